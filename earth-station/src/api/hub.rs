//! What the API serves, fed by the Earth station's loop: the store (every
//! record and teleprogram), the live event feed, the mission clock, the run
//! folder, and the way to the loop for uploads.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use tokio::sync::{broadcast, mpsc, oneshot};
use vap_clock::{MissionTime, SharedClock};
use vap_protocol::{Envelope, Teleprogram};

use crate::store::{MapFile, ProgramRow, ProgramSource, Record, Store, StoreError};

/// How many live events a slow viewer may fall behind before its stream ends
/// (it reconnects with `Last-Event-ID` and gets the rest from the store).
pub const LIVE_BACKLOG: usize = 1024;

/// An operator's upload, asked of the Earth station's loop (the one place that
/// signs and sends, for the automatic upload too).
#[derive(Debug)]
pub struct UploadOrder {
    /// The stored program's id.
    pub id: String,
    /// The answer: the program as uploaded, or why not.
    pub reply: oneshot::Sender<Result<ProgramRow, UploadError>>,
}

/// Why an upload did not go.
#[derive(Debug, thiserror::Error)]
pub enum UploadError {
    /// No program of that id is stored.
    #[error("no teleprogram {0:?} is stored")]
    NotFound(String),
    /// It was uploaded before (a new upload is a new program).
    #[error("teleprogram {id:?} is {status}, not stored: an upload is never repeated")]
    NotStored {
        /// The program.
        id: String,
        /// Where it is.
        status: String,
    },
    /// The store or the network failed.
    #[error("{0}")]
    Failed(String),
}

/// The state the API and the loop share.
#[derive(Debug)]
pub struct Hub {
    store: Mutex<Store>,
    live: broadcast::Sender<Record>,
    clock: SharedClock,
    run_dir: PathBuf,
    uploads: mpsc::Sender<UploadOrder>,
}

impl Hub {
    /// A hub over `store`, serving the run folder `run_dir`; uploads go to `uploads`.
    pub fn new(store: Store, clock: SharedClock, run_dir: &Path, uploads: mpsc::Sender<UploadOrder>) -> Hub {
        let (live, _) = broadcast::channel(LIVE_BACKLOG);
        Hub { store: Mutex::new(store), live, clock, run_dir: run_dir.to_path_buf(), uploads }
    }

    /// The store (the lock is held for one call's SQL only).
    pub fn store(&self) -> MutexGuard<'_, Store> {
        // A panic while holding the lock leaves SQLite consistent (every write is a transaction).
        self.store.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Mission time now.
    pub fn now(&self) -> MissionTime {
        self.clock.now()
    }

    /// The run folder.
    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// A message that came down (or a link statistic): stored, then sent to the live viewers.
    pub fn received(&self, env: &Envelope, arrived: MissionTime) -> Result<Record, StoreError> {
        let record = self.store().received(env, arrived)?;
        // No viewer is not an error.
        let _ = self.live.send(record.clone());
        Ok(record)
    }

    /// Messages the reliable transport delivered: stored with the transport's
    /// state `journal` (name, value) in one transaction, then sent to the live viewers.
    pub fn received_all(
        &self,
        envs: &[Envelope],
        arrived: MissionTime,
        journal: (&str, &[u8]),
    ) -> Result<Vec<Record>, StoreError> {
        let records = self.store().received_all(envs, arrived, journal)?;
        for r in &records {
            let _ = self.live.send(r.clone());
        }
        Ok(records)
    }

    /// The live feed of records, from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Record> {
        self.live.subscribe()
    }

    /// The site map is in the run folder: its files are listed in the store.
    pub fn map_ready(&self, report_files: &[String]) -> Result<Vec<MapFile>, StoreError> {
        let files = map_files(&self.run_dir, report_files);
        self.store().set_map_files(&files, self.now())?;
        Ok(files)
    }

    /// More files of the map in the run folder (the planned routes): added to its list.
    pub fn add_map_files(&self, names: &[String]) -> Result<Vec<MapFile>, StoreError> {
        let mut store = self.store();
        let mut all: Vec<String> = store.map_files()?.into_iter().map(|f| f.name).collect();
        all.extend(names.iter().filter(|n| is_map_file(n)).cloned());
        let files = map_files(&self.run_dir, &all);
        store.set_map_files(&files, self.now())?;
        Ok(files)
    }

    /// Stores the Earth station's own program for its automatic upload, unless a
    /// program of that id is stored already (the station restarted): then it
    /// says whether that one still waits for its upload.
    pub fn store_automatic(&self, program: &Teleprogram) -> Result<bool, StoreError> {
        let mut store = self.store();
        if let Some(row) = store.program(&program.id)? {
            return Ok(row.status == crate::store::ProgramStatus::Stored);
        }
        store.insert_program(program, ProgramSource::Automatic, self.now())?;
        Ok(true)
    }

    /// Asks the loop to sign and upload a stored program; waits for its answer.
    pub async fn upload(&self, id: &str) -> Result<ProgramRow, UploadError> {
        let (reply, answer) = oneshot::channel();
        self.uploads
            .send(UploadOrder { id: id.to_string(), reply })
            .await
            .map_err(|_| UploadError::Failed("the Earth station is stopping".into()))?;
        answer.await.map_err(|_| UploadError::Failed("the Earth station stopped before uploading".into()))?
    }
}

/// The media type of a map file, by extension.
pub fn content_type(name: &str) -> &'static str {
    match name.rsplit_once('.').map(|(_, e)| e) {
        Some("tif" | "tiff") => "image/tiff",
        Some("png") => "image/png",
        Some("json") => "application/json",
        Some("geojson") => "application/geo+json",
        _ => "application/octet-stream",
    }
}

/// Whether a file of the run folder is a map's (a picture, a raster, JSON or GeoJSON).
fn is_map_file(name: &str) -> bool {
    content_type(name) != "application/octet-stream"
}

/// The site map's files: those the pipeline reported (a folder such as `layers/`
/// stands for its files), and any routes GeoJSON (`*.geojson`) in the run folder,
/// each a plain file inside it.
fn map_files(run_dir: &Path, reported: &[String]) -> Vec<MapFile> {
    let mut names: Vec<String> = Vec::new();
    for name in reported {
        if let Some(folder) = name.strip_suffix('/') {
            if let Ok(entries) = std::fs::read_dir(run_dir.join(folder)) {
                names.extend(entries.flatten().map(|e| format!("{folder}/{}", e.file_name().to_string_lossy())));
            }
        } else {
            names.push(name.clone());
        }
    }
    if let Ok(entries) = std::fs::read_dir(run_dir) {
        names.extend(
            entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.ends_with(".geojson")),
        );
    }
    names.sort();
    names.dedup();
    names
        .into_iter()
        .filter_map(|name| {
            let meta = std::fs::symlink_metadata(run_dir.join(&name)).ok()?;
            meta.is_file().then(|| MapFile { content_type: content_type(&name).into(), bytes: meta.len(), name })
        })
        .collect()
}
