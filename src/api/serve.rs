//! The listener: accepts connections up to `api.max_connections` and serves each with hyper's
//! HTTP/1 server, with a header read timeout; stops gracefully, but within a bound.
//!
//! `axum::serve` can set none of these, so the router is served through hyper directly (axum's
//! "serve with hyper" pattern). Why each bound:
//!
//! * **Header read timeout** (`api.header_read_timeout_ms`): hyper runs it from the moment it
//!   waits for a request head, so it closes a half-sent request *and* a kept-alive connection
//!   that stays idle; authentication runs only once the headers are in, so without it any peer
//!   could hold a descriptor for ever.
//! * **Connection cap** (`api.max_connections`): past it a connection gets a canned 503 written
//!   without waiting (the socket's send buffer is empty when it is accepted) and is closed at
//!   once. The cap bounds the descriptors, the memory and the tasks a flood can create, which is
//!   what stalled the control loop when thousands of connections closed at once (issue 14).
//! * **Accept errors**: running out of descriptors (EMFILE) makes `accept` fail at once, again
//!   and again; the loop waits [`ACCEPT_BACKOFF`] after such an error instead of spinning.
//! * **Stop**: on `shutdown` it stops accepting, asks each connection to finish its request and
//!   close, and after [`SHUTDOWN_GRACE`] drops the rest (a status stream never ends by itself).
//! * **A runtime of its own** ([`serve_apart`]): the server runs on a single-threaded tokio
//!   runtime on its own thread, not on the robot's. A tokio worker busy with ready tasks polls
//!   its timers only every few dozen task polls; under a flood the accept loop is always ready,
//!   and on the robot's runtime, on a busy machine, that kept the control loop's tick 110 ms
//!   late (a stale-sample fault; the figures are in the book's HTTP API page, from
//!   `tests/api_connections.rs`). Apart, a flood costs the control loop only what the OS
//!   scheduler gives the API thread. The handlers reach the robot through its actors'
//!   channels, which work across runtimes.

use super::guard::LocalAddr;
use axum::Router;
use axum::extract::Request;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use std::future::Future;
use std::io::ErrorKind;
use std::time::Duration;
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinSet;
use tower::ServiceExt;

/// How long the server waits after an accept error that is not about one connection.
pub const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// How long open connections get to finish when the server stops.
pub const SHUTDOWN_GRACE: Duration = Duration::from_millis(500);

/// The connection bounds, from `[api]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnectionLimits {
    pub max_connections: usize,
    pub header_read_timeout: Duration,
}

/// The whole answer past the cap: status line, headers and a JSON error.
fn busy_answer(max_connections: usize) -> Vec<u8> {
    let body = serde_json::json!({
        "error": format!(
            "the API is serving its limit of {max_connections} connections (api.max_connections); try again"
        )
    })
    .to_string();
    format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\ncontent-length: {}\r\nretry-after: 1\r\nconnection: close\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// Whether an accept error concerns only the connection being accepted (then the next accept
/// can go ahead at once).
fn only_that_connection(error: &std::io::Error) -> bool {
    matches!(
        error.kind(),
        ErrorKind::ConnectionAborted | ErrorKind::ConnectionReset | ErrorKind::Interrupted
    )
}

/// [`serve`] on a thread and tokio runtime of its own; the returned future ends when it does.
pub async fn serve_apart(
    listener: TcpListener,
    router: Router,
    limits: ConnectionLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    // The listener moves to the new runtime's reactor.
    let listener = listener.into_std()?;
    let (done, result) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name("bedside-api".into())
        .spawn(move || {
            let served = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .and_then(|runtime| {
                    runtime.block_on(async {
                        let listener = TcpListener::from_std(listener)?;
                        serve(listener, router, limits, shutdown).await
                    })
                });
            let _ = done.send(served);
        })?;
    result
        .await
        .unwrap_or_else(|_| Err(std::io::Error::other("the API's thread ended abruptly")))
}

/// Serves `router` on `listener` until `shutdown` resolves.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ConnectionLimits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout);
    let busy = busy_answer(limits.max_connections);
    let graceful = GracefulShutdown::new();
    let mut connections = JoinSet::new();
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let stream: TcpStream = tokio::select! {
            () = &mut shutdown => break,
            Some(_) = connections.join_next(), if !connections.is_empty() => continue,
            accepted = listener.accept() => match accepted {
                Ok((stream, _peer)) => stream,
                Err(e) if only_that_connection(&e) => continue,
                Err(e) => {
                    tracing::warn!(error = %e, "the API cannot accept connections; waiting");
                    tokio::select! {
                        () = &mut shutdown => break,
                        () = tokio::time::sleep(ACCEPT_BACKOFF) => continue,
                    }
                }
            },
        };
        while connections.try_join_next().is_some() {}
        if connections.len() >= limits.max_connections {
            // Best effort and never a wait: the peer gets the 503 or just the close. Then the
            // other tasks and the timers get their turn before the next accept.
            let _ = stream.try_write(&busy);
            drop(stream);
            tokio::task::yield_now().await;
            continue;
        }
        let local = stream.local_addr().ok();
        let service = router
            .clone()
            .map_request(move |mut request: Request<Incoming>| {
                if let Some(local) = local {
                    request.extensions_mut().insert(LocalAddr(local));
                }
                request
            });
        let connection = graceful
            .watch(http.serve_connection(TokioIo::new(stream), TowerToHyperService::new(service)));
        connections.spawn(async move {
            if let Err(e) = connection.await {
                tracing::debug!(error = %e, "API connection ended with an error");
            }
        });
    }
    drop(listener);
    if tokio::time::timeout(SHUTDOWN_GRACE, graceful.shutdown())
        .await
        .is_err()
    {
        tracing::debug!(
            open = connections.len(),
            "API connections still open at the stop are dropped"
        );
    }
    connections.shutdown().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_busy_answer_is_a_complete_json_response() {
        let answer = String::from_utf8(busy_answer(64)).unwrap();
        let (head, body) = answer.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 503 "), "{head}");
        assert!(
            head.contains(&format!("content-length: {}", body.len())),
            "{head}"
        );
        let error: serde_json::Value = serde_json::from_str(body).unwrap();
        assert!(
            error["error"]
                .as_str()
                .unwrap()
                .contains("api.max_connections")
        );
    }

    #[test]
    fn only_per_connection_errors_are_retried_at_once() {
        assert!(only_that_connection(&ErrorKind::ConnectionAborted.into()));
        let emfile = std::io::Error::from_raw_os_error(libc::EMFILE);
        assert!(!only_that_connection(&emfile));
    }
}
