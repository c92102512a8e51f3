//! Mission items between the wire (MISSION_ITEM_INT, legacy MISSION_ITEM)
//! and [`MissionItem`], through the mission module's scalings.

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionType, MISSION_COUNT_DATA, MISSION_ITEM_DATA,
    MISSION_ITEM_INT_DATA,
};
use num_traits::FromPrimitive;

use super::MissionProtocolError;
use crate::mission::{MissionItem, MissionItemFloat, MissionItemInt};

/// MISSION_COUNT: `count` items of `mission_type` to `target` (system,
/// component); `opaque_id` names the plan (0: unknown).
pub fn mission_count(
    count: u16,
    target: (u8, u8),
    mission_type: MavMissionType,
    opaque_id: u32,
) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count,
        target_system: target.0,
        target_component: target.1,
        mission_type,
        opaque_id,
    })
}

/// A MISSION_ITEM_INT as a [`MissionItem`], through the mission module's
/// one copy of the wire scalings (degrees·1e7 in every global frame — QGC's
/// frame 3 included —, metres·1e4 in local frames).
pub fn item_from_int(d: &MISSION_ITEM_INT_DATA) -> MissionItem {
    MissionItem::from_item_int(&MissionItemInt {
        seq: d.seq,
        frame: d.frame as u8,
        command: d.command as u16,
        current: d.current,
        autocontinue: d.autocontinue,
        param1: d.param1,
        param2: d.param2,
        param3: d.param3,
        param4: d.param4,
        x: d.x,
        y: d.y,
        z: d.z,
    })
}

/// A legacy MISSION_ITEM (float x/y: degrees or metres) as a [`MissionItem`].
pub fn item_from_legacy(d: &MISSION_ITEM_DATA) -> MissionItem {
    MissionItem::from_item_float(&MissionItemFloat {
        seq: d.seq,
        frame: d.frame as u8,
        command: d.command as u16,
        current: d.current,
        autocontinue: d.autocontinue,
        param1: d.param1,
        param2: d.param2,
        param3: d.param3,
        param4: d.param4,
        x: d.x,
        y: d.y,
        z: d.z,
    })
}

/// A [`MissionItem`] as MISSION_ITEM_INT addressed to a ground station.
pub fn item_to_int(
    it: &MissionItem,
    target_system: u8,
    target_component: u8,
) -> Result<MISSION_ITEM_INT_DATA, MissionProtocolError> {
    let command = MavCmd::from_u16(it.command).ok_or(MissionProtocolError::Unrepresentable {
        seq: it.seq,
        what: format!("command {}", it.command),
    })?;
    let frame = MavFrame::from_u8(it.frame).ok_or(MissionProtocolError::Unrepresentable {
        seq: it.seq,
        what: format!("frame {}", it.frame),
    })?;
    let w = it
        .to_item_int()
        .map_err(|e| MissionProtocolError::Unrepresentable {
            seq: it.seq,
            what: e.reason(),
        })?;
    Ok(MISSION_ITEM_INT_DATA {
        param1: w.param1,
        param2: w.param2,
        param3: w.param3,
        param4: w.param4,
        x: w.x,
        y: w.y,
        z: w.z,
        seq: w.seq,
        command,
        target_system,
        target_component,
        frame,
        current: w.current,
        autocontinue: w.autocontinue,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}
