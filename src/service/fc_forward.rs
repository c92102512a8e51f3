//! Which of the flight controller's messages go on to the ground stations.
//!
//! The service is the vehicle to a ground station (system id, component 1),
//! and the FC usually shares that system id and component. Anything the
//! FC says about the vehicle's identity, mode, health, mission or
//! parameters would contradict the service under the same ids (a GCS would
//! see two autopilots, flip between their modes, or mix two mission
//! protocols), so those messages stop here; the service sends its own,
//! built from what the FC reports. Everything else (sensor data, position,
//! actuator outputs, text) is passed on, rate-limited to the telemetry rate.
//! The list is documented in docs/serve.md. The FC's STATUSTEXTs go on
//! as the service's own, marked "FC: ", so a ground station can tell the
//! FC's "Armed" from the service's.

use mavlink::dialects::common::STATUSTEXT_DATA;

use super::Core;

/// Message ids (with names, for reading) the service answers or streams
/// itself, never forwarded.
const OWN: &[(u32, &str)] = &[
    (0, "HEARTBEAT"),
    (1, "SYS_STATUS"),
    (2, "SYSTEM_TIME"),
    (22, "PARAM_VALUE"),
    (30, "ATTITUDE"),
    (32, "LOCAL_POSITION_NED"),
    (39, "MISSION_ITEM"),
    (40, "MISSION_REQUEST"),
    (42, "MISSION_CURRENT"),
    (44, "MISSION_COUNT"),
    (46, "MISSION_ITEM_REACHED"),
    (47, "MISSION_ACK"),
    (51, "MISSION_REQUEST_INT"),
    (73, "MISSION_ITEM_INT"),
    (74, "VFR_HUD"),
    (85, "POSITION_TARGET_LOCAL_NED"),
    (141, "ALTITUDE"),
    (148, "AUTOPILOT_VERSION"),
    (242, "HOME_POSITION"),
    (245, "EXTENDED_SYS_STATE"),
    (251, "NAMED_VALUE_FLOAT"),
    (300, "PROTOCOL_VERSION"),
    (435, "AVAILABLE_MODES"),
    (436, "CURRENT_MODE"),
    (437, "AVAILABLE_MODES_MONITOR"),
];

/// Whether an FC message with this id may reach the ground stations.
/// (COMMAND_ACKs addressed to the service itself are consumed before this.)
pub fn passes(msg_id: u32) -> bool {
    !OWN.iter().any(|(id, _)| *id == msg_id)
}

impl Core {
    pub(super) fn forward_fc_text(&mut self, t: &STATUSTEXT_DATA) {
        let text = t.text.to_str().unwrap_or("(not UTF-8)");
        self.text(t.severity, &format!("FC: {text}"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_mode_and_mission_messages_stop_sensor_data_passes() {
        for id in [0, 1, 42, 148, 242, 245, 436] {
            assert!(!passes(id), "{id}");
        }
        // GLOBAL_POSITION_INT, GPS_RAW_INT, HIGHRES_IMU, ACTUATOR_OUTPUT_STATUS,
        // BATTERY_STATUS, STATUSTEXT.
        for id in [33, 24, 105, 375, 147, 253] {
            assert!(passes(id), "{id}");
        }
    }
}
