//! The connection slots of `api.max_connections`, and which connection gives its slot up when a
//! new one arrives at the cap.
//!
//! A connection *holds a request* from the moment the last byte of a request's body has arrived
//! until the last byte of its answer has been written (hyper drops the answer's body then). At
//! any other moment — nothing sent yet, half-sent headers, a half-sent body, kept alive and idle
//! after an answer — it is only *waiting*, and waiting costs the server nothing but the slot.
//!
//! At the cap the server closes the oldest waiting connection and serves the newcomer (`serve.rs`),
//! rather than refusing the newcomer: otherwise any local process holding `max_connections`
//! half-sent requests, reopened as the header timeout closes them, locks every client out — the
//! emergency stop included (issue 25, item 9: 4 of 4 `bedside estop` failed that way). A request
//! that arrives whole in a millisecond is then always served: to close it, 63 (with the default
//! cap) newer connections would have to arrive before its few bytes are read. Only when every
//! slot holds a request — real work, each bounded by its own timeouts, or a status stream (fewer
//! than the cap, `api.max_status_streams`) — is the newcomer refused with 503.

use hyper::body::{Body, Frame, SizeHint};
use std::collections::BTreeMap;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::task::{Context, Poll};
use tokio::task::AbortHandle;

/// How many requests a connection holds (HTTP/1: at most one at a time, but hyper may read the
/// next head while the last answer's body is still being dropped).
#[derive(Debug, Default)]
pub struct Held(AtomicUsize);

impl Held {
    fn count(&self) -> usize {
        self.0.load(Ordering::Acquire)
    }
}

/// One request on its way through a connection: counted in the connection's [`Held`] once its
/// body is in, until both its body and its answer's body are dropped.
#[derive(Debug)]
pub struct InHand {
    held: Arc<Held>,
    counted: AtomicBool,
}

impl InHand {
    pub fn new(held: &Arc<Held>) -> Arc<InHand> {
        Arc::new(InHand {
            held: held.clone(),
            counted: AtomicBool::new(false),
        })
    }

    /// The request has arrived whole.
    fn arrived(&self) {
        if !self.counted.swap(true, Ordering::AcqRel) {
            self.held.0.fetch_add(1, Ordering::AcqRel);
        }
    }
}

impl Drop for InHand {
    fn drop(&mut self) {
        if *self.counted.get_mut() {
            self.held.0.fetch_sub(1, Ordering::AcqRel);
        }
    }
}

/// A request's body that marks its request [`InHand::arrived`] at its end (at once for none).
pub struct Arriving<B> {
    inner: B,
    request: Arc<InHand>,
}

impl<B: Body> Arriving<B> {
    pub fn new(inner: B, request: Arc<InHand>) -> Self {
        if inner.is_end_stream() {
            request.arrived();
        }
        Arriving { inner, request }
    }
}

impl<B: Body + Unpin> Body for Arriving<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<B::Data>, B::Error>>> {
        let polled = Pin::new(&mut self.inner).poll_frame(cx);
        match &polled {
            Poll::Ready(None) => self.request.arrived(),
            Poll::Ready(Some(Ok(_))) if self.inner.is_end_stream() => self.request.arrived(),
            _ => {}
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// An answer's body that keeps its request in hand until hyper has written it and drops it.
pub struct Answering<B> {
    inner: B,
    _request: Arc<InHand>,
}

impl<B> Answering<B> {
    pub fn new(inner: B, request: Arc<InHand>) -> Self {
        Answering {
            inner,
            _request: request,
        }
    }
}

impl<B: Body + Unpin> Body for Answering<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<B::Data>, B::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// One open connection: its task and the requests it holds.
#[derive(Debug)]
struct Slot {
    task: AbortHandle,
    held: Arc<Held>,
}

/// The open connections, in the order they were accepted.
#[derive(Debug, Default)]
pub struct Slots {
    next: u64,
    open: BTreeMap<u64, Slot>,
}

impl Slots {
    pub fn len(&self) -> usize {
        self.open.len()
    }

    /// A connection accepted now, served by `task`, holding what `held` counts.
    pub fn add(&mut self, task: AbortHandle, held: Arc<Held>) {
        self.open.insert(self.next, Slot { task, held });
        self.next += 1;
    }

    /// Forgets the connections whose task has ended.
    pub fn forget_ended(&mut self) {
        self.open.retain(|_, slot| !slot.task.is_finished());
    }

    /// Closes the oldest connection that holds no request, to give its slot to a newcomer;
    /// false if every one holds a request.
    pub fn close_oldest_waiting(&mut self) -> bool {
        let oldest = self
            .open
            .iter()
            .find(|(_, slot)| slot.held.count() == 0)
            .map(|(&accepted, _)| accepted);
        match oldest.and_then(|accepted| self.open.remove(&accepted)) {
            Some(slot) => {
                slot.task.abort();
                true
            }
            None => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body as AxumBody;

    fn held_by(requests: usize) -> Arc<Held> {
        Arc::new(Held(AtomicUsize::new(requests)))
    }

    #[tokio::test]
    async fn the_oldest_connection_without_a_request_is_closed_first() {
        let mut tasks = tokio::task::JoinSet::new();
        let mut slots = Slots::default();
        let mut handles = Vec::new();
        for requests in [1, 0, 0, 1] {
            let task = tasks.spawn(std::future::pending::<()>());
            handles.push(task.clone());
            slots.add(task, held_by(requests));
        }
        assert!(slots.close_oldest_waiting());
        assert_eq!(slots.len(), 3);
        // The second is closed: the first holds a request.
        tokio::task::yield_now().await;
        let ended: Vec<bool> = handles.iter().map(AbortHandle::is_finished).collect();
        assert_eq!(ended, [false, true, false, false]);
        assert!(slots.close_oldest_waiting());
        assert!(!slots.close_oldest_waiting(), "both left hold a request");
        assert_eq!(slots.len(), 2);
        tasks.abort_all();
        while tasks.join_next().await.is_some() {}
        slots.forget_ended();
        assert_eq!(slots.len(), 0);
    }

    /// A request is held from the end of its body to the drop of its answer's body; a body
    /// never read to its end never counts.
    #[tokio::test]
    async fn a_request_is_held_from_its_last_byte_to_its_answers_last_byte() {
        let held = Arc::new(Held::default());
        let request = InHand::new(&held);
        let body = Arriving::new(AxumBody::from("{\"reason\": \"x\"}"), request.clone());
        assert_eq!(held.count(), 0, "not read yet");
        let answer = Answering::new(AxumBody::from("{}"), request);
        let read = axum::body::to_bytes(AxumBody::new(body), usize::MAX)
            .await
            .unwrap();
        assert_eq!(&read[..], b"{\"reason\": \"x\"}");
        assert_eq!(held.count(), 1, "read whole, not answered");
        drop(answer);
        assert_eq!(held.count(), 0, "answered");

        // No body: held at once. A body dropped unread: never.
        let request = InHand::new(&held);
        let empty = Arriving::new(AxumBody::empty(), request.clone());
        assert_eq!(held.count(), 1);
        drop((empty, request));
        assert_eq!(held.count(), 0);
        let request = InHand::new(&held);
        drop(Arriving::new(AxumBody::from("unread"), request));
        assert_eq!(held.count(), 0);
    }
}
