//! The socket: [`RawFrame`]s in and out of a SocketCAN interface through the `socketcan` crate's
//! tokio socket, each one written to the `--can-log` when there is one. Shared by the backend and
//! the emulator.

use crate::candump::{CAN_ERR_FLAG, CanLog};
use crate::protocol::RawFrame;
use socketcan::tokio::CanSocket;
use socketcan::{CanFrame, EmbeddedFrame, Frame, SocketOptions};
use std::io;
use std::sync::Arc;
use std::time::Duration;

/// A write that cannot be queued for this long fails: on a real bus a full transmit queue means
/// nobody acknowledges (unplugged, wrong bit rate), and waiting on it would hang the backend.
const WRITE_TIMEOUT: Duration = Duration::from_millis(100);

/// A CAN bus as the backend and the emulator use it: frames out, frames (and error frames) in.
/// [`Link`] is a SocketCAN interface; [`crate::memory::MemoryBus`] is an in-process bus, so
/// the bus task and the emulator run on tokio's paused clock in unit tests.
pub trait Transport: Send + Sync + 'static {
    /// The interface's name, for messages.
    fn iface(&self) -> &str;

    /// Sends one frame; fails rather than waiting forever on a full transmit queue.
    fn send(&self, frame: &RawFrame) -> impl Future<Output = io::Result<()>> + Send;

    /// The next frame. Must be cancel-safe: a dropped call loses no frame.
    fn recv(&self) -> impl Future<Output = io::Result<Incoming>> + Send;
}

impl Transport for Link {
    fn iface(&self) -> &str {
        Link::iface(self)
    }

    fn send(&self, frame: &RawFrame) -> impl Future<Output = io::Result<()>> + Send {
        Link::send(self, frame)
    }

    fn recv(&self) -> impl Future<Output = io::Result<Incoming>> + Send {
        Link::recv(self)
    }
}

/// What came off the bus.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    Frame(RawFrame),
    /// An error frame from the controller: its class bits and data, decoded.
    BusError(BusError),
}

/// A CAN error frame's meaning for the robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusError {
    /// Why the robot must stop (bus-off, error-passive, no ack, transmit timeout), or `None` for
    /// a condition the controller rides out (a warning level, a lost arbitration, a restart).
    pub fatal: Option<String>,
    /// The `socketcan` crate's description, for the log.
    pub description: String,
}

// Error classes and controller status bits of `linux/can/error.h`.
const CAN_ERR_TX_TIMEOUT: u32 = 0x0001;
const CAN_ERR_CRTL: u32 = 0x0004;
const CAN_ERR_ACK: u32 = 0x0020;
const CAN_ERR_BUSOFF: u32 = 0x0040;
const CAN_ERR_CRTL_RX_PASSIVE: u8 = 0x10;
const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;

/// Which error-frame conditions stop the robot. Pure, so each class is unit-tested.
pub fn fatal_bus_condition(class_bits: u32, data: &[u8]) -> Option<String> {
    let controller = data.get(1).copied().unwrap_or(0);
    let mut reasons = Vec::new();
    if class_bits & CAN_ERR_BUSOFF != 0 {
        reasons.push("bus-off");
    }
    if class_bits & CAN_ERR_ACK != 0 {
        reasons.push("no acknowledgement (no drive on the bus, or a wrong bit rate)");
    }
    if class_bits & CAN_ERR_TX_TIMEOUT != 0 {
        reasons.push("transmit timeout");
    }
    if class_bits & CAN_ERR_CRTL != 0
        && controller & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE) != 0
    {
        reasons.push("error-passive");
    }
    (!reasons.is_empty()).then(|| reasons.join(", "))
}

/// An open interface.
#[derive(Debug)]
pub struct Link {
    socket: CanSocket,
    iface: String,
    log: Option<Arc<CanLog>>,
}

impl Link {
    /// Opens `iface` and asks for every error frame (bus-off, error-passive and no-ack among them).
    pub fn open(iface: &str, log: Option<Arc<CanLog>>) -> io::Result<Self> {
        let socket = CanSocket::open(iface)?;
        socket.set_error_filter_accept_all()?;
        Ok(Self {
            socket,
            iface: iface.to_string(),
            log,
        })
    }

    pub fn iface(&self) -> &str {
        &self.iface
    }

    pub async fn send(&self, frame: &RawFrame) -> io::Result<()> {
        let socket_frame = to_socket(frame)?;
        match tokio::time::timeout(WRITE_TIMEOUT, self.socket.write_frame(socket_frame)).await {
            Ok(result) => result?,
            Err(_) => {
                return Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    format!(
                        "transmit queue of {} full for {} ms",
                        self.iface,
                        WRITE_TIMEOUT.as_millis()
                    ),
                ));
            }
        }
        self.record(frame);
        Ok(())
    }

    /// Sends without waiting (for `Drop`, where nothing can be awaited).
    pub fn try_send(&self, frame: &RawFrame) -> io::Result<()> {
        self.socket.try_write_frame(to_socket(frame)?)?;
        self.record(frame);
        Ok(())
    }

    /// The next frame. Cancel-safe: it waits on readiness, so a dropped call loses no frame.
    pub async fn recv(&self) -> io::Result<Incoming> {
        let frame = self.socket.read_frame().await?;
        let (raw, incoming) = match frame {
            CanFrame::Data(d) => {
                let raw = RawFrame {
                    id: d.raw_id(),
                    extended: d.is_extended(),
                    ..RawFrame::data(0, d.data())
                };
                (raw, Incoming::Frame(raw))
            }
            CanFrame::Remote(r) => {
                let raw = RawFrame {
                    extended: r.is_extended(),
                    ..RawFrame::remote(r.raw_id(), r.dlc().min(8) as u8)
                };
                (raw, Incoming::Frame(raw))
            }
            CanFrame::Error(e) => {
                let bits = e.error_bits();
                let raw = RawFrame {
                    extended: true,
                    ..RawFrame::data(bits | CAN_ERR_FLAG, e.data())
                };
                let fatal = fatal_bus_condition(bits, e.data());
                let description = e.into_error().to_string();
                (raw, Incoming::BusError(BusError { fatal, description }))
            }
        };
        self.record(&raw);
        Ok(incoming)
    }

    fn record(&self, frame: &RawFrame) {
        if let Some(log) = &self.log {
            log.record(frame);
        }
    }
}

fn to_socket(frame: &RawFrame) -> io::Result<CanFrame> {
    let made = if frame.remote {
        CanFrame::remote_from_raw_id(frame.id, usize::from(frame.len.min(8)))
    } else {
        CanFrame::from_raw_id(frame.id, frame.payload())
    };
    made.ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("frame id {:#x} cannot be sent", frame.id),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_off_no_ack_and_error_passive_are_fatal_warnings_are_not() {
        assert_eq!(
            fatal_bus_condition(CAN_ERR_BUSOFF, &[0; 8]).unwrap(),
            "bus-off"
        );
        assert!(
            fatal_bus_condition(CAN_ERR_ACK, &[0; 8])
                .unwrap()
                .starts_with("no acknowledgement")
        );
        let passive = [0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0];
        assert_eq!(
            fatal_bus_condition(CAN_ERR_CRTL, &passive).unwrap(),
            "error-passive"
        );
        // A warning level (0x08 = TX_WARNING), a lost arbitration (0x02), a restart (0x100).
        let warning = [0, 0x08, 0, 0, 0, 0, 0, 0];
        assert_eq!(fatal_bus_condition(CAN_ERR_CRTL, &warning), None);
        assert_eq!(fatal_bus_condition(0x02 | 0x100, &[0; 8]), None);
        // Short data never panics.
        assert_eq!(fatal_bus_condition(CAN_ERR_CRTL, &[]), None);
    }
}
