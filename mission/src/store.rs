//! Durable mission storage: SQLite in WAL mode.
//!
//! Each mission is one row holding its record as JSON, keyed by id, so the schema does not
//! change whenever a record gains a field (new fields get serde defaults). WAL with
//! `synchronous = FULL` makes every committed write survive a power cut, and a crashed writer
//! never leaves a half-written row: the queue writes a mission here *before* it answers the
//! submit, so an accepted mission is on disk.
//!
//! A small `meta` table keeps the next id (ids are never reused, even after the finished history
//! is cleared) and whether a mission has ever started with this database (then, after a restart,
//! the robot may be anywhere, and the runtime must not move until the pose is confirmed).

use crate::book::MissionRecord;
use crate::mission::MissionId;
use rusqlite::{Connection, OptionalExtension, params};
use std::path::Path;

/// Schema version in `PRAGMA user_version`; a newer database is refused rather than misread.
const SCHEMA_VERSION: i64 = 1;

/// A storage failure, with what was being done.
#[derive(Debug, thiserror::Error)]
#[error("{doing}: {source}")]
pub struct StoreError {
    doing: String,
    #[source]
    source: Box<dyn std::error::Error + Send + Sync>,
}

fn failed<E: std::error::Error + Send + Sync + 'static>(
    doing: impl Into<String>,
) -> impl FnOnce(E) -> StoreError {
    let doing = doing.into();
    move |e| StoreError {
        doing,
        source: Box::new(e),
    }
}

impl StoreError {
    fn new(
        doing: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        StoreError {
            doing: doing.into(),
            source: source.into(),
        }
    }
}

/// The store as the queue actor uses it: every call runs on tokio's blocking pool, so a slow
/// `fsync` never holds up a runtime worker — the sampler and the motion actor share them, and a
/// stalled sampler is a stale-sample fault.
#[derive(Clone)]
pub struct AsyncStore {
    inner: std::sync::Arc<std::sync::Mutex<MissionStore>>,
}

impl AsyncStore {
    pub fn new(store: MissionStore) -> Self {
        AsyncStore {
            inner: std::sync::Arc::new(std::sync::Mutex::new(store)),
        }
    }

    /// Runs `f` on the store, off the async workers, and waits for it.
    pub async fn run<T: Send + 'static>(
        &self,
        f: impl FnOnce(&mut MissionStore) -> Result<T, StoreError> + Send + 'static,
    ) -> Result<T, StoreError> {
        let inner = self.inner.clone();
        let task = tokio::task::spawn_blocking(move || {
            // A panic inside a write cannot leave a half-written row (SQLite rolls back), so the
            // store stays usable after one.
            let mut store = inner
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            f(&mut store)
        });
        match task.await {
            Ok(result) => result,
            Err(e) => Err(StoreError::new("the store task failed", e)),
        }
    }
}

/// What a database held when it was opened.
#[derive(Debug, Clone, Default)]
pub struct Stored {
    pub records: Vec<MissionRecord>,
    pub next_id: u64,
    /// A mission has started on this database before: the robot may not be where it starts.
    pub has_moved: bool,
}

/// The mission database.
pub struct MissionStore {
    conn: Connection,
}

impl MissionStore {
    /// Opens (or creates) the database at `path`.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let conn = Connection::open(path).map_err(failed(format!(
            "cannot open the mission database {}",
            path.display()
        )))?;
        let mode: String = conn
            .query_row("PRAGMA journal_mode = WAL", [], |row| row.get(0))
            .map_err(failed("cannot switch the mission database to WAL"))?;
        if !mode.eq_ignore_ascii_case("wal") {
            tracing::warn!(%mode, "the mission database is not in WAL mode");
        }
        Self::init(conn, &path.display().to_string())
    }

    /// A database that lives only as long as the process (tests, and runs configured without
    /// `missions.database`).
    pub fn in_memory() -> Result<Self, StoreError> {
        let conn =
            Connection::open_in_memory().map_err(failed("cannot open an in-memory database"))?;
        Self::init(conn, ":memory:")
    }

    fn init(conn: Connection, name: &str) -> Result<Self, StoreError> {
        conn.execute_batch(
            "PRAGMA synchronous = FULL;
             PRAGMA busy_timeout = 2000;
             CREATE TABLE IF NOT EXISTS missions (id INTEGER PRIMARY KEY, record TEXT NOT NULL);
             CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value INTEGER NOT NULL);",
        )
        .map_err(failed(format!(
            "cannot prepare the mission database {name}"
        )))?;
        let version: i64 = conn
            .query_row("PRAGMA user_version", [], |row| row.get(0))
            .map_err(failed("cannot read the schema version"))?;
        match version {
            0 => conn
                .execute_batch(&format!("PRAGMA user_version = {SCHEMA_VERSION}"))
                .map_err(failed("cannot set the schema version"))?,
            SCHEMA_VERSION => {}
            other => {
                return Err(StoreError::new(
                    format!("the mission database {name} has schema version {other}"),
                    format!("this bedside reads version {SCHEMA_VERSION}"),
                ));
            }
        }
        Ok(MissionStore { conn })
    }

    /// Reads everything back, in id order.
    pub fn load(&self) -> Result<Stored, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT id, record FROM missions ORDER BY id")
            .map_err(failed("cannot read the missions"))?;
        let rows = stmt
            .query_map([], |row| {
                Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?))
            })
            .map_err(failed("cannot read the missions"))?;
        let mut records = Vec::new();
        for row in rows {
            let (id, json) = row.map_err(failed("cannot read a mission row"))?;
            let record: MissionRecord = serde_json::from_str(&json)
                .map_err(failed(format!("mission row {id} is not a valid record")))?;
            records.push(record);
        }
        let next_id = self.meta("next_id")?.unwrap_or(1).max(1) as u64;
        let next_id = records.iter().map(|r| r.id.0 + 1).fold(next_id, u64::max);
        Ok(Stored {
            records,
            next_id,
            has_moved: self.meta("has_moved")?.unwrap_or(0) != 0,
        })
    }

    fn meta(&self, key: &str) -> Result<Option<i64>, StoreError> {
        self.conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |row| {
                row.get(0)
            })
            .optional()
            .map_err(failed(format!("cannot read {key}")))
    }

    // Writes go through `prepare_cached`: a mission's every step is a write, and parsing the
    // same SQL each time was most of a write's cost.
    fn set_meta(conn: &Connection, key: &str, value: i64) -> rusqlite::Result<usize> {
        conn.prepare_cached(
            "INSERT INTO meta (key, value) VALUES (?1, ?2)
             ON CONFLICT(key) DO UPDATE SET value = excluded.value",
        )?
        .execute(params![key, value])
    }

    /// Runs `write` in one transaction: all of it reaches the disk, or none of it.
    fn in_transaction(
        &mut self,
        what: &str,
        write: impl FnOnce(&rusqlite::Transaction<'_>) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        let tx = self
            .conn
            .transaction()
            .map_err(failed("cannot begin a write"))?;
        write(&tx)?;
        tx.commit().map_err(failed(format!("cannot commit {what}")))
    }

    /// Writes a new mission and advances the id counter, in one transaction.
    pub fn insert(&mut self, record: &MissionRecord) -> Result<(), StoreError> {
        let json = serde_json::to_string(record).map_err(failed("cannot encode the mission"))?;
        self.in_transaction(&format!("mission {}", record.id), |tx| {
            tx.prepare_cached("INSERT INTO missions (id, record) VALUES (?1, ?2)")
                .and_then(|mut insert| insert.execute(params![record.id.0 as i64, json]))
                .map_err(failed(format!("cannot store mission {}", record.id)))?;
            Self::set_meta(tx, "next_id", record.id.0 as i64 + 1)
                .map_err(failed("cannot advance the mission id"))?;
            Ok(())
        })
    }

    /// Writes a mission's new state (and, when it starts, that the robot has moved).
    pub fn update(&mut self, record: &MissionRecord) -> Result<(), StoreError> {
        let json = serde_json::to_string(record).map_err(failed("cannot encode the mission"))?;
        self.in_transaction(&format!("mission {}", record.id), |tx| {
            tx.prepare_cached(
                "INSERT INTO missions (id, record) VALUES (?1, ?2)
                 ON CONFLICT(id) DO UPDATE SET record = excluded.record",
            )
            .and_then(|mut upsert| upsert.execute(params![record.id.0 as i64, json]))
            .map_err(failed(format!("cannot update mission {}", record.id)))?;
            if record.started_ms.is_some() {
                Self::set_meta(tx, "has_moved", 1).map_err(failed("cannot record the start"))?;
            }
            Ok(())
        })
    }

    /// Deletes the given missions (the cleared history).
    pub fn delete(&mut self, ids: &[MissionId]) -> Result<(), StoreError> {
        self.in_transaction("the cleared history", |tx| {
            for id in ids {
                tx.execute("DELETE FROM missions WHERE id = ?1", [id.0 as i64])
                    .map_err(failed(format!("cannot delete mission {id}")))?;
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::{Mission, MissionState, Priority};

    #[test]
    fn records_survive_reopening_in_order_and_ids_are_not_reused() {
        let dir = std::env::temp_dir().join(format!("bedside-store-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("missions.db");
        let _ = std::fs::remove_file(&path);
        {
            let mut store = MissionStore::open(&path).unwrap();
            for id in 1..=3 {
                let mut r = MissionRecord::new(MissionId(id), Mission::Home, Priority::Normal);
                store.insert(&r).unwrap();
                if id == 2 {
                    r.set_state(MissionState::Active {
                        step: 0,
                        description: "drive to home".into(),
                    });
                    store.update(&r).unwrap();
                }
            }
            store.delete(&[MissionId(3)]).unwrap();
        }
        let store = MissionStore::open(&path).unwrap();
        let stored = store.load().unwrap();
        let ids: Vec<_> = stored.records.iter().map(|r| r.id.0).collect();
        assert_eq!(ids, vec![1, 2]);
        assert!(matches!(
            stored.records[1].state,
            MissionState::Active { .. }
        ));
        assert_eq!(
            stored.next_id, 4,
            "id 3 was used and is not given out again"
        );
        assert!(stored.has_moved);
        let mode: String = store
            .conn
            .query_row("PRAGMA journal_mode", [], |row| row.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_fresh_database_is_empty_and_has_not_moved() {
        let stored = MissionStore::in_memory().unwrap().load().unwrap();
        assert!(stored.records.is_empty());
        assert_eq!(stored.next_id, 1);
        assert!(!stored.has_moved);
    }

    #[test]
    fn a_database_from_a_newer_schema_is_refused() {
        let conn = Connection::open_in_memory().unwrap();
        conn.execute_batch("PRAGMA user_version = 7").unwrap();
        let err = MissionStore::init(conn, "test").err().unwrap();
        assert!(err.to_string().contains("schema version 7"), "{err}");
    }
}
