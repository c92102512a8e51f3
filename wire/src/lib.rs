//! morphlink-wire: the MAVLink wire layer the service (`morphlink serve`)
//! and the SITL (`morphlink-sitl`) share, so that both read and write the
//! same bytes the same way and the service does not link the simulator.
//!
//! - [`frame`]: MAVLink 1 / 2 frames found in streams and datagrams, CRC
//!   checked, every defect reported with what it was; MAVLink 2 encoding.
//! - [`endpoint`]: endpoint strings as MAVLink tools write them
//!   (`udpin:`, `udpout:`, `tcpin:`, `tcpout:`, `serial:`).
//! - [`payload`]: typed views of raw payloads the dialect cannot parse (an
//!   unknown MAV_CMD, an item with an unknown frame), with named offsets,
//!   and the raw COMMAND_ACK that answers them.
//! - [`text`]: fixed-size MAVLink strings (`name10`, STATUSTEXT chunks).
//! - [`realtime`]: opt-in `SCHED_FIFO` for processes that run a control
//!   cycle.
//!
//! The `mavlink` crate gives the message definitions, CRCs and payload
//! parsing; framing is ours so unparseable frames still reach the caller
//! with their sender.

pub mod endpoint;
pub mod frame;
pub mod payload;
pub mod realtime;
pub mod text;

pub use endpoint::{Endpoint, EndpointError};
pub use frame::{Frame, FrameParser, Parsed, RawFrame, Unparsed};
