//! Typed views of raw payloads: the fields a service or FC must still read
//! from a frame the dialect refused (an unknown MAV_CMD, an item with an
//! unknown frame), at named offsets, and the raw COMMAND_ACK that answers
//! such a command (the dialect cannot name its command id).
//!
//! Offsets are those of the MAVLink wire order (fields sorted by size),
//! checked against the dialect's own serialiser in the tests below.

use mavlink::MavHeader;

use crate::frame::{crc_extra, encode_v2_raw, RawFrame};

/// COMMAND_INT.
pub const COMMAND_INT_ID: u32 = 75;
/// COMMAND_LONG.
pub const COMMAND_LONG_ID: u32 = 76;
/// COMMAND_ACK.
pub const COMMAND_ACK_ID: u32 = 77;
/// MISSION_ITEM.
pub const MISSION_ITEM_ID: u32 = 39;
/// MISSION_ITEM_INT.
pub const MISSION_ITEM_INT_ID: u32 = 73;

/// The command id and target of a COMMAND_LONG or COMMAND_INT (both keep
/// them at the same offsets, after seven 4-byte parameters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandView {
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
}

impl CommandView {
    const COMMAND: usize = 28;
    const TARGET_SYSTEM: usize = 30;
    const TARGET_COMPONENT: usize = 31;
    /// COMMAND_INT's length, the longer of the two.
    const LEN: usize = 35;

    /// Read an unparsed COMMAND_LONG / COMMAND_INT; `None` for other ids.
    pub fn of(raw: &RawFrame) -> Option<CommandView> {
        Self::from_payload(raw.msg_id, &raw.payload)
    }

    /// Read a raw payload of message `msg_id` (MAVLink 2 may have trimmed
    /// its trailing zeros).
    pub fn from_payload(msg_id: u32, payload: &[u8]) -> Option<CommandView> {
        if msg_id != COMMAND_LONG_ID && msg_id != COMMAND_INT_ID {
            return None;
        }
        let p = padded::<{ Self::LEN }>(payload);
        Some(CommandView {
            command: u16::from_le_bytes([p[Self::COMMAND], p[Self::COMMAND + 1]]),
            target_system: p[Self::TARGET_SYSTEM],
            target_component: p[Self::TARGET_COMPONENT],
        })
    }
}

/// The addressing fields of a MISSION_ITEM or MISSION_ITEM_INT (both share
/// this layout after their seven 4-byte parameters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MissionItemView {
    pub seq: u16,
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
    pub frame: u8,
    pub mission_type: u8,
}

impl MissionItemView {
    const SEQ: usize = 28;
    const COMMAND: usize = 30;
    const TARGET_SYSTEM: usize = 32;
    const TARGET_COMPONENT: usize = 33;
    const FRAME: usize = 34;
    const MISSION_TYPE: usize = 37;
    const LEN: usize = 38;

    /// Read an unparsed MISSION_ITEM / MISSION_ITEM_INT; `None` for other ids.
    pub fn of(raw: &RawFrame) -> Option<MissionItemView> {
        if raw.msg_id != MISSION_ITEM_ID && raw.msg_id != MISSION_ITEM_INT_ID {
            return None;
        }
        let p = padded::<{ Self::LEN }>(&raw.payload);
        let u16_at = |i: usize| u16::from_le_bytes([p[i], p[i + 1]]);
        Some(MissionItemView {
            seq: u16_at(Self::SEQ),
            command: u16_at(Self::COMMAND),
            target_system: p[Self::TARGET_SYSTEM],
            target_component: p[Self::TARGET_COMPONENT],
            frame: p[Self::FRAME],
            mission_type: p[Self::MISSION_TYPE],
        })
    }
}

/// The fields of a COMMAND_ACK this layer writes raw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandAckView {
    pub command: u16,
    /// A MAV_RESULT value.
    pub result: u8,
    pub target_system: u8,
    pub target_component: u8,
}

impl CommandAckView {
    const COMMAND: usize = 0;
    const RESULT: usize = 2;
    const TARGET_SYSTEM: usize = 8;
    const TARGET_COMPONENT: usize = 9;
    const LEN: usize = 10;

    /// Read a raw COMMAND_ACK payload; `None` for other ids.
    pub fn from_payload(msg_id: u32, payload: &[u8]) -> Option<CommandAckView> {
        if msg_id != COMMAND_ACK_ID {
            return None;
        }
        let p = padded::<{ Self::LEN }>(payload);
        Some(CommandAckView {
            command: u16::from_le_bytes([p[Self::COMMAND], p[Self::COMMAND + 1]]),
            result: p[Self::RESULT],
            target_system: p[Self::TARGET_SYSTEM],
            target_component: p[Self::TARGET_COMPONENT],
        })
    }

    /// This ACK as a MAVLink 2 frame from `header` (every command gets an
    /// ACK, one the dialect cannot name too).
    pub fn frame(&self, header: MavHeader) -> Vec<u8> {
        let mut p = [0u8; Self::LEN];
        p[Self::COMMAND..Self::COMMAND + 2].copy_from_slice(&self.command.to_le_bytes());
        p[Self::RESULT] = self.result;
        p[Self::TARGET_SYSTEM] = self.target_system;
        p[Self::TARGET_COMPONENT] = self.target_component;
        encode_v2_raw(header, COMMAND_ACK_ID, crc_extra(COMMAND_ACK_ID), &p)
    }
}

/// `payload` zero-padded (or cut) to `N` bytes, undoing MAVLink 2's
/// trailing-zero truncation.
fn padded<const N: usize>(payload: &[u8]) -> [u8; N] {
    let mut p = [0u8; N];
    let n = payload.len().min(N);
    p[..n].copy_from_slice(&payload[..n]);
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{
        MavCmd, MavFrame, MavMessage, MavMissionType, MavResult, COMMAND_ACK_DATA,
        COMMAND_INT_DATA, COMMAND_LONG_DATA, MISSION_ITEM_INT_DATA,
    };
    use mavlink::{MavlinkVersion, Message};

    fn ser(msg: &MavMessage) -> Vec<u8> {
        let mut b = [0u8; 255];
        let n = msg.ser(MavlinkVersion::V2, &mut b);
        b[..n].to_vec()
    }

    #[test]
    fn offsets_agree_with_the_dialect() {
        let long = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            target_system: 7,
            target_component: 9,
            param7: 3.0,
            ..Default::default()
        });
        let want = CommandView {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF as u16,
            target_system: 7,
            target_component: 9,
        };
        assert_eq!(
            CommandView::from_payload(COMMAND_LONG_ID, &ser(&long)),
            Some(want)
        );
        let int = MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            target_system: 7,
            target_component: 9,
            ..Default::default()
        });
        assert_eq!(
            CommandView::from_payload(COMMAND_INT_ID, &ser(&int)),
            Some(want)
        );
        assert_eq!(CommandView::from_payload(COMMAND_ACK_ID, &[]), None);

        let item = MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            seq: 513,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: 1,
            target_component: 2,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
            ..Default::default()
        });
        let raw = RawFrame {
            version: MavlinkVersion::V2,
            header: MavHeader::default(),
            msg_id: MISSION_ITEM_INT_ID,
            payload: ser(&item),
            reason: crate::frame::Unparsed::UnknownId,
        };
        assert_eq!(
            MissionItemView::of(&raw),
            Some(MissionItemView {
                seq: 513,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT as u16,
                target_system: 1,
                target_component: 2,
                frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8,
                mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE as u8,
            })
        );
    }

    #[test]
    fn raw_ack_is_the_dialects_ack() {
        let ack = CommandAckView {
            command: MavCmd::MAV_CMD_NAV_LAND as u16,
            result: MavResult::MAV_RESULT_UNSUPPORTED as u8,
            target_system: 255,
            target_component: 190,
        };
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 4,
        };
        let theirs = crate::frame::encode_v2(
            header,
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_NAV_LAND,
                result: MavResult::MAV_RESULT_UNSUPPORTED,
                target_system: 255,
                target_component: 190,
                ..Default::default()
            }),
        );
        assert_eq!(ack.frame(header), theirs);
        let payload = &theirs[10..theirs.len() - 2];
        assert_eq!(
            CommandAckView::from_payload(COMMAND_ACK_ID, payload),
            Some(ack)
        );
    }
}
