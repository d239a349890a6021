//! The signals that end `bedside run`, listened for from the moment they are set up.
//!
//! Every signal whose default action would end the process while the motors run is caught here
//! and ends the run the same way — motors stopped first, then the actors, then the report:
//!
//! * SIGINT (Ctrl-C) and SIGTERM (`kill`, systemd's stop);
//! * SIGHUP: the terminal that started the run was closed (the Quick start's terminal 1);
//! * SIGQUIT (Ctrl-\): its default action dumps core, which would leave the drives holding
//!   their last command until their own watchdogs notice.
//!
//! SIGPIPE is not among them: the Rust runtime sets it to "ignore" before `main`, so a write to
//! a closed stdout (`bedside run | head -1`) fails with `EPIPE` instead of killing the process;
//! `say!` drops that error and the run goes on to its normal end (`tests/shutdown.rs` checks).
//! SIGKILL cannot be caught; the systemd unit's `ExecStopPost` covers it.
//!
//! `tokio::signal::ctrl_c()` and a `signal()` made inside a future register their handler only
//! when first polled. In `run`'s event loop that poll could come after the robot had already
//! started moving: `select!` polls its branches in random order and stops at the first ready
//! one, and at startup the mission events are ready. A SIGTERM in that window (systemd stopping
//! the unit during startup; `tests/shutdown.rs` caught it on a loaded host) took the default
//! action and killed the process without the runtime's own motor stop. So the handlers are
//! installed before the robot starts, and only *waited on* in the loop.

use tokio::signal::unix::{Signal, SignalKind, signal};

/// A signal that stops the run: its name for the output, its number to install the handler.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stopping {
    pub name: &'static str,
    pub number: i32,
}

/// The signals that stop a running robot, in the order they are checked.
const STOPPING: [Stopping; 4] = [
    Stopping {
        name: "SIGINT",
        number: libc::SIGINT,
    },
    Stopping {
        name: "SIGTERM",
        number: libc::SIGTERM,
    },
    Stopping {
        name: "SIGHUP",
        number: libc::SIGHUP,
    },
    Stopping {
        name: "SIGQUIT",
        number: libc::SIGQUIT,
    },
];

/// The installed handlers of every signal in [`STOPPING`].
pub struct ShutdownSignals {
    handlers: Vec<(Stopping, Signal)>,
}

impl ShutdownSignals {
    /// Installs every handler now (inside a tokio runtime). From here on none of these signals
    /// has its default, process-killing action.
    pub fn listen() -> std::io::Result<Self> {
        let handlers = STOPPING
            .iter()
            .map(|s| Ok((*s, signal(SignalKind::from_raw(s.number))?)))
            .collect::<std::io::Result<_>>()?;
        Ok(Self { handlers })
    }

    /// The names of the signals listened for, for messages.
    pub fn names() -> String {
        let names: Vec<_> = STOPPING.iter().map(|s| s.name).collect();
        names.join(", ")
    }

    /// The first signal received since [`ShutdownSignals::listen`]. Cancel-safe: a signal that
    /// arrives while nobody waits is kept for the next call.
    pub async fn recv(&mut self) -> Stopping {
        let waits = self.handlers.iter_mut().map(|(stopping, handler)| {
            let stopping = *stopping;
            Box::pin(async move {
                handler.recv().await;
                stopping
            })
        });
        futures_util::future::select_all(waits).await.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each signal delivered after `listen` but before anyone waits — the window the lazy handler
    /// left open — is received, not fatal: without the handler this test binary would die of it.
    #[tokio::test]
    async fn every_stopping_signal_before_the_first_wait_is_received() {
        let mut signals = ShutdownSignals::listen().expect("handlers install");
        for expected in STOPPING {
            let sent = std::process::Command::new("kill")
                .args([
                    format!("-{}", expected.number),
                    std::process::id().to_string(),
                ])
                .status()
                .expect("kill runs");
            assert!(sent.success());
            let got = tokio::time::timeout(std::time::Duration::from_secs(10), signals.recv())
                .await
                .expect("the signal was kept for the first wait");
            assert_eq!(got, expected);
        }
    }
}
