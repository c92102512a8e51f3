//! The ground-station side of the service as sans-IO state machines: they
//! take received messages and the time, and return messages to send and
//! events for the service. No sockets, no clocks of their own: time is a
//! [`Duration`](std::time::Duration) since any fixed start the caller
//! picks.
//!
//! - [`mission_protocol`]: mission upload / download / clear / set current.
//! - [`params`]: the parameter table and the parameter protocol.
//! - [`command`]: COMMAND_LONG / COMMAND_INT retry de-duplication.

pub mod command;
pub mod mission_protocol;
pub mod params;

use mavlink::dialects::common::{MavMessage, MavSeverity, STATUSTEXT_DATA};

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

/// STATUSTEXT messages carrying `text`: one if it fits 50 bytes, else
/// MAVLink 2 chunks sharing `id` (non-zero) with rising `chunk_seq`.
pub fn status_text(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    const N: usize = 50;
    let bytes = text.as_bytes();
    let mk = |chunk: &[u8], id: u16, seq: u8| {
        let mut data = [0u8; N];
        data[..chunk.len()].copy_from_slice(chunk);
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: data.into(),
            id,
            chunk_seq: seq,
        })
    };
    if bytes.len() <= N {
        return vec![mk(bytes, 0, 0)];
    }
    let id = id.max(1);
    // A text ending exactly on a chunk boundary needs no terminator chunk:
    // the receiver stops at the first chunk shorter than 50 or at the NUL.
    bytes
        .chunks(N)
        .take(256)
        .enumerate()
        .map(|(i, c)| mk(c, id, i as u8))
        .collect()
}

/// Text of a NUL-padded MAVLink char array (lossy on bad UTF-8).
pub(crate) fn char_array_text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_status_text_is_chunked() {
        let short = status_text(MavSeverity::MAV_SEVERITY_ERROR, "item 3: bad", 7);
        assert_eq!(short.len(), 1);
        match &short[0] {
            MavMessage::STATUSTEXT(s) => {
                assert_eq!(s.id, 0);
                assert_eq!(char_array_text(&s.text[..]), "item 3: bad");
            }
            m => panic!("{m:?}"),
        }
        let text: String = "x".repeat(120);
        let long = status_text(MavSeverity::MAV_SEVERITY_ERROR, &text, 9);
        assert_eq!(long.len(), 3);
        let mut joined = String::new();
        for (i, m) in long.iter().enumerate() {
            let MavMessage::STATUSTEXT(s) = m else {
                panic!()
            };
            assert_eq!(s.id, 9);
            assert_eq!(s.chunk_seq as usize, i);
            joined.push_str(&char_array_text(&s.text[..]));
        }
        assert_eq!(joined, text);
    }
}
