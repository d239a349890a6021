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
//! * **Connection cap** (`api.max_connections`): a connection arriving at the cap takes the slot
//!   of the oldest connection that holds no request (nothing sent, half-sent, or kept alive and
//!   idle: `slots.rs`), which is closed; only when every slot holds a request does the newcomer
//!   get a canned 503, written without waiting (the socket's send buffer is empty when it is
//!   accepted), and the close. So a complete request always gets through (the emergency stop
//!   above all, issue 25), while the cap still bounds the descriptors, the memory and the tasks a
//!   flood can create, which is what stalled the control loop when thousands of connections
//!   closed at once (issue 14).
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
use super::slots::{Answering, Arriving, Held, InHand, Slots};
use axum::Router;
use axum::extract::Request;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use std::convert::Infallible;
use std::future::Future;
use std::io::ErrorKind;
use std::net::SocketAddr;
use std::sync::Arc;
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

/// The whole answer past the cap, when every connection holds a request: status line, headers
/// and a JSON error.
fn busy_answer(max_connections: usize) -> Vec<u8> {
    let body = serde_json::json!({
        "error": format!(
            "the API is serving requests on all of its {max_connections} connections (api.max_connections); try again"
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

/// The service of one connection: `router`, with the connection's local address on each request
/// and each request counted in `held` while the connection holds it (`slots.rs`).
fn connection_service(
    router: Router,
    local: Option<SocketAddr>,
    held: Arc<Held>,
) -> impl tower::Service<
    Request<Incoming>,
    Response = axum::response::Response<Answering<axum::body::Body>>,
    Error = Infallible,
    Future: Send,
> + Clone {
    tower::service_fn(move |request: Request<Incoming>| {
        let in_hand = InHand::new(&held);
        let mut request = request.map(|body| Arriving::new(body, in_hand.clone()));
        if let Some(local) = local {
            request.extensions_mut().insert(LocalAddr(local));
        }
        let router = router.clone();
        async move {
            let Ok(response) = router.oneshot(request).await;
            Ok(response.map(|body| Answering::new(body, in_hand)))
        }
    })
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
    let mut slots = Slots::default();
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
        slots.forget_ended();
        if slots.len() >= limits.max_connections {
            if slots.close_oldest_waiting() {
                tracing::debug!(
                    "API at its connection cap: the oldest connection without a request is closed for a new one"
                );
            } else {
                // Best effort and never a wait: the peer gets the 503 or just the close. Then
                // the other tasks and the timers get their turn before the next accept.
                let _ = stream.try_write(&busy);
                drop(stream);
                tokio::task::yield_now().await;
                continue;
            }
        }
        let held = Arc::new(Held::default());
        let service = connection_service(router.clone(), stream.local_addr().ok(), held.clone());
        let connection = graceful
            .watch(http.serve_connection(TokioIo::new(stream), TowerToHyperService::new(service)));
        let task = connections.spawn(async move {
            if let Err(e) = connection.await {
                tracing::debug!(error = %e, "API connection ended with an error");
            }
        });
        slots.add(task, held);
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

    /// The cap's two answers, on real loopback sockets: a newcomer takes the slot of the oldest
    /// connection that holds no request; when every slot holds one, it gets the 503.
    #[tokio::test]
    async fn at_the_cap_a_waiting_connection_makes_room_and_only_held_requests_refuse() {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        use tokio::sync::{Notify, Semaphore};

        const CAP: usize = 4;
        // `/hold` answers once the test lets it; each one in the handler adds a permit.
        let release = Arc::new(Notify::new());
        let entered = Arc::new(Semaphore::new(0));
        let router = {
            let (release, entered) = (release.clone(), entered.clone());
            Router::new().route(
                "/hold",
                axum::routing::get(move || async move {
                    entered.add_permits(1);
                    release.notified().await;
                    "done"
                }),
            )
        };
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let limits = ConnectionLimits {
            max_connections: CAP,
            header_read_timeout: Duration::from_secs(60),
        };
        let server = tokio::spawn(serve(listener, router, limits, async {
            let _ = stopped.await;
        }));
        let hold = b"GET /hold HTTP/1.1\r\nHost: x\r\n\r\n";
        let read_all = |mut stream: TcpStream| async move {
            let mut answer = Vec::new();
            let _ = stream.read_to_end(&mut answer).await;
            String::from_utf8_lossy(&answer).into_owned()
        };
        // CAP - 1 connections hold a request, and one has only half of its headers in.
        let mut holding = Vec::new();
        for _ in 0..CAP - 1 {
            let mut stream = TcpStream::connect(address).await.unwrap();
            stream.write_all(hold).await.unwrap();
            holding.push(stream);
        }
        let _entered = entered.acquire_many(CAP as u32 - 1).await.unwrap();
        let mut waiting = TcpStream::connect(address).await.unwrap();
        waiting
            .write_all(b"GET /hold HTTP/1.1\r\nHo")
            .await
            .unwrap();
        // A newcomer: served, and the half-sent one is closed for it.
        let mut newcomer = TcpStream::connect(address).await.unwrap();
        newcomer.write_all(hold).await.unwrap();
        let mut buf = [0u8; 64];
        assert_eq!(waiting.read(&mut buf).await.unwrap_or(0), 0, "closed");
        let _entered = entered.acquire().await.unwrap();
        // Now all CAP hold a request: the next one is refused.
        let refused = read_all(TcpStream::connect(address).await.unwrap()).await;
        assert!(refused.starts_with("HTTP/1.1 503 "), "{refused}");
        assert!(refused.contains("api.max_connections"), "{refused}");
        // The held requests are answered.
        release.notify_waiters();
        holding.push(newcomer);
        for stream in holding {
            let mut stream = stream;
            let mut answer = vec![0u8; 256];
            let n = stream.read(&mut answer).await.unwrap();
            let answer = String::from_utf8_lossy(&answer[..n]);
            assert!(answer.starts_with("HTTP/1.1 200 "), "{answer}");
        }
        stop.send(()).unwrap();
        server.await.unwrap().unwrap();
    }

    #[test]
    fn only_per_connection_errors_are_retried_at_once() {
        assert!(only_that_connection(&ErrorKind::ConnectionAborted.into()));
        let emfile = std::io::Error::from_raw_os_error(libc::EMFILE);
        assert!(!only_that_connection(&emfile));
    }
}
