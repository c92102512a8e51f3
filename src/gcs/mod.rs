//! The ground-station side of the service as sans-IO state machines: they
//! take received messages and the time, and return messages to send and
//! events for the service. No sockets, no clocks of their own: time is a
//! [`Duration`](std::time::Duration) since any fixed start the caller
//! picks.
//!
//! - [`mission_protocol`]: mission upload / download / clear / set current.
//! - [`params`]: the parameter table and the parameter protocol.
//! - [`command`]: COMMAND_LONG / COMMAND_INT retry de-duplication and
//!   parameter checks.
//! - [`item_check`]: numbers no mission item may carry.

pub mod command;
pub mod item_check;
pub mod mission_protocol;
pub mod params;
pub mod text;

use mavlink::dialects::common::MavMessage;

use crate::link::{LinkEvent, PeerId};

/// Who sent a message: the peer it came from (link and address) and the
/// sender's MAVLink system and component id. Replies go back to exactly
/// this (MAVProxy answers only messages addressed to its own ids).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Remote {
    pub peer: PeerId,
    pub system_id: u8,
    pub component_id: u8,
}

impl Remote {
    /// The sender of a received frame.
    pub fn of(event: &LinkEvent) -> Remote {
        Remote {
            peer: event.peer,
            system_id: event.header.system_id as u8,
            component_id: event.header.component_id,
        }
    }
}

/// A message to send to one remote (its target fields already set).
/// Messages without target fields (PARAM_VALUE, MISSION_CURRENT,
/// STATUSTEXT) may be broadcast by the service instead.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub to: Remote,
    pub msg: MavMessage,
}

/// What one input produced: messages to send (in order) and events for
/// the service.
#[derive(Debug, Clone, PartialEq)]
pub struct Output<E> {
    pub send: Vec<Outgoing>,
    pub events: Vec<E>,
}

impl<E> Default for Output<E> {
    fn default() -> Self {
        Self {
            send: Vec::new(),
            events: Vec::new(),
        }
    }
}

impl<E> Output<E> {
    pub fn new() -> Self {
        Self::default()
    }

    fn push(&mut self, to: Remote, msg: MavMessage) {
        self.send.push(Outgoing { to, msg });
    }

    pub fn is_empty(&self) -> bool {
        self.send.is_empty() && self.events.is_empty()
    }
}

// Char arrays live in the wire layer, shared with the SITL; the service's
// STATUSTEXT goes through `text` (ASCII only).
pub use morphlink_wire::text::char_array_text;
pub use text::{ascii, status_text, TextIds, TextSender};
