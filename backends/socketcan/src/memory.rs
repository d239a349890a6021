//! An in-process CAN bus: every frame an endpoint sends is received by every other endpoint, as
//! on a real bus (where SocketCAN does not hand a socket back its own frames). It lets the bus
//! task and the drive emulator talk on tokio's paused clock, so their timing — the keepalive
//! period, how soon a silent drive is stopped — is tested exactly, without a kernel's vcan.
//! Every frame is also kept with the (tokio) time it was sent, for the tests to read back.

use crate::link::{Incoming, Transport};
use crate::protocol::RawFrame;
use std::io;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;
use tokio::time::Instant;

/// Frames in flight per endpoint before a slow reader skips some (as a real receive queue drops).
const CAPACITY: usize = 4096;

/// One frame on the bus: who sent it, when, and the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sent {
    pub from: usize,
    pub at: Instant,
    pub frame: RawFrame,
}

/// The bus; [`MemoryBus::endpoint`] attaches a device to it.
#[derive(Debug, Clone)]
pub struct MemoryBus {
    name: String,
    frames: broadcast::Sender<Sent>,
    next: Arc<AtomicUsize>,
    history: Arc<Mutex<Vec<Sent>>>,
}

impl MemoryBus {
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            frames: broadcast::channel(CAPACITY).0,
            next: Arc::new(AtomicUsize::new(0)),
            history: Arc::default(),
        }
    }

    /// A new device on the bus, with an id of its own (the [`Sent::from`] of its frames).
    pub fn endpoint(&self) -> MemoryLink {
        MemoryLink {
            id: self.next.fetch_add(1, Ordering::Relaxed),
            bus: self.clone(),
            rx: tokio::sync::Mutex::new(self.frames.subscribe()),
        }
    }

    /// Every frame sent so far, in order.
    pub fn history(&self) -> Vec<Sent> {
        self.history.lock().map(|h| h.clone()).unwrap_or_default()
    }
}

/// One device's connection to a [`MemoryBus`].
#[derive(Debug)]
pub struct MemoryLink {
    id: usize,
    bus: MemoryBus,
    rx: tokio::sync::Mutex<broadcast::Receiver<Sent>>,
}

impl MemoryLink {
    /// This endpoint's id, as in [`Sent::from`].
    pub fn id(&self) -> usize {
        self.id
    }
}

impl Transport for MemoryLink {
    fn iface(&self) -> &str {
        &self.bus.name
    }

    async fn send(&self, frame: &RawFrame) -> io::Result<()> {
        let sent = Sent {
            from: self.id,
            at: Instant::now(),
            frame: *frame,
        };
        if let Ok(mut history) = self.bus.history.lock() {
            history.push(sent);
        }
        // No receiver is not an error: a frame nobody hears is lost on a real bus too.
        let _ = self.bus.frames.send(sent);
        Ok(())
    }

    async fn recv(&self) -> io::Result<Incoming> {
        let mut rx = self.rx.lock().await;
        loop {
            match rx.recv().await {
                Ok(sent) if sent.from != self.id => return Ok(Incoming::Frame(sent.frame)),
                Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => {}
                Err(broadcast::error::RecvError::Closed) => {
                    return Err(io::Error::new(io::ErrorKind::NotConnected, "bus closed"));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn a_frame_reaches_every_other_endpoint_but_not_its_sender() {
        let bus = MemoryBus::new("mem0");
        let (a, b, c) = (bus.endpoint(), bus.endpoint(), bus.endpoint());
        let frame = RawFrame::data(0x0C, &[1, 2]);
        a.send(&frame).await.unwrap();
        for other in [&b, &c] {
            assert_eq!(other.recv().await.unwrap(), Incoming::Frame(frame));
        }
        let own = tokio::time::timeout(std::time::Duration::from_millis(10), a.recv()).await;
        assert!(own.is_err(), "the sender heard itself: {own:?}");
        assert_eq!(bus.history().len(), 1);
        assert_eq!(bus.history()[0].from, a.id());
    }
}
