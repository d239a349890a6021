//! Ultrasonic range finders behind the kernel's IIO `srf04` driver (drivers/iio/proximity/srf04.c:
//! HC-SR04, SRF04, SRF05, MaxBotix LV). Each sensor is an IIO device
//! `/sys/bus/iio/devices/iio:deviceN` whose `name` file reads `srf04`; reading its
//! `in_distance_raw` fires the trigger and blocks until the echo ends, then yields millimetres
//! (`in_distance_scale` is 0.001: metres per unit).
//!
//! Driver facts (srf04.c): it waits at most 20 ms for the echo to start and 20 ms more for it to
//! end, answering `ETIMEDOUT` otherwise, and answers `EIO` for an echo longer than 3 m's worth.
//! A read can therefore take ~40 ms, and a wedged driver or GPIO could block for good: reads run
//! on a blocking thread under a timeout, never on the control loop's task, and a sensor whose
//! previous read is still stuck answers `Timeout` at once rather than piling up threads.

use bedside_runtime::hal::{DeviceRole, ErrorKind, HalError, HalResult, Range, RangeFinders};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::BACKEND;
use crate::sysfs::{ETIMEDOUT, SysfsIo, io_error, parse_i64};

/// `root/bus/iio/devices`.
pub fn devices_dir(root: &Path) -> PathBuf {
    root.join("bus/iio/devices")
}

fn error(kind: ErrorKind, message: String) -> HalError {
    HalError::new(DeviceRole::RangeFinders, BACKEND, kind, message)
}

/// The `instance`-th IIO device (in `iio:deviceN` order) whose `name` is `name`.
pub fn find_device(
    io: &dyn SysfsIo,
    root: &Path,
    name: &str,
    instance: usize,
) -> HalResult<PathBuf> {
    let dir = devices_dir(root);
    let entries =
        std::fs::read_dir(&dir).map_err(|e| io_error(DeviceRole::RangeFinders, &dir, &e))?;
    let mut devices: Vec<(u32, PathBuf)> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let file = e.file_name();
            let n = file.to_str()?.strip_prefix("iio:device")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    devices.sort();
    let mut seen = Vec::new();
    let mut matches = 0;
    for (_, path) in devices {
        let Ok(text) = io.read(&path.join("name")) else {
            continue;
        };
        let found = text.trim().to_owned();
        if found == name {
            if matches == instance {
                return Ok(path);
            }
            matches += 1;
        }
        seen.push(found);
    }
    Err(error(
        ErrorKind::NotConnected,
        format!(
            "no IIO device named {name:?} (instance {instance}) under {}: found {seen:?}; \
             is the srf04 overlay loaded?",
            dir.display()
        ),
    ))
}

/// What one sensor read may return: millimetres within the configured range.
pub fn parse_distance(text: &str, path: &Path, min_mm: f64, max_mm: f64) -> HalResult<f64> {
    let mm = parse_i64(text).ok_or_else(|| {
        error(
            ErrorKind::InvalidData,
            format!(
                "{} held {:?}, expected millimetres",
                path.display(),
                text.trim()
            ),
        )
    })? as f64;
    if !(min_mm..=max_mm).contains(&mm) {
        return Err(error(
            ErrorKind::InvalidData,
            format!(
                "{} read {mm} mm, outside the sensor's {min_mm}–{max_mm} mm",
                path.display()
            ),
        ));
    }
    Ok(mm)
}

struct Sensor {
    raw: PathBuf,
    busy: Arc<AtomicBool>,
}

/// The IIO range finders.
pub struct IioRangeFinders {
    io: Arc<dyn SysfsIo>,
    sensors: Vec<Sensor>,
    timeout: Duration,
    min_mm: f64,
    max_mm: f64,
}

/// One sensor to find: the `instance`-th device called `name`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorId {
    pub name: String,
    pub instance: usize,
}

impl IioRangeFinders {
    /// Finds every sensor's device now, so a missing one is reported at start-up.
    pub fn open(
        io: Arc<dyn SysfsIo>,
        root: &Path,
        sensors: &[SensorId],
        timeout: Duration,
        min_mm: f64,
        max_mm: f64,
    ) -> HalResult<Self> {
        let sensors = sensors
            .iter()
            .map(|id| {
                Ok(Sensor {
                    raw: find_device(io.as_ref(), root, &id.name, id.instance)?
                        .join("in_distance_raw"),
                    busy: Arc::default(),
                })
            })
            .collect::<HalResult<_>>()?;
        Ok(Self {
            io,
            sensors,
            timeout,
            min_mm,
            max_mm,
        })
    }
}

#[async_trait::async_trait]
impl RangeFinders for IioRangeFinders {
    fn sensor_count(&self) -> usize {
        self.sensors.len()
    }

    async fn read(&mut self, sensor: usize) -> HalResult<Range> {
        let s = self.sensors.get(sensor).ok_or_else(|| {
            error(
                ErrorKind::Other,
                format!(
                    "no range finder {sensor}: {} configured",
                    self.sensors.len()
                ),
            )
        })?;
        if s.busy.swap(true, Ordering::AcqRel) {
            return Err(error(
                ErrorKind::Timeout,
                format!(
                    "{}: the previous read has not returned yet",
                    s.raw.display()
                ),
            ));
        }
        let (io, path, busy) = (self.io.clone(), s.raw.clone(), s.busy.clone());
        let read = tokio::task::spawn_blocking(move || {
            let result = io.read(&path);
            busy.store(false, Ordering::Release);
            result
        });
        let text = match tokio::time::timeout(self.timeout, read).await {
            Err(_) => {
                return Err(error(
                    ErrorKind::Timeout,
                    format!(
                        "{}: no answer within {} ms",
                        s.raw.display(),
                        self.timeout.as_millis()
                    ),
                ));
            }
            Ok(Err(join)) => {
                return Err(error(ErrorKind::Other, format!("range read task: {join}")));
            }
            Ok(Ok(Err(e))) if e.raw_os_error() == Some(ETIMEDOUT) => {
                return Err(error(
                    ErrorKind::Timeout,
                    format!("{}: no echo (the driver's ETIMEDOUT)", s.raw.display()),
                ));
            }
            Ok(Ok(Err(e))) if e.raw_os_error() == Some(crate::sysfs::EIO) => {
                return Err(error(
                    ErrorKind::InvalidData,
                    format!(
                        "{}: echo beyond the driver's 3 m limit (EIO)",
                        s.raw.display()
                    ),
                ));
            }
            Ok(Ok(Err(e))) => return Err(io_error(DeviceRole::RangeFinders, &s.raw, &e)),
            Ok(Ok(Ok(text))) => text,
        };
        let taken_at = tokio::time::Instant::now();
        let distance_mm = parse_distance(&text, &s.raw, self.min_mm, self.max_mm)?;
        Ok(Range {
            sensor,
            distance_mm,
            taken_at,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sysfs::{EIO, FaultInjector, RealSysfs};

    /// `iio:device0` an accelerometer, `iio:device1` and `iio:device3` two srf04 rangers.
    fn sysfs() -> tempfile::TempDir {
        let root = tempfile::tempdir().unwrap();
        for (n, name) in [(0, "adxl345"), (1, "srf04"), (3, "srf04")] {
            let dir = devices_dir(root.path()).join(format!("iio:device{n}"));
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join("name"), format!("{name}\n")).unwrap();
            std::fs::write(dir.join("in_distance_raw"), format!("{}\n", 1000 + n)).unwrap();
            std::fs::write(dir.join("in_distance_scale"), "0.001000\n").unwrap();
        }
        root
    }

    fn ids(instances: &[usize]) -> Vec<SensorId> {
        instances
            .iter()
            .map(|&instance| SensorId {
                name: "srf04".into(),
                instance,
            })
            .collect()
    }

    fn open(io: Arc<dyn SysfsIo>, root: &Path) -> IioRangeFinders {
        IioRangeFinders::open(
            io,
            root,
            &ids(&[0, 1]),
            Duration::from_millis(200),
            20.0,
            3000.0,
        )
        .unwrap()
    }

    #[tokio::test]
    async fn sensors_are_found_by_name_in_device_order_and_read_in_mm() {
        let root = sysfs();
        let mut r = open(Arc::new(RealSysfs), root.path());
        assert_eq!(r.sensor_count(), 2);
        assert_eq!(r.read(0).await.unwrap().distance_mm, 1001.0);
        assert_eq!(r.read(1).await.unwrap().distance_mm, 1003.0);
        assert_eq!(r.read(2).await.unwrap_err().kind, ErrorKind::Other);
    }

    fn open_err(root: &Path, instances: &[usize]) -> HalError {
        let timeout = Duration::from_millis(50);
        IioRangeFinders::open(
            Arc::new(RealSysfs),
            root,
            &ids(instances),
            timeout,
            20.0,
            3000.0,
        )
        .err()
        .unwrap()
    }

    #[test]
    fn a_missing_sensor_is_not_connected_and_says_what_is_there() {
        let root = sysfs();
        let err = open_err(root.path(), &[2]);
        assert_eq!(err.kind, ErrorKind::NotConnected);
        assert_eq!(err.role, DeviceRole::RangeFinders);
        assert!(
            err.message
                .contains(r#"found ["adxl345", "srf04", "srf04"]"#),
            "{err}"
        );
        let none = tempfile::tempdir().unwrap();
        assert_eq!(open_err(none.path(), &[0]).kind, ErrorKind::NotConnected);
    }

    #[tokio::test]
    async fn driver_errors_and_bad_readings_are_typed() {
        let root = sysfs();
        let io = FaultInjector::new();
        let mut r = open(io.clone(), root.path());
        let raw = devices_dir(root.path()).join("iio:device1/in_distance_raw");

        io.fail(&raw, ETIMEDOUT);
        assert_eq!(r.read(0).await.unwrap_err().kind, ErrorKind::Timeout);
        io.fail(&raw, EIO);
        let err = r.read(0).await.unwrap_err();
        assert_eq!(err.kind, ErrorKind::InvalidData);
        assert!(err.message.contains("3 m"), "{err}");
        io.fail(&raw, crate::sysfs::EACCES);
        assert!(
            r.read(0)
                .await
                .unwrap_err()
                .message
                .contains("permission denied")
        );
        io.heal(&raw);

        std::fs::write(&raw, "5000\n").unwrap();
        let err = r.read(0).await.unwrap_err();
        assert_eq!(err.kind, ErrorKind::InvalidData);
        assert!(
            err.message.contains("outside the sensor's 20–3000 mm"),
            "{err}"
        );
        std::fs::write(&raw, "\n").unwrap();
        assert_eq!(r.read(0).await.unwrap_err().kind, ErrorKind::InvalidData);
        std::fs::write(&raw, "250\n").unwrap();
        assert_eq!(r.read(0).await.unwrap().distance_mm, 250.0);
    }

    /// A read that never returns (here a FIFO with no writer: open() blocks, as a wedged driver
    /// would) times out without blocking the caller, the next read answers at once, and the
    /// sensor works again once the stuck read comes back.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_read_that_hangs_times_out_and_never_blocks_the_caller() {
        let root = sysfs();
        let raw = devices_dir(root.path()).join("iio:device1/in_distance_raw");
        std::fs::remove_file(&raw).unwrap();
        let status = std::process::Command::new("mkfifo")
            .arg(&raw)
            .status()
            .unwrap();
        assert!(status.success());
        let mut r = open(Arc::new(RealSysfs), root.path());

        let start = std::time::Instant::now();
        let err = r.read(0).await.unwrap_err();
        assert_eq!(err.kind, ErrorKind::Timeout);
        assert!(err.message.contains("no answer within 200 ms"), "{err}");
        assert!(start.elapsed() < Duration::from_secs(2));
        // The stuck read is still out: no second thread is started for the same sensor.
        let err = r.read(0).await.unwrap_err();
        assert!(
            err.message.contains("previous read has not returned"),
            "{err}"
        );
        // The other sensor is unaffected.
        assert_eq!(r.read(1).await.unwrap().distance_mm, 1003.0);

        // Release the stuck read: a writer opens the FIFO, writes a distance and closes it.
        std::fs::write(&raw, "420\n").unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        while r.sensors[0].busy.load(Ordering::Acquire) {
            assert!(
                std::time::Instant::now() < deadline,
                "the stuck read never returned"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // The FIFO now blocks again for the next read; swap a regular file back in.
        std::fs::remove_file(&raw).unwrap();
        std::fs::write(&raw, "421\n").unwrap();
        assert_eq!(r.read(0).await.unwrap().distance_mm, 421.0);
    }
}
