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

#[test]
fn past_the_caps_connections_and_status_streams_get_503() {
    let (robot, _dir) = start("max_connections = 8\nmax_status_streams = 2\n");
    let streams: Vec<TcpStream> = (0..2)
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
    let mut past = connect(&robot);
    let mut answer = Vec::new();
    past.set_read_timeout(Some(PATIENCE)).unwrap();
    // The server writes its answer without reading; a reset after it is no news.
    let _ = past.read_to_end(&mut answer);
    let answer = raw_http::parse(&answer);
    assert_eq!(answer.status, 503, "{answer:?}");
    assert!(answer.error().contains("api.max_connections"), "{answer:?}");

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
