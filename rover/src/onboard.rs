//! What the rover keeps across a restart, in its journal in the run folder
//! (`rover-journal.sqlite`, [`vap_transport::journal`]): its end of the
//! reliable transport (what it has received of the Earth station's streams,
//! and everything it sent home that Earth has not acknowledged yet: the
//! store and forward of its acknowledgements, events and data), the last
//! upload sequence number it accepted (so that a restarted rover still refuses
//! a replay), and the program in progress.
//!
//! A rover restarted in the middle of a program does not run it on: it does
//! not know what the interrupted task did (a drive half done, an experiment
//! half run). It ends the program the way a fault does ([`Progress::interrupted`]):
//! the task in progress fails with the reason, the program completes with
//! the counts, and the rover waits for Earth in its safe mode. Every task is so
//! executed at most once, and Earth hears of each.
//!
//! The journal is written before anything it records leaves the rover
//! ([`OnBoard::save`] is called before publishing): what Earth sees
//! acknowledged has been done and is remembered.

use std::path::Path;

use serde::{Deserialize, Serialize};
use vap_protocol::{Message, TaskEventKind, Teleprogram};
use vap_transport::journal::{Journal, JournalError};
use vap_transport::{Endpoint, TransportConfig};

/// The journal's file name in the run folder.
pub const FILE_NAME: &str = "rover-journal.sqlite";

/// The program being executed, as far as its events went.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Progress {
    /// The program's id.
    pub program_id: String,
    /// Its task ids, in order.
    pub tasks: Vec<String>,
    /// Tasks completed so far.
    pub completed: u32,
    /// Tasks failed so far.
    pub failed: u32,
}

impl Progress {
    /// A program accepted, nothing run yet.
    pub fn new(program: &Teleprogram) -> Self {
        Progress {
            program_id: program.id.clone(),
            tasks: program.tasks.iter().map(|t| t.id.clone()).collect(),
            completed: 0,
            failed: 0,
        }
    }

    /// Follows one of the program's events; false once the program is over.
    pub fn event(&mut self, event: &TaskEventKind) -> bool {
        match event {
            TaskEventKind::Completed => self.completed += 1,
            TaskEventKind::Failed { .. } => self.failed += 1,
            TaskEventKind::ProgramCompleted { .. } => return false,
            TaskEventKind::Started
            | TaskEventKind::Rerouted { .. }
            | TaskEventKind::Perceived { .. }
            | TaskEventKind::Localised { .. }
            | TaskEventKind::Detoured { .. }
            | TaskEventKind::Modelled { .. }
            | TaskEventKind::Transmitted { .. } => {}
        }
        true
    }

    /// The events that end a program interrupted by a restart: the task that
    /// was running (or due next) fails with `reason`, then the program
    /// completes with the counts.
    pub fn interrupted(&self, reason: &str) -> Vec<Message> {
        let mut out = Vec::new();
        let index = self.completed + self.failed;
        let mut failed = self.failed;
        if let Some(task_id) = self.tasks.get(index as usize) {
            failed += 1;
            out.push(Message::TaskEvent {
                program_id: self.program_id.clone(),
                task_id: task_id.clone(),
                task_index: index,
                event: TaskEventKind::Failed { reason: reason.to_string() },
            });
        }
        out.push(Message::TaskEvent {
            program_id: self.program_id.clone(),
            task_id: String::new(),
            task_index: index + u32::from(failed > self.failed),
            event: TaskEventKind::ProgramCompleted { completed: self.completed, failed },
        });
        out
    }
}

/// The rover's own memory (besides the transport).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Memory {
    /// The last upload sequence number accepted.
    pub last_upload: Option<u64>,
    /// The program in progress.
    pub program: Option<Progress>,
}

/// Why the journal failed.
#[derive(Debug, thiserror::Error)]
pub enum OnBoardError {
    /// SQLite said no.
    #[error(transparent)]
    Journal(#[from] JournalError),
    /// A journalled value does not read back.
    #[error("rover journal: {0}")]
    Corrupt(String),
}

const TRANSPORT: &str = "transport";
const MEMORY: &str = "memory";

/// The rover's journal, its transport end and its memory.
#[derive(Debug)]
pub struct OnBoard {
    journal: Journal,
    /// The rover's end of the reliable transport.
    pub transport: Endpoint<Message>,
    /// What it remembers.
    pub memory: Memory,
    /// Whether something changed since the last save.
    pub dirty: bool,
}

impl OnBoard {
    /// Opens the journal in `run_dir` (empty the first time) and reads back what it holds.
    pub fn open(run_dir: &Path, config: TransportConfig) -> Result<OnBoard, OnBoardError> {
        let journal = Journal::open(&run_dir.join(FILE_NAME))?;
        let transport = match journal.load(TRANSPORT)? {
            Some(bytes) => {
                Endpoint::from_state_bytes(config, &bytes).map_err(|e| OnBoardError::Corrupt(e.to_string()))?
            }
            None => Endpoint::new(config),
        };
        let memory = match journal.load(MEMORY)? {
            Some(bytes) => serde_json::from_slice(&bytes).map_err(|e| OnBoardError::Corrupt(e.to_string()))?,
            None => Memory::default(),
        };
        Ok(OnBoard { journal, transport, memory, dirty: false })
    }

    /// Writes the transport state and the memory, in one transaction.
    pub fn save(&mut self) -> Result<(), OnBoardError> {
        let memory = serde_json::to_vec(&self.memory).map_err(|e| OnBoardError::Corrupt(e.to_string()))?;
        let transport = self.transport.state_bytes();
        self.journal.save(&[(TRANSPORT, &transport), (MEMORY, &memory)])?;
        self.dirty = false;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_clock::MissionTime;
    use vap_protocol::{Priority, Task, TaskAction};

    fn program() -> Teleprogram {
        let wait = |id: &str| Task { id: id.into(), action: TaskAction::Wait { duration_s: 1.0 } };
        Teleprogram { id: "p".into(), tasks: vec![wait("a"), wait("b"), wait("c")], network: None, map: None }
    }

    fn events(m: &[Message]) -> Vec<(u32, String, TaskEventKind)> {
        m.iter()
            .map(|m| match m {
                Message::TaskEvent { task_index, task_id, event, .. } => (*task_index, task_id.clone(), event.clone()),
                other => panic!("{other:?}"),
            })
            .collect()
    }

    #[test]
    fn an_interrupted_program_fails_the_task_in_progress_and_completes_with_the_counts() {
        let mut p = Progress::new(&program());
        assert!(p.event(&TaskEventKind::Started));
        assert!(p.event(&TaskEventKind::Completed));
        assert!(p.event(&TaskEventKind::Started));
        let why = "the rover restarted".to_string();
        assert_eq!(
            events(&p.interrupted(&why)),
            [
                (1, "b".into(), TaskEventKind::Failed { reason: why.clone() }),
                (2, String::new(), TaskEventKind::ProgramCompleted { completed: 1, failed: 1 }),
            ]
        );
        // Every task done but the completion not yet sent: only the completion.
        assert!(p.event(&TaskEventKind::Completed) && p.event(&TaskEventKind::Completed));
        assert_eq!(
            events(&p.interrupted(&why)),
            [(3, String::new(), TaskEventKind::ProgramCompleted { completed: 3, failed: 0 })]
        );
        assert!(!p.event(&TaskEventKind::ProgramCompleted { completed: 3, failed: 0 }));
    }

    #[test]
    fn the_memory_and_the_transport_come_back_after_a_kill() {
        let dir = tempfile::tempdir().unwrap();
        let mut b = OnBoard::open(dir.path(), TransportConfig::default()).unwrap();
        assert_eq!((b.memory.clone(), b.transport.unacknowledged_count()), (Memory::default(), 0));
        b.memory = Memory { last_upload: Some(4), program: Some(Progress::new(&program())) };
        let hb = Message::Heartbeat { node: vap_protocol::Node::Rover, started: MissionTime(0) };
        b.transport.send(MissionTime(5), Priority::Event, hb, 10).unwrap();
        b.save().unwrap();
        std::mem::forget(b);
        let b = OnBoard::open(dir.path(), TransportConfig::default()).unwrap();
        assert_eq!(b.memory.last_upload, Some(4));
        assert_eq!(b.memory.program.as_ref().map(|p| p.tasks.len()), Some(3));
        assert_eq!(b.transport.unacknowledged_count(), 1, "what Earth has not acknowledged is still held");
    }
}
