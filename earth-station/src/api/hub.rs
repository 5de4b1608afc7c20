//! What the API serves, fed by the Earth station's loop: the store (every
//! record and teleprogram), the live event feed, the mission clock, the run
//! folder, the site map once built, what the station knows of the mission (the
//! link's configuration, the planner's settings), and the way to the loop for
//! uploads.
//!
//! SQLite is called on tokio's blocking threads ([`Hub::blocking`]), never on
//! the async workers: a slow query never stalls the event stream or the loop.
//! What the mission state shows of the latest records ([`Latest`]) is kept in
//! memory as they are stored, and each record is serialised once for every
//! viewer of the live stream and for the watch mirror ([`Stored`]): the hot
//! paths of the API touch neither SQLite nor the store's lock.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard, RwLock};

use tokio::sync::{broadcast, mpsc, oneshot};
use vap_clock::{MissionTime, SharedClock};
use vap_config::link::LinkConfig;
use vap_config::scenario::{EarthSection, StartPose};
use vap_mapping::site_map::{SiteMap, SiteMapReport};
use vap_protocol::{Envelope, Teleprogram};

use super::{LinkView, RoverView};
use crate::store::{MapFile, ProgramRow, ProgramSource, Record, Store, StoreError};

/// A record as it was stored, with its JSON (the live stream's event data and the
/// watch mirror's payload), serialised once whoever sends it.
#[derive(Debug)]
pub struct Stored {
    /// The record.
    pub record: Record,
    /// `record` as JSON.
    pub json: String,
}

impl Stored {
    /// `record` with its JSON.
    pub fn new(record: Record) -> Stored {
        // A record is plain data (strings, numbers, a JSON body): it always serialises.
        let json = serde_json::to_string(&record).unwrap_or_else(|_| "null".into());
        Stored { record, json }
    }
}

/// What the mission state shows of the records: the rover's latest telemetry, the
/// link's latest statistics (each with its record's number) and how many records
/// are stored. Read from the store when the hub opens, then kept as records are stored.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Latest {
    /// The latest telemetry.
    pub rover: Option<(u64, RoverView)>,
    /// The latest link statistics.
    pub link: Option<(u64, LinkView)>,
    /// Records stored (the largest record number).
    pub records: u64,
}

impl Latest {
    /// What the store holds.
    fn of_store(store: &Store) -> Result<Latest, StoreError> {
        let mut latest = Latest { records: store.record_count()?, ..Latest::default() };
        for kind in ["telemetry", "link_stats"] {
            if let Some(r) = store.latest(kind)? {
                latest.note(&r);
            }
        }
        Ok(latest)
    }

    /// `r` was stored.
    fn note(&mut self, r: &Record) {
        self.records = self.records.max(r.n);
        let newer = |held: Option<u64>| held.is_none_or(|n| r.n > n);
        match r.kind.as_str() {
            "telemetry" if newer(self.rover.as_ref().map(|h| h.0)) => {
                if let Some(v) = RoverView::of(r) {
                    self.rover = Some((r.n, v));
                }
            }
            "link_stats" if newer(self.link.as_ref().map(|h| h.0)) => {
                if let Some(v) = LinkView::of(r) {
                    self.link = Some((r.n, v));
                }
            }
            _ => {}
        }
    }
}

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

/// What the Earth station knows of the mission, for the API: the link as
/// configured (its contact windows), the planner's settings, where the rover
/// started, the mission's deadline. The station's own configuration, one source.
#[derive(Clone, Debug, Default)]
pub struct MissionContext {
    /// The link, as the operator knows it (the configuration the link emulator runs).
    pub link: LinkConfig,
    /// The station's section: the route planner's settings and the scenario's goals.
    pub earth: EarthSection,
    /// Where the rover started.
    pub rover_start: StartPose,
    /// Mission time after which the mission times out.
    pub deadline: MissionTime,
}

/// The state the API and the loop share.
#[derive(Debug)]
pub struct Hub {
    store: Arc<Mutex<Store>>,
    live: broadcast::Sender<Arc<Stored>>,
    latest: Mutex<Latest>,
    clock: SharedClock,
    run_dir: PathBuf,
    uploads: mpsc::Sender<UploadOrder>,
    mission: MissionContext,
    map: RwLock<Option<Arc<SiteMap>>>,
}

impl Hub {
    /// A hub over `store`, serving the run folder `run_dir`; uploads go to `uploads`.
    pub fn new(
        store: Store,
        clock: SharedClock,
        run_dir: &Path,
        uploads: mpsc::Sender<UploadOrder>,
    ) -> Result<Hub, StoreError> {
        let (live, _) = broadcast::channel(LIVE_BACKLOG);
        Ok(Hub {
            latest: Mutex::new(Latest::of_store(&store)?),
            store: Arc::new(Mutex::new(store)),
            live,
            clock,
            run_dir: run_dir.to_path_buf(),
            uploads,
            mission: MissionContext::default(),
            map: RwLock::new(None),
        })
    }

    /// The same hub, knowing the mission as `mission` says.
    pub fn with_mission(self, mission: MissionContext) -> Hub {
        Hub { mission, ..self }
    }

    /// What the station knows of the mission.
    pub fn mission(&self) -> &MissionContext {
        &self.mission
    }

    /// The store, locked, for a blocking thread (the lock is held for one call's SQL
    /// only). From async code use [`Hub::blocking`].
    pub fn store(&self) -> MutexGuard<'_, Store> {
        lock(&self.store)
    }

    /// Runs `f` on the store on one of tokio's blocking threads and waits for it.
    pub async fn blocking<T: Send + 'static>(&self, f: impl FnOnce(&mut Store) -> T + Send + 'static) -> T {
        let store = self.store.clone();
        match tokio::task::spawn_blocking(move || f(&mut lock(&store))).await {
            Ok(v) => v,
            Err(e) => std::panic::resume_unwind(e.into_panic()),
        }
    }

    /// The site map, once the loop has built it.
    pub fn site_map(&self) -> Option<Arc<SiteMap>> {
        self.map.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Mission time now.
    pub fn now(&self) -> MissionTime {
        self.clock.now()
    }

    /// The run folder.
    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// A message that came down (or a link statistic): stored (and serialised, on a
    /// blocking thread), then sent to the live viewers.
    pub async fn received(&self, env: &Envelope, arrived: MissionTime) -> Result<Arc<Stored>, StoreError> {
        let env = env.clone();
        let stored = self.blocking(move |s| s.received(&env, arrived).map(|r| Arc::new(Stored::new(r)))).await?;
        self.publish(&stored);
        Ok(stored)
    }

    /// Messages the reliable transport delivered: stored with the transport's
    /// state `journal` (name, value) in one transaction on a blocking thread, then
    /// sent to the live viewers. Committed when this returns: the caller acknowledges
    /// them after.
    pub async fn received_all(
        &self,
        envs: Vec<Envelope>,
        arrived: MissionTime,
        journal: (&'static str, Vec<u8>),
    ) -> Result<Vec<Arc<Stored>>, StoreError> {
        let stored: Vec<Arc<Stored>> = self
            .blocking(move |s| {
                let records = s.received_all(&envs, arrived, (journal.0, &journal.1))?;
                Ok::<_, StoreError>(records.into_iter().map(|r| Arc::new(Stored::new(r))).collect())
            })
            .await?;
        for s in &stored {
            self.publish(s);
        }
        Ok(stored)
    }

    /// A stored record: kept for the mission state, then sent to the live viewers.
    fn publish(&self, stored: &Arc<Stored>) {
        lock(&self.latest).note(&stored.record);
        // No viewer is not an error.
        let _ = self.live.send(stored.clone());
    }

    /// The live feed of records, from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Stored>> {
        self.live.subscribe()
    }

    /// What the mission state shows of the records (no SQLite: kept as they are stored).
    pub fn latest(&self) -> Latest {
        lock(&self.latest).clone()
    }

    /// The site map is built: kept for the planning call.
    pub fn set_site_map(&self, map: Arc<SiteMap>) {
        *self.map.write().unwrap_or_else(|e| e.into_inner()) = Some(map);
    }

    /// The site map is in the run folder: its files are listed in the store, with
    /// the build's report (what a restarted station reloads it by).
    pub async fn map_ready(&self, report: &SiteMapReport) -> Result<Vec<MapFile>, StoreError> {
        let report = report.clone();
        let (dir, now) = (self.run_dir.clone(), self.now());
        self.blocking(move |s| {
            let files = map_files(&dir, &report.files);
            s.set_site_map(&report, &files, now)?;
            Ok(files)
        })
        .await
    }

    /// More files of the map in the run folder (the planned routes): added to its list.
    pub async fn add_map_files(&self, names: &[String]) -> Result<Vec<MapFile>, StoreError> {
        let names: Vec<String> = names.iter().filter(|n| is_map_file(n)).cloned().collect();
        let (dir, now) = (self.run_dir.clone(), self.now());
        self.blocking(move |store| {
            let mut all: Vec<String> = store.map_files()?.into_iter().map(|f| f.name).collect();
            all.extend(names);
            let files = map_files(&dir, &all);
            store.set_map_files(&files, now)?;
            Ok(files)
        })
        .await
    }

    /// Stores the Earth station's own program for its automatic upload, unless a
    /// program of that id is stored already (the station restarted): then it
    /// says whether that one still waits for its upload.
    pub async fn store_automatic(&self, program: &Teleprogram) -> Result<bool, StoreError> {
        let (program, now) = (program.clone(), self.now());
        self.blocking(move |store| {
            if let Some(row) = store.program(&program.id)? {
                return Ok(row.status == crate::store::ProgramStatus::Stored);
            }
            store.insert_program(&program, ProgramSource::Automatic, now)?;
            Ok(true)
        })
        .await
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

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding the lock leaves SQLite consistent (every write is a
    // transaction), and `Latest` whole (it is replaced field by field).
    m.lock().unwrap_or_else(|e| e.into_inner())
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
