//! The telemetry streams the service sends every ground station and their
//! rates (SET_MESSAGE_INTERVAL, TEL_RATE_HZ): HEARTBEAT, SYS_STATUS,
//! ATTITUDE, LOCAL_POSITION_NED, the reference, the arm length …

use mavlink::dialects::common::{
    MavAutopilot, MavFrame, MavLandedState, MavModeFlag, MavProtocolCapability, MavState, MavType,
    MavVtolState, PositionTargetTypemask, AUTOPILOT_VERSION_DATA, EXTENDED_SYS_STATE_DATA,
    HEARTBEAT_DATA, NAMED_VALUE_FLOAT_DATA, POSITION_TARGET_LOCAL_NED_DATA,
};

use super::*;
use morphlink_wire::text::name10;

/// A telemetry stream to the ground stations.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stream {
    pub interval: Option<Duration>,
    pub next: Duration,
    pub default: Duration,
}

/// Message ids of the streams whose rate SET_MESSAGE_INTERVAL can change.
pub(super) const HEARTBEAT_ID: u32 = 0;
pub(super) const SYS_STATUS_ID: u32 = 1;
pub(super) const ATTITUDE_ID: u32 = 30;
pub(super) const LOCAL_POSITION_ID: u32 = 32;
pub(super) const MISSION_CURRENT_ID: u32 = 42;
pub(super) const POSITION_TARGET_ID: u32 = 85;
pub(super) const EXTENDED_SYS_STATE_ID: u32 = 245;
pub(super) const NAMED_VALUE_FLOAT_ID: u32 = 251;
pub(super) const AUTOPILOT_VERSION_ID: u32 = 148;
pub(super) const HOME_POSITION_ID: u32 = 242;
pub(super) const AVAILABLE_MODES_ID: u32 = 435;
pub(super) const CURRENT_MODE_ID: u32 = 436;

impl Core {
    pub(super) fn init_streams(&mut self, now: Duration) {
        let fast = Duration::from_secs_f32(1.0 / self.param("TEL_RATE_HZ"));
        let slow = Duration::from_secs(1);
        for (id, d) in [
            (HEARTBEAT_ID, slow),
            (SYS_STATUS_ID, slow),
            (EXTENDED_SYS_STATE_ID, slow),
            (MISSION_CURRENT_ID, slow),
            (CURRENT_MODE_ID, Duration::from_secs(2)),
            (ATTITUDE_ID, fast),
            (LOCAL_POSITION_ID, fast),
            (POSITION_TARGET_ID, fast),
            (NAMED_VALUE_FLOAT_ID, fast),
        ]
        .into_iter()
        .chain(telemetry::STREAMS)
        {
            self.streams.insert(
                id,
                Stream {
                    interval: Some(d),
                    next: now,
                    default: d,
                },
            );
        }
    }

    pub(super) fn stream_message(&self, id: u32) -> Vec<MavMessage> {
        let t_ms = self.fc_time_ms();
        match id {
            HEARTBEAT_ID => vec![self.heartbeat()],
            SYS_STATUS_ID => vec![self.sys_status()],
            EXTENDED_SYS_STATE_ID => {
                vec![MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state: self.landed_state(),
                })]
            }
            MISSION_CURRENT_ID => vec![self.mission_current()],
            CURRENT_MODE_ID => vec![self.current_mode()],
            ATTITUDE_ID => self
                .fc
                .attitude
                .as_ref()
                .map(|(a, _)| MavMessage::ATTITUDE(a.clone()))
                .into_iter()
                .collect(),
            LOCAL_POSITION_ID => self
                .fc
                .position
                .as_ref()
                .map(|(p, _)| MavMessage::LOCAL_POSITION_NED(p.clone()))
                .into_iter()
                .collect(),
            POSITION_TARGET_ID => self
                .target
                .map(
                    |RefSample {
                         t,
                         pos: p,
                         vel: v,
                         acc: a,
                         ..
                     }| {
                        MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
                            time_boot_ms: (t * 1000.0) as u32,
                            x: p.x as f32,
                            y: p.y as f32,
                            z: p.z as f32,
                            vx: v.x as f32,
                            vy: v.y as f32,
                            vz: v.z as f32,
                            afx: a.x as f32,
                            afy: a.y as f32,
                            afz: a.z as f32,
                            yaw: self.reference.as_ref().map_or(0.0, |r| r.traj.yaw as f32),
                            yaw_rate: 0.0,
                            type_mask:
                                PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                        })
                    },
                )
                .into_iter()
                .collect(),
            NAMED_VALUE_FLOAT_ID => {
                let mut v = Vec::new();
                if let Some(arm) = self.fc.arm {
                    v.push(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                        time_boot_ms: arm.t_ms,
                        value: arm.len as f32,
                        name: name10("ARM_LEN"),
                    }));
                }
                if let Some(RefSample { arm, .. }) = self.target {
                    v.push(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                        time_boot_ms: t_ms,
                        value: arm as f32,
                        name: name10("ARM_LEN_SP"),
                    }));
                }
                v
            }
            _ => self.telemetry_message(id),
        }
    }

    pub(super) fn heartbeat(&self) -> MavMessage {
        // Every mode shown is one of PX4's AUTO modes (`px4_mode`): PX4
        // sets these flags for them.
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if self.mode.armed() {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let status = if self.gcs_lost || self.fc.stale_reported {
            MavState::MAV_STATE_CRITICAL
        } else if self.mode.flying() {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.px4_mode().custom_mode(),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        })
    }

    pub(super) fn landed_state(&self) -> MavLandedState {
        match self.mode {
            FlightMode::Standby | FlightMode::Armed => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            FlightMode::Takeoff if self.fc_pos().is_some_and(|p| p.z > -0.1) => {
                MavLandedState::MAV_LANDED_STATE_TAKEOFF
            }
            FlightMode::Land => MavLandedState::MAV_LANDED_STATE_LANDING,
            _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
        }
    }

    pub(super) fn autopilot_version(&self) -> MavMessage {
        let v = |s: &str| s.parse::<u32>().unwrap_or(0);
        let version = (v(env!("CARGO_PKG_VERSION_MAJOR")) << 24)
            | (v(env!("CARGO_PKG_VERSION_MINOR")) << 16)
            | (v(env!("CARGO_PKG_VERSION_PATCH")) << 8)
            | 0xff; // FIRMWARE_VERSION_TYPE_OFFICIAL
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
            flight_sw_version: version,
            middleware_sw_version: version,
            uid: 0x6d6f_7270_686c_6e6b, // "morphlnk"
            ..Default::default()
        })
    }

    /// Send the streams that are due now.
    pub(super) fn stream_tick(&mut self) {
        let now = self.now();
        let mut due: Vec<u32> = self
            .streams
            .iter()
            .filter(|(_, s)| s.interval.is_some() && s.next <= now)
            .map(|(id, _)| *id)
            .collect();
        // In id order: the same input gives the same effects.
        due.sort_unstable();
        for id in due {
            for m in self.stream_message(id) {
                self.send_gcs(&m);
            }
            if let Some(s) = self.streams.get_mut(&id) {
                let iv = s.interval.unwrap_or(s.default);
                s.next += iv;
                if s.next < now {
                    s.next = now + iv;
                }
            }
        }
    }
}
