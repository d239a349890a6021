//! The API's connection hygiene over real loopback sockets against `bedside run --serve`: the
//! caps on connections and status streams answer 503 past them, the server closes half-sent
//! headers, half-sent bodies and idle kept-alive connections by itself, and a flood of
//! connections opened and closed while a mission runs on the default control loop and watchdog
//! latches no fault (issue 14: 8,000 closing at once stalled the loop 232 ms).
//!
//! Real clock and real sockets (the point is the kernel and the server's tasks); the assertions
//! are on what happened — answers, closes, faults — never on how long it took.

mod common;

use common::raw_http::{self, Answer};
use common::runtime::{self, PROFILE, Runtime, TOKEN};
use serde_json::{Value, json};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

/// How long a test waits for the server to close a connection: far past any timeout configured
/// here (at most 2 s), so only a server that does not close them by itself fails; and below
/// hyper's own default of 30 s, which is not this server's bound.
const PATIENCE: Duration = Duration::from_secs(15);
const LONG: Duration = Duration::from_secs(180);

fn start(api: &str) -> (Runtime, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let robot = Runtime::start(&format!("[api]\n{api}"), &dir.path().join("m.db"));
    (robot, dir)
}

fn connect(robot: &Runtime) -> TcpStream {
    TcpStream::connect(raw_http::address(&robot.base)).expect("connects")
}

fn host(robot: &Runtime) -> String {
    robot.base.trim_start_matches("http://").to_string()
}

/// A status stream, read up to its first event.
fn open_stream(robot: &Runtime) -> Result<TcpStream, Answer> {
    let mut stream = connect(robot);
    let auth = format!("Bearer {TOKEN}");
    let request = format!(
        "GET /status/stream HTTP/1.1\r\nHost: {}\r\nAuthorization: {auth}\r\n\r\n",
        host(robot)
    );
    stream.write_all(request.as_bytes()).unwrap();
    stream.set_read_timeout(Some(PATIENCE)).unwrap();
    let mut seen = Vec::new();
    let mut buf = [0u8; 4096];
    while !String::from_utf8_lossy(&seen).contains("event: status") {
        let n = stream.read(&mut buf).expect("the stream answers");
        if n == 0 {
            return Err(raw_http::parse(&seen));
        }
        seen.extend_from_slice(&buf[..n]);
        if seen.starts_with(b"HTTP/1.1 5") && raw_http::try_parse(&seen).is_some() {
            // An error answer with a body: read to its end.
            let _ = stream.read_to_end(&mut seen);
            return Err(raw_http::parse(&seen));
        }
    }
    Ok(stream)
}

/// `GET path` until it is answered 200, through a server that may be shedding load.
fn get_when_served(robot: &Runtime, path: &str) -> Value {
    let auth = format!("Bearer {TOKEN}");
    let request = raw_http::request(
        "GET",
        path,
        &[("Host", &host(robot)), ("Authorization", &auth)],
        b"",
    );
    let start = Instant::now();
    loop {
        if let Ok(answer) = raw_http::try_send(&robot.base, &request)
            && answer.status == 200
        {
            return answer.body;
        }
        assert!(start.elapsed() < LONG, "{path} was never served");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Past `api.max_status_streams` a stream gets 503. At `api.max_connections` a new connection
/// is served and the oldest one holding no request is closed for it (issue 25, item 9: refusing
/// the newcomer let half-sent connections lock the emergency stop out); a connection holding a
/// request (a stream here) is never the one closed. (The 503 when every slot holds a request is
/// tested in `src/api/serve.rs`: whole requests cannot be held open from here.)
#[test]
fn at_the_connection_cap_the_oldest_waiting_connection_makes_room_and_streams_are_capped() {
    let (robot, _dir) = start("max_connections = 8\nmax_status_streams = 2\n");
    let mut streams: Vec<TcpStream> = (0..2)
        .map(|_| open_stream(&robot).expect("a stream under the cap opens"))
        .collect();
    let refused = open_stream(&robot).expect_err("a third stream is past the cap");
    assert_eq!(refused.status, 503, "{refused:?}");
    assert!(
        refused.error().contains("api.max_status_streams"),
        "{refused:?}"
    );

    // 2 streams and 6 idle connections: the cap of 8 is reached.
    let mut idle: Vec<TcpStream> = (0..6).map(|_| connect(&robot)).collect();
    // The server has them once it has answered on the last one; a request there proves it.
    let status_request = raw_http::request(
        "GET",
        "/status",
        &[
            ("Host", &host(&robot)),
            ("Authorization", &format!("Bearer {TOKEN}")),
        ],
        b"",
    );
    let last = idle.last_mut().unwrap();
    last.write_all(&status_request).unwrap();
    let mut answer = Vec::new();
    last.read_to_end(&mut answer).unwrap();
    assert_eq!(raw_http::parse(&answer).status, 200);
    idle.pop();
    idle.push(connect(&robot)); // back to 8
    // ... and the last of them has been accepted once a request on a ninth is answered: the
    // server accepts in order.
    let answer = raw_http::send(&robot.base, &status_request);
    assert_eq!(answer.status, 200, "{answer:?}");
    // That ninth took the slot of the oldest idle connection, which the server closed.
    assert!(
        raw_http::closed_by_server(&mut idle[0], PATIENCE),
        "the oldest idle connection is still open"
    );
    // The streams, older still, go on.
    for (i, stream) in streams.iter_mut().enumerate() {
        stream.set_read_timeout(Some(PATIENCE)).unwrap();
        let mut buf = [0u8; 4096];
        let n = stream.read(&mut buf).expect("the stream goes on");
        assert!(n > 0, "stream {i} was closed");
    }

    // Slots come back as connections close: first for requests, then for a stream.
    drop(idle);
    get_when_served(&robot, "/status");
    drop(streams);
    let start = Instant::now();
    while open_stream(&robot).is_err() {
        assert!(start.elapsed() < LONG, "no stream slot came back");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(robot.stop(), Some(130));
}

#[test]
fn half_sent_requests_and_idle_connections_are_closed_by_the_server() {
    let (robot, _dir) = start("header_read_timeout_ms = 300\nbody_read_timeout_ms = 300\n");
    let host = host(&robot);
    let auth = format!("Bearer {TOKEN}");
    let mut half_headers = connect(&robot);
    half_headers
        .write_all(format!("POST /missions HTTP/1.1\r\nHost: {host}\r\nContent-").as_bytes())
        .unwrap();
    let mut nothing_sent = connect(&robot);
    let mut half_body = connect(&robot);
    half_body
        .write_all(
            format!(
                "POST /missions HTTP/1.1\r\nHost: {host}\r\nAuthorization: {auth}\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{{\"mission\":"
            )
            .as_bytes(),
        )
        .unwrap();
    // A whole request answered, then the connection kept alive and left idle.
    let mut kept_alive = connect(&robot);
    kept_alive
        .write_all(
            format!("GET /status HTTP/1.1\r\nHost: {host}\r\nAuthorization: {auth}\r\n\r\n")
                .as_bytes(),
        )
        .unwrap();

    for (what, stream) in [
        ("half-sent headers", &mut half_headers),
        ("nothing sent", &mut nothing_sent),
        ("kept alive after an answer", &mut kept_alive),
    ] {
        assert!(
            raw_http::closed_by_server(stream, PATIENCE),
            "{what}: still open"
        );
    }
    // The half-sent body gets a 408 naming the setting, then the close.
    let mut answer = Vec::new();
    half_body.set_read_timeout(Some(PATIENCE)).unwrap();
    let _ = half_body.read_to_end(&mut answer);
    let answer = raw_http::parse(&answer);
    assert_eq!(answer.status, 408, "{answer:?}");
    assert!(
        answer.error().contains("api.body_read_timeout_ms"),
        "{answer:?}"
    );
    // Nothing was stored from the half-sent requests.
    assert_eq!(robot.get("/missions").1, json!([]));
    assert_eq!(robot.stop(), Some(130));
}

/// The flood: `HELD` half-sent requests held open, and bursts of `BURST` connections opened at
/// once and closed at once (half of them with a whole request), until the mission is done and
/// at least `FLOOD_AT_LEAST` connections were made.
const HELD: usize = 32;
const BURST: usize = 8000;
const FLOOD_AT_LEAST: usize = 16000;

#[test]
fn a_flood_of_connections_does_not_stall_the_default_control_loop() {
    // The test profile without its widened stale bound: the default watchdog and loop.
    let profile = PROFILE.replace("stale_after_periods = 6", "");
    let profile = runtime::merge(&profile, "[api]\nheader_read_timeout_ms = 2000\n");
    let dir = tempfile::tempdir().unwrap();
    let robot = Runtime::start_with(&profile, &dir.path().join("m.db"), Some(TOKEN));
    let host = host(&robot);
    let status = robot.get("/status").1;
    assert_eq!(status["timing"]["loop"], "tokio", "{status:#}");

    let mut held: Vec<TcpStream> = (0..HELD)
        .map(|_| {
            let mut s = connect(&robot);
            s.write_all(format!("GET /status HTTP/1.1\r\nHost: {host}\r\nAuthor").as_bytes())
                .unwrap();
            s
        })
        .collect();
    let (code, record) = robot.post(
        "/missions",
        Some(json!({ "mission": { "kind": "go-to", "place": "shelf" } })),
    );
    assert_eq!(code, 201, "{record}");

    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flood = {
        let stop = stop.clone();
        let address = raw_http::address(&robot.base);
        let request = raw_http::request("GET", "/status", &[("Host", &host)], b"");
        std::thread::spawn(move || {
            let mut made = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) || made < FLOOD_AT_LEAST {
                let burst: Vec<TcpStream> = (0..BURST)
                    .filter_map(|i| {
                        let mut s = TcpStream::connect(address).ok()?;
                        if i % 2 == 0 {
                            let _ = s.write_all(&request);
                        }
                        Some(s)
                    })
                    .collect();
                made += burst.len();
                drop(burst); // all at once
            }
            made
        })
    };
    let start = Instant::now();
    let done = loop {
        let missions = get_when_served(&robot, "/missions");
        let state = missions[0]["state"]["state"]
            .as_str()
            .unwrap_or("?")
            .to_string();
        if state != "queued" && state != "active" {
            break missions;
        }
        assert!(
            start.elapsed() < LONG,
            "the mission never finished: {missions:#}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let made = flood.join().expect("the flood thread");

    let status = get_when_served(&robot, "/status");
    eprintln!(
        "flood: {made} connections, {HELD} half-sent held; control loop lateness max {} µs, p99.9 {} µs, {} missed ticks",
        status["timing"]["lateness"]["max_us"],
        status["timing"]["lateness"]["p999_us"],
        status["timing"]["missed_ticks"]
    );
    assert!(
        status["fault"].is_null() && status["stops"]["protective"].is_null(),
        "a fault latched under the flood: {status:#}"
    );
    assert_eq!(done[0]["state"]["state"], "done", "{done:#}");
    for (i, stream) in held.iter_mut().enumerate() {
        assert!(
            raw_http::closed_by_server(stream, PATIENCE),
            "half-sent request {i} is still open"
        );
    }
    assert_eq!(robot.stop(), Some(130));
}

/// Every connection slot held by half-sent requests, as a hostile local process would: `held`
/// sockets, each with half a request sent, any the server closes opened again at once, and the
/// oldest closed and opened again every [`HOLD_CHURN`] besides (the issue's ~13/s).
struct SlotHold {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<usize>,
}

const HOLD_CHURN: Duration = Duration::from_millis(75);

impl SlotHold {
    fn start(robot: &Runtime, held: usize) -> SlotHold {
        let address = raw_http::address(&robot.base);
        let half = format!("GET /status HTTP/1.1\r\nHost: {}\r\nAuthor", host(robot));
        let open = move || -> Option<TcpStream> {
            let mut s = TcpStream::connect(address).ok()?;
            s.write_all(half.as_bytes()).ok()?;
            s.set_nonblocking(true).ok()?;
            Some(s)
        };
        let mut sockets: std::collections::VecDeque<TcpStream> = (0..held)
            .map(|_| open().expect("a half-sent request"))
            .collect();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stopping = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut reopened = 0;
            let mut churned_at = Instant::now();
            while !stopping.load(std::sync::atomic::Ordering::Relaxed) {
                sockets.retain_mut(|s| {
                    let mut buf = [0u8; 512];
                    match s.read(&mut buf) {
                        Ok(0) => false,   // closed
                        Ok(1..) => false, // answered (an error): the close follows
                        Err(e) => e.kind() == std::io::ErrorKind::WouldBlock,
                    }
                });
                if churned_at.elapsed() >= HOLD_CHURN {
                    sockets.pop_front();
                    churned_at = Instant::now();
                }
                reopened += held - sockets.len();
                while sockets.len() < held {
                    match open() {
                        Some(s) => sockets.push_back(s),
                        None => break,
                    }
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            reopened
        });
        SlotHold { stop, thread }
    }

    /// Ends the hold; how many connections it opened again.
    fn end(self) -> usize {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().expect("the hold's thread")
    }
}

/// `POST path` with the token until it is answered 200, through a server whose slots are held.
fn post_when_served(robot: &Runtime, path: &str) {
    let auth = format!("Bearer {TOKEN}");
    let request = raw_http::request(
        "POST",
        path,
        &[
            ("Host", &host(robot)),
            ("Authorization", &auth),
            ("Content-Type", "application/json"),
        ],
        b"",
    );
    let start = Instant::now();
    while !raw_http::try_send(&robot.base, &request).is_ok_and(|a| a.status == 200) {
        assert!(start.elapsed() < LONG, "{path} was never served");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Issue 25, item 9: 64 half-sent connections (the cap), reopened ~13/s, made 4 of 4
/// `bedside estop` fail with "Broken pipe". With every slot held and the holder reopening each
/// one the server closes, `bedside estop` gets through every time (and is reset in between, so
/// each is a real stop). `ESTOP_TRIES` sets how many (10 by default; the book's figure is 100).
#[test]
fn bedside_estop_gets_through_while_every_connection_slot_is_held() {
    use common::cli::{bedside_with_env, text};
    let tries: usize = std::env::var("ESTOP_TRIES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(10);
    let (robot, _dir) = start("");
    let cap = bedside::api::ApiSettings::default().max_connections;
    let hold = SlotHold::start(&robot, cap);
    let api = host(&robot);
    let env = [("BEDSIDE__API__TOKEN", TOKEN)];
    let mut retried = 0;
    let mut slowest = Duration::ZERO;
    for i in 0..tries {
        let reason = format!("e-stop {i} under a held API");
        let started = Instant::now();
        let out = bedside_with_env(&["estop", "--reason", &reason, "--api", &api], &env);
        let took = started.elapsed();
        let said = text(&out);
        assert!(out.status.success(), "e-stop {i} of {tries}: {said}");
        assert!(said.contains(&reason), "e-stop {i}: {said}");
        if said.contains("got through on try") {
            retried += 1;
        }
        slowest = slowest.max(took);
        post_when_served(&robot, "/faults/reset");
    }
    let reopened = hold.end();
    eprintln!(
        "{tries} of {tries} `bedside estop` got through with {cap} half-sent connections held \
         ({reopened} reopened by the holder); {retried} needed more than one try; slowest {:.0} ms",
        slowest.as_secs_f64() * 1000.0
    );
    assert_eq!(robot.stop(), Some(130));
}
