//! MAVLink links: endpoints (`udpin:`, `udpout:`, `tcpin:`, `tcpout:`,
//! `serial:`), one tokio task per link with its own peer table, framing of
//! MAVLink 1 and 2 with per-link counters, raw forwarding and `.tlog`
//! logging.
//!
//! The `mavlink` crate is used for message definitions, CRCs and payload
//! parsing only; sockets and peers are ours so that several ground
//! stations can be served at once and unparseable frames still reach the
//! service with their sender.

pub mod endpoint;
pub mod frame;
pub mod hub;
pub mod peers;
pub mod signing;
pub mod tlog;

pub use endpoint::{Endpoint, EndpointError};
pub use frame::{Frame, FrameParser, Parsed, RawFrame, Unparsed};
pub use hub::{LinkError, LinkEvent, LinkHub, LinkId, LinkStats, PeerId, Target};
pub use peers::PeerPolicy;
pub use signing::{Signing, SigningStore};
pub use tlog::{TlogError, TlogRecord, TlogWriter};
