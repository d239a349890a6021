//! The stops that survive a restart, in a file that can be written when the disk is full.
//!
//! An e-stop, a protective stop or a pause must hold across a crash — and a protective stop is
//! what a mission store that cannot write (a full disk) latches, so its own record cannot depend
//! on finding free space. The file is made at its full size when the runtime starts (two slots of
//! [`SLOT`] bytes, zero-filled and synced), and every write overwrites one slot in place and
//! syncs it: on ext4, XFS or tmpfs an overwrite of blocks the file already owns needs none from
//! the free space. (A copy-on-write file system — btrfs, ZFS — allocates on every write, and
//! this promise does not hold there; the book says so.)
//!
//! The two slots alternate, each with a sequence number and a CRC-32 over its contents, so a
//! write torn by a power cut leaves the other slot, one change older, to be read back.

use bedside_runtime::actors::authority::StopStore;
use bedside_runtime::authority::DurableStops;
use std::fs::{File, OpenOptions};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// Bytes per slot: three stops of at most a few hundred characters each, as JSON, with room.
pub const SLOT: usize = 16 * 1024;

const MAGIC: &[u8; 8] = b"BEDSTOP1";

/// Header: magic, sequence number, length of the JSON, its CRC-32.
const HEADER: usize = 8 + 8 + 4 + 4;

/// The stops file beside the mission database (`missions.db` → `missions.db.stops`).
#[derive(Debug)]
pub struct StopFile {
    path: PathBuf,
    file: File,
    /// The sequence number of the newest slot written.
    seq: u64,
}

/// The stops file of the mission database at `database`.
pub fn beside(database: &Path) -> PathBuf {
    let mut name = database.as_os_str().to_os_string();
    name.push(".stops");
    PathBuf::from(name)
}

impl StopFile {
    /// Opens the file at `path`, making it at its full size if it does not exist. Returns it and
    /// the stops it holds (`None`: the file was new).
    pub fn open(path: &Path) -> io::Result<(StopFile, Option<DurableStops>)> {
        let context = |e: io::Error, doing: &str| {
            io::Error::new(e.kind(), format!("{}: {doing}: {e}", path.display()))
        };
        let existed = path.exists();
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(|e| context(e, "cannot open"))?;
        let len = file
            .metadata()
            .map_err(|e| context(e, "cannot stat"))?
            .len();
        if !existed || len == 0 {
            file.write_all(&vec![0; 2 * SLOT])
                .and_then(|()| file.sync_all())
                .map_err(|e| context(e, "cannot make it at its full size"))?;
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                // The new name survives a power cut too.
                File::open(dir)
                    .and_then(|d| d.sync_all())
                    .map_err(|e| context(e, "cannot sync its directory"))?;
            }
            let stops = StopFile {
                path: path.to_path_buf(),
                file,
                seq: 0,
            };
            return Ok((stops, None));
        }
        if len != (2 * SLOT) as u64 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{}: {len} bytes, not a stops file ({} bytes): move it away if it is not bedside's",
                    path.display(),
                    2 * SLOT
                ),
            ));
        }
        let mut bytes = vec![0; 2 * SLOT];
        file.seek(SeekFrom::Start(0))
            .and_then(|_| file.read_exact(&mut bytes))
            .map_err(|e| context(e, "cannot read"))?;
        let newest = bytes
            .chunks(SLOT)
            .filter_map(read_slot)
            .max_by_key(|(seq, _)| *seq);
        let (seq, stops) = match newest {
            Some((seq, stops)) => (seq, Some(stops)),
            // Made but never written (a first start ended before any stop): nothing held.
            None if bytes.iter().all(|&b| b == 0) => (0, Some(DurableStops::default())),
            None => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!(
                        "{}: neither slot holds a valid record: the stops it kept cannot be read",
                        path.display()
                    ),
                ));
            }
        };
        Ok((
            StopFile {
                path: path.to_path_buf(),
                file,
                seq,
            },
            stops,
        ))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// A slot's record, if it is whole.
fn read_slot(slot: &[u8]) -> Option<(u64, DurableStops)> {
    if &slot[..8] != MAGIC {
        return None;
    }
    let seq = u64::from_le_bytes(slot[8..16].try_into().ok()?);
    let len = u32::from_le_bytes(slot[16..20].try_into().ok()?) as usize;
    let crc = u32::from_le_bytes(slot[20..24].try_into().ok()?);
    let body = slot.get(HEADER..HEADER + len)?;
    (crc32fast::hash(body) == crc)
        .then(|| serde_json::from_slice(body).ok())
        .flatten()
        .map(|stops| (seq, stops))
}

/// `stops` as one slot's bytes. Reasons too long for a slot are shortened (never refused: a stop
/// must always be writable).
fn encode(seq: u64, stops: &DurableStops) -> Vec<u8> {
    let mut stops = stops.clone();
    let mut body = serde_json::to_vec(&stops).unwrap_or_default();
    while body.len() > SLOT - HEADER {
        for latch in [&mut stops.estop, &mut stops.protective, &mut stops.pause]
            .into_iter()
            .flatten()
        {
            let keep = latch.reason.chars().count() / 2;
            latch.reason = latch.reason.chars().take(keep).collect();
            let keep = latch.by.chars().count() / 2;
            latch.by = latch.by.chars().take(keep).collect();
        }
        body = serde_json::to_vec(&stops).unwrap_or_default();
    }
    let mut slot = Vec::with_capacity(SLOT);
    slot.extend_from_slice(MAGIC);
    slot.extend_from_slice(&seq.to_le_bytes());
    slot.extend_from_slice(&(body.len() as u32).to_le_bytes());
    slot.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
    slot.extend_from_slice(&body);
    slot.resize(SLOT, 0);
    slot
}

impl StopStore for StopFile {
    fn save(&mut self, stops: &DurableStops) -> io::Result<()> {
        let seq = self.seq + 1;
        let slot = encode(seq, stops);
        let offset = (seq % 2) * SLOT as u64;
        self.file
            .seek(SeekFrom::Start(offset))
            .and_then(|_| self.file.write_all(&slot))
            .and_then(|()| self.file.sync_data())
            .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", self.path.display())))?;
        self.seq = seq;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bedside_runtime::authority::Latch;

    fn latch(reason: &str) -> Latch {
        Latch {
            reason: reason.into(),
            by: "a nurse".into(),
            since_ms: 7,
        }
    }

    #[test]
    fn stops_read_back_after_a_reopen_and_a_new_file_holds_none() {
        let dir = tempfile::tempdir().unwrap();
        let path = beside(&dir.path().join("missions.db"));
        assert!(path.ends_with("missions.db.stops"));
        let (mut file, held) = StopFile::open(&path).unwrap();
        assert_eq!(held, None);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 2 * SLOT as u64);
        let (_, held) = StopFile::open(&path).unwrap();
        assert_eq!(held, Some(DurableStops::default()), "made, never written");
        let stops = DurableStops {
            estop: Some(latch("STOP")),
            protective: None,
            pause: Some(latch("night")),
        };
        file.save(&stops).unwrap();
        file.save(&DurableStops::default()).unwrap();
        file.save(&stops).unwrap();
        let (_, held) = StopFile::open(&path).unwrap();
        assert_eq!(held, Some(stops));
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 2 * SLOT as u64);
    }

    #[test]
    fn a_torn_write_leaves_the_record_before_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.stops");
        let (mut file, _) = StopFile::open(&path).unwrap();
        let first = DurableStops {
            estop: Some(latch("first")),
            ..DurableStops::default()
        };
        file.save(&first).unwrap();
        file.save(&DurableStops::default()).unwrap();
        // Tear the newest slot (seq 2, slot 0) in its body.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[HEADER + 3] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        let (_, held) = StopFile::open(&path).unwrap();
        assert_eq!(held, Some(first));
    }

    #[test]
    fn a_file_of_another_size_or_unreadable_slots_is_refused_naming_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("y.stops");
        std::fs::write(&path, b"not ours").unwrap();
        let e = StopFile::open(&path).unwrap_err();
        assert!(e.to_string().contains("y.stops"), "{e}");
        std::fs::write(&path, vec![1; 2 * SLOT]).unwrap();
        let e = StopFile::open(&path).unwrap_err();
        assert!(e.to_string().contains("neither slot"), "{e}");
    }

    #[test]
    fn a_reason_too_long_for_a_slot_is_shortened_not_refused() {
        let long = "x".repeat(3 * SLOT);
        let stops = DurableStops {
            estop: Some(latch(&long)),
            ..DurableStops::default()
        };
        let slot = encode(1, &stops);
        assert_eq!(slot.len(), SLOT);
        let (_, back) = read_slot(&slot).unwrap();
        assert!(back.estop.unwrap().reason.len() < SLOT);
    }
}
