//! Task-by-task execution of a teleprogram, without an operator.
//!
//! A plain state machine driven by mission time: [`Executor::advance`] moves
//! the rover to `now` and returns what happened (task events, data to send).
//! The motion model is kinematic for now (turn in place towards the next
//! waypoint, then drive straight at the set speed); the rover's real
//! hardware replaces it when the world simulator serves the drive.

use vap_clock::{MissionDuration, MissionTime};
use vap_protocol::{Pose2, RoverState, Task, TaskAction, TaskEventKind, Teleprogram};

/// Something the executor wants the rover to report or do.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    /// A task event (the program's completion is the last one).
    Event {
        /// Index of the task.
        task_index: u32,
        /// Id of the task (empty for the program's completion).
        task_id: String,
        /// What happened.
        event: TaskEventKind,
        /// The mission time at which it happened.
        at: MissionTime,
    },
    /// Send a data product home.
    Transmit {
        /// Which product.
        product: String,
        /// How many bytes.
        bytes: u64,
        /// The task that asked.
        task_id: String,
    },
}

#[derive(Clone, Debug, PartialEq)]
enum Phase {
    /// The task at `index` has not started yet.
    Pending,
    /// Driving: next waypoint index.
    Driving { next: usize },
    /// Busy until `until`.
    Busy { until: MissionTime },
}

/// Executes one program.
#[derive(Clone, Debug)]
pub struct Executor {
    program: Teleprogram,
    index: usize,
    phase: Phase,
    pose: Pose2,
    odometry_m: f64,
    speed_mps: f64,
    clock: MissionTime,
    completed: u32,
    failed: u32,
    finished: bool,
}

impl Executor {
    /// Starts executing `program` at `now` from `pose`. The program must have been validated.
    pub fn new(program: Teleprogram, pose: Pose2, speed_mps: f64, now: MissionTime) -> Self {
        Executor {
            program,
            index: 0,
            phase: Phase::Pending,
            pose,
            odometry_m: 0.0,
            speed_mps,
            clock: now,
            completed: 0,
            failed: 0,
            finished: false,
        }
    }

    /// The program's id.
    pub fn program_id(&self) -> &str {
        &self.program.id
    }
    /// Where the rover is (site frame).
    pub fn pose(&self) -> Pose2 {
        self.pose
    }
    /// Distance driven, metres.
    pub fn odometry_m(&self) -> f64 {
        self.odometry_m
    }
    /// Whether the whole program has run.
    pub fn finished(&self) -> bool {
        self.finished
    }
    /// The current task's id.
    pub fn current_task(&self) -> Option<&str> {
        (!self.finished).then(|| self.program.tasks.get(self.index).map(|t| t.id.as_str())).flatten()
    }
    /// What the rover is doing.
    pub fn state(&self) -> RoverState {
        if self.finished {
            return RoverState::Idle;
        }
        match self.program.tasks.get(self.index).map(|t| &t.action) {
            Some(TaskAction::MoveTo { .. }) => RoverState::Moving,
            Some(TaskAction::Wait { .. }) => RoverState::Waiting,
            Some(TaskAction::Experiment { .. }) => RoverState::Experimenting,
            Some(TaskAction::Transmit { .. }) => RoverState::Transmitting,
            None => RoverState::Idle,
        }
    }

    /// Mission time at which something next happens (for sleeping), if anything is pending.
    pub fn next_deadline(&self) -> Option<MissionTime> {
        match &self.phase {
            _ if self.finished => None,
            Phase::Busy { until } => Some(*until),
            Phase::Pending => Some(self.clock),
            Phase::Driving { next } => {
                let task = &self.program.tasks[self.index];
                let TaskAction::MoveTo { waypoints } = &task.action else { return Some(self.clock) };
                let [x, y] = waypoints[*next];
                let d = (x - self.pose.x_m).hypot(y - self.pose.y_m);
                Some(self.clock + MissionDuration::from_secs_f64(d / self.speed_mps))
            }
        }
    }

    /// Runs the program up to mission time `now`.
    pub fn advance(&mut self, now: MissionTime) -> Vec<Output> {
        let mut out = Vec::new();
        // Each pass either finishes a phase or consumes all the time up to `now`.
        while !self.finished && self.clock <= now {
            let task: Task = self.program.tasks[self.index].clone();
            let ti = self.index as u32;
            match self.phase.clone() {
                Phase::Pending => {
                    out.push(Output::Event {
                        task_index: ti,
                        task_id: task.id.clone(),
                        event: TaskEventKind::Started,
                        at: self.clock,
                    });
                    self.phase = match &task.action {
                        TaskAction::MoveTo { .. } => Phase::Driving { next: 0 },
                        TaskAction::Wait { duration_s } | TaskAction::Experiment { duration_s, .. } => {
                            Phase::Busy { until: self.clock + MissionDuration::from_secs_f64(*duration_s) }
                        }
                        TaskAction::Transmit { product, bytes } => {
                            out.push(Output::Transmit {
                                product: product.clone(),
                                bytes: *bytes,
                                task_id: task.id.clone(),
                            });
                            Phase::Busy { until: self.clock }
                        }
                    };
                }
                Phase::Busy { until } => {
                    if until > now {
                        self.clock = now;
                        break;
                    }
                    self.clock = until;
                    self.finish_task(&mut out, TaskEventKind::Completed);
                }
                Phase::Driving { next } => {
                    let TaskAction::MoveTo { waypoints } = &task.action else {
                        unreachable!("driving a non-move task")
                    };
                    let [x, y] = waypoints[next];
                    let (dx, dy) = (x - self.pose.x_m, y - self.pose.y_m);
                    let dist = dx.hypot(dy);
                    if dist > 1e-9 {
                        self.pose.yaw_rad = dy.atan2(dx);
                    }
                    let available = (now - self.clock).as_secs_f64() * self.speed_mps;
                    if available + 1e-9 < dist {
                        let f = available / dist;
                        self.pose.x_m += dx * f;
                        self.pose.y_m += dy * f;
                        self.odometry_m += available;
                        self.clock = now;
                        break;
                    }
                    self.pose.x_m = x;
                    self.pose.y_m = y;
                    self.odometry_m += dist;
                    self.clock += MissionDuration::from_secs_f64(dist / self.speed_mps);
                    if next + 1 < waypoints.len() {
                        self.phase = Phase::Driving { next: next + 1 };
                    } else {
                        self.finish_task(&mut out, TaskEventKind::Completed);
                    }
                }
            }
        }
        out
    }

    fn finish_task(&mut self, out: &mut Vec<Output>, event: TaskEventKind) {
        let task = &self.program.tasks[self.index];
        if matches!(event, TaskEventKind::Failed { .. }) {
            self.failed += 1;
        } else {
            self.completed += 1;
        }
        out.push(Output::Event { task_index: self.index as u32, task_id: task.id.clone(), event, at: self.clock });
        self.index += 1;
        self.phase = Phase::Pending;
        if self.index == self.program.tasks.len() {
            self.finished = true;
            out.push(Output::Event {
                task_index: self.index as u32,
                task_id: String::new(),
                event: TaskEventKind::ProgramCompleted { completed: self.completed, failed: self.failed },
                at: self.clock,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn program() -> Teleprogram {
        Teleprogram {
            id: "p".into(),
            tasks: vec![
                Task { id: "m".into(), action: TaskAction::MoveTo { waypoints: vec![[3.0, 4.0], [3.0, 10.0]] } },
                Task { id: "e".into(), action: TaskAction::Experiment { name: "x".into(), duration_s: 100.0 } },
                Task { id: "s".into(), action: TaskAction::Transmit { product: "x".into(), bytes: 10 } },
            ],
        }
    }

    fn t(s: f64) -> MissionTime {
        MissionTime::from_secs_f64(s)
    }

    #[test]
    fn drives_at_speed_then_runs_the_experiment_then_transmits() {
        let mut ex = Executor::new(program(), Pose2::default(), 0.5, t(0.0));
        let out = ex.advance(t(5.0));
        assert_eq!(out.len(), 1, "{out:?}");
        assert!((ex.pose().x_m - 1.5).abs() < 1e-9 && (ex.pose().y_m - 2.0).abs() < 1e-9);
        assert_eq!(ex.state(), RoverState::Moving);
        // 5 m then 6 m at 0.5 m/s: the move ends at 22 s.
        let out = ex.advance(t(21.9));
        assert!(out.is_empty());
        let out = ex.advance(t(22.0));
        assert!(matches!(&out[0], Output::Event { event: TaskEventKind::Completed, at, .. } if *at == t(22.0)));
        assert!((ex.odometry_m() - 11.0).abs() < 1e-9);
        assert_eq!(ex.state(), RoverState::Experimenting);
        let out = ex.advance(t(200.0));
        // experiment completes at 122, transmit starts, completes, program completes.
        let kinds: Vec<_> = out
            .iter()
            .map(|o| match o {
                Output::Event { event, task_id, .. } => format!("{task_id}:{event:?}"),
                Output::Transmit { product, .. } => format!("tx:{product}"),
            })
            .collect();
        assert_eq!(
            kinds,
            ["e:Completed", "s:Started", "tx:x", "s:Completed", ":ProgramCompleted { completed: 3, failed: 0 }"]
        );
        assert!(ex.finished());
        assert_eq!(ex.next_deadline(), None);
    }

    #[test]
    fn advancing_in_small_steps_gives_the_same_result_as_one_big_step() {
        let mut a = Executor::new(program(), Pose2::default(), 0.3, t(0.0));
        let mut b = a.clone();
        let big = a.advance(t(500.0));
        let mut small = Vec::new();
        let mut s = 0.0;
        while s <= 500.0 {
            small.extend(b.advance(t(s)));
            s += 0.7;
        }
        small.extend(b.advance(t(500.0)));
        assert_eq!(big, small);
        assert_eq!(a.pose(), b.pose());
    }
}
