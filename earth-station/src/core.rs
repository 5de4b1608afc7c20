//! The Earth station's pure core: what the station decides, driven by mission
//! time and by what arrives, with no network (the tests drive it directly;
//! [`crate::run`] wires it to zenoh, the recorder and standard output).
//!
//! - In **operator mode** (`automatic: false`) nothing is uploaded or planned
//!   automatically: the station builds its map and an operator plans and uploads
//!   through the API; the outcome is still the first conclusion below.
//! - A **given** program (written by the operator) is uploaded at `upload_at`, once.
//! - A **planned** program: when the site map is ready the station asks for the
//!   program to be planned on it ([`Action::PlanProgram`]); once planned it is
//!   uploaded at `upload_at` or at once if that has passed, once. A map that
//!   could not be built, or a plan that could not be made, ends the mission
//!   (`planning_failed`, with the reason): nothing is uploaded.
//! - The mission's outcome is the first of: the program's rejection on board,
//!   its completion (with the counts the rover reports), a planning failure, or
//!   the deadline passing with none of them. It is announced once and never
//!   changes after.
//! - When both views of one acquisition of the orbiter's stereo pair have
//!   arrived (two `ImageProduct`s, views 1 and 2, the same acquisition time),
//!   it asks for the site map to be built from them, once per mission: a
//!   station restarted with a map it had built reloads that one instead
//!   ([`Station::map_reloading`], [`Station::map_reloaded`]).
//! - Everything else that arrives (telemetry, events, data, heartbeats) only
//!   gets recorded by the caller.

use std::collections::BTreeMap;

use vap_clock::MissionTime;
use vap_protocol::{AckOutcome, Envelope, ImageMeta, Message, TaskEventKind, Teleprogram};

use crate::record::Outcome;

/// What the station does, for the caller to carry out.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// Send the teleprogram up.
    Upload(Teleprogram),
    /// The mission's outcome is known: say it (once).
    Announce(Outcome),
    /// Both views of the orbiter's pair are here: build the site map (once).
    BuildMap(OrbiterPair),
    /// The map is ready: plan the program on it (once; a planned mission only).
    PlanProgram,
}

/// One acquisition of the orbiter's stereo pair, as it arrived: views 1 and 2.
#[derive(Clone, Debug, PartialEq)]
pub struct OrbiterPair {
    /// Each view's metadata (camera model included) and grey pixels, row-major.
    pub views: [(ImageMeta, Vec<u8>); 2],
}

/// The station's plan: the program (or that it is to be planned) and when to
/// upload it, and the deadline.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// The teleprogram as written (validated before the station starts), or None:
    /// plan it on the map.
    pub program: Option<Teleprogram>,
    /// Mission time of the upload.
    pub upload_at: MissionTime,
    /// Mission time after which the outcome is `timeout` if nothing concluded.
    pub deadline: MissionTime,
    /// Plan and upload automatically (false: operator mode, the operator does both).
    pub automatic: bool,
}

/// The Earth station's state.
#[derive(Clone, Debug)]
pub struct Station {
    plan: Plan,
    /// The program to upload, once known (given, or planned).
    program: Option<Teleprogram>,
    planning_asked: bool,
    uploaded: bool,
    outcome: Option<Outcome>,
    /// Orbiter views waiting for their other half, by (acquisition, view).
    views: BTreeMap<(MissionTime, u8), (ImageMeta, Vec<u8>)>,
    map_requested: bool,
}

impl Station {
    /// A station that has done nothing yet.
    pub fn new(plan: Plan) -> Self {
        Station {
            program: if plan.automatic { plan.program.clone() } else { None },
            plan,
            planning_asked: false,
            uploaded: false,
            outcome: None,
            views: BTreeMap::new(),
            map_requested: false,
        }
    }

    /// Goes on from the outcome a station concluded before it restarted (from
    /// its store): concluded again, so announced again (once), and final.
    /// (A program uploaded before is not uploaded again: the store refuses it.)
    pub fn restore(&mut self, outcome: Option<Outcome>) -> Vec<Action> {
        outcome.and_then(|o| self.conclude(o)).into_iter().collect()
    }

    /// What is due at `now`.
    pub fn tick(&mut self, now: MissionTime) -> Vec<Action> {
        let mut out = Vec::new();
        if !self.uploaded
            && self.outcome.is_none()
            && now >= self.plan.upload_at
            && let Some(program) = &self.program
        {
            self.uploaded = true;
            out.push(Action::Upload(program.clone()));
        }
        if self.outcome.is_none() && now >= self.plan.deadline {
            out.extend(self.conclude(Outcome::Timeout));
        }
        out
    }

    /// A message from the downlink.
    pub fn received(&mut self, env: &Envelope) -> Vec<Action> {
        if let Message::ImageProduct { meta, pixels } = &env.body {
            return self.orbiter_view(meta, pixels).into_iter().collect();
        }
        let concluded = match &env.body {
            Message::TeleprogramAck { outcome: AckOutcome::Rejected { reason, .. }, .. } => {
                Some(Outcome::Rejected { reason: reason.clone() })
            }
            Message::TaskEvent { event: TaskEventKind::ProgramCompleted { completed, failed }, .. } => {
                Some(Outcome::Completed { completed: *completed, failed: *failed })
            }
            _ => None,
        };
        concluded.and_then(|o| self.conclude(o)).into_iter().collect()
    }

    fn orbiter_view(&mut self, meta: &ImageMeta, pixels: &[u8]) -> Option<Action> {
        if self.map_requested || !(meta.view == 1 || meta.view == 2) {
            return None;
        }
        self.views.insert((meta.acquired, meta.view), (meta.clone(), pixels.to_vec()));
        let (k1, k2) = ((meta.acquired, 1), (meta.acquired, 2));
        if !(self.views.contains_key(&k1) && self.views.contains_key(&k2)) {
            return None;
        }
        let views = [self.views.remove(&k1)?, self.views.remove(&k2)?];
        self.map_requested = true;
        self.views.clear();
        Some(Action::BuildMap(OrbiterPair { views }))
    }

    /// Whether the site map was asked for.
    pub fn map_requested(&self) -> bool {
        self.map_requested
    }

    /// The station restarted with a site map it had built: it is being reloaded
    /// from the run folder, so a pair arriving meanwhile builds nothing.
    pub fn map_reloading(&mut self) {
        self.map_requested = true;
        self.views.clear();
    }

    /// The site map built before the restart is reloaded (`Ok`), or could not be
    /// (`Err`, why: then the next pair builds it again). Reloaded, it is as if just
    /// built ([`Station::map_done`]), unless the station had planned its program
    /// on it already (`planned_before`: the program is in the store, uploaded).
    pub fn map_reloaded(&mut self, result: Result<(), String>, planned_before: bool) -> Vec<Action> {
        match result {
            Ok(()) if planned_before => {
                self.planning_asked = true;
                Vec::new()
            }
            Ok(()) => self.map_done(Ok(())),
            Err(_) => {
                self.map_requested = false;
                Vec::new()
            }
        }
    }

    /// The site map is built (`Ok`) or could not be (`Err`, why).
    pub fn map_done(&mut self, result: Result<(), String>) -> Vec<Action> {
        if !self.plan.automatic || self.plan.program.is_some() || self.planning_asked {
            return Vec::new();
        }
        match result {
            Ok(()) => {
                self.planning_asked = true;
                vec![Action::PlanProgram]
            }
            Err(reason) => self
                .conclude(Outcome::PlanningFailed { reason: format!("no site map: {reason}") })
                .into_iter()
                .collect(),
        }
    }

    /// The planned program (`Ok`, validated by the caller), or why none could be
    /// planned; then [`Station::tick`] uploads it when due.
    pub fn planned(&mut self, result: Result<Teleprogram, String>) -> Vec<Action> {
        if !self.plan.automatic || self.plan.program.is_some() || self.program.is_some() {
            return Vec::new();
        }
        match result {
            Ok(program) => {
                self.program = Some(program);
                Vec::new()
            }
            Err(reason) => self.conclude(Outcome::PlanningFailed { reason }).into_iter().collect(),
        }
    }

    fn conclude(&mut self, outcome: Outcome) -> Option<Action> {
        if self.outcome.is_some() {
            return None;
        }
        self.outcome = Some(outcome.clone());
        Some(Action::Announce(outcome))
    }

    /// The next mission time at which [`Station::tick`] has something to do (None: nothing planned).
    pub fn next_deadline(&self) -> Option<MissionTime> {
        let upload =
            (!self.uploaded && self.program.is_some() && self.outcome.is_none()).then_some(self.plan.upload_at);
        let deadline = self.outcome.is_none().then_some(self.plan.deadline);
        [upload, deadline].into_iter().flatten().min()
    }

    /// The outcome, once known.
    pub fn outcome(&self) -> Option<&Outcome> {
        self.outcome.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_protocol::Node;

    fn s(t: f64) -> MissionTime {
        MissionTime::from_secs_f64(t)
    }

    fn station() -> Station {
        let program = Teleprogram { id: "p".into(), tasks: vec![], network: None, map: None };
        Station::new(Plan { program: Some(program), upload_at: s(30.0), deadline: s(1000.0), automatic: true })
    }

    fn planned_station() -> Station {
        Station::new(Plan { program: None, upload_at: s(30.0), deadline: s(1000.0), automatic: true })
    }

    #[test]
    fn in_operator_mode_nothing_is_planned_or_uploaded_but_the_outcome_still_concludes() {
        for program in [None, Some(Teleprogram { id: "p".into(), tasks: vec![], network: None, map: None })] {
            let mut st = Station::new(Plan { program, upload_at: s(30.0), deadline: s(1000.0), automatic: false });
            assert!(st.tick(s(500.0)).is_empty(), "no automatic upload");
            assert!(st.map_done(Ok(())).is_empty(), "no automatic planning");
            assert!(
                st.map_done(Err("no pair".into())).is_empty(),
                "a missing map ends nothing: the operator may upload a program of their own"
            );
            assert_eq!(st.next_deadline(), Some(s(1000.0)));
            // The operator's program completes: that is the outcome.
            let a = st.received(&from_rover(completed(2, 0)));
            assert_eq!(a, vec![Action::Announce(Outcome::Completed { completed: 2, failed: 0 })]);
        }
        let mut st = Station::new(Plan { program: None, upload_at: s(30.0), deadline: s(1000.0), automatic: false });
        assert_eq!(st.tick(s(1000.0)), vec![Action::Announce(Outcome::Timeout)], "it waits up to the deadline");
    }

    #[test]
    fn a_planned_program_is_asked_for_when_the_map_is_ready_and_uploaded_once_planned() {
        let mut st = planned_station();
        // Nothing to upload at upload time: nothing planned yet.
        assert!(st.tick(s(30.0)).is_empty());
        assert_eq!(st.next_deadline(), Some(s(1000.0)));
        assert_eq!(st.map_done(Ok(())), vec![Action::PlanProgram]);
        assert!(st.map_done(Ok(())).is_empty(), "planning is asked for once");
        let program = Teleprogram { id: "planned".into(), tasks: vec![], network: None, map: None };
        assert!(st.planned(Ok(program.clone())).is_empty());
        // Upload time has passed: due at once, and only once.
        assert_eq!(st.next_deadline(), Some(s(30.0)));
        assert_eq!(st.tick(s(400.0)), vec![Action::Upload(program)]);
        assert!(st.tick(s(401.0)).is_empty());
    }

    #[test]
    fn a_map_or_a_plan_that_fails_ends_the_mission_without_an_upload() {
        let mut st = planned_station();
        let a = st.map_done(Err("no target".into()));
        assert_eq!(a, vec![Action::Announce(Outcome::PlanningFailed { reason: "no site map: no target".into() })]);
        assert!(st.tick(s(500.0)).is_empty());
        let mut st = planned_station();
        st.map_done(Ok(()));
        let a = st.planned(Err("goal 0 (rocks) is outside the map".into()));
        assert!(matches!(&a[..], [Action::Announce(Outcome::PlanningFailed { reason })] if reason.contains("outside")));
        assert!(st.tick(s(500.0)).is_empty());
        assert_eq!(st.next_deadline(), None);
    }

    #[test]
    fn a_given_program_ignores_the_map() {
        let mut st = station();
        assert!(st.map_done(Ok(())).is_empty());
        assert!(st.planned(Err("x".into())).is_empty());
        assert!(matches!(st.tick(s(30.0)).as_slice(), [Action::Upload(p)] if p.id == "p"));
    }

    fn from_rover(body: Message) -> Envelope {
        Envelope::new(Node::Rover, 0, s(1.0), body)
    }

    fn completed(completed: u32, failed: u32) -> Message {
        Message::TaskEvent {
            program_id: "p".into(),
            task_id: String::new(),
            task_index: 0,
            event: TaskEventKind::ProgramCompleted { completed, failed },
        }
    }

    #[test]
    fn uploads_once_at_its_time() {
        let mut st = station();
        assert_eq!(st.next_deadline(), Some(s(30.0)));
        assert!(st.tick(s(29.9)).is_empty());
        assert!(matches!(st.tick(s(30.0)).as_slice(), [Action::Upload(p)] if p.id == "p"));
        assert!(st.tick(s(31.0)).is_empty());
        assert_eq!(st.next_deadline(), Some(s(1000.0)));
    }

    #[test]
    fn the_first_conclusion_is_the_outcome_and_is_announced_once() {
        let mut st = station();
        st.tick(s(30.0));
        let ack = Message::TeleprogramAck { program_id: "p".into(), sequence: 1, outcome: AckOutcome::Accepted };
        assert!(st.received(&from_rover(ack)).is_empty());
        let a = st.received(&from_rover(completed(3, 1)));
        assert_eq!(a, vec![Action::Announce(Outcome::Completed { completed: 3, failed: 1 })]);
        // A late duplicate, a rejection, or the deadline change nothing.
        assert!(st.received(&from_rover(completed(3, 0))).is_empty());
        assert!(st.tick(s(2000.0)).is_empty());
        assert_eq!(st.outcome(), Some(&Outcome::Completed { completed: 3, failed: 1 }));
        assert_eq!(st.next_deadline(), None);
    }

    fn view(view: u8, acquired_s: f64) -> Envelope {
        let meta = ImageMeta {
            product_id: format!("orbiter-1-view{view}"),
            view,
            width: 2,
            height: 1,
            gsd_m: 0.5,
            acquired: s(acquired_s),
            camera_json: String::new(),
        };
        Envelope::new(Node::OrbiterSim, view as u64, s(60.0), Message::ImageProduct { meta, pixels: vec![view, view] })
    }

    #[test]
    fn the_map_is_asked_for_once_both_views_of_one_acquisition_are_here() {
        let mut st = station();
        assert!(st.received(&view(2, 60.0)).is_empty());
        // View 1 of another acquisition does not make a pair with it.
        assert!(st.received(&view(1, 90.0)).is_empty());
        let a = st.received(&view(1, 60.0));
        match a.as_slice() {
            [Action::BuildMap(pair)] => {
                assert_eq!((pair.views[0].0.view, pair.views[1].0.view), (1, 2));
                assert_eq!(pair.views[0].0.acquired, pair.views[1].0.acquired);
                assert_eq!((pair.views[0].1.clone(), pair.views[1].1.clone()), (vec![1, 1], vec![2, 2]));
            }
            other => panic!("{other:?}"),
        }
        assert!(st.map_requested());
        // Later views (a second acquisition) ask for nothing more.
        assert!(st.received(&view(2, 90.0)).is_empty());
    }

    #[test]
    fn a_site_map_reloaded_after_a_restart_is_not_built_again_and_planned_on_unless_planned_before() {
        // Reloading: a pair arriving meanwhile builds nothing; reloaded, the program is planned on it.
        let mut st = planned_station();
        st.map_reloading();
        assert!(st.received(&view(1, 60.0)).is_empty() && st.received(&view(2, 60.0)).is_empty());
        assert_eq!(st.map_reloaded(Ok(()), false), vec![Action::PlanProgram]);
        assert!(st.map_done(Ok(())).is_empty(), "planning is asked for once");
        // Planned (and uploaded) before the restart: not planned again.
        let mut st = planned_station();
        st.map_reloading();
        assert!(st.map_reloaded(Ok(()), true).is_empty());
        assert!(st.map_done(Ok(())).is_empty());
        assert!(st.tick(s(500.0)).is_empty(), "nothing to upload again");
        // The reload failed: the next pair builds the map.
        let mut st = planned_station();
        st.map_reloading();
        assert!(st.map_reloaded(Err("dem.tif is gone".into()), false).is_empty());
        assert!(st.outcome().is_none(), "a failed reload ends nothing");
        assert!(st.received(&view(1, 90.0)).is_empty());
        assert!(matches!(st.received(&view(2, 90.0)).as_slice(), [Action::BuildMap(_)]));
        // Operator mode and a given program plan nothing on a reloaded map.
        let mut st = Station::new(Plan { program: None, upload_at: s(30.0), deadline: s(1000.0), automatic: false });
        st.map_reloading();
        assert!(st.map_reloaded(Ok(()), false).is_empty());
        let mut st = station();
        st.map_reloading();
        assert!(st.map_reloaded(Ok(()), false).is_empty());
    }

    #[test]
    fn a_restored_outcome_is_announced_again_and_final() {
        let mut st = station();
        assert!(st.restore(None).is_empty());
        let done = Outcome::Completed { completed: 1, failed: 0 };
        assert_eq!(st.restore(Some(done.clone())), vec![Action::Announce(done.clone())]);
        assert!(st.tick(s(2000.0)).iter().all(|a| !matches!(a, Action::Announce(_))), "no timeout after it");
        assert_eq!(st.outcome(), Some(&done));
    }

    #[test]
    fn a_rejection_or_the_deadline_concludes() {
        let mut st = station();
        let rejected = Message::TeleprogramAck {
            program_id: "p".into(),
            sequence: 1,
            outcome: AckOutcome::Rejected { task_index: Some(0), reason: "no".into() },
        };
        assert_eq!(
            st.received(&from_rover(rejected)),
            vec![Action::Announce(Outcome::Rejected { reason: "no".into() })]
        );
        let mut st = station();
        let a = st.tick(s(1000.0));
        assert_eq!(a.len(), 2, "{a:?}");
        assert!(matches!(a[0], Action::Upload(_)));
        assert_eq!(a[1], Action::Announce(Outcome::Timeout));
    }
}
