//! Microswitch bumpers on GPIO lines through the GPIO character device (`/dev/gpiochipN`), with
//! both-edge events so a press reaches the watchdog as it happens instead of at the next sample.
//!
//! The device side only turns kernel line events into [`Edge`]s on a channel (one task per line);
//! [`GpioBumpers`] debounces whatever arrives there with [`Debouncer`], so tests feed it edges
//! without hardware.

use bedside_runtime::hal::{BumperState, Bumpers, DeviceRole, ErrorKind, HalError, HalResult};
use futures_util::StreamExt;
use gpio_cdev::{AsyncLineEventHandle, Chip, EventRequestFlags, EventType, LineRequestFlags};
use std::path::Path;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio::time::{Duration, Instant};

use crate::BACKEND;
use crate::debounce::{Debouncer, closed_at};

/// A switch changed level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Edge {
    /// Index into the configured lines (the bit in [`BumperState::closed_mask`]).
    pub switch: usize,
    pub closed: bool,
}

/// Debounced bumpers fed by an edge channel.
pub struct GpioBumpers {
    edges: mpsc::Receiver<HalResult<Edge>>,
    debouncer: Debouncer,
    last_returned: BumperState,
    /// The per-line event tasks; stopped with the bumpers.
    tasks: Vec<JoinHandle<()>>,
}

impl GpioBumpers {
    /// Bumpers over an edge channel; `initial` is each switch's level when it was opened.
    pub fn from_edges(
        edges: mpsc::Receiver<HalResult<Edge>>,
        initial: &[bool],
        release_after: Duration,
    ) -> Self {
        let debouncer = Debouncer::new(initial, release_after, Instant::now());
        Self {
            edges,
            last_returned: debouncer.state(),
            debouncer,
            tasks: Vec::new(),
        }
    }

    fn apply(&mut self, item: Option<HalResult<Edge>>) -> HalResult<()> {
        match item {
            Some(Ok(edge)) => {
                self.debouncer
                    .edge(edge.switch, edge.closed, Instant::now());
                Ok(())
            }
            Some(Err(e)) => Err(e),
            None => Err(HalError::new(
                DeviceRole::Bumpers,
                BACKEND,
                ErrorKind::NotConnected,
                "the bumper line events stopped",
            )),
        }
    }

    /// Takes every edge already queued.
    fn drain(&mut self) -> HalResult<()> {
        loop {
            match self.edges.try_recv() {
                Ok(item) => self.apply(Some(item))?,
                Err(mpsc::error::TryRecvError::Empty) => return Ok(()),
                Err(mpsc::error::TryRecvError::Disconnected) => return self.apply(None),
            }
        }
    }
}

#[async_trait::async_trait]
impl Bumpers for GpioBumpers {
    async fn state(&mut self) -> HalResult<BumperState> {
        self.drain()?;
        self.debouncer.settle(Instant::now());
        self.last_returned = self.debouncer.state();
        Ok(self.last_returned)
    }

    async fn next_change(&mut self) -> HalResult<BumperState> {
        loop {
            self.drain()?;
            self.debouncer.settle(Instant::now());
            let now = self.debouncer.state();
            if now != self.last_returned {
                self.last_returned = now;
                return Ok(now);
            }
            let deadline = self.debouncer.next_deadline();
            tokio::select! {
                item = self.edges.recv() => self.apply(item)?,
                _ = tokio::time::sleep_until(deadline.unwrap_or_else(Instant::now)), if deadline.is_some() => {}
            }
        }
    }
}

impl Drop for GpioBumpers {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}

fn gpio_error(what: String, e: gpio_cdev::Error) -> HalError {
    HalError::new(
        DeviceRole::Bumpers,
        BACKEND,
        ErrorKind::Io,
        format!("{what}: {e}"),
    )
}

/// Requests `lines` of `chip` for both-edge events and starts a task per line forwarding its
/// edges. Must run inside a tokio runtime.
pub fn open(
    chip_path: &Path,
    lines: &[u32],
    active_low: bool,
    release_after: Duration,
) -> HalResult<GpioBumpers> {
    let shown = chip_path.display().to_string();
    if !chip_path.exists() {
        return Err(HalError::new(
            DeviceRole::Bumpers,
            BACKEND,
            ErrorKind::NotConnected,
            format!("{shown} does not exist: wrong gpio_chip?"),
        ));
    }
    let mut chip = Chip::new(chip_path).map_err(|e| gpio_error(shown.clone(), e))?;
    let (tx, rx) = mpsc::channel(64);
    let mut initial = Vec::with_capacity(lines.len());
    let mut streams = Vec::with_capacity(lines.len());
    for &offset in lines {
        let what = format!("{shown} line {offset}");
        let handle = chip
            .get_line(offset)
            .and_then(|line| {
                line.events(
                    LineRequestFlags::INPUT,
                    EventRequestFlags::BOTH_EDGES,
                    "bedside-bumper",
                )
            })
            .map_err(|e| gpio_error(what.clone(), e))?;
        let level = handle
            .get_value()
            .map_err(|e| gpio_error(what.clone(), e))?;
        initial.push(closed_at(level != 0, active_low));
        streams.push((
            what.clone(),
            AsyncLineEventHandle::new(handle).map_err(|e| gpio_error(what, e))?,
        ));
    }
    let mut bumpers = GpioBumpers::from_edges(rx, &initial, release_after);
    for (switch, (what, mut stream)) in streams.into_iter().enumerate() {
        let tx = tx.clone();
        bumpers.tasks.push(tokio::spawn(async move {
            while let Some(event) = stream.next().await {
                let item = event
                    .map(|ev| Edge {
                        switch,
                        closed: closed_at(ev.event_type() == EventType::RisingEdge, active_low),
                    })
                    .map_err(|e| gpio_error(what.clone(), e));
                let failed = item.is_err();
                if tx.send(item).await.is_err() || failed {
                    return;
                }
            }
        }));
    }
    Ok(bumpers)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bumpers(initial: &[bool]) -> (mpsc::Sender<HalResult<Edge>>, GpioBumpers) {
        let (tx, rx) = mpsc::channel(16);
        (
            tx,
            GpioBumpers::from_edges(rx, initial, Duration::from_millis(20)),
        )
    }

    #[tokio::test(start_paused = true)]
    async fn a_press_is_seen_at_its_edge_and_a_bouncy_release_after_the_quiet_time() {
        let (tx, mut b) = bumpers(&[false, false, false]);
        assert_eq!(b.state().await.unwrap().closed_mask, 0);
        tx.send(Ok(Edge {
            switch: 2,
            closed: true,
        }))
        .await
        .unwrap();
        let pressed_at = Instant::now();
        assert_eq!(b.next_change().await.unwrap().closed_mask, 0b100);
        assert_eq!(
            Instant::now(),
            pressed_at,
            "a press must not wait for the debounce time"
        );
        // Bounce on release.
        for closed in [false, true, false] {
            tx.send(Ok(Edge { switch: 2, closed })).await.unwrap();
        }
        let released_from = Instant::now();
        assert_eq!(b.next_change().await.unwrap().closed_mask, 0);
        assert_eq!(Instant::now() - released_from, Duration::from_millis(20));
    }

    #[tokio::test(start_paused = true)]
    async fn switches_closed_at_open_are_reported_closed() {
        let (_tx, mut b) = bumpers(&[false, true]);
        assert_eq!(b.state().await.unwrap().closed_mask, 0b10);
    }

    #[tokio::test(start_paused = true)]
    async fn a_line_error_or_a_vanished_chip_is_a_typed_error() {
        let (tx, mut b) = bumpers(&[false]);
        tx.send(Err(HalError::new(
            DeviceRole::Bumpers,
            BACKEND,
            ErrorKind::Io,
            "line 5: EIO",
        )))
        .await
        .unwrap();
        assert_eq!(b.next_change().await.unwrap_err().kind, ErrorKind::Io);
        drop(tx);
        let err = b.next_change().await.unwrap_err();
        assert_eq!(err.kind, ErrorKind::NotConnected);
        assert_eq!(err.role, DeviceRole::Bumpers);
    }

    #[tokio::test]
    async fn a_missing_gpio_chip_is_not_connected() {
        let dir = tempfile::tempdir().unwrap();
        let err = open(
            &dir.path().join("gpiochip9"),
            &[5],
            true,
            Duration::from_millis(20),
        )
        .err()
        .unwrap();
        assert_eq!(err.kind, ErrorKind::NotConnected);
        assert!(err.message.contains("gpiochip9"), "{err}");
    }
}
