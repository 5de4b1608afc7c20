//! The journal: named blobs in one SQLite table, written in one transaction,
//! so that what an endpoint journalled survives the process being killed
//! (SIGKILL) the next instant (WAL mode, `synchronous = NORMAL`: only a power
//! cut could lose the last transaction).
//!
//! The rover keeps its own journal file in the run folder
//! ([`Journal::open`]: its transport state, its last accepted upload, the
//! program in progress); the Earth station keeps the same table in its own
//! store ([`SCHEMA`], [`put`], [`get`]), written in the transaction that
//! records what came down, so that a record and the transport state that
//! acknowledges it are stored together or not at all.

use std::path::Path;

use rusqlite::{Connection, OptionalExtension as _, params};

/// The journal's table (for a store that keeps it in its own schema).
pub const SCHEMA: &str =
    "CREATE TABLE IF NOT EXISTS journal (name TEXT PRIMARY KEY NOT NULL, value BLOB NOT NULL) STRICT;";

/// Why the journal failed.
#[derive(Debug, thiserror::Error)]
#[error("journal {path}: {source}")]
pub struct JournalError {
    /// Its file.
    pub path: String,
    /// What SQLite said.
    #[source]
    pub source: rusqlite::Error,
}

/// Writes `value` under `name` (inside the caller's transaction when `conn` is one).
pub fn put(conn: &Connection, name: &str, value: &[u8]) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO journal (name, value) VALUES (?1, ?2) ON CONFLICT(name) DO UPDATE SET value = excluded.value",
        params![name, value],
    )?;
    Ok(())
}

/// The value under `name`.
pub fn get(conn: &Connection, name: &str) -> rusqlite::Result<Option<Vec<u8>>> {
    conn.query_row("SELECT value FROM journal WHERE name = ?1", [name], |r| r.get(0)).optional()
}

/// A journal file of its own.
#[derive(Debug)]
pub struct Journal {
    path: String,
    conn: Connection,
}

impl Journal {
    /// Opens (creating when absent) the journal at `path`.
    pub fn open(path: &Path) -> Result<Journal, JournalError> {
        let err = |source| JournalError { path: path.display().to_string(), source };
        let conn = Connection::open(path).map_err(err)?;
        conn.pragma_update(None, "journal_mode", "WAL").map_err(err)?;
        conn.pragma_update(None, "synchronous", "NORMAL").map_err(err)?;
        conn.execute_batch(SCHEMA).map_err(err)?;
        Ok(Journal { path: path.display().to_string(), conn })
    }

    /// Writes every `(name, value)` in one transaction.
    pub fn save(&mut self, entries: &[(&str, &[u8])]) -> Result<(), JournalError> {
        let err = |source| JournalError { path: self.path.clone(), source };
        let tx = self.conn.transaction().map_err(err)?;
        for (name, value) in entries {
            put(&tx, name, value).map_err(err)?;
        }
        tx.commit().map_err(err)
    }

    /// The value under `name`.
    pub fn load(&self, name: &str) -> Result<Option<Vec<u8>>, JournalError> {
        get(&self.conn, name).map_err(|source| JournalError { path: self.path.clone(), source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_was_saved_is_there_after_reopening_without_a_clean_close() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.sqlite");
        let mut j = Journal::open(&path).unwrap();
        assert_eq!(j.load("a").unwrap(), None);
        j.save(&[("a", b"one"), ("b", b"two")]).unwrap();
        j.save(&[("a", b"three")]).unwrap();
        // No close: the connection is leaked, as a killed process would leave it.
        std::mem::forget(j);
        let j = Journal::open(&path).unwrap();
        assert_eq!(j.load("a").unwrap().as_deref(), Some(&b"three"[..]));
        assert_eq!(j.load("b").unwrap().as_deref(), Some(&b"two"[..]));
    }

    #[test]
    fn a_path_that_cannot_be_a_database_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let e = Journal::open(&dir.path().join("no").join("such").join("j.sqlite")).unwrap_err();
        assert!(e.to_string().contains("j.sqlite"), "{e}");
    }
}
