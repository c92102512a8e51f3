//! What the SITL sends: the telemetry due at each physics step (HEARTBEAT,
//! positions, actuators, IMU, ATTITUDE last), and STATUSTEXT for motor
//! failures and the FC's events.

use mavlink::dialects::common::*;
use morphlink_wire::text::{name10, status_chunk};
use nalgebra::Vector3;

use super::Sitl;
use crate::fc::FlightMode;
use crate::plant::PlantState;

impl Sitl {
    pub(super) fn statustexts(&mut self) {
        let failed = self.plant.failed_motors();
        for (i, f) in failed.iter().enumerate() {
            if *f && !self.failed_reported[i] {
                self.failed_reported[i] = true;
                let text = format!("Motor {} failed", i + 1);
                tracing::warn!("{text}");
                self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &text);
            }
        }
        for e in self.fc.take_events() {
            let sev = if e.warning {
                MavSeverity::MAV_SEVERITY_WARNING
            } else {
                MavSeverity::MAV_SEVERITY_INFO
            };
            self.statustext(sev, &e.text);
        }
    }

    /// One STATUSTEXT, cut at 50 bytes: the service forwards each FC text
    /// as one of its own, so the FC does not chunk.
    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        self.link
            .send(&status_chunk(severity, text.as_bytes(), 0, 0));
    }

    /// The messages due at physics step `i`, ATTITUDE (the lockstep marker)
    /// last.
    pub(super) fn telemetry(&mut self, i: u64) -> Vec<MavMessage> {
        let dt = self.opts.plant.dt;
        let s = self.reported;
        let truth = *self.plant.state();
        let t_ms = (s.t * 1000.0).round() as u32;
        let t_us = (s.t * 1e6).round() as u64;
        let d = self.div;
        let mut out = Vec::new();
        if i % d.heartbeat == 0 {
            out.push(self.heartbeat());
            out.push(MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
                time_boot_ms: t_ms,
                value: self.bad_total().min(i32::MAX as u64) as i32,
                name: name10("BAD_MSGS"),
            }));
        }
        if i % d.position == 0 {
            out.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t_ms,
                x: s.pos.x as f32,
                y: s.pos.y as f32,
                z: s.pos.z as f32,
                vx: s.vel.x as f32,
                vy: s.vel.y as f32,
                vz: s.vel.z as f32,
            }));
            out.push(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms: t_ms,
                value: s.arm as f32,
                name: name10("ARM_LEN"),
            }));
            out.push(self.global_position(&s, t_ms));
        }
        if i % d.actuator == 0 {
            let mut actuator = [0f32; 32];
            for (a, w) in actuator.iter_mut().zip(truth.motor_speed) {
                *a = w as f32;
            }
            actuator[4] = truth.servo_angle as f32;
            actuator[5] = truth.arm as f32;
            out.push(MavMessage::ACTUATOR_OUTPUT_STATUS(
                ACTUATOR_OUTPUT_STATUS_DATA {
                    time_usec: t_us,
                    active: 0b11_1111,
                    actuator,
                },
            ));
        }
        if i % d.imu == 0 {
            // Specific force from the last step's velocity change (the
            // ground's reaction included), in FRD.
            let g = self.opts.vehicle.body.gravity;
            let accel = if i == 0 {
                Vector3::zeros()
            } else {
                (truth.vel - self.prev_vel) / dt
            };
            let f = truth.attitude.inverse() * (accel - Vector3::new(0.0, 0.0, g));
            let mag = truth.attitude.inverse() * EARTH_FIELD_NED;
            out.push(MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                time_usec: t_us,
                xacc: f.x as f32,
                yacc: f.y as f32,
                zacc: f.z as f32,
                xgyro: truth.body_rate.x as f32,
                ygyro: truth.body_rate.y as f32,
                zgyro: truth.body_rate.z as f32,
                xmag: mag.x as f32,
                ymag: mag.y as f32,
                zmag: mag.z as f32,
                pressure_alt: (self.opts.home.alt_m - s.pos.z) as f32,
                fields_updated: HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZACC
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XGYRO
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YGYRO
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZGYRO
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XMAG
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YMAG
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZMAG
                    | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_PRESSURE_ALT,
                ..Default::default()
            }));
        }
        if i % d.attitude == 0 {
            let (roll, pitch, yaw) = s.euler();
            out.push(MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: t_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: s.body_rate.x as f32,
                pitchspeed: s.body_rate.y as f32,
                yawspeed: s.body_rate.z as f32,
            }));
        }
        out
    }

    fn global_position(&self, s: &PlantState, t_ms: u32) -> MavMessage {
        const EARTH_RADIUS: f64 = 6_371_000.0;
        let h = self.opts.home;
        let lat = h.lat_deg + (s.pos.x / EARTH_RADIUS).to_degrees();
        let lon =
            h.lon_deg + (s.pos.y / (EARTH_RADIUS * h.lat_deg.to_radians().cos())).to_degrees();
        let (_, _, yaw) = s.euler();
        let hdg = yaw.to_degrees().rem_euclid(360.0);
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: t_ms,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: ((h.alt_m - s.pos.z) * 1000.0).round() as i32,
            relative_alt: (-s.pos.z * 1000.0).round() as i32,
            vx: (s.vel.x * 100.0).round() as i16,
            vy: (s.vel.y * 100.0).round() as i16,
            vz: (s.vel.z * 100.0).round() as i16,
            hdg: ((hdg * 100.0).round() as u16).min(35999),
        })
    }

    fn heartbeat(&self) -> MavMessage {
        // PX4's custom-mode encoding: main mode << 16 | sub mode << 24.
        let (custom_mode, status) = match self.fc.mode() {
            FlightMode::Idle => (1 << 16, MavState::MAV_STATE_STANDBY),
            FlightMode::OffboardAttitude | FlightMode::OffboardDirect => {
                (6 << 16, MavState::MAV_STATE_ACTIVE)
            }
            FlightMode::Failsafe => ((4 << 16) | (6 << 24), MavState::MAV_STATE_CRITICAL),
        };
        let status = if self.fc.armed() || self.fc.mode() == FlightMode::Failsafe {
            status
        } else {
            MavState::MAV_STATE_STANDBY
        };
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.fc.armed() {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if matches!(
            self.fc.mode(),
            FlightMode::OffboardAttitude | FlightMode::OffboardDirect
        ) {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        })
    }
}

/// The Earth's magnetic field in NED, gauss, at the default home (Zurich,
/// about 0.48 G, inclination 63°): the simulated magnetometer reads it
/// rotated into the body frame.
const EARTH_FIELD_NED: Vector3<f64> = Vector3::new(0.216, 0.008, 0.424);
