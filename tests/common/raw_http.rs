//! HTTP/1.1 requests written byte for byte over a TCP socket, for the tests that must send
//! exactly what a browser or a hostile peer sends (a client library adds and fixes headers).

use serde_json::Value;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// The socket address of a base URL `http://host:port`.
pub fn address(base: &str) -> SocketAddr {
    base.trim_start_matches("http://")
        .trim_end_matches('/')
        .parse()
        .unwrap_or_else(|e| panic!("{base} is not http://ip:port: {e}"))
}

/// A request with `headers` and `body`: `Content-Length` always (as browsers send it on a
/// POST, 0 for none), `Connection: close` so the answer ends with the connection.
pub fn request(method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Vec<u8> {
    let mut text = format!("{method} {path} HTTP/1.1\r\n");
    for (name, value) in headers {
        text.push_str(&format!("{name}: {value}\r\n"));
    }
    if method != "GET" && method != "HEAD" && method != "OPTIONS" {
        text.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    text.push_str("Connection: close\r\n\r\n");
    let mut bytes = text.into_bytes();
    bytes.extend_from_slice(body);
    bytes
}

/// An answer: status, headers (names lowercase), body as JSON (or a JSON string of its text).
#[derive(Debug)]
pub struct Answer {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Value,
}

impl Answer {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The `error` text of a JSON error answer; panics if it is not one.
    pub fn error(&self) -> &str {
        self.body["error"]
            .as_str()
            .unwrap_or_else(|| panic!("not a JSON error: {self:?}"))
    }
}

/// Parses what a server sent on a connection it then closed.
pub fn parse(raw: &[u8]) -> Answer {
    try_parse(raw)
        .unwrap_or_else(|| panic!("no complete answer: {:?}", String::from_utf8_lossy(raw)))
}

/// [`parse`], `None` for what is not a complete answer.
pub fn try_parse(raw: &[u8]) -> Option<Answer> {
    let text = String::from_utf8_lossy(raw);
    let (head, body) = text.split_once("\r\n\r\n")?;
    let mut lines = head.lines();
    let status = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|s| s.parse().ok())?;
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let body = serde_json::from_str(body).unwrap_or_else(|_| Value::String(body.to_string()));
    Some(Answer {
        status,
        headers,
        body,
    })
}

/// Sends `request` and reads the answer to the end of the connection.
pub fn send(base: &str, request: &[u8]) -> Answer {
    try_send(base, request).unwrap_or_else(|e| panic!("{base}: {e}"))
}

/// [`send`], with a failure to connect, write or read (a server shedding load resets
/// connections) as an error.
pub fn try_send(base: &str, request: &[u8]) -> std::io::Result<Answer> {
    let mut stream = TcpStream::connect(address(base))?;
    stream.set_read_timeout(Some(Duration::from_secs(20)))?;
    stream.write_all(request)?;
    let mut raw = Vec::new();
    stream.read_to_end(&mut raw)?;
    try_parse(&raw).ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("no complete answer: {:?}", String::from_utf8_lossy(&raw)),
        )
    })
}

/// Whether the server closes `stream` (end of file or a reset) before `patience` runs out;
/// whatever it sends first is read and dropped.
pub fn closed_by_server(stream: &mut TcpStream, patience: Duration) -> bool {
    stream
        .set_read_timeout(Some(patience))
        .expect("read timeout");
    let mut buf = [0u8; 1024];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return false;
            }
            Err(_) => return true,
        }
    }
}
