//! A run's records as types.
//!
//! - [`link::LinkRecord`]: one line of `link-records.jsonl` per message that
//!   reached the link (written by `vap-link`);
//! - [`earth::EarthRecord`]: one line of `earth-records.jsonl` per message the
//!   Earth station sent or received, its map's progress and its end;
//! - [`summary::Summary`]: the launcher's `summary.json`;
//! - [`foxglove`]: the mission's messages as Foxglove's well-known schemas
//!   (JSON encoding), and [`mcap_file`]: `mission.mcap`, written live in
//!   chunks and read back (up to the last complete chunk of a truncated file);
//! - [`truth::TruthRow`]: one line of `truth-track.csv` per true pose of the
//!   simulator (written by orbiter-sim, read by the launcher's evaluation).
//!
//! One writer ([`JsonlWriter`]) and one strict reader ([`read_jsonl`]) for the
//! JSONL files: a line that does not parse as its record is an error naming
//! the file and the line, never a panic nor a silently skipped line.
//!
//! No networking here (no zenoh, no tokio): the segments, the recorder and the
//! launcher's report share these types.

pub mod earth;
pub mod foxglove;
pub mod link;
pub mod mcap_file;
pub mod summary;
pub mod truth;

use std::io::Write as _;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

pub use earth::{EarthRecord, MapEvent, MapState, Outcome, PlanEvent};
pub use link::{Channel, LinkKind, LinkRecord, Undelivered};
pub use summary::{EndInfo, Evaluation, Summary};

/// The link's records in a run folder.
pub const LINK_RECORDS: &str = "link-records.jsonl";
/// The Earth station's records in a run folder.
pub const EARTH_RECORDS: &str = "earth-records.jsonl";
/// The launcher's summary in a run folder.
pub const SUMMARY: &str = "summary.json";
/// The recording of both networks in a run folder.
pub const MISSION_MCAP: &str = "mission.mcap";

/// Why a record file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created, written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A line is not a record of the file's kind.
    #[error("{path}: line {line}: not a {what} record: {source}")]
    Line {
        /// The file.
        path: PathBuf,
        /// The line number, from 1.
        line: usize,
        /// What the line should have been.
        what: &'static str,
        /// What is wrong with it.
        source: serde_json::Error,
    },
    /// A record could not be encoded.
    #[error("{path}: encoding a record: {source}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// Why.
        source: serde_json::Error,
    },
    /// A whole-file JSON record (e.g. `summary.json`) does not parse.
    #[error("{path}: not a {what}: {source}")]
    File {
        /// The file.
        path: PathBuf,
        /// What it should have been.
        what: &'static str,
        /// Why.
        source: serde_json::Error,
    },
    /// A line of a CSV record file is not a row of its kind.
    #[error("{path}: line {line}: {reason}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// The line number, from 1.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// An MCAP file could not be written or read.
    #[error("{path}: {reason}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// A kind of JSONL record: names itself in errors.
pub trait Record: Serialize + DeserializeOwned {
    /// What a line of this kind is (`"link"`, `"Earth station"`).
    const WHAT: &'static str;
}

/// Appends records of one kind to a JSONL file, one JSON object per line.
#[derive(Debug)]
pub struct JsonlWriter<T> {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    kind: PhantomData<fn(&T)>,
}

impl<T: Record> JsonlWriter<T> {
    /// Creates (truncates) the file.
    pub fn create(path: &Path) -> Result<JsonlWriter<T>, RecordError> {
        let f = std::fs::File::create(path).map_err(|source| RecordError::Io { path: path.to_path_buf(), source })?;
        Ok(JsonlWriter { path: path.to_path_buf(), out: std::io::BufWriter::new(f), kind: PhantomData })
    }

    /// Opens the file to append to it (creating it when absent): a process
    /// restarted on its run folder goes on with the same file.
    pub fn append(path: &Path) -> Result<JsonlWriter<T>, RecordError> {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|source| RecordError::Io { path: path.to_path_buf(), source })?;
        Ok(JsonlWriter { path: path.to_path_buf(), out: std::io::BufWriter::new(f), kind: PhantomData })
    }

    /// Appends one record (buffered: see [`JsonlWriter::flush`]).
    pub fn write(&mut self, record: &T) -> Result<(), RecordError> {
        serde_json::to_writer(&mut self.out, record)
            .map_err(|source| RecordError::Encode { path: self.path.clone(), source })?;
        self.out.write_all(b"\n").map_err(|source| RecordError::Io { path: self.path.clone(), source })
    }

    /// Writes what is buffered to the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.out.flush().map_err(|source| RecordError::Io { path: self.path.clone(), source })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Reads every record of a JSONL file, strictly: a line that is not a record
/// of kind `T` is an error naming the file and the line (blank lines are
/// skipped). A missing file is no records.
pub fn read_jsonl<T: Record>(path: &Path) -> Result<Vec<T>, RecordError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(RecordError::Io { path: path.to_path_buf(), source }),
    };
    parse_jsonl(&text, path)
}

/// [`read_jsonl`] on text already read from `path` (named in errors).
pub fn parse_jsonl<T: Record>(text: &str, path: &Path) -> Result<Vec<T>, RecordError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|source| RecordError::Line {
                path: path.to_path_buf(),
                line: i + 1,
                what: T::WHAT,
                source,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_protocol::keys::Direction;

    fn link_record(seq: u64) -> LinkRecord {
        LinkRecord {
            direction: Direction::Uplink,
            channel: Channel::Rover,
            kind: LinkKind::Message(vap_protocol::MessageKind::Heartbeat),
            seq: Some(seq),
            sender: Some(vap_protocol::Node::EarthStation),
            bytes: 40,
            light_time_s: 200.0,
            sent_s: Some(1.0),
            accepted_s: 1.0,
            tx_start_s: Some(1.0),
            tx_end_s: Some(1.1),
            delivered_s: Some(201.1),
            held_s: None,
            dropped: None,
            duplicate: false,
        }
    }

    #[test]
    fn what_the_writer_writes_the_reader_reads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(LINK_RECORDS);
        let mut w = JsonlWriter::create(&path).unwrap();
        let records = vec![link_record(0), LinkRecord { dropped: Some(Undelivered::Loss), ..link_record(1) }];
        for r in &records {
            w.write(r).unwrap();
        }
        w.flush().unwrap();
        assert_eq!(read_jsonl::<LinkRecord>(&path).unwrap(), records);
        assert!(read_jsonl::<LinkRecord>(&dir.path().join("none.jsonl")).unwrap().is_empty());
    }

    #[test]
    fn an_evaluation_reads_back_and_a_damaged_one_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(Evaluation::FILE);
        assert_eq!(Evaluation::read(&path).unwrap(), None);
        let e = Evaluation { map_missing: Some("no dem.tif".into()), ..Evaluation::default() };
        std::fs::write(&path, serde_json::to_string(&e).unwrap()).unwrap();
        assert_eq!(Evaluation::read(&path).unwrap(), Some(e));
        std::fs::write(&path, "{\"map\": 3}").unwrap();
        let msg = Evaluation::read(&path).unwrap_err().to_string();
        assert!(msg.contains("evaluation.json: not a run evaluation"), "{msg}");
    }

    #[test]
    fn a_corrupted_line_is_an_error_naming_the_file_and_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(LINK_RECORDS);
        let good = serde_json::to_string(&link_record(0)).unwrap();
        let cases = [
            format!("{good}\n{}\n", &good[..good.len() / 2]),
            format!("{good}\n{}\n", good.replace("\"uplink\"", "\"sideways\"")),
            format!("{good}\n{}\n", good.replace("\"bytes\":40", "\"bytes\":-4")),
            format!("{good}\n\u{0}\u{ff}garbage\n"),
        ];
        for text in cases {
            std::fs::write(&path, &text).unwrap();
            let e = read_jsonl::<LinkRecord>(&path).unwrap_err();
            let msg = e.to_string();
            assert!(matches!(e, RecordError::Line { line: 2, .. }), "{msg}");
            assert!(msg.contains("link-records.jsonl: line 2: not a link record"), "{msg}");
        }
    }
}
