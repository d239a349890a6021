//! Durable mission storage: SQLite in WAL mode.
//!
//! Each mission is one row holding its record as JSON, keyed by id, so the schema does not
//! change whenever a record gains a field (new fields get serde defaults). WAL with
//! `synchronous = FULL` makes every committed write survive a power cut, and a crashed writer
//! never leaves a half-written row: the queue writes a mission here *before* it answers the
//! submit, so an accepted mission is on disk.
//!
//! A small `meta` table keeps the next id (ids are never reused, even after the finished history
//! is cleared), whether a mission has ever started with this database (then, after a restart,
//! the robot may be anywhere, and the runtime must not move until the pose is confirmed), and
//! when the runtime was last known alive (every write, and a heartbeat while a mission runs):
//! the end time of a mission a crash interrupted.
//!
//! The `safety` table (schema version 2) is where a runtime before the stops file kept what held
//! the robot across a restart (a latched fault or emergency stop, a pause). The stops now live in
//! the stops file beside the database ([`crate::stop_file`]); the rows are read once, moved
//! there, and cleared ([`crate::safety`]).
//!
//! **Which files are taken.** A missing file is created (a new robot's first start). A 0-byte
//! file is what a crashed copy or a `touch` leaves, not a database anyone chose to start afresh:
//! it is refused unless `init` says to create one there. A file that is not SQLite is refused
//! always — it holds something, and this store does not overwrite it.

use crate::book::MissionRecord;
use crate::mission::MissionId;
use rusqlite::{Connection, OptionalExtension, params};
use std::path::Path;

/// Schema version in `PRAGMA user_version`; a newer database is refused rather than misread.
/// 1: missions and meta; 2: the safety table.
const SCHEMA_VERSION: i64 = 2;

/// The 16 bytes every SQLite 3 database file starts with.
const SQLITE_HEADER: &[u8; 16] = b"SQLite format 3\0";

/// A storage failure: which database, what was being done, and why.
#[derive(Debug, thiserror::Error)]
#[error("mission database {database}: {doing}: {source}")]
pub struct StoreError {
    database: String,
    doing: String,
    #[source]
    source: Box<dyn std::error::Error + Send + Sync>,
}

impl StoreError {
    fn new(
        database: &str,
        doing: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        StoreError {
            database: database.to_string(),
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
    name: std::sync::Arc<str>,
}

impl AsyncStore {
    pub fn new(store: MissionStore) -> Self {
        AsyncStore {
            name: store.name.as_str().into(),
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
            Err(e) => Err(StoreError::new(&self.name, "the store task failed", e)),
        }
    }
}

/// A condition that holds the robot and is kept across a restart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Hold {
    /// A latched emergency stop (its reason is the one given with it).
    EmergencyStop,
    /// Any other latched fault (its text is the fault's).
    Fault,
    /// The queue paused by an operator.
    OperatorPause,
    /// The queue paused by a failed mission, until resumed.
    FailurePause,
}

impl Hold {
    const ALL: [Hold; 4] = [
        Hold::EmergencyStop,
        Hold::Fault,
        Hold::OperatorPause,
        Hold::FailurePause,
    ];

    /// The row's key in the `safety` table.
    fn key(self) -> &'static str {
        match self {
            Hold::EmergencyStop => "e-stop",
            Hold::Fault => "fault",
            Hold::OperatorPause => "operator-pause",
            Hold::FailurePause => "failure-pause",
        }
    }

    fn from_key(key: &str) -> Option<Hold> {
        Hold::ALL.into_iter().find(|h| h.key() == key)
    }

    /// Whether this is a latched fault (an emergency stop is one): at most one is stored.
    pub fn is_latch(self) -> bool {
        matches!(self, Hold::EmergencyStop | Hold::Fault)
    }
}

/// A stored [`Hold`] with its text and since when (wall-clock ms).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Held {
    pub hold: Hold,
    pub reason: String,
    pub since_ms: u64,
}

/// What a database held when it was opened.
#[derive(Debug, Clone, Default)]
pub struct Stored {
    pub records: Vec<MissionRecord>,
    pub next_id: u64,
    /// A mission has started on this database before: the robot may not be where it starts.
    pub has_moved: bool,
    /// When the runtime last wrote here or sent its heartbeat (`None`: a version 1 database,
    /// which did not record it).
    pub last_alive_ms: Option<u64>,
    /// The safety conditions that held when the runtime stopped.
    pub held: Vec<Held>,
}

/// The mission database.
pub struct MissionStore {
    conn: Connection,
    /// The path (or `:memory:`), for every error message.
    name: String,
}

/// Whether the file at `path` may be opened as the mission database.
fn check_file(path: &Path, init: bool) -> Result<(), StoreError> {
    use std::io::Read;
    let name = path.display().to_string();
    let len = match std::fs::metadata(path) {
        Ok(meta) => meta.len(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            tracing::info!(path = %name, "no mission database yet: creating one");
            return Ok(());
        }
        Err(e) => return Err(StoreError::new(&name, "cannot read the file", e)),
    };
    if len == 0 {
        if init {
            tracing::warn!(path = %name, "an empty file: initialising a new mission database (init_database)");
            return Ok(());
        }
        return Err(StoreError::new(
            &name,
            "refusing an empty (0-byte) file",
            "a crashed copy or `touch` leaves one, and taking it as a fresh database would queue \
             the startup missions and move the robot; restore the database, delete the file, or \
             start once with `bedside run --init-database` (or `missions.init_database = true`)",
        ));
    }
    let mut header = Vec::with_capacity(SQLITE_HEADER.len());
    std::fs::File::open(path)
        .and_then(|f| f.take(SQLITE_HEADER.len() as u64).read_to_end(&mut header))
        .map_err(|e| StoreError::new(&name, "cannot read the file", e))?;
    if header != SQLITE_HEADER {
        return Err(StoreError::new(
            &name,
            "refusing a file that is not an SQLite database",
            format!(
                "its {len} byte(s) do not start with the SQLite header; it is not overwritten \
                 (even with init_database): move it away or set missions.database to another path"
            ),
        ));
    }
    Ok(())
}

impl MissionStore {
    /// Opens the database at `path`, or creates it if there is no file; refuses a 0-byte file
    /// unless `init`, and any file that is not SQLite.
    pub fn open(path: &Path, init: bool) -> Result<Self, StoreError> {
        let name = path.display().to_string();
        check_file(path, init)?;
        let conn = Connection::open(path)
            .map_err(|e| StoreError::new(&name, "cannot open the database", e))?;
        let mode: String = conn
            .query_row("PRAGMA journal_mode = WAL", [], |row| row.get(0))
            .map_err(|e| StoreError::new(&name, "cannot switch to WAL", e))?;
        if !mode.eq_ignore_ascii_case("wal") {
            tracing::warn!(%mode, path = %name, "the mission database is not in WAL mode");
        }
        Self::init(conn, name)
    }

    /// A database that lives only as long as the process (tests, and runs configured without
    /// `missions.database`).
    pub fn in_memory() -> Result<Self, StoreError> {
        let name = ":memory:".to_string();
        let conn = Connection::open_in_memory()
            .map_err(|e| StoreError::new(&name, "cannot open an in-memory database", e))?;
        Self::init(conn, name)
    }

    /// Where this database is (a path, or `:memory:`).
    pub fn name(&self) -> &str {
        &self.name
    }

    fn fail<E: std::error::Error + Send + Sync + 'static, D: Into<String>>(
        &self,
        doing: D,
    ) -> impl FnOnce(E) -> StoreError + use<E, D> {
        let (name, doing) = (self.name.clone(), doing.into());
        move |e| StoreError::new(&name, doing, e)
    }

    fn init(conn: Connection, name: String) -> Result<Self, StoreError> {
        let fail = |doing: &str| {
            let (name, doing) = (name.clone(), doing.to_string());
            move |e: rusqlite::Error| StoreError::new(&name, doing, e)
        };
        let version: i64 = conn
            .query_row("PRAGMA user_version", [], |row| row.get(0))
            .map_err(fail(
                "cannot read the schema version (is it an SQLite database?)",
            ))?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::new(
                &name,
                format!("has schema version {version}"),
                format!("this bedside reads versions up to {SCHEMA_VERSION}"),
            ));
        }
        conn.execute_batch(
            "PRAGMA synchronous = FULL;
             PRAGMA busy_timeout = 2000;
             CREATE TABLE IF NOT EXISTS missions (id INTEGER PRIMARY KEY, record TEXT NOT NULL);
             CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value INTEGER NOT NULL);",
        )
        .map_err(fail("cannot prepare the tables"))?;
        if version < 2 {
            // 0 (new) or 1 (missions and meta only): add the safety table. One transaction, so
            // a crash here leaves version 1 and the migration runs again.
            conn.execute_batch(&format!(
                "BEGIN;
                 CREATE TABLE IF NOT EXISTS safety (
                     what TEXT PRIMARY KEY, reason TEXT NOT NULL, since_ms INTEGER NOT NULL);
                 PRAGMA user_version = {SCHEMA_VERSION};
                 COMMIT;"
            ))
            .map_err(fail(&format!(
                "cannot migrate from schema version {version} to {SCHEMA_VERSION}"
            )))?;
            if version == 1 {
                tracing::info!(path = %name, "mission database migrated to schema version 2");
            }
        }
        Ok(MissionStore { conn, name })
    }

    /// Reads everything back, in id order.
    pub fn load(&self) -> Result<Stored, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT id, record FROM missions ORDER BY id")
            .map_err(self.fail("cannot read the missions"))?;
        let rows = stmt
            .query_map([], |row| {
                Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?))
            })
            .map_err(self.fail("cannot read the missions"))?;
        let mut records = Vec::new();
        for row in rows {
            let (id, json) = row.map_err(self.fail("cannot read a mission row"))?;
            let record: MissionRecord = serde_json::from_str(&json)
                .map_err(self.fail(format!("mission row {id} is not a valid record")))?;
            records.push(record);
        }
        let next_id = self.meta("next_id")?.unwrap_or(1).max(1) as u64;
        let next_id = records.iter().map(|r| r.id.0 + 1).fold(next_id, u64::max);
        Ok(Stored {
            records,
            next_id,
            has_moved: self.meta("has_moved")?.unwrap_or(0) != 0,
            last_alive_ms: self.meta("alive_ms")?.map(|ms| ms.max(0) as u64),
            held: self.held()?,
        })
    }

    fn held(&self) -> Result<Vec<Held>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT what, reason, since_ms FROM safety")
            .map_err(self.fail("cannot read the safety state"))?;
        let rows = stmt
            .query_map([], |row| {
                Ok((
                    row.get::<_, String>(0)?,
                    row.get::<_, String>(1)?,
                    row.get::<_, i64>(2)?,
                ))
            })
            .map_err(self.fail("cannot read the safety state"))?;
        let mut held = Vec::new();
        for row in rows {
            let (key, reason, since_ms) = row.map_err(self.fail("cannot read a safety row"))?;
            let hold = Hold::from_key(&key).ok_or_else(|| {
                StoreError::new(
                    &self.name,
                    "cannot read the safety state",
                    format!("unknown safety row `{key}`"),
                )
            })?;
            held.push(Held {
                hold,
                reason,
                since_ms: since_ms.max(0) as u64,
            });
        }
        held.sort_by_key(|h| h.hold);
        Ok(held)
    }

    fn meta(&self, key: &str) -> Result<Option<i64>, StoreError> {
        self.conn
            .query_row("SELECT value FROM meta WHERE key = ?1", [key], |row| {
                row.get(0)
            })
            .optional()
            .map_err(self.fail(format!("cannot read {key}")))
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

    /// Runs `write` in one transaction, with the alive time: all of it reaches the disk, or
    /// none of it.
    fn in_transaction(
        &mut self,
        what: &str,
        write: impl FnOnce(&rusqlite::Transaction<'_>, &str) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        let name = self.name.clone();
        let fail = |doing: String| {
            let name = name.clone();
            move |e: rusqlite::Error| StoreError::new(&name, doing, e)
        };
        let tx = self
            .conn
            .transaction()
            .map_err(fail("cannot begin a write".into()))?;
        write(&tx, &name)?;
        Self::set_meta(&tx, "alive_ms", crate::book::now_ms() as i64)
            .map_err(fail("cannot record the alive time".into()))?;
        tx.commit().map_err(fail(format!("cannot commit {what}")))
    }

    /// Writes a new mission and advances the id counter, in one transaction.
    pub fn insert(&mut self, record: &MissionRecord) -> Result<(), StoreError> {
        let json = serde_json::to_string(record).map_err(self.fail("cannot encode the mission"))?;
        self.in_transaction(&format!("mission {}", record.id), |tx, name| {
            let fail = |doing: String| move |e| StoreError::new(name, doing, e);
            tx.prepare_cached("INSERT INTO missions (id, record) VALUES (?1, ?2)")
                .and_then(|mut insert| insert.execute(params![record.id.0 as i64, json]))
                .map_err(fail(format!("cannot store mission {}", record.id)))?;
            Self::set_meta(tx, "next_id", record.id.0 as i64 + 1)
                .map_err(fail("cannot advance the mission id".into()))?;
            Ok(())
        })
    }

    /// Writes a mission's new state (and, when it starts, that the robot has moved).
    pub fn update(&mut self, record: &MissionRecord) -> Result<(), StoreError> {
        let json = serde_json::to_string(record).map_err(self.fail("cannot encode the mission"))?;
        self.in_transaction(&format!("mission {}", record.id), |tx, name| {
            let fail = |doing: String| move |e| StoreError::new(name, doing, e);
            tx.prepare_cached(
                "INSERT INTO missions (id, record) VALUES (?1, ?2)
                 ON CONFLICT(id) DO UPDATE SET record = excluded.record",
            )
            .and_then(|mut upsert| upsert.execute(params![record.id.0 as i64, json]))
            .map_err(fail(format!("cannot update mission {}", record.id)))?;
            if record.started_ms.is_some() {
                Self::set_meta(tx, "has_moved", 1)
                    .map_err(fail("cannot record the start".into()))?;
            }
            Ok(())
        })
    }

    /// Deletes the given missions (the cleared history).
    pub fn delete(&mut self, ids: &[MissionId]) -> Result<(), StoreError> {
        self.in_transaction("the cleared history", |tx, name| {
            for id in ids {
                tx.execute("DELETE FROM missions WHERE id = ?1", [id.0 as i64])
                    .map_err(|e| StoreError::new(name, format!("cannot delete mission {id}"), e))?;
            }
            Ok(())
        })
    }

    /// Records that the runtime is alive now (the heartbeat while a mission runs).
    pub fn heartbeat(&mut self) -> Result<(), StoreError> {
        self.in_transaction("the heartbeat", |_, _| Ok(()))
    }

    /// Stores `held` (replacing any row of the same kind; a latch replaces the other latch
    /// kind too: one fault is latched at a time), as a runtime before the stops file did: the
    /// stops now live in [`crate::stop_file`], and an older database's rows are read once and
    /// cleared at start. Kept so that tests can make such a database.
    pub fn hold(&mut self, held: &Held) -> Result<(), StoreError> {
        self.in_transaction(&format!("the {} state", held.hold.key()), |tx, name| {
            let fail = |e| StoreError::new(name, format!("cannot store the {}", held.hold.key()), e);
            if held.hold.is_latch() {
                tx.execute(
                    "DELETE FROM safety WHERE what IN (?1, ?2)",
                    [Hold::EmergencyStop.key(), Hold::Fault.key()],
                )
                .map_err(fail)?;
            }
            tx.prepare_cached(
                "INSERT INTO safety (what, reason, since_ms) VALUES (?1, ?2, ?3)
                 ON CONFLICT(what) DO UPDATE SET reason = excluded.reason, since_ms = excluded.since_ms",
            )
            .and_then(|mut upsert| {
                upsert.execute(params![held.hold.key(), held.reason, held.since_ms as i64])
            })
            .map_err(fail)?;
            Ok(())
        })
    }

    /// Deletes the stored rows of these kinds (the condition was lifted).
    pub fn release(&mut self, holds: &[Hold]) -> Result<(), StoreError> {
        self.in_transaction("the lifted safety state", |tx, name| {
            for hold in holds {
                tx.execute("DELETE FROM safety WHERE what = ?1", [hold.key()])
                    .map_err(|e| {
                        StoreError::new(name, format!("cannot clear the {}", hold.key()), e)
                    })?;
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
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("missions.db");
        {
            let mut store = MissionStore::open(&path, false).unwrap();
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
        let store = MissionStore::open(&path, false).unwrap();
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
        assert!(stored.last_alive_ms.is_some(), "every write records it");
        let mode: String = store
            .conn
            .query_row("PRAGMA journal_mode", [], |row| row.get(0))
            .unwrap();
        assert_eq!(mode, "wal");
    }

    #[test]
    fn a_fresh_database_is_empty_and_has_not_moved() {
        let stored = MissionStore::in_memory().unwrap().load().unwrap();
        assert!(stored.records.is_empty());
        assert_eq!(stored.next_id, 1);
        assert!(!stored.has_moved);
        assert!(stored.held.is_empty());
        assert_eq!(stored.last_alive_ms, None);
    }

    #[test]
    fn a_database_from_a_newer_schema_is_refused() {
        let conn = Connection::open_in_memory().unwrap();
        conn.execute_batch("PRAGMA user_version = 7").unwrap();
        let err = MissionStore::init(conn, "test.db".into()).err().unwrap();
        let text = err.to_string();
        assert!(text.contains("schema version 7"), "{text}");
        assert!(text.contains("test.db"), "{text}");
    }

    #[test]
    fn safety_holds_survive_reopening_and_one_latch_replaces_the_other() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("missions.db");
        {
            let mut store = MissionStore::open(&path, false).unwrap();
            let held = |hold, reason: &str| Held {
                hold,
                reason: reason.into(),
                since_ms: 5,
            };
            store.hold(&held(Hold::Fault, "bumper closed")).unwrap();
            store.hold(&held(Hold::EmergencyStop, "nurse")).unwrap();
            store
                .hold(&held(Hold::OperatorPause, "patient asleep"))
                .unwrap();
            store
                .hold(&held(Hold::FailurePause, "mission 3 failed"))
                .unwrap();
            store.release(&[Hold::FailurePause]).unwrap();
        }
        let stored = MissionStore::open(&path, false).unwrap().load().unwrap();
        let held: Vec<_> = stored
            .held
            .iter()
            .map(|h| (h.hold, h.reason.as_str()))
            .collect();
        assert_eq!(
            held,
            vec![
                (Hold::EmergencyStop, "nurse"),
                (Hold::OperatorPause, "patient asleep")
            ]
        );
    }

    /// A version 1 database (as bedside wrote it before the safety table) keeps its missions
    /// and gains the table.
    #[test]
    fn a_version_1_database_is_migrated() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v1.db");
        {
            let conn = Connection::open(&path).unwrap();
            let record = MissionRecord::new(MissionId(4), Mission::Home, Priority::Normal);
            conn.execute_batch(
                "CREATE TABLE missions (id INTEGER PRIMARY KEY, record TEXT NOT NULL);
                 CREATE TABLE meta (key TEXT PRIMARY KEY, value INTEGER NOT NULL);
                 INSERT INTO meta VALUES ('next_id', 5), ('has_moved', 1);
                 PRAGMA user_version = 1;",
            )
            .unwrap();
            conn.execute(
                "INSERT INTO missions VALUES (4, ?1)",
                [serde_json::to_string(&record).unwrap()],
            )
            .unwrap();
        }
        let mut store = MissionStore::open(&path, false).unwrap();
        let stored = store.load().unwrap();
        assert_eq!(stored.records.len(), 1);
        assert_eq!((stored.next_id, stored.has_moved), (5, true));
        assert_eq!(stored.last_alive_ms, None, "version 1 did not record it");
        store
            .hold(&Held {
                hold: Hold::OperatorPause,
                reason: "r".into(),
                since_ms: 1,
            })
            .unwrap();
        let version: i64 = store
            .conn
            .query_row("PRAGMA user_version", [], |row| row.get(0))
            .unwrap();
        assert_eq!(version, 2);
    }

    #[test]
    fn an_empty_file_is_refused_unless_init_and_the_message_names_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.db");
        std::fs::write(&path, b"").unwrap();
        let err = MissionStore::open(&path, false).err().unwrap().to_string();
        assert!(err.contains(&path.display().to_string()), "{err}");
        assert!(err.contains("0-byte"), "{err}");
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 0, "left alone");
        let store = MissionStore::open(&path, true).unwrap();
        assert!(store.load().unwrap().records.is_empty());
    }

    #[test]
    fn a_file_that_is_not_sqlite_is_refused_even_with_init() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notes.db");
        std::fs::write(&path, b"shopping list: milk, bread\n").unwrap();
        for init in [false, true] {
            let err = MissionStore::open(&path, init).err().unwrap().to_string();
            assert!(err.contains(&path.display().to_string()), "{err}");
            assert!(err.contains("not an SQLite database"), "{err}");
        }
        assert_eq!(
            std::fs::read(&path).unwrap(),
            b"shopping list: milk, bread\n"
        );
    }

    #[test]
    fn a_missing_file_is_created() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("new.db");
        MissionStore::open(&path, false).unwrap();
        assert!(path.exists());
    }
}
