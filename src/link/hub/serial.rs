//! `serial:DEVICE:BAUD` links: the flight controller on a UART, as
//! companion computers are wired (INTERFACES.md §1).
//!
//! On `tokio-serial` (serialport + mio): the serial crate rust-mavlink's
//! own serial transport uses, already in our dependency tree through
//! mavlink-core; built without libudev (no port enumeration is needed).
//! The port is opened raw (8N1, no flow control); MAVLink frames are
//! parsed from the byte stream as on TCP. A serial line has one peer, the
//! device itself; if it fails (unplugged, pty closed) the link ends and says
//! why, like a TCP connection that went away.

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::sync::mpsc;
use tokio_serial::{SerialPortBuilderExt, SerialStream};

use super::shared::LinkShared;
use super::stream::pump;
use super::{LinkError, Outgoing};

/// The address the serial line's one peer is known by (peer tables key
/// peers by address; a UART has none).
const SERIAL_PEER: SocketAddr =
    SocketAddr::new(std::net::IpAddr::V4(std::net::Ipv4Addr::UNSPECIFIED), 0);

/// Open `device` at `baud`, raw 8N1.
pub(super) fn open(device: &str, baud: u32, endpoint: &str) -> Result<SerialStream, LinkError> {
    tokio_serial::new(device, baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(tokio_serial::FlowControl::None)
        .open_native_async()
        .map_err(|e| LinkError::SerialOpen {
            endpoint: endpoint.to_string(),
            message: e.to_string(),
        })
}

/// Carry frames both ways until the line fails or the hub closes.
pub(super) async fn run(
    stream: SerialStream,
    shared: Arc<LinkShared>,
    mut cmds: mpsc::Receiver<Outgoing>,
) {
    let idx = shared.add_fixed(SERIAL_PEER, !shared.strict());
    let (rd, wr) = tokio::io::split(stream);
    pump(rd, wr, &shared, &mut cmds, idx, "serial").await;
    shared.remove_peer(idx);
}
