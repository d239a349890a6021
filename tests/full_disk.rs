//! Issue 25 item 8: a full disk. The mission database lives on a small tmpfs that the test fills
//! while a mission drives: the next write the store cannot make is a protective stop — the robot
//! brakes and stands, it does not drive on — and that stop is written to the stops file (made
//! at its full size at the start, so it needs no free space) and survives `kill -9`. After space
//! is freed and the runtime restarted, the stop is still latched, the missions are there (the
//! active one interrupted by the crash, the other queued), and nothing moves until the stop is
//! reset, the pose confirmed and a person resumes.
//!
//! A tmpfs is mounted with `mount(8)`, which needs root (CI runs as root, as these machines do):
//! without it the test says why and does nothing, except under `BEDSIDE_CI=1`, where it fails.

mod common;

use common::runtime::Runtime;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const WAIT: Duration = Duration::from_secs(60);

/// A tmpfs of `size` mounted at a new directory, unmounted when dropped.
struct SmallDisk {
    dir: tempfile::TempDir,
}

impl SmallDisk {
    fn mount(size: &str) -> Option<SmallDisk> {
        let dir = tempfile::tempdir().expect("a mount point");
        let mounted = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir.path())
            .status()
            .is_ok_and(|s| s.success());
        if mounted {
            return Some(SmallDisk { dir });
        }
        if std::env::var("BEDSIDE_CI").as_deref() == Ok("1") {
            panic!("cannot mount a tmpfs, and BEDSIDE_CI=1 says this machine must be able to");
        }
        eprintln!(
            "skipped: cannot mount a tmpfs here (needs root): the full-disk test did not run"
        );
        None
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Writes zeros to a file until the disk refuses more: the disk is full.
    fn fill(&self) -> PathBuf {
        use std::io::Write;
        let path = self.path().join("filler");
        let mut file = std::fs::File::create(&path).expect("the filler file");
        let block = vec![0u8; 64 * 1024];
        while file.write_all(&block).is_ok() {}
        let small = vec![0u8; 512];
        while file.write_all(&small).is_ok() {}
        let _ = file.sync_all();
        path
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}

/// The tests' profile with a slow robot, so a drive takes long enough for the store's heartbeat
/// (every 5 s) to be the write the full disk refuses, while the robot is under way.
fn slow() -> String {
    common::runtime::PROFILE
        .replace("max_speed_mm_s = 450.0", "max_speed_mm_s = 120.0")
        .replace("accel_mm_s2 = 900.0", "accel_mm_s2 = 300.0")
}

fn start(db: &Path) -> Runtime {
    Runtime::start_with(&slow(), db, Some(common::runtime::TOKEN))
}

fn speeds(status: &Value) -> (f64, f64) {
    let v = &status["wheel_speed_mm_s"];
    (v["left"].as_f64().unwrap(), v["right"].as_f64().unwrap())
}

#[test]
fn a_full_disk_is_a_protective_stop_that_survives_a_restart() {
    let Some(disk) = SmallDisk::mount("4m") else {
        return;
    };
    let db = disk.path().join("missions.db");
    let first = start(&db);
    let mut ids = Vec::new();
    for place in ["door", "shelf"] {
        let (code, record) = first.post(
            "/missions",
            Some(json!({ "mission": { "kind": "go-to", "place": place } })),
        );
        assert_eq!(code, 201, "{record}");
        ids.push(record["id"].as_u64().unwrap());
    }
    first.wait_for("/status", WAIT, |s| {
        s["motion"]["state"] == "running" && speeds(s).0 > 30.0
    });
    let filler = disk.fill();
    let full_at = Instant::now();
    let stopped = first.wait_for("/status", WAIT, |s| {
        s["stops"]["protective"]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("mission store cannot write"))
    });
    println!(
        "figure: disk full to protective stop: {} ms (the next store write: a heartbeat every 5 s)",
        full_at.elapsed().as_millis()
    );
    // Stopped under way (the door is at x 2600 mm), the mission held, not driven to its end.
    let x = stopped["pose"]["x_mm"].as_f64().unwrap();
    assert!(
        x < 2400.0,
        "drove on to x {x:.0} mm on a full disk: {stopped:#}"
    );
    let first_mission = first.get(&format!("/missions/{}", ids[0])).1;
    assert_ne!(first_mission["state"]["state"], "done", "{first_mission:#}");
    // It stands, and stays standing.
    first.wait_for("/status", WAIT, |s| speeds(s) == (0.0, 0.0));
    let watched = Instant::now();
    while watched.elapsed() < Duration::from_secs(2) {
        let s = first.get("/status").1;
        assert_eq!(speeds(&s), (0.0, 0.0), "driving on a full disk: {s:#}");
        assert_eq!(s["command"]["left"], 0.0, "{s:#}");
        std::thread::sleep(Duration::from_millis(100));
    }
    println!("stopped: {}", stopped["stops"]["protective"]);
    first.kill_hard();

    // Space freed, the runtime restarted: the stop is still latched.
    std::fs::remove_file(filler).expect("free the space");
    let second = start(&db);
    let status = second.get("/status").1;
    assert!(
        status["stops"]["protective"]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("mission store cannot write")),
        "the stop survived the restart: {status:#}"
    );
    let list = second.get("/missions").1;
    let states: Vec<&str> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["state"]["state"].as_str().unwrap())
        .collect();
    assert_eq!(states, ["interrupted", "queued"], "{list:#}");
    // Nothing moves until the stop is reset, the pose confirmed and a person resumes.
    let (code, answer) = second.post("/faults/reset", None);
    assert_eq!(code, 200, "{answer}");
    let (code, answer) = second.post("/pose/confirm", None);
    assert_eq!(code, 200, "{answer}");
    let watched = Instant::now();
    while watched.elapsed() < Duration::from_secs(1) {
        let s = second.get("/status").1;
        assert!(s["active"].is_null(), "started by itself: {s:#}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let (code, answer) = second.post("/queue/resume", None);
    assert_eq!(code, 200, "{answer}");
    second.wait_for("/status", WAIT, |s| s["active"]["id"] == ids[1]);
    assert_eq!(second.stop(), Some(130));
}
