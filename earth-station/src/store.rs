//! The Earth station's store: one SQLite file in the run folder
//! (`earth-station.sqlite`), schema by migrations, written in WAL mode so that
//! what a call stored survives the process being killed (SIGKILL) the next
//! instant. It holds:
//!
//! - `teleprograms`: every program stored (by the operator through the API, or
//!   the automatic upload), in its file form, with its status and the mission
//!   times of each step (stored, uploaded with its sequence number,
//!   acknowledged or rejected with the reason, completed with the counts);
//! - `records`: every message that came down (and every link statistic), with
//!   its mission times of sending and of arrival, a JSON summary of its body and,
//!   for data and image products, the bytes;
//! - `map_files`: the site map's files in the run folder;
//! - `site_map`: what the site map's build reported (its DEM's size, its files),
//!   stored with its file list once it is built, so that a restarted station
//!   reloads the map from the run folder ([`Store::site_map_report`]);
//! - `journal`: the station's end of the reliable transport (`vap-transport`:
//!   what it received of the rover's streams, its uploads not yet
//!   acknowledged), written in the transaction that stores what the transport
//!   delivered ([`Store::received_all`]): a record and the acknowledgement
//!   state that covers it are stored together or not at all.
//!
//! Every write is one transaction: nothing is stored half-way.

use std::path::Path;

use rusqlite::{Connection, OptionalExtension as _, params};
use rusqlite_migration::{M, Migrations};
use serde::Serialize;
use vap_clock::MissionTime;
use vap_mapping::site_map::SiteMapReport;
use vap_protocol::teleprogram::ProgramFile;
use vap_protocol::{AckOutcome, Envelope, Message, TaskEventKind, Teleprogram};

/// The store's file name in the run folder.
pub const FILE_NAME: &str = "earth-station.sqlite";

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite said no.
    #[error("earth-station store: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The schema could not be brought up to date.
    #[error("earth-station store migrations: {0}")]
    Migration(#[from] rusqlite_migration::Error),
    /// A stored value does not read back.
    #[error("earth-station store: {0}")]
    Corrupt(String),
    /// The caller abandoned the write (nothing was stored).
    #[error("earth-station store: write abandoned: {0}")]
    Abandoned(String),
    /// A teleprogram with this id is already stored.
    #[error("a teleprogram with id {0:?} is already stored")]
    Duplicate(String),
}

type Result<T> = std::result::Result<T, StoreError>;

const MIGRATIONS: &[M<'static>] = &[
    M::up(
        "CREATE TABLE teleprograms (
        id TEXT PRIMARY KEY NOT NULL,
        program TEXT NOT NULL,
        source TEXT NOT NULL,
        status TEXT NOT NULL,
        stored_s REAL NOT NULL,
        sequence INTEGER UNIQUE,
        uploaded_s REAL,
        ack_sent_s REAL,
        ack_received_s REAL,
        reason TEXT,
        task_index INTEGER,
        completed_sent_s REAL,
        completed_received_s REAL,
        tasks_completed INTEGER,
        tasks_failed INTEGER
    ) STRICT;
    CREATE TABLE records (
        n INTEGER PRIMARY KEY NOT NULL,
        kind TEXT NOT NULL,
        sender TEXT NOT NULL,
        seq INTEGER NOT NULL,
        sent_s REAL NOT NULL,
        received_s REAL NOT NULL,
        body TEXT NOT NULL,
        product_id TEXT,
        data BLOB
    ) STRICT;
    CREATE INDEX records_kind ON records(kind, n);
    CREATE INDEX records_product ON records(product_id) WHERE product_id IS NOT NULL;
    CREATE TABLE map_files (
        name TEXT PRIMARY KEY NOT NULL,
        content_type TEXT NOT NULL,
        bytes INTEGER NOT NULL,
        at_s REAL NOT NULL
    ) STRICT;",
    ),
    M::up(vap_transport::journal::SCHEMA),
    M::up(
        "CREATE TABLE site_map (
        id INTEGER PRIMARY KEY NOT NULL CHECK (id = 1),
        report TEXT NOT NULL,
        at_s REAL NOT NULL
    ) STRICT;",
    ),
];

/// Where a teleprogram is in its life.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProgramStatus {
    /// Validated and stored on Earth, not uploaded.
    Stored,
    /// Signed and sent up; no acknowledgement yet.
    Uploaded,
    /// The rover accepted it.
    Acknowledged,
    /// The rover refused it (see `reason`).
    Rejected,
    /// The rover ran every task (see the counts).
    Completed,
}

impl ProgramStatus {
    /// The status's name (as in JSON).
    pub fn name(self) -> &'static str {
        match self {
            ProgramStatus::Stored => "stored",
            ProgramStatus::Uploaded => "uploaded",
            ProgramStatus::Acknowledged => "acknowledged",
            ProgramStatus::Rejected => "rejected",
            ProgramStatus::Completed => "completed",
        }
    }

    fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "stored" => ProgramStatus::Stored,
            "uploaded" => ProgramStatus::Uploaded,
            "acknowledged" => ProgramStatus::Acknowledged,
            "rejected" => ProgramStatus::Rejected,
            "completed" => ProgramStatus::Completed,
            other => return Err(StoreError::Corrupt(format!("unknown teleprogram status {other:?}"))),
        })
    }
}

/// Who stored a teleprogram.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProgramSource {
    /// An operator, through the API.
    Operator,
    /// The Earth station's own plan (the automatic upload).
    Automatic,
}

/// A stored teleprogram and what became of it; times are mission seconds.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ProgramRow {
    /// The program's id.
    pub id: String,
    /// Who stored it.
    pub source: ProgramSource,
    /// Where it is.
    pub status: ProgramStatus,
    /// When it was stored.
    pub stored_s: f64,
    /// The upload's sequence number, once uploaded.
    pub sequence: Option<u64>,
    /// When it was sent up.
    pub uploaded_s: Option<f64>,
    /// When the rover sent its acknowledgement (accepted or rejected).
    pub ack_sent_s: Option<f64>,
    /// When that acknowledgement arrived on Earth.
    pub ack_received_s: Option<f64>,
    /// Why the rover refused it.
    pub reason: Option<String>,
    /// The refused task's index, when the refusal is about a task.
    pub task_index: Option<u32>,
    /// When the rover sent its completion.
    pub completed_sent_s: Option<f64>,
    /// When that completion arrived on Earth.
    pub completed_received_s: Option<f64>,
    /// Tasks completed.
    pub tasks_completed: Option<u32>,
    /// Tasks failed.
    pub tasks_failed: Option<u32>,
    /// The program, in the teleprogram file's form.
    #[schema(value_type = Object)]
    pub program: ProgramFile,
}

/// One record: a message that came down, or a link statistic.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Record {
    /// Its number in the store, from 1, in arrival order.
    pub n: u64,
    /// The message kind (`telemetry`, `task_event`, `teleprogram_ack`, `link_stats`, ...).
    pub kind: String,
    /// Who sent it.
    pub sender: String,
    /// The sender's sequence number.
    pub seq: u64,
    /// Mission time of sending, seconds.
    pub sent_s: f64,
    /// Mission time of arrival on Earth, seconds.
    pub received_s: f64,
    /// The message body (bulk bytes summarised by their length).
    #[schema(value_type = Object)]
    pub body: serde_json::Value,
}

/// A downlinked product (an orbiter image or the rover's data), without its bytes.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ProductInfo {
    /// The product's id.
    pub product_id: String,
    /// `image_product` or `data_product`.
    pub kind: String,
    /// How many bytes.
    pub bytes: u64,
    /// Mission time of sending, seconds.
    pub sent_s: f64,
    /// Mission time of arrival, seconds.
    pub received_s: f64,
    /// The record it came in.
    pub record: u64,
}

/// One file of the site map, relative to the run folder.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct MapFile {
    /// Its path relative to the run folder (`dem.tif`, `layers/slope.png`).
    pub name: String,
    /// Its media type.
    pub content_type: String,
    /// Its size.
    pub bytes: u64,
}

/// The store.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
}

fn secs(t: MissionTime) -> f64 {
    t.as_secs_f64()
}

impl Store {
    /// Opens (creating when absent) the store at `path` and brings its schema up to date.
    pub fn open(path: &Path) -> Result<Store> {
        let mut conn = Connection::open(path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        // A killed process loses nothing committed (only a power cut could, in WAL mode).
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        Migrations::from_slice(MIGRATIONS).to_latest(&mut conn)?;
        Ok(Store { conn })
    }

    /// Stores a validated program; a program whose id is taken is refused.
    pub fn insert_program(
        &mut self,
        program: &Teleprogram,
        source: ProgramSource,
        now: MissionTime,
    ) -> Result<ProgramRow> {
        let file = ProgramFile::from(program);
        let json = serde_json::to_string(&file).map_err(|e| StoreError::Corrupt(e.to_string()))?;
        let source_name = match source {
            ProgramSource::Operator => "operator",
            ProgramSource::Automatic => "automatic",
        };
        let inserted = self.conn.execute(
            "INSERT INTO teleprograms (id, program, source, status, stored_s) VALUES (?1, ?2, ?3, 'stored', ?4)
             ON CONFLICT(id) DO NOTHING",
            params![program.id, json, source_name, secs(now)],
        )?;
        if inserted == 0 {
            return Err(StoreError::Duplicate(program.id.clone()));
        }
        self.program(&program.id)?.ok_or_else(|| StoreError::Corrupt(format!("{} vanished", program.id)))
    }

    /// A stored program.
    pub fn program(&self, id: &str) -> Result<Option<ProgramRow>> {
        self.conn
            .query_row(
                "SELECT id, source, status, stored_s, sequence, uploaded_s, ack_sent_s, ack_received_s, reason,
                        task_index, completed_sent_s, completed_received_s, tasks_completed, tasks_failed, program
                 FROM teleprograms WHERE id = ?1",
                [id],
                row_of,
            )
            .optional()?
            .transpose()
    }

    /// Every stored program, in the order they were stored.
    pub fn programs(&self) -> Result<Vec<ProgramRow>> {
        let mut stmt = self.conn.prepare(
            "SELECT id, source, status, stored_s, sequence, uploaded_s, ack_sent_s, ack_received_s, reason,
                    task_index, completed_sent_s, completed_received_s, tasks_completed, tasks_failed, program
             FROM teleprograms ORDER BY rowid",
        )?;
        let rows = stmt.query_map([], row_of)?;
        rows.map(|r| r?).collect()
    }

    /// Takes the next sequence number for `id` (one more than any used, from 1) and
    /// marks it uploaded at `now`, in one transaction; the program to sign comes back.
    /// A program already uploaded is refused (an upload is never repeated: a new
    /// upload is a new program).
    pub fn begin_upload(&mut self, id: &str, now: MissionTime) -> Result<Option<(Teleprogram, u64)>> {
        self.begin_upload_with(id, now, |program, sequence| Ok(((program, sequence), None)))
    }

    /// As [`Store::begin_upload`], in the same transaction handing the program
    /// and its sequence number to `numbered`, which returns what to give back and
    /// what to journal (name, value: the transport's state once it has numbered the
    /// upload): a program is marked uploaded exactly when its upload is journalled
    /// to go. An error from `numbered` leaves the store as it was.
    pub fn begin_upload_with<T>(
        &mut self,
        id: &str,
        now: MissionTime,
        numbered: impl FnOnce(Teleprogram, u64) -> std::result::Result<(T, Option<(&'static str, Vec<u8>)>), String>,
    ) -> Result<Option<T>> {
        let tx = self.conn.transaction()?;
        let row: Option<(String, String)> = tx
            .query_row("SELECT status, program FROM teleprograms WHERE id = ?1", [id], |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?;
        let Some((status, program)) = row else { return Ok(None) };
        if status != "stored" {
            return Err(StoreError::Duplicate(format!("{id} (already {status})")));
        }
        let next: i64 = tx.query_row("SELECT COALESCE(MAX(sequence), 0) + 1 FROM teleprograms", [], |r| r.get(0))?;
        tx.execute(
            "UPDATE teleprograms SET status = 'uploaded', sequence = ?2, uploaded_s = ?3 WHERE id = ?1",
            params![id, next, secs(now)],
        )?;
        let file: ProgramFile = serde_json::from_str(&program).map_err(|e| StoreError::Corrupt(e.to_string()))?;
        let program = file.into_program().map_err(|e| StoreError::Corrupt(e.to_string()))?;
        let (out, journal) = numbered(program, next as u64).map_err(StoreError::Abandoned)?;
        if let Some((name, value)) = journal {
            vap_transport::journal::put(&tx, name, &value)?;
        }
        tx.commit()?;
        Ok(Some(out))
    }

    /// Records a message that came down, and what it says of a stored program
    /// (an acknowledgement of its upload, its completion), in one transaction.
    pub fn received(&mut self, env: &Envelope, arrived: MissionTime) -> Result<Record> {
        let tx = self.conn.transaction()?;
        let record = insert_received(&tx, env, arrived)?;
        tx.commit()?;
        Ok(record)
    }

    /// Records messages the transport delivered, and journals `journal`
    /// (name, value) with them, in one transaction.
    pub fn received_all(
        &mut self,
        envs: &[Envelope],
        arrived: MissionTime,
        journal: (&str, &[u8]),
    ) -> Result<Vec<Record>> {
        let tx = self.conn.transaction()?;
        let records = envs.iter().map(|env| insert_received(&tx, env, arrived)).collect::<Result<Vec<_>>>()?;
        vap_transport::journal::put(&tx, journal.0, journal.1)?;
        tx.commit()?;
        Ok(records)
    }

    /// Journals `value` under `name`.
    pub fn set_journal(&mut self, name: &str, value: &[u8]) -> Result<()> {
        Ok(vap_transport::journal::put(&self.conn, name, value)?)
    }

    /// The value journalled under `name`.
    pub fn journal(&self, name: &str) -> Result<Option<Vec<u8>>> {
        Ok(vap_transport::journal::get(&self.conn, name)?)
    }

    /// Records after record `after`, oldest first, at most `limit`, of one kind if asked.
    pub fn records(&self, after: u64, limit: u32, kind: Option<&str>) -> Result<Vec<Record>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT n, kind, sender, seq, sent_s, received_s, body FROM records
             WHERE n > ?1 AND (?2 IS NULL OR kind = ?2) ORDER BY n LIMIT ?3",
        )?;
        let rows = stmt.query_map(params![after as i64, kind, limit], record_of)?;
        rows.map(|r| r?).collect()
    }

    /// The latest record of a kind.
    pub fn latest(&self, kind: &str) -> Result<Option<Record>> {
        self.conn
            .prepare_cached(
                "SELECT n, kind, sender, seq, sent_s, received_s, body FROM records
                 WHERE kind = ?1 ORDER BY n DESC LIMIT 1",
            )?
            .query_row([kind], record_of)
            .optional()?
            .transpose()
    }

    /// The number of records (they are numbered from 1 and never deleted: the
    /// largest number, read from the key's index rather than by a scan).
    pub fn record_count(&self) -> Result<u64> {
        Ok(self.conn.query_row("SELECT COALESCE(MAX(n), 0) FROM records", [], |r| r.get::<_, i64>(0))? as u64)
    }

    /// Every product that came down, in arrival order.
    pub fn products(&self) -> Result<Vec<ProductInfo>> {
        let mut stmt = self.conn.prepare(
            "SELECT product_id, kind, length(data), sent_s, received_s, n FROM records
             WHERE product_id IS NOT NULL ORDER BY n",
        )?;
        let rows = stmt.query_map([], |r| {
            Ok(ProductInfo {
                product_id: r.get(0)?,
                kind: r.get(1)?,
                bytes: r.get::<_, Option<i64>>(2)?.unwrap_or(0) as u64,
                sent_s: r.get(3)?,
                received_s: r.get(4)?,
                record: r.get::<_, i64>(5)? as u64,
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// A product's bytes (the last one of that id, if it came down twice).
    pub fn product(&self, product_id: &str) -> Result<Option<(String, Vec<u8>)>> {
        Ok(self
            .conn
            .query_row(
                "SELECT kind, data FROM records WHERE product_id = ?1 ORDER BY n DESC LIMIT 1",
                [product_id],
                |r| Ok((r.get(0)?, r.get::<_, Option<Vec<u8>>>(1)?.unwrap_or_default())),
            )
            .optional()?)
    }

    /// Replaces the site map's file list.
    pub fn set_map_files(&mut self, files: &[MapFile], now: MissionTime) -> Result<()> {
        let tx = self.conn.transaction()?;
        replace_map_files(&tx, files, now)?;
        tx.commit()?;
        Ok(())
    }

    /// The site map is built: its build's report and its file list, in one transaction.
    pub fn set_site_map(&mut self, report: &SiteMapReport, files: &[MapFile], now: MissionTime) -> Result<()> {
        let json = serde_json::to_string(report).map_err(|e| StoreError::Corrupt(e.to_string()))?;
        let tx = self.conn.transaction()?;
        replace_map_files(&tx, files, now)?;
        tx.execute(
            "INSERT INTO site_map (id, report, at_s) VALUES (1, ?1, ?2)
             ON CONFLICT(id) DO UPDATE SET report = excluded.report, at_s = excluded.at_s",
            params![json, secs(now)],
        )?;
        tx.commit()?;
        Ok(())
    }

    /// What the build of the site map reported, once it was built (none before).
    pub fn site_map_report(&self) -> Result<Option<SiteMapReport>> {
        let json: Option<String> =
            self.conn.query_row("SELECT report FROM site_map WHERE id = 1", [], |r| r.get(0)).optional()?;
        json.map(|j| serde_json::from_str(&j).map_err(|e| StoreError::Corrupt(format!("the site map's report: {e}"))))
            .transpose()
    }

    /// The site map's files, by name.
    pub fn map_files(&self) -> Result<Vec<MapFile>> {
        let mut stmt = self.conn.prepare("SELECT name, content_type, bytes FROM map_files ORDER BY name")?;
        let rows = stmt.query_map([], |r| {
            Ok(MapFile { name: r.get(0)?, content_type: r.get(1)?, bytes: r.get::<_, i64>(2)? as u64 })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }
}

fn replace_map_files(tx: &rusqlite::Transaction<'_>, files: &[MapFile], now: MissionTime) -> Result<()> {
    tx.execute("DELETE FROM map_files", [])?;
    for f in files {
        tx.execute(
            "INSERT INTO map_files (name, content_type, bytes, at_s) VALUES (?1, ?2, ?3, ?4)",
            params![f.name, f.content_type, f.bytes as i64, secs(now)],
        )?;
    }
    Ok(())
}

/// Inserts the record of a message that came down, and applies what it says of a stored program.
fn insert_received(tx: &rusqlite::Transaction<'_>, env: &Envelope, arrived: MissionTime) -> Result<Record> {
    // The record's form of the body (bulk payloads by their size; their bytes in `data`).
    let body =
        serde_json::to_value(vap_record::earth::Body::of(&env.body)).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let (product_id, data) = match &env.body {
        Message::ImageProduct { meta, pixels } => (Some(meta.product_id.as_str()), Some(pixels.as_slice())),
        Message::DataProduct { product_id, data, .. } => (Some(product_id.as_str()), Some(data.as_slice())),
        _ => (None, None),
    };
    tx.execute(
        "INSERT INTO records (kind, sender, seq, sent_s, received_s, body, product_id, data)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        params![
            env.kind.name(),
            env.sender.name(),
            env.seq as i64,
            secs(env.sent),
            secs(arrived),
            body.to_string(),
            product_id,
            data
        ],
    )?;
    let n = tx.last_insert_rowid() as u64;
    let (sent, got) = (secs(env.sent), secs(arrived));
    match &env.body {
        // Only the upload this acknowledgement names (by its sequence number) changes.
        Message::TeleprogramAck { program_id, sequence, outcome } => {
            let (status, reason, task_index) = match outcome {
                AckOutcome::Accepted => ("acknowledged", None, None),
                AckOutcome::Rejected { task_index, reason } => ("rejected", Some(reason.as_str()), *task_index),
            };
            tx.execute(
                "UPDATE teleprograms SET status = ?3, reason = ?4, task_index = ?5, ack_sent_s = ?6,
                     ack_received_s = ?7
                 WHERE id = ?1 AND sequence = ?2 AND status = 'uploaded'",
                params![program_id, *sequence as i64, status, reason, task_index, sent, got],
            )?;
        }
        Message::TaskEvent { program_id, event: TaskEventKind::ProgramCompleted { completed, failed }, .. } => {
            tx.execute(
                "UPDATE teleprograms SET status = 'completed', completed_sent_s = ?2, completed_received_s = ?3,
                     tasks_completed = ?4, tasks_failed = ?5
                 WHERE id = ?1 AND status IN ('uploaded', 'acknowledged')",
                params![program_id, sent, got, completed, failed],
            )?;
        }
        _ => {}
    }
    Ok(Record {
        n,
        kind: env.kind.name().into(),
        sender: env.sender.name().into(),
        seq: env.seq,
        sent_s: sent,
        received_s: got,
        body,
    })
}

fn record_of(r: &rusqlite::Row<'_>) -> rusqlite::Result<Result<Record>> {
    let body: String = r.get(6)?;
    let record = Record {
        n: r.get::<_, i64>(0)? as u64,
        kind: r.get(1)?,
        sender: r.get(2)?,
        seq: r.get::<_, i64>(3)? as u64,
        sent_s: r.get(4)?,
        received_s: r.get(5)?,
        body: serde_json::Value::Null,
    };
    Ok(serde_json::from_str(&body)
        .map(|body| Record { body, ..record })
        .map_err(|e| StoreError::Corrupt(e.to_string())))
}

fn row_of(r: &rusqlite::Row<'_>) -> rusqlite::Result<Result<ProgramRow>> {
    let u32_at = |i: usize| r.get::<_, Option<i64>>(i).map(|v| v.map(|v| v as u32));
    let source = match r.get::<_, String>(1)?.as_str() {
        "operator" => ProgramSource::Operator,
        "automatic" => ProgramSource::Automatic,
        other => return Ok(Err(StoreError::Corrupt(format!("unknown teleprogram source {other:?}")))),
    };
    let status = match ProgramStatus::parse(&r.get::<_, String>(2)?) {
        Ok(s) => s,
        Err(e) => return Ok(Err(e)),
    };
    let program: ProgramFile = match serde_json::from_str(&r.get::<_, String>(14)?) {
        Ok(p) => p,
        Err(e) => return Ok(Err(StoreError::Corrupt(e.to_string()))),
    };
    Ok(Ok(ProgramRow {
        id: r.get(0)?,
        source,
        status,
        stored_s: r.get(3)?,
        sequence: r.get::<_, Option<i64>>(4)?.map(|v| v as u64),
        uploaded_s: r.get(5)?,
        ack_sent_s: r.get(6)?,
        ack_received_s: r.get(7)?,
        reason: r.get(8)?,
        task_index: u32_at(9)?,
        completed_sent_s: r.get(10)?,
        completed_received_s: r.get(11)?,
        tasks_completed: u32_at(12)?,
        tasks_failed: u32_at(13)?,
        program,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_protocol::{Node, Task, TaskAction};

    fn program(id: &str) -> Teleprogram {
        Teleprogram {
            id: id.into(),
            tasks: vec![Task { id: "w".into(), action: TaskAction::Wait { duration_s: 5.0 } }],
            network: None,
            map: None,
        }
    }

    fn s(t: f64) -> MissionTime {
        MissionTime::from_secs_f64(t)
    }

    fn ack(id: &str, sequence: u64, outcome: AckOutcome) -> Envelope {
        Envelope::new(Node::Rover, 3, s(40.0), Message::TeleprogramAck { program_id: id.into(), sequence, outcome })
    }

    #[test]
    fn a_program_goes_from_stored_to_completed_and_sequences_increase() {
        let dir = tempfile::tempdir().unwrap();
        let mut st = Store::open(&dir.path().join(FILE_NAME)).unwrap();
        let row = st.insert_program(&program("a"), ProgramSource::Operator, s(1.0)).unwrap();
        assert_eq!((row.status, row.sequence, row.stored_s), (ProgramStatus::Stored, None, 1.0));
        assert!(matches!(
            st.insert_program(&program("a"), ProgramSource::Operator, s(2.0)),
            Err(StoreError::Duplicate(_))
        ));
        st.insert_program(&program("b"), ProgramSource::Automatic, s(2.0)).unwrap();
        let (p, seq) = st.begin_upload("a", s(3.0)).unwrap().unwrap();
        assert_eq!((p, seq), (program("a"), 1));
        assert!(st.begin_upload("a", s(3.5)).is_err(), "an upload is never repeated");
        assert_eq!(st.begin_upload("b", s(4.0)).unwrap().unwrap().1, 2);
        assert_eq!(st.begin_upload("nope", s(4.0)).unwrap(), None);
        // An acknowledgement of another upload of "a" (a replay's refusal) changes nothing.
        st.received(&ack("a", 7, AckOutcome::Rejected { task_index: None, reason: "replay".into() }), s(41.0)).unwrap();
        assert_eq!(st.program("a").unwrap().unwrap().status, ProgramStatus::Uploaded);
        st.received(&ack("a", 1, AckOutcome::Accepted), s(42.0)).unwrap();
        let done = Message::TaskEvent {
            program_id: "a".into(),
            task_id: String::new(),
            task_index: 0,
            event: TaskEventKind::ProgramCompleted { completed: 1, failed: 0 },
        };
        st.received(&Envelope::new(Node::Rover, 4, s(50.0), done), s(52.0)).unwrap();
        let a = st.program("a").unwrap().unwrap();
        assert_eq!(a.status, ProgramStatus::Completed);
        assert_eq!((a.ack_sent_s, a.ack_received_s, a.completed_received_s), (Some(40.0), Some(42.0), Some(52.0)));
        assert_eq!((a.tasks_completed, a.tasks_failed), (Some(1), Some(0)));
        st.received(&ack("b", 2, AckOutcome::Rejected { task_index: Some(0), reason: "no".into() }), s(43.0)).unwrap();
        let b = st.program("b").unwrap().unwrap();
        assert_eq!((b.status, b.reason.as_deref(), b.task_index), (ProgramStatus::Rejected, Some("no"), Some(0)));
        assert_eq!(st.record_count().unwrap(), 4);
        assert_eq!(st.latest("teleprogram_ack").unwrap().unwrap().n, 4);
        assert_eq!(st.records(1, 2, Some("teleprogram_ack")).unwrap().iter().map(|r| r.n).collect::<Vec<_>>(), [2, 4]);
    }

    #[test]
    fn the_site_maps_report_is_stored_with_its_files_and_read_back_after_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let dem = vap_dem::Dem::from_fn(0.0, 0.0, 1.0, 4, 3, |x, _| x as f32).unwrap();
        let report = crate::map::report_of(&dem);
        let files = vec![MapFile { name: "dem.tif".into(), content_type: "image/tiff".into(), bytes: 10 }];
        {
            let mut st = Store::open(&path).unwrap();
            assert_eq!(st.site_map_report().unwrap(), None, "no map before it is built");
            st.set_site_map(&report, &files, s(5.0)).unwrap();
            // No clean close.
            std::mem::forget(st);
        }
        let mut st = Store::open(&path).unwrap();
        assert_eq!(st.site_map_report().unwrap().as_ref(), Some(&report));
        assert_eq!(st.map_files().unwrap(), files);
        let mut other = report.clone();
        other.rocks = 7;
        st.set_site_map(&other, &files, s(6.0)).unwrap();
        assert_eq!(st.site_map_report().unwrap(), Some(other), "a map built again replaces the first");
    }

    #[test]
    fn an_upload_is_marked_uploaded_with_its_journal_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let mut st = Store::open(&dir.path().join(FILE_NAME)).unwrap();
        st.insert_program(&program("a"), ProgramSource::Operator, s(1.0)).unwrap();
        let abandoned = st.begin_upload_with("a", s(2.0), |_, _| Err::<((), _), _>("the window is full".into()));
        assert!(matches!(abandoned, Err(StoreError::Abandoned(ref e)) if e.contains("window")), "{abandoned:?}");
        assert_eq!(st.program("a").unwrap().unwrap().status, ProgramStatus::Stored, "nothing changed");
        assert_eq!(st.journal("transport").unwrap(), None);
        let got =
            st.begin_upload_with("a", s(3.0), |p, seq| Ok(((p.id, seq), Some(("transport", b"numbered".to_vec())))));
        assert_eq!(got.unwrap(), Some(("a".to_string(), 1)));
        assert_eq!(st.program("a").unwrap().unwrap().status, ProgramStatus::Uploaded);
        assert_eq!(st.journal("transport").unwrap().as_deref(), Some(&b"numbered"[..]));
    }

    #[test]
    fn what_the_transport_delivered_is_stored_with_its_state_in_one_transaction() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let mut st = Store::open(&path).unwrap();
        assert_eq!(st.journal("transport").unwrap(), None);
        st.insert_program(&program("a"), ProgramSource::Operator, s(1.0)).unwrap();
        st.begin_upload("a", s(2.0)).unwrap();
        let done = Message::TaskEvent {
            program_id: "a".into(),
            task_id: String::new(),
            task_index: 1,
            event: TaskEventKind::ProgramCompleted { completed: 1, failed: 0 },
        };
        let envs = [ack("a", 1, AckOutcome::Accepted), Envelope::new(Node::Rover, 4, s(50.0), done)];
        let recs = st.received_all(&envs, s(60.0), ("transport", b"state-1")).unwrap();
        assert_eq!(recs.iter().map(|r| r.n).collect::<Vec<_>>(), [1, 2]);
        st.set_journal("transport", b"state-2").unwrap();
        std::mem::forget(st);
        let st = Store::open(&path).unwrap();
        assert_eq!(st.journal("transport").unwrap().as_deref(), Some(&b"state-2"[..]));
        assert_eq!(st.program("a").unwrap().unwrap().status, ProgramStatus::Completed);
        assert_eq!(st.record_count().unwrap(), 2);
    }

    #[test]
    fn a_record_read_back_holds_the_very_floats_it_was_stored_with() {
        // The heading of a telemetry record in a CI run: serde_json's default parser
        // reads its text back one ulp off, as -9.16130820094452e-8.
        let dir = tempfile::tempdir().unwrap();
        let mut st = Store::open(&dir.path().join(FILE_NAME)).unwrap();
        let yaw_rad = -9.161308200944519e-8;
        let telemetry = Message::Telemetry {
            world_from_rover: vap_protocol::Pose2 { x_m: 0.1 + 0.2, y_m: 1.0 / 3.0, yaw_rad },
            pose_covariance: vap_protocol::PoseCovariance { yaw_yaw_rad2: 7.615446666921963e-5, ..Default::default() },
            current_task: None,
            state: vap_protocol::RoverState::Moving,
            odometry_m: 2.0f64.sqrt(),
        };
        let stored = st.received(&Envelope::new(Node::Rover, 9, s(1181.22075), telemetry), s(1241.93165)).unwrap();
        let read = st.latest("telemetry").unwrap().unwrap();
        assert_eq!(read, stored);
        assert_eq!(read.body["Telemetry"]["world_from_rover"]["yaw_rad"].as_f64(), Some(yaw_rad));
    }

    #[test]
    fn everything_stored_is_there_after_reopening_without_a_clean_close() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let mut st = Store::open(&path).unwrap();
        st.insert_program(&program("a"), ProgramSource::Operator, s(1.0)).unwrap();
        st.begin_upload("a", s(2.0)).unwrap();
        let data = Message::DataProduct {
            product_id: "a/t/f.bin".into(),
            description: "d".into(),
            file_name: "f.bin".into(),
            media_type: "application/octet-stream".into(),
            priority: 0,
            data: vec![1, 2, 3],
        };
        st.received(&Envelope::new(Node::Rover, 0, s(3.0), data), s(4.0)).unwrap();
        st.set_map_files(&[MapFile { name: "dem.tif".into(), content_type: "image/tiff".into(), bytes: 9 }], s(5.0))
            .unwrap();
        let before = (st.programs().unwrap(), st.records(0, 100, None).unwrap(), st.map_files().unwrap());
        // No close: the connection is leaked, as a killed process would leave it.
        std::mem::forget(st);
        let st = Store::open(&path).unwrap();
        assert_eq!((st.programs().unwrap(), st.records(0, 100, None).unwrap(), st.map_files().unwrap()), before);
        assert_eq!(st.product("a/t/f.bin").unwrap(), Some(("data_product".into(), vec![1, 2, 3])));
        assert_eq!(st.products().unwrap()[0].bytes, 3);
        assert!(Migrations::from_slice(MIGRATIONS).validate().is_ok());
    }
}
