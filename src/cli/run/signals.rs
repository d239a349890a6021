//! SIGINT and SIGTERM for `bedside run`, listened for from the moment they are set up.
//!
//! `tokio::signal::ctrl_c()` and a `signal()` made inside a future register their handler only
//! when first polled. In `run`'s event loop that poll could come after the robot had already
//! started moving: `select!` polls its branches in random order and stops at the first ready
//! one, and at startup the mission events are ready. A SIGTERM in that window (systemd stopping
//! the unit during startup; `tests/shutdown.rs` caught it on a loaded host) took the default
//! action and killed the process without the runtime's own motor stop. So the handlers are
//! installed before the robot starts, and only *waited on* in the loop.

use tokio::signal::unix::{Signal, SignalKind, signal};

/// The two signals that stop a running robot.
pub struct ShutdownSignals {
    interrupt: Signal,
    terminate: Signal,
}

impl ShutdownSignals {
    /// Installs both handlers now (inside a tokio runtime). From here on neither signal has its
    /// default, process-killing action.
    pub fn listen() -> std::io::Result<Self> {
        Ok(Self {
            interrupt: signal(SignalKind::interrupt())?,
            terminate: signal(SignalKind::terminate())?,
        })
    }

    /// The name of the first signal received since [`ShutdownSignals::listen`]. Cancel-safe: a
    /// signal that arrives while nobody waits is kept for the next call.
    pub async fn recv(&mut self) -> &'static str {
        tokio::select! {
            _ = self.interrupt.recv() => "SIGINT",
            _ = self.terminate.recv() => "SIGTERM",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A SIGTERM delivered after `listen` but before anyone waits — the window the lazy handler
    /// left open — is received, not fatal: without the handler this test binary would die of it.
    #[tokio::test]
    async fn a_signal_before_the_first_wait_is_received() {
        let mut signals = ShutdownSignals::listen().expect("handlers install");
        let sent = std::process::Command::new("kill")
            .args(["-TERM", &std::process::id().to_string()])
            .status()
            .expect("kill runs");
        assert!(sent.success());
        let name = tokio::time::timeout(std::time::Duration::from_secs(10), signals.recv())
            .await
            .expect("the signal was kept for the first wait");
        assert_eq!(name, "SIGTERM");
    }
}
