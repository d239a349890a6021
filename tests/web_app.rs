//! The web app in a real browser (headless Chromium through chromedriver) against a real
//! `bedside run --serve` on the simulator, in real time on the quick-room profile.
//!
//! Each test prints its figures (`figure: …`); timings are printed, never asserted (they are
//! measured on a machine the tests share). Screenshots go to `target/screenshots/`.

#[path = "common/browser.rs"]
mod browser;
mod common;

use browser::{Browser, DESKTOP, Finger, PHONE};
use common::runtime::{Runtime, TOKEN};
use serde_json::{Value, json};
use std::time::{Duration, Instant};

/// The waits are generous: the machine is shared with compilers.
const WAIT: Duration = Duration::from_secs(30);

/// Confirmations by a call only (no dwell), so the page's "Loaded" and "I've taken it" are
/// what moves the mission on.
const BY_CALL: &str = "[missions]\nconfirm = \"call\"\n";

fn database() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temp dir")
}

/// A robot started with `config` on a fresh database, and a desktop browser signed in on its
/// caregiver view with the pose drawn live; none where Chromium is missing (the skip is printed).
fn care_view(config: &str) -> Option<(tempfile::TempDir, Runtime, Browser)> {
    let db = database();
    let robot = Runtime::start(config, &db.path().join("missions.db"));
    let browser = Browser::start()?;
    browser.set_size(DESKTOP);
    sign_in(&browser, &robot.base);
    browser.goto(&format!("{}/care", robot.base));
    browser.wait_for("a live pose", DRAWN, WAIT, |v| v[2] == json!(true));
    Some((db, robot, browser))
}

/// The patient signs in once (the runtime has a token), then sees the patient view.
fn sign_in(browser: &Browser, base: &str) {
    browser.goto(&format!("{base}/"));
    browser.wait_for(
        "the sign-in form",
        "return !document.getElementById('login').hidden;",
        WAIT,
        |v| v == &json!(true),
    );
    browser.type_into("#token", TOKEN);
    browser.click("#login-form button[type=submit]");
    browser.wait_for(
        "the patient view after signing in",
        "return !document.getElementById('patient').hidden;",
        WAIT,
        |v| v == &json!(true),
    );
}

fn distance_to_polyline(p: (f64, f64), line: &[(f64, f64)]) -> f64 {
    line.windows(2)
        .map(|w| {
            let ((ax, ay), (bx, by)) = (w[0], w[1]);
            let (dx, dy) = (bx - ax, by - ay);
            let t = (((p.0 - ax) * dx + (p.1 - ay) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
            ((p.0 - ax - t * dx).powi(2) + (p.1 - ay - t * dy).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

const DRAWN: &str = "const d = document.getElementById('map').dataset; return d.x === undefined ? null : [Number(d.x), Number(d.y), d.live === 'true'];";

/// Issue 16's first scenario: "Bring water" → queued → driven → the map follows the route →
/// "Here — take the water" → "I've taken it" → done. The screenshots of both views come from it.
#[test]
fn the_patient_asks_for_water_and_takes_it() {
    let db = database();
    let robot = Runtime::start(BY_CALL, &db.path().join("missions.db"));
    let Some(browser) = Browser::start() else {
        return;
    };
    browser.set_size(PHONE);
    browser.screenshot("login-phone");
    sign_in(&browser, &robot.base);
    browser.wait_text("#now", "Ready", WAIT);
    browser.screenshot("patient-phone");
    let patient = browser.current_tab();

    // The caregiver's map in a second tab, to watch the marker along the route.
    let care = browser.new_tab();
    browser.set_size(DESKTOP);
    browser.goto(&format!("{}/care", robot.base));
    browser.wait_for("the map's first pose", DRAWN, WAIT, |v| !v.is_null());
    browser.switch_to(&patient);

    let tapped = Instant::now();
    browser.click("button[data-item=water]");
    let list = robot.wait_for("/missions", WAIT, |v| {
        v.as_array().is_some_and(|l| !l.is_empty())
    });
    assert_eq!(list[0]["mission"]["kind"], "fetch", "{list:#}");
    assert_eq!(list[0]["mission"]["item"], "water", "{list:#}");
    assert_eq!(list[0]["mission"]["from"], "shelf", "{list:#}");
    let id = list[0]["id"].as_u64().unwrap();
    println!(
        "figure: tap to mission queued in {} ms",
        tapped.elapsed().as_millis()
    );
    browser.wait_text("#now", "On the way to the shelf", WAIT);
    browser.wait_text("#queue", "Bring water", WAIT);
    browser.screenshot("patient-driving-phone");

    // The map's marker follows the route home → hall → shelf of the quick room.
    let route = [(700.0, 700.0), (1200.0, 1200.0), (1700.0, 1700.0)];
    browser.switch_to(&care);
    let mut seen: Vec<(f64, f64)> = Vec::new();
    let start = Instant::now();
    while start.elapsed() < WAIT {
        let drawn = browser.run(DRAWN, json!([]));
        let (x, y) = (drawn[0].as_f64().unwrap(), drawn[1].as_f64().unwrap());
        if seen.last() != Some(&(x, y)) {
            seen.push((x, y));
            // Once, on the leg from the hall to the shelf.
            if x > 1350.0 && !seen.iter().rev().skip(1).any(|p| p.0 > 1350.0) {
                browser.screenshot("care-driving-desktop");
            }
        }
        let status = robot.get("/status").1;
        if status["active"]["state"]["step"] == 1 {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        seen.len() >= 5,
        "the marker moved through few poses: {seen:?}"
    );
    for p in &seen {
        let off = distance_to_polyline(*p, &route);
        assert!(off < 60.0, "marker at {p:?} is {off:.0} mm off the route");
    }
    let last = seen.last().unwrap();
    assert!(
        (last.0 - 1700.0).abs() < 60.0 && (last.1 - 1700.0).abs() < 60.0,
        "{seen:?}"
    );

    // At the shelf: loaded (in the patient view, as a caregiver at the shelf would), then the
    // trip to the bedside, and the patient's confirmation.
    browser.switch_to(&patient);
    browser.wait_text("#now", "Waiting for the water to be loaded", WAIT);
    browser.click("#loaded");
    browser.wait_text("#now", "Coming to you with the water", WAIT);
    browser.wait_text("#now", "Here — take the water", WAIT);
    browser.screenshot("patient-here-phone");
    browser.set_size(DESKTOP);
    browser.screenshot("patient-here-desktop");
    browser.click("#taken");
    let done = robot.wait_for(&format!("/missions/{id}"), WAIT, |m| {
        m["state"]["state"] == "done"
    });
    assert_eq!(done["state"]["state"], "done", "{done:#}");
    browser.wait_text("#now", "Ready", WAIT);

    browser.switch_to(&care);
    browser.wait_text("#history", "done", WAIT);
    browser.screenshot("care-desktop");
    browser.set_size(PHONE);
    browser.screenshot("care-phone");
}

/// STOP during a drive latches the emergency stop; the page says so and how to continue.
#[test]
fn stop_during_a_drive_latches_the_emergency_stop() {
    let db = database();
    let robot = Runtime::start("", &db.path().join("missions.db"));
    let Some(browser) = Browser::start() else {
        return;
    };
    browser.set_size(PHONE);
    sign_in(&browser, &robot.base);
    let (code, answer) = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "door" } })),
    );
    assert_eq!(code, 201, "{answer}");
    robot.wait_for("/status", WAIT, |s| s["motion"]["state"] == "running");
    // The click and the answer that the latch holds (the API answers once the watchdog has it
    // and the store does too), timed in the page.
    let elapsed = browser.run_async(
        "const done = arguments[arguments.length - 1];
         const t0 = performance.now();
         const real = window.fetch;
         window.fetch = (url, init) => real(url, init).then((r) => {
             if (String(url).endsWith('/estop')) done(performance.now() - t0);
             return r;
         });
         document.getElementById('stop').click();",
        json!([]),
    );
    let status = robot.get("/status").1;
    assert_eq!(
        status["stops"]["estop"]["by"], "the patient's screen",
        "{status:#}"
    );
    assert_eq!(status["mode"], "faulted", "{status:#}");
    println!(
        "figure: STOP click to emergency stop latched and stored: {:.1} ms (sample period 50 ms)",
        elapsed.as_f64().unwrap_or(f64::NAN)
    );
    let settled = robot.wait_for("/status", WAIT, |s| {
        s["wheel_speed_mm_s"]["left"] == 0.0 && s["wheel_speed_mm_s"]["right"] == 0.0
    });
    assert_eq!(settled["motion"]["state"], "idle", "{settled:#}");
    browser.wait_text("#now", "Stopped", WAIT);
    browser.wait_text("#stopped-help", "press Continue", WAIT);
    browser.screenshot("patient-stopped-phone");
    // Continue: the patient's reset and resume in one (issue 25 item 10): the mission the STOP
    // held goes on to its end, and the patient's next request runs.
    browser.click("#continue");
    robot.wait_for("/status", WAIT, |s| {
        s["stops"]["estop"].is_null() && s["stops"]["waiting"].is_null()
    });
    let id = answer["id"].as_u64().unwrap();
    robot.wait_for(&format!("/missions/{id}"), Duration::from_secs(60), |m| {
        m["state"]["state"] == "done"
    });
    browser.click("button[data-item=water]");
    robot.wait_for("/status", WAIT, |s| {
        s["active"]["mission"]["item"] == "water"
    });
}

/// The status stream's loss shows as "disconnected", and the map's pose stops being live.
#[test]
fn losing_the_stream_shows_disconnected() {
    let Some((_db, robot, browser)) = care_view("") else {
        return;
    };
    let stopped = Instant::now();
    assert_eq!(robot.stop(), Some(130), "bedside exits on SIGTERM");
    browser.wait_for(
        "the disconnected state",
        "return document.getElementById('conn').dataset.state;",
        WAIT,
        |v| v == "down",
    );
    println!(
        "figure: server stopped to \"disconnected\" shown: {} ms",
        stopped.elapsed().as_millis()
    );
    let drawn = browser.run(DRAWN, json!([]));
    assert_eq!(drawn[2], json!(false), "the pose is not shown as live");
    assert!(
        browser.text("#banner").contains("No connection"),
        "{}",
        browser.text("#banner")
    );
    assert!(
        browser.text("#map-summary").contains("not live"),
        "{}",
        browser.text("#map-summary")
    );
    browser.screenshot("care-disconnected-desktop");
}

/// axe-core finds no serious or critical WCAG 2.1 A/AA violation in any view.
#[test]
fn every_view_passes_the_accessibility_check() {
    let db = database();
    let robot = Runtime::start("", &db.path().join("missions.db"));
    let Some(browser) = Browser::start() else {
        return;
    };
    let Some(axe) = browser::axe_core() else {
        return;
    };
    let check = |what: &str| -> Vec<Value> {
        browser.run(&axe, json!([]));
        let result = browser.run_async(
            "const done = arguments[arguments.length - 1];
             axe.run(document, { runOnly: { type: 'tag', values: ['wcag2a', 'wcag2aa', 'wcag21a', 'wcag21aa'] } })
                .then((r) => done(r.violations.map((v) => ({ id: v.id, impact: v.impact, nodes: v.nodes.map((n) => n.target.join(' ')) }))))
                .catch((e) => done([{ id: 'axe failed', impact: 'critical', nodes: [String(e)] }]));",
            json!([]),
        );
        let violations = result.as_array().cloned().unwrap_or_default();
        println!("axe on {what}: {violations:?}");
        violations
            .into_iter()
            .filter(|v| v["impact"] == "serious" || v["impact"] == "critical")
            .collect()
    };
    for size in [PHONE, DESKTOP] {
        browser.set_size(size);
        browser.goto(&format!("{}/", robot.base));
        browser.wait_for(
            "the sign-in form",
            "return !document.getElementById('login').hidden;",
            WAIT,
            |v| v == &json!(true),
        );
        assert_eq!(check("the sign-in form"), Vec::<Value>::new());
    }
    sign_in(&browser, &robot.base);
    for (path, ready) in [("/", "#now"), ("/care", "#facts")] {
        for size in [PHONE, DESKTOP] {
            browser.set_size(size);
            browser.goto(&format!("{}{path}", robot.base));
            browser.wait_for(
                "the view's first status",
                &format!("return document.querySelector('{ready}').textContent.length > 1;"),
                WAIT,
                |v| v == &json!(true),
            );
            assert_eq!(
                check(&format!("{path} at {size:?}")),
                Vec::<Value>::new(),
                "{path} at {size:?}"
            );
        }
    }
}

/// Polls the status every 10 ms until both drive commands are zero; the time it took.
fn time_to_stop(robot: &Runtime) -> Duration {
    let start = Instant::now();
    loop {
        let s = robot.get("/status").1;
        if s["command"]["left"] == 0.0 && s["command"]["right"] == 0.0 {
            return start.elapsed();
        }
        assert!(start.elapsed() < WAIT, "still driving: {s:#}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// What the page says about the pad and its connection (for a failure's message).
const PAD_STATE: &str = "const t = (id) => document.getElementById(id).textContent; const d = document.getElementById('pad').dataset; return { held: d.held, forward: d.forward, turn: d.turn, pad: t('pad-state'), connection: t('conn-text'), manual: t('manual-result') };";

/// The deflection the page is sending: `[forward, turn]`.
const DEFLECTION: &str =
    "const d = document.getElementById('pad').dataset; return [Number(d.forward), Number(d.turn)];";

/// Pressing takes control, the banner's words change, and the pad moves under the finger (by
/// ~100 px at 1280 × 800: CI caught it as a drag that drove nowhere, the finger's drag read
/// against a pad that had moved by as much). The stick must read the finger's drag from where
/// the pad was pressed, not from where the pad has gone. Here the finger drags 50 px up, holds,
/// and drags 1 px more; meanwhile (300 ms after the press) the page moves 100 px down. The
/// stick must read the finger's 51 px, whenever the page moved.
fn the_stick_reads_the_finger_when_the_page_moves(browser: &Browser) {
    browser.run(
        "const pad = document.getElementById('pad');
         window.forwardAtPress = null; window.pageMovedAt = null; window.lastDragAt = null;
         pad.addEventListener('pointerdown', () => {
           window.forwardAtPress = Number(pad.dataset.forward);
           setTimeout(() => {
             const s = document.createElement('div'); s.id = 'page-moved'; s.style.height = '100px';
             document.body.prepend(s); window.pageMovedAt = performance.now();
           }, 300);
         }, { once: true });
         pad.addEventListener('pointermove', () => { window.lastDragAt = performance.now(); });
         return null;",
        json!([]),
    );
    let held = [
        Finger::Drag(0, -50),
        Finger::Still(Duration::from_millis(1500)),
        Finger::Drag(0, -1),
    ];
    browser.press("#pad", &held);
    let (at_press, radius_px) = {
        let v = browser.run(
            "return [window.forwardAtPress, document.getElementById('pad').getBoundingClientRect().width / 2];",
            json!([]),
        );
        (v[0].as_f64().unwrap(), v[1].as_f64().unwrap())
    };
    let dragged = at_press + 51.0 / radius_px;
    let read = browser.wait_for("the finger's 51 px read", DEFLECTION, WAIT, |v| {
        v[0].as_f64().is_some_and(|f| (f - dragged).abs() < 0.005)
            && v[1].as_f64().is_some_and(|t| t.abs() < 0.02)
    });
    // The page must have moved before the finger's last drag, or this checked nothing.
    let order = browser.run("return [window.pageMovedAt, window.lastDragAt];", json!([]));
    assert!(
        order[0]
            .as_f64()
            .is_some_and(|moved| order[1].as_f64() > Some(moved)),
        "the page did not move before the finger's last drag ({order}): nothing was checked"
    );
    println!(
        "figure: the finger 51 px up the pad, the page moved 100 px meanwhile: forward {:.3} (the finger's: {dragged:.3})",
        read[0].as_f64().unwrap()
    );
    browser.release_pointer();
    browser.run(
        "document.getElementById('page-moved').remove(); return null;",
        json!([]),
    );
    browser.wait_for("the pad let go", DEFLECTION, WAIT, |v| {
        v[0].as_f64() == Some(0.0) && v[1].as_f64() == Some(0.0)
    });
}

/// Holds the pad full forward until the wheels run, then measures the centre's mean speed over a
/// second from the odometry pose (a speed from two samples is quantised to one pulse per period,
/// 40 mm/s here, too coarse to check a limit with).
///
/// The page lets go of the pad by itself when its status stream has been quiet for 1.5 s (it must
/// not drive on a stale picture), which a starved machine can bring about. The test then does
/// what a person does when the page says "Not driving": lets go, waits for the page to be live,
/// and presses again — each time printed. A failure prints what the page says it sends.
fn hold_forward_until_moving(robot: &Runtime, browser: &Browser) -> f64 {
    let start = Instant::now();
    let pose = |s: &Value| {
        (
            s["pose"]["x_mm"].as_f64().unwrap(),
            s["pose"]["y_mm"].as_f64().unwrap(),
        )
    };
    let press = || browser.press("#pad", &[Finger::Drag(0, -100)]);
    let let_go_by_the_page = || {
        browser.run(
            "return document.getElementById('pad').dataset.held;",
            json!([]),
        ) == "false"
    };
    press();
    loop {
        let s = robot.get("/status").1;
        let speeds = &s["wheel_speed_mm_s"];
        let (l, r) = (
            speeds["left"].as_f64().unwrap(),
            speeds["right"].as_f64().unwrap(),
        );
        if s["motion"]["state"] == "manual" && l > 150.0 && r > 150.0 {
            let (from, t0) = (pose(&s), Instant::now());
            std::thread::sleep(Duration::from_secs(1));
            let to = pose(&robot.get("/status").1);
            let travelled = ((to.0 - from.0).powi(2) + (to.1 - from.1).powi(2)).sqrt();
            return travelled / t0.elapsed().as_secs_f64();
        }
        assert!(
            start.elapsed() < WAIT,
            "the pad does not drive; the page: {}; the robot: {s:#}",
            browser.run(PAD_STATE, json!([]))
        );
        if let_go_by_the_page() {
            println!(
                "the page let go of the pad ({}): pressing again once it is live",
                browser.text("#pad-state")
            );
            browser.release_pointer();
            browser.wait_for("a live pose", DRAWN, WAIT, |v| v[2] == json!(true));
            press();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Lost mode: the banner says so; the on-screen joystick drives within the gamepad's speed
/// limit; letting go stops the robot; closing the tab while driving stops it too (the page
/// renews nothing, the lease runs out).
#[test]
fn the_on_screen_joystick_drives_while_lost_and_stops_when_let_go_or_closed() {
    let db = database();
    let robot = Runtime::start("", &db.path().join("missions.db"));
    let Some(browser) = Browser::start() else {
        return;
    };
    // Away from home, "at home now" cannot fix the pose: the robot is lost.
    let (code, answer) = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "fridge" } })),
    );
    assert_eq!(code, 201, "{answer}");
    let id = answer["id"].as_u64().unwrap();
    robot.wait_for(&format!("/missions/{id}"), WAIT, |m| {
        m["state"]["state"] == "done"
    });
    let (code, answer) = robot.post("/home/arrived", None);
    assert_eq!(code, 422, "{answer}");
    robot.wait_for("/status", WAIT, |s| s["control"]["mode"] == "lost");

    browser.set_size(DESKTOP);
    sign_in(&browser, &robot.base);
    browser.goto(&format!("{}/care", robot.base));
    browser.wait_text("#banner", "Lost", WAIT);
    browser.screenshot("care-lost-desktop");

    the_stick_reads_the_finger_when_the_page_moves(&browser);
    // Full forward: the top of the pad (220 px across).
    let speed = hold_forward_until_moving(&robot, &browser);
    let limit = 200.0; // [joystick] max_speed_mm_s
    println!("figure: full forward on the pad: {speed:.0} mm/s (limit {limit})");
    // Only the limit is checked: on a starved machine the page's renewals come late, the lease
    // lapses between them and the mean is lower (the dead-man doing its job).
    assert!(
        speed <= limit * 1.05,
        "full forward drove at {speed:.0} mm/s; the joystick's limit is {limit}"
    );
    browser.screenshot("care-driving-manually-desktop");
    browser.release_pointer();
    let stopped = time_to_stop(&robot);
    println!(
        "figure: pad let go to drive commands zero: {} ms",
        stopped.as_millis()
    );
    // And it stays stopped past a lease (no late renewal presses the dead-man again).
    std::thread::sleep(Duration::from_millis(800));
    let s = robot.get("/status").1;
    assert_eq!(s["command"]["left"], 0.0, "{s:#}");
    assert_ne!(s["motion"]["state"], "manual", "{s:#}");

    // Again in a tab of its own, closed while the pad is held.
    let first = browser.current_tab();
    browser.new_tab();
    browser.goto(&format!("{}/care", robot.base));
    browser.wait_for("a live pose", DRAWN, WAIT, |v| v[2] == json!(true));
    hold_forward_until_moving(&robot, &browser);
    browser.close_tab();
    let stopped = time_to_stop(&robot);
    println!(
        "figure: tab closed while driving to drive commands zero: {} ms",
        stopped.as_millis()
    );
    browser.switch_to(&first);
}

/// What the robot says of the manual lease: who holds it (a page's id) and whether it drives.
fn lease_of(status: &Value) -> (String, bool) {
    let lease = &status["stops"]["lease"];
    (
        lease["owner"]["id"].as_str().unwrap_or("").to_string(),
        lease["driving"] == true,
    )
}

/// Issue 25 item 5: taking over with the on-screen joystick while a mission drives holds the
/// mission (back to the head of the queue, at its step), it does not end it as interrupted; it
/// never shows in History, and giving control back lets it go on to its end.
#[test]
fn taking_over_with_the_pad_holds_the_mission_and_giving_back_goes_on() {
    let Some((_db, robot, browser)) = care_view("") else {
        return;
    };
    let (code, answer) = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "fetch", "item": "water", "from": "shelf" } })),
    );
    assert_eq!(code, 201, "{answer}");
    let id = answer["id"].as_u64().unwrap();
    robot.wait_for("/status", WAIT, |s| s["motion"]["state"] == "running");
    browser.press("#pad", &[Finger::Drag(0, 40)]);
    let held = robot.wait_for(&format!("/missions/{id}"), WAIT, |m| !m["held"].is_null());
    browser.release_pointer();
    assert_eq!(held["state"]["state"], "queued", "{held:#}");
    assert!(
        held["held"]["reason"]
            .as_str()
            .is_some_and(|r| r.contains("taken over")),
        "{held:#}"
    );
    // Not in History (nothing finished), and it stays held while the joystick has control.
    std::thread::sleep(Duration::from_millis(1000));
    assert_eq!(browser.text("#history"), "", "History lists no mission");
    let still = robot.get(&format!("/missions/{id}")).1;
    assert_eq!(still["state"]["state"], "queued", "{still:#}");
    browser.click("#give-back");
    let done = robot.wait_for(&format!("/missions/{id}"), Duration::from_secs(60), |m| {
        m["state"]["state"] == "done"
    });
    println!(
        "figure: a mission taken over by the pad went on after the give-back: {}",
        done["state"]["state"]
    );
}

/// Issue 25 item 6: a second device holding the lease: this page is told "driving from another
/// device" and drives nothing, the commands never flip between the two; it takes over only
/// when asked (the other device then hears so), and when it lets go the robot stops.
#[test]
fn a_second_device_is_told_and_takes_over_only_explicitly() {
    let Some((_db, robot, browser)) = care_view("") else {
        return;
    };
    // The other device: a tablet renewing its lease at 20 Hz, slowly forward, until refused.
    let other = std::sync::Arc::new(std::sync::Mutex::new(Vec::<(u16, Value)>::new()));
    let stop_other = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let tablet = {
        let (base, answers, stop) = (robot.base.clone(), other.clone(), stop_other.clone());
        std::thread::spawn(move || {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let body = json!({ "forward": 0.2, "turn": 0.0, "client": "tablet-2" });
                let answer = common::runtime::call(
                    &base,
                    "POST",
                    "/manual/drive",
                    Some(body.to_string().as_bytes()),
                    Some(TOKEN),
                );
                let refused = answer.0 != 200;
                answers.lock().unwrap().push(answer);
                if refused {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        })
    };
    robot.wait_for("/status", WAIT, |s| {
        lease_of(s) == ("tablet-2".into(), true)
    });
    // This page presses: refused, told why, offered a take-over; the tablet keeps the lease.
    browser.press(
        "#pad",
        &[
            Finger::Drag(0, -80),
            Finger::Still(Duration::from_millis(800)),
        ],
    );
    browser.wait_text("#pad-state", "another device", WAIT);
    assert!(
        browser.run(
            "return !document.getElementById('take-over').hidden;",
            json!([])
        ) == json!(true),
        "a Take over button"
    );
    for _ in 0..10 {
        let s = robot.get("/status").1;
        assert_eq!(lease_of(&s).0, "tablet-2", "the lease flipped: {s:#}");
        std::thread::sleep(Duration::from_millis(50));
    }
    browser.release_pointer();
    // Take over, explicitly: this page drives, the tablet is refused with who took over.
    browser.click("#take-over");
    browser.press(
        "#pad",
        &[
            Finger::Drag(0, -80),
            Finger::Still(Duration::from_millis(300)),
        ],
    );
    let taken = robot.wait_for("/status", WAIT, |s| {
        let (owner, driving) = lease_of(s);
        driving && owner != "tablet-2"
    });
    tablet.join().expect("the tablet's thread");
    let last = other
        .lock()
        .unwrap()
        .last()
        .cloned()
        .expect("the tablet's answers");
    assert_eq!(last.0, 409, "{last:?}");
    assert!(
        last.1["error"]
            .as_str()
            .is_some_and(|e| e.contains("took over")),
        "{last:?}"
    );
    println!(
        "figure: taken over by this page: {}",
        taken["stops"]["lease"]
    );
    // Let go: the robot stops, and nobody else drives it on.
    browser.release_pointer();
    let stopped = time_to_stop(&robot);
    println!(
        "figure: the page let go to commands zero: {} ms",
        stopped.as_millis()
    );
    std::thread::sleep(Duration::from_millis(800));
    let s = robot.get("/status").1;
    assert_eq!(s["command"]["left"], 0.0, "{s:#}");
    stop_other.store(true, std::sync::atomic::Ordering::Relaxed);
}

/// Issue 25 item 7: with the bumper closed against a box, the page says how to recover; the pad
/// backs the robot off the contact (only away from it, at creep speed); once free, Reset works.
#[test]
fn a_pressed_bumper_is_backed_off_with_the_pad_and_then_reset() {
    // A box across the way from home (700, 700) to the fridge (700, 1700).
    let boxed = "[[sim.boxes]]\nname = \"chair\"\nx_min_mm = 300.0\ny_min_mm = 1250.0\nx_max_mm = 1100.0\ny_max_mm = 1400.0\n";
    let Some((_db, robot, browser)) = care_view(boxed) else {
        return;
    };
    let (code, answer) = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "fridge" } })),
    );
    assert_eq!(code, 201, "{answer}");
    robot.wait_for("/status", WAIT, |s| s["fault"]["fault"] == "bumper");
    browser.wait_text("#banner", "drag away from the contact", WAIT);
    browser.wait_text("#pad-state", "Contact", WAIT);
    browser.screenshot("care-bumper-desktop");
    let pressed_at = robot.get("/status").1["pose"]["y_mm"].as_f64().unwrap();
    // Drag down (reverse): the robot backs off, slowly.
    browser.press(
        "#pad",
        &[
            Finger::Drag(0, 100),
            Finger::Still(Duration::from_millis(2500)),
        ],
    );
    browser.wait_text("#pad-state", "Backing off", WAIT);
    // The speed from the pose over windows of at least 800 ms: the status's wheel speed comes
    // from two samples taken on the wall clock, whose spacing jitters on a loaded machine (one
    // pulse per period is 40 mm/s here), so it cannot bound a creep of 50 mm/s honestly.
    let mut track: Vec<(Instant, f64, f64)> = Vec::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(2500) {
        let pose = robot.get("/status").1["pose"].clone();
        track.push((
            Instant::now(),
            pose["x_mm"].as_f64().unwrap(),
            pose["y_mm"].as_f64().unwrap(),
        ));
        std::thread::sleep(Duration::from_millis(50));
    }
    let fastest = fastest_over_windows(&track, Duration::from_millis(800));
    browser.release_pointer();
    time_to_stop(&robot);
    let s = robot.get("/status").1;
    let backed = pressed_at - s["pose"]["y_mm"].as_f64().unwrap();
    println!(
        "figure: backed off the contact {backed:.0} mm at up to {fastest:.0} mm/s (pose over 800 ms windows)"
    );
    assert!(backed > 20.0, "backed off {backed:.0} mm: {s:#}");
    // The creep limit is 50 mm/s; 10 % for the poll's own timing over an 800 ms window.
    assert!(fastest <= 55.0, "{fastest:.1} mm/s");
    assert_eq!(
        s["fault"]["fault"], "bumper",
        "still latched until reset: {s:#}"
    );
    browser.click("#reset");
    browser.wait_text("#reset-result", "reset", WAIT);
    let s = robot.wait_for("/status", WAIT, |s| s["stops"]["protective"].is_null());
    assert!(
        !s["stops"]["waiting"].is_null(),
        "nothing moves until a resume: {s:#}"
    );
}

/// The fastest mean speed over any stretch of the track at least `window` long.
fn fastest_over_windows(track: &[(Instant, f64, f64)], window: Duration) -> f64 {
    let mut fastest = 0.0_f64;
    for (i, &(t0, x0, y0)) in track.iter().enumerate() {
        if let Some(&(t1, x1, y1)) = track[i..].iter().find(|(t, _, _)| *t - t0 >= window) {
            let speed = (x1 - x0).hypot(y1 - y0) / (t1 - t0).as_secs_f64();
            fastest = fastest.max(speed);
        }
    }
    fastest
}

/// Issue 25 item 1: on the sign-in screen (a token is set, the device not signed in), STOP
/// works: the e-stop latches, and the page says so.
#[test]
fn stop_on_the_sign_in_screen_latches_the_emergency_stop() {
    let db = database();
    let robot = Runtime::start("", &db.path().join("missions.db"));
    let Some(browser) = Browser::start() else {
        return;
    };
    browser.set_size(PHONE);
    let (code, answer) = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "door" } })),
    );
    assert_eq!(code, 201, "{answer}");
    robot.wait_for("/status", WAIT, |s| s["motion"]["state"] == "running");
    browser.goto(&format!("{}/", robot.base));
    browser.wait_for(
        "the sign-in form",
        "return !document.getElementById('login').hidden;",
        WAIT,
        |v| v == &json!(true),
    );
    browser.click("#stop");
    let status = robot.wait_for("/status", WAIT, |s| !s["stops"]["estop"].is_null());
    assert_eq!(
        status["stops"]["estop"]["by"], "the patient's screen",
        "{status:#}"
    );
    browser.wait_text("#banner", "Stopped", WAIT);
    time_to_stop(&robot);
}
