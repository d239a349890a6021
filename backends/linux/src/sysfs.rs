//! Reading and writing sysfs attribute files, and turning what goes wrong into [`HalError`]s.
//!
//! Every sysfs-backed source (PWM, counter, IIO) goes through a [`SysfsIo`] rooted at a directory
//! (`/sys` on a board), so tests lay out a temporary directory like the kernel's and inject the
//! errors a root-run test cannot provoke with real files (root ignores `chmod 000`, and a regular
//! file never answers `EIO`): see [`FaultInjector`].

use bedside_runtime::hal::{DeviceRole, ErrorKind, HalError};
use std::collections::HashMap;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::BACKEND;

/// `EIO`, `ETIMEDOUT`, `EISDIR` and `EACCES` on Linux (asm-generic/errno-base.h, errno.h); the
/// error mapping needs them and they are the same on every Linux architecture bedside targets.
pub const EIO: i32 = 5;
pub const EACCES: i32 = 13;
pub const EISDIR: i32 = 21;
pub const ETIMEDOUT: i32 = 110;

/// Attribute file access, so tests can stand in for the kernel.
pub trait SysfsIo: Send + Sync + 'static {
    fn read(&self, path: &Path) -> io::Result<String>;
    /// Writes `value` to an existing attribute (never creates one: a missing attribute is a
    /// missing device, not something to make up).
    fn write(&self, path: &Path, value: &str) -> io::Result<()>;
}

/// The real file system.
#[derive(Debug, Clone, Copy, Default)]
pub struct RealSysfs;

impl SysfsIo for RealSysfs {
    fn read(&self, path: &Path) -> io::Result<String> {
        std::fs::read_to_string(path)
    }

    fn write(&self, path: &Path, value: &str) -> io::Result<()> {
        // One write() call per attribute, as sysfs expects. O_TRUNC is what a shell's `echo 1 >`
        // sends too: sysfs ignores it, and a test's regular file then holds just the new value.
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .truncate(true)
            .open(path)?;
        file.write_all(value.as_bytes())
    }
}

/// The real file system with errors injected per path: the test double for `EIO` from a driver
/// and `EACCES` for a user not in the device's group.
#[derive(Debug, Default)]
pub struct FaultInjector {
    faults: Mutex<HashMap<PathBuf, i32>>,
}

impl FaultInjector {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Every later read or write of `path` fails with `errno`.
    pub fn fail(&self, path: impl Into<PathBuf>, errno: i32) {
        self.faults
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(path.into(), errno);
    }

    pub fn heal(&self, path: &Path) {
        self.faults
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(path);
    }

    fn fault(&self, path: &Path) -> io::Result<()> {
        match self
            .faults
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(path)
        {
            Some(&errno) => Err(io::Error::from_raw_os_error(errno)),
            None => Ok(()),
        }
    }
}

impl SysfsIo for FaultInjector {
    fn read(&self, path: &Path) -> io::Result<String> {
        self.fault(path)?;
        RealSysfs.read(path)
    }

    fn write(&self, path: &Path, value: &str) -> io::Result<()> {
        self.fault(path)?;
        RealSysfs.write(path, value)
    }
}

/// Maps an I/O error on `path` to a typed error that says what to fix.
pub fn io_error(role: DeviceRole, path: &Path, err: &io::Error) -> HalError {
    let shown = path.display();
    let (kind, message) = match (err.kind(), err.raw_os_error()) {
        (io::ErrorKind::NotFound, _) => (
            ErrorKind::NotConnected,
            format!(
                "{shown} does not exist: is the device tree overlay loaded and the driver bound?"
            ),
        ),
        (io::ErrorKind::PermissionDenied, _) | (_, Some(EACCES)) => (
            ErrorKind::Io,
            format!(
                "{shown}: permission denied: the service user needs the device's group (deploy/udev)"
            ),
        ),
        (_, Some(ETIMEDOUT)) => (ErrorKind::Timeout, format!("{shown}: the device timed out")),
        (_, Some(EIO)) => (
            ErrorKind::Io,
            format!("{shown}: I/O error from the driver (EIO)"),
        ),
        (_, Some(EISDIR)) => (
            ErrorKind::Io,
            format!("{shown} is a directory, not an attribute: wrong path?"),
        ),
        _ => (ErrorKind::Io, format!("{shown}: {err}")),
    };
    HalError::new(role, BACKEND, kind, message)
}

/// Parses an unsigned decimal attribute (`"1234\n"`).
pub fn parse_u64(text: &str) -> Option<u64> {
    text.trim().parse().ok()
}

/// Parses a signed decimal attribute (`"-12\n"`).
pub fn parse_i64(text: &str) -> Option<i64> {
    text.trim().parse().ok()
}

/// A garbled attribute: what it held and where.
pub fn invalid_data(role: DeviceRole, path: &Path, text: &str, expected: &str) -> HalError {
    HalError::new(
        role,
        BACKEND,
        ErrorKind::InvalidData,
        format!(
            "{} held {:?}, expected {expected}",
            path.display(),
            text.trim()
        ),
    )
}

/// Reads and parses an unsigned attribute.
pub fn read_u64(io: &dyn SysfsIo, role: DeviceRole, path: &Path) -> Result<u64, HalError> {
    let text = io.read(path).map_err(|e| io_error(role, path, &e))?;
    parse_u64(&text).ok_or_else(|| invalid_data(role, path, &text, "an unsigned decimal number"))
}

/// Writes an attribute.
pub fn write(io: &dyn SysfsIo, role: DeviceRole, path: &Path, value: &str) -> Result<(), HalError> {
    io.write(path, value).map_err(|e| io_error(role, path, &e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attributes_parse_with_their_newline_and_garbage_does_not() {
        assert_eq!(parse_u64("4294967295\n"), Some(4_294_967_295));
        assert_eq!(parse_i64("-12\n"), Some(-12));
        assert_eq!(parse_u64("-1\n"), None);
        assert_eq!(parse_u64(""), None);
        assert_eq!(parse_u64("12 mm"), None);
    }

    #[test]
    fn errors_map_to_kinds_that_say_what_to_fix() {
        let p = Path::new("/sys/class/pwm/pwmchip0/pwm0/enable");
        let r = DeviceRole::Motors;
        let e = io_error(r, p, &io::Error::from(io::ErrorKind::NotFound));
        assert_eq!(e.kind, ErrorKind::NotConnected);
        assert!(e.message.contains("pwmchip0/pwm0/enable"), "{e}");
        let e = io_error(r, p, &io::Error::from_raw_os_error(EACCES));
        assert_eq!(e.kind, ErrorKind::Io);
        assert!(e.message.contains("permission denied"), "{e}");
        assert_eq!(
            io_error(r, p, &io::Error::from_raw_os_error(ETIMEDOUT)).kind,
            ErrorKind::Timeout
        );
        let e = io_error(r, p, &io::Error::from_raw_os_error(EIO));
        assert!(e.message.contains("EIO"), "{e}");
        assert_eq!(e.role, DeviceRole::Motors);
        assert_eq!(e.backend, "linux");
    }

    #[test]
    fn real_writes_never_create_a_missing_attribute() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("duty_cycle");
        let err = RealSysfs.write(&missing, "0").unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::NotFound);
        assert!(!missing.exists());
    }

    #[test]
    fn injected_faults_fail_reads_and_writes_until_healed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("count");
        std::fs::write(&path, "7\n").unwrap();
        let io = FaultInjector::new();
        io.fail(&path, EIO);
        assert_eq!(io.read(&path).unwrap_err().raw_os_error(), Some(EIO));
        assert_eq!(io.write(&path, "1").unwrap_err().raw_os_error(), Some(EIO));
        io.heal(&path);
        assert_eq!(read_u64(io.as_ref(), DeviceRole::Counters, &path), Ok(7));
    }
}
