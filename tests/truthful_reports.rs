//! What the client commands tell an operator, against a real `bedside run --serve` on the
//! simulator: `bedside at-home` waits for the fix and exits non-zero with the reason when it
//! fails (issue 14 item 12), and `bedside status` prints every condition in words (item 13).

mod common;

use common::cli::{bedside_with_env, text};
use common::runtime::{Runtime, TOKEN};
use serde_json::json;
use std::time::Duration;

/// Runs a client command against `runtime`.
fn client(runtime: &Runtime, args: &[&str]) -> (Option<i32>, String) {
    let mut all: Vec<&str> = args.to_vec();
    all.extend(["--api", runtime.base.as_str()]);
    let out = bedside_with_env(&all, &[("BEDSIDE__API__TOKEN", TOKEN)]);
    (out.status.code(), text(&out))
}

#[test]
fn at_home_exits_0_when_the_fix_succeeds_and_1_with_the_reason_when_it_fails() {
    let dir = tempfile::tempdir().unwrap();
    // At home, as the profile says: the fix succeeds.
    let at_home = Runtime::start("", &dir.path().join("a.db"));
    let (code, out) = client(&at_home, &["at-home"]);
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("re-localised at home"), "{out}");
    drop(at_home);

    // Truly a metre out along x while it believes it is at home: the ranges disagree with the
    // home pose, the fix is refused, and the command says so.
    let carried_off = "[sim]\nstart = { x_mm = 1700.0, y_mm = 700.0, heading_deg = 180.0 }\n";
    let away = Runtime::start(carried_off, &dir.path().join("b.db"));
    let (code, out) = client(&away, &["at-home"]);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("re-localisation failed"), "{out}");
    let status = away.wait_for("/status", Duration::from_secs(30), |s| {
        s["control"]["mode"] == "lost"
    });
    assert_eq!(status["position"]["state"], "unknown", "{status:#}");
}

#[test]
fn status_prints_every_condition_in_words() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = Runtime::start("", &dir.path().join("c.db"));
    let (code, answer) = runtime.post("/queue/pause", Some(json!({ "reason": "patient asleep" })));
    assert_eq!(code, 200, "{answer}");
    let (code, answer) = runtime.post("/estop", Some(json!({ "reason": "nurse call" })));
    assert_eq!(code, 200, "{answer}");
    let (code, out) = client(&runtime, &["status"]);
    assert_eq!(code, Some(0), "{out}");
    for line in [
        "mode: faulted",
        "emergency stop latched: nurse call (by the HTTP API)",
        "paused: patient asleep",
        "control: nobody: stopped (emergency stop requested: nurse call)",
        "position: confirmed",
    ] {
        assert!(out.contains(line), "`{line}` missing from:\n{out}");
    }
    assert!(!out.contains('{'), "words, not JSON:\n{out}");
}

/// Reads one HTTP request's head (up to the blank line) from `stream`; returns it as text.
fn read_head(stream: &mut std::net::TcpStream) -> String {
    use std::io::Read;
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        match stream.read(&mut byte) {
            Ok(1) => head.push(byte[0]),
            _ => break,
        }
    }
    String::from_utf8_lossy(&head).to_string()
}

fn key_of(head: &str) -> Option<String> {
    head.lines().find_map(|line| {
        let (name, value) = line.split_once(':')?;
        name.eq_ignore_ascii_case("idempotency-key")
            .then(|| value.trim().to_string())
    })
}

/// Issue 14 item 10: `bedside mission add` sends an `Idempotency-Key` and, when the connection
/// drops before the answer, asks once more with the same key (so the runtime can return the
/// mission it may already have stored instead of queuing a second one).
#[test]
fn mission_add_retries_a_dropped_connection_once_with_the_same_key() {
    use std::io::Write;
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let address = listener.local_addr().unwrap().to_string();
    let server = std::thread::spawn(move || {
        // The first connection: the request is read, and the connection dropped unanswered.
        let (mut first, _) = listener.accept().unwrap();
        let first_head = read_head(&mut first);
        drop(first);
        // The retry is answered.
        let (mut second, _) = listener.accept().unwrap();
        let second_head = read_head(&mut second);
        let body = r#"{"id":5,"mission":{"kind":"home"},"priority":"normal","state":{"state":"queued"},"created_ms":1}"#;
        write!(
            second,
            "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
        .unwrap();
        (first_head, second_head)
    });
    let out = bedside_with_env(&["mission", "add", "home", "--api", &address], &[]);
    let (first, second) = server.join().unwrap();
    let all = text(&out);
    assert_eq!(out.status.code(), Some(0), "{all}");
    assert!(all.contains("queued mission #5"), "{all}");
    let key = key_of(&first).unwrap_or_else(|| panic!("no key in the first request:\n{first}"));
    assert!(!key.is_empty());
    assert_eq!(
        key_of(&second),
        Some(key),
        "the retry carries the same key:\n{second}"
    );
}

/// Where nothing listens the submission cannot have been stored: one attempt, and the error says
/// the runtime is unreachable rather than that a connection dropped.
#[test]
fn mission_add_does_not_retry_where_nothing_listens() {
    // A port that was free a moment ago: bound, then released.
    let address = {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        listener.local_addr().unwrap().to_string()
    };
    let out = bedside_with_env(&["mission", "add", "home", "--api", &address], &[]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(1), "{all}");
    assert!(all.contains("cannot reach the runtime"), "{all}");
    assert!(!all.contains("asking again"), "{all}");
}

/// Issue 25, item 9: the CLI did not retry a failed e-stop. `bedside estop` tries again on what
/// may pass by itself (here: a connection dropped unanswered, then a 503) and says so once it is
/// through; where nothing answers at all it gives up within its bound, saying for how long it
/// tried.
#[test]
fn estop_tries_again_until_through_and_says_how_long_it_tried_when_it_gives_up() {
    use std::io::Write;
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let address = listener.local_addr().unwrap().to_string();
    let server = std::thread::spawn(move || {
        let (mut dropped, _) = listener.accept().unwrap();
        read_head(&mut dropped);
        drop(dropped);
        let answer = |stream: &mut std::net::TcpStream, status: &str, body: &str| {
            read_head(stream);
            write!(
                stream,
                "HTTP/1.1 {status}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            )
            .unwrap();
        };
        let (mut busy, _) = listener.accept().unwrap();
        answer(&mut busy, "503 Service Unavailable", r#"{"error":"busy"}"#);
        let (mut through, _) = listener.accept().unwrap();
        let fault = r#"{"fault":{"fault":"emergency-stop","reason":"test"}}"#;
        answer(&mut through, "200 OK", fault);
    });
    let out = bedside_with_env(&["estop", "--api", &address], &[]);
    server.join().unwrap();
    let all = text(&out);
    assert_eq!(out.status.code(), Some(0), "{all}");
    assert!(all.contains("got through on try 3"), "{all}");
    assert!(all.contains("emergency-stop"), "{all}");

    // Nothing listens: tried until the bound, then the reason and how long.
    let address = {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        listener.local_addr().unwrap().to_string()
    };
    let out = bedside_with_env(&["estop", "--api", &address], &[]);
    let all = text(&out);
    assert_eq!(out.status.code(), Some(1), "{all}");
    assert!(
        all.contains("the emergency stop did not get through: tried "),
        "{all}"
    );
    assert!(
        all.contains(" s; the last try: cannot reach the runtime"),
        "{all}"
    );
}
