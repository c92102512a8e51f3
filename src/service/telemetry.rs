//! Telemetry a ground station trusts: SYS_STATUS whose sensor bits say
//! what the flight controller really reports, GPS_RAW_INT, VFR_HUD,
//! ALTITUDE, SYSTEM_TIME and HOME_POSITION, all built from the FC's own
//! messages (see docs/serve.md, "Telemetry").
//!
//! Sensor presence comes from the FC: its SYS_STATUS when it sends one (a
//! real PX4 does), otherwise what its messages show it has: HIGHRES_IMU's
//! `fields_updated` (gyro, accelerometer, magnetometer, barometer) and
//! GLOBAL_POSITION_INT (a global position fix). A sensor is healthy while
//! its messages are fresh. Nothing is claimed that the FC did not report:
//! no fence, no RC receiver, and a battery only when the FC reports one.

use std::time::Duration;

use mavlink::dialects::common::{
    GpsFixType, HighresImuUpdatedFlags, MavMessage, MavSysStatusSensor, MavSysStatusSensorExtended,
    MissionState, ALTITUDE_DATA, BATTERY_STATUS_DATA, GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA,
    SYSTEM_TIME_DATA, SYS_STATUS_DATA, VFR_HUD_DATA,
};

use super::px4_mode::Px4Mode;
use super::Core;

pub const SYSTEM_TIME_ID: u32 = 2;
pub const GPS_RAW_INT_ID: u32 = 24;
pub const VFR_HUD_ID: u32 = 74;
pub const ALTITUDE_ID: u32 = 141;

/// The streams this module adds, with their default intervals.
pub const STREAMS: [(u32, Duration); 5] = [
    (SYSTEM_TIME_ID, Duration::from_secs(1)),
    // PX4's "normal" mode rates (mavlink_main.cpp, UDP GCS link).
    (GPS_RAW_INT_ID, Duration::from_secs(1)),
    (VFR_HUD_ID, Duration::from_millis(250)),
    (ALTITUDE_ID, Duration::from_secs(1)),
    // HOME_POSITION, once home is known (PX4 streams it too).
    (super::streams::HOME_POSITION_ID, Duration::from_secs(1)),
];

/// What the FC has reported about its sensors, with arrival times.
#[derive(Debug, Default)]
pub struct FcSensors {
    imu: Option<(HighresImuUpdatedFlags, Duration)>,
    global: Option<(GLOBAL_POSITION_INT_DATA, Duration)>,
    /// The FC sends GPS_RAW_INT itself: it is forwarded, not synthesised.
    gps_raw: Option<Duration>,
    sys_status: Option<(SYS_STATUS_DATA, Duration)>,
    battery: Option<(BATTERY_STATUS_DATA, Duration)>,
    /// Mean squared motor speed, (rad/s)², from ACTUATOR_OUTPUT_STATUS.
    motor_w2: Option<f64>,
}

impl FcSensors {
    /// Note what an FC message says about the FC's sensors.
    pub fn on_fc(&mut self, msg: &MavMessage, now: Duration) {
        match msg {
            MavMessage::HIGHRES_IMU(m) => self.imu = Some((m.fields_updated, now)),
            MavMessage::GLOBAL_POSITION_INT(g) => self.global = Some((g.clone(), now)),
            MavMessage::GPS_RAW_INT(_) => self.gps_raw = Some(now),
            MavMessage::SYS_STATUS(s) => self.sys_status = Some((s.clone(), now)),
            MavMessage::BATTERY_STATUS(b) => self.battery = Some((b.clone(), now)),
            MavMessage::ACTUATOR_OUTPUT_STATUS(a) => {
                let w = &a.actuator[..4];
                self.motor_w2 = Some(w.iter().map(|&w| (w as f64).powi(2)).sum::<f64>() / 4.0);
            }
            _ => {}
        }
    }
}

/// Inputs of SYS_STATUS besides the FC's sensors.
#[derive(Debug, Clone, Copy)]
pub struct Status {
    pub now: Duration,
    /// How long a message counts as fresh.
    pub fresh: Duration,
    /// ATTITUDE from the FC is fresh (the attitude estimate, AHRS).
    pub attitude_fresh: bool,
    /// Arming would be accepted now (MAVSDK's `is_armable`).
    pub armable: bool,
    /// The controllers are running (in flight).
    pub flying: bool,
}

type Sensor = MavSysStatusSensor;

/// Present and healthy bits being gathered.
struct Bits {
    present: Sensor,
    healthy: Sensor,
}

impl Bits {
    // Not `Default`: the dialect's flag types default to their first flag
    // (3D_GYRO), which is how SYS_STATUS used to claim a lone gyro.
    fn none() -> Self {
        Self {
            present: Sensor::empty(),
            healthy: Sensor::empty(),
        }
    }

    fn put(&mut self, bits: Sensor, ok: bool) {
        self.present |= bits;
        if ok {
            self.healthy |= bits;
        }
    }
}

/// SYS_STATUS: present / enabled / healthy bits and the battery.
pub fn sys_status(s: &FcSensors, st: Status) -> SYS_STATUS_DATA {
    let fresh = |at: Duration| st.now.saturating_sub(at) <= st.fresh;
    let mut b = Bits::none();
    let fc_status = s.sys_status.as_ref().filter(|(_, at)| fresh(*at));
    if let Some((f, _)) = fc_status {
        // A real autopilot's own account of its sensors (not its
        // control, mission or arming bits: the service's own below).
        let sensors = Sensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | Sensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | Sensor::MAV_SYS_STATUS_SENSOR_3D_MAG
            | Sensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | Sensor::MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
            | Sensor::MAV_SYS_STATUS_SENSOR_GPS
            | Sensor::MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
            | Sensor::MAV_SYS_STATUS_SENSOR_VISION_POSITION
            | Sensor::MAV_SYS_STATUS_SENSOR_LASER_POSITION
            | Sensor::MAV_SYS_STATUS_SENSOR_3D_GYRO2
            | Sensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL2
            | Sensor::MAV_SYS_STATUS_SENSOR_3D_MAG2
            | Sensor::MAV_SYS_STATUS_SENSOR_BATTERY;
        b.present |= f.onboard_control_sensors_present & sensors;
        b.healthy |= f.onboard_control_sensors_health & f.onboard_control_sensors_present & sensors;
    } else {
        if let Some((fields, at)) = s.imu {
            type F = HighresImuUpdatedFlags;
            let ok = fresh(at);
            for (need, bit) in [
                (
                    F::HIGHRES_IMU_UPDATED_XGYRO
                        | F::HIGHRES_IMU_UPDATED_YGYRO
                        | F::HIGHRES_IMU_UPDATED_ZGYRO,
                    Sensor::MAV_SYS_STATUS_SENSOR_3D_GYRO,
                ),
                (
                    F::HIGHRES_IMU_UPDATED_XACC
                        | F::HIGHRES_IMU_UPDATED_YACC
                        | F::HIGHRES_IMU_UPDATED_ZACC,
                    Sensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                ),
                (
                    F::HIGHRES_IMU_UPDATED_XMAG
                        | F::HIGHRES_IMU_UPDATED_YMAG
                        | F::HIGHRES_IMU_UPDATED_ZMAG,
                    Sensor::MAV_SYS_STATUS_SENSOR_3D_MAG,
                ),
                (
                    F::HIGHRES_IMU_UPDATED_ABS_PRESSURE | F::HIGHRES_IMU_UPDATED_PRESSURE_ALT,
                    Sensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
                ),
            ] {
                if fields.intersects(need) {
                    b.put(bit, ok);
                }
            }
        }
        if let Some((_, at)) = s.global {
            b.put(Sensor::MAV_SYS_STATUS_SENSOR_GPS, fresh(at));
        }
        if s.battery.is_some() {
            b.put(
                Sensor::MAV_SYS_STATUS_SENSOR_BATTERY,
                s.battery.as_ref().is_some_and(|(_, at)| fresh(*at)),
            );
        }
    }
    b.put(Sensor::MAV_SYS_STATUS_AHRS, st.attitude_fresh);
    // No geofence: not present, not enabled, and healthy (nothing
    // breached), as ArduPilot reports it. A clear health bit reads as a
    // breach to MAVProxy, which says "fence breach" on connect.
    b.healthy |= Sensor::MAV_SYS_STATUS_GEOFENCE;
    b.put(Sensor::MAV_SYS_STATUS_PREARM_CHECK, st.armable);
    let Bits {
        mut present,
        mut healthy,
    } = b;
    let mut enabled = present;
    // The control loops are enabled (and healthy while the FC's state is
    // fresh) only in flight.
    let control = Sensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | Sensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | Sensor::MAV_SYS_STATUS_SENSOR_YAW_POSITION
        | Sensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | Sensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL;
    present |= control;
    if st.flying {
        enabled |= control;
        if st.attitude_fresh {
            healthy |= control;
        }
    } else {
        // Not running is not a fault: reported healthy while disabled.
        healthy |= control;
    }
    let (voltage_battery, current_battery, battery_remaining) = battery(s, fc_status);
    SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: enabled,
        onboard_control_sensors_health: healthy,
        voltage_battery,
        current_battery,
        battery_remaining,
        onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
        ..Default::default()
    }
}

/// SYS_STATUS battery fields (mV, cA, %): the FC's if it reports a battery,
/// else "unknown" as the message defines it (UINT16_MAX, -1, -1).
fn battery(s: &FcSensors, fc_status: Option<&(SYS_STATUS_DATA, Duration)>) -> (u16, i16, i8) {
    if let Some((f, _)) = fc_status {
        return (f.voltage_battery, f.current_battery, f.battery_remaining);
    }
    match &s.battery {
        Some((b, _)) => {
            let cells = b.voltages.iter().take_while(|&&v| v != u16::MAX);
            let mv: u32 = cells.map(|&v| v as u32).sum();
            let mv = if mv == 0 {
                u16::MAX
            } else {
                mv.min(65534) as u16
            };
            (mv, b.current_battery, b.battery_remaining)
        }
        None => (u16::MAX, -1, -1),
    }
}

/// GPS_RAW_INT from the FC's global position when it sends none of its
/// own: a 3D fix there. Accuracies and satellites are unknown (the spec's
/// UINT16_MAX / UINT8_MAX), not made up.
pub fn gps_raw_int(g: &GLOBAL_POSITION_INT_DATA) -> GPS_RAW_INT_DATA {
    let (vn, ve) = (g.vx as f64, g.vy as f64);
    let speed = (vn * vn + ve * ve).sqrt();
    let cog = if speed > 0.0 {
        (ve.atan2(vn).to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000
    } else {
        u16::MAX
    };
    GPS_RAW_INT_DATA {
        time_usec: g.time_boot_ms as u64 * 1000,
        lat: g.lat,
        lon: g.lon,
        alt: g.alt,
        eph: u16::MAX,
        epv: u16::MAX,
        vel: speed.round().min(65534.0) as u16,
        cog,
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        satellites_visible: u8::MAX,
        ..Default::default()
    }
}

/// VFR_HUD: no airspeed sensor, so airspeed is ground speed (still air);
/// throttle is the mean thrust against full thrust, %.
pub fn vfr_hud(g: &GLOBAL_POSITION_INT_DATA, yaw: f32, thrust_fraction: f64) -> VFR_HUD_DATA {
    let speed = ((g.vx as f32).powi(2) + (g.vy as f32).powi(2)).sqrt() / 100.0;
    VFR_HUD_DATA {
        airspeed: speed,
        groundspeed: speed,
        alt: g.alt as f32 / 1000.0,
        climb: -(g.vz as f32) / 100.0,
        heading: (yaw.to_degrees().rem_euclid(360.0).round() as i16) % 360,
        throttle: (thrust_fraction * 100.0).round().clamp(0.0, 100.0) as u16,
    }
}

/// ALTITUDE: home is the local origin, so local and relative altitudes are
/// both height above home; terrain and clearance are unknown (NaN).
pub fn altitude(g: &GLOBAL_POSITION_INT_DATA) -> ALTITUDE_DATA {
    let amsl = g.alt as f32 / 1000.0;
    let rel = g.relative_alt as f32 / 1000.0;
    ALTITUDE_DATA {
        time_usec: g.time_boot_ms as u64 * 1000,
        altitude_monotonic: amsl,
        altitude_amsl: amsl,
        altitude_local: rel,
        altitude_relative: rel,
        altitude_terrain: f32::NAN,
        bottom_clearance: f32::NAN,
    }
}

impl Core {
    /// The messages of this module's streams (empty until the FC has
    /// reported what they are made from).
    pub(super) fn telemetry_message(&self, id: u32) -> Vec<MavMessage> {
        let global = self.sensors.global.as_ref().map(|(g, _)| g);
        let msg = match id {
            SYSTEM_TIME_ID => Some(MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: (self.unix_at_start + self.now()).as_micros() as u64,
                // The vehicle's boot clock is the FC's, as in ATTITUDE (a
                // lockstep SITL's runs fast): one clock for every message,
                // or MAVProxy reports "Time has wrapped".
                time_boot_ms: self.fc_time_ms(),
            })),
            GPS_RAW_INT_ID if self.sensors.gps_raw.is_none() => {
                global.map(|g| MavMessage::GPS_RAW_INT(gps_raw_int(g)))
            }
            VFR_HUD_ID => global.map(|g| {
                let yaw = self.fc.attitude.as_ref().map_or(0.0, |(a, _)| a.yaw);
                MavMessage::VFR_HUD(vfr_hud(g, yaw, self.thrust_fraction()))
            }),
            ALTITUDE_ID => global.map(|g| MavMessage::ALTITUDE(altitude(g))),
            super::streams::HOME_POSITION_ID => self.home_position(),
            _ => None,
        };
        msg.into_iter().collect()
    }

    /// MISSION_CURRENT with the mission's state: active while the vehicle
    /// flies it (or climbs to its start), complete once its last leg is
    /// reached, paused when left before that.
    pub(super) fn mission_current(&self) -> MavMessage {
        let mut m = self.mp.mission_current();
        if let MavMessage::MISSION_CURRENT(c) = &mut m {
            let flying_it = self.px4_mode() == Px4Mode::MISSION;
            let done = self
                .active
                .as_ref()
                .map(|p| self.next_leg >= p.plan.legs.len());
            c.mission_state = if c.total == 0 {
                MissionState::MISSION_STATE_NO_MISSION
            } else if flying_it {
                MissionState::MISSION_STATE_ACTIVE
            } else {
                match done {
                    Some(true) => MissionState::MISSION_STATE_COMPLETE,
                    Some(false) => MissionState::MISSION_STATE_PAUSED,
                    None => MissionState::MISSION_STATE_NOT_STARTED,
                }
            };
            // MISSION_CURRENT.mission_mode: 1 in mission mode, 2 suspended.
            c.mission_mode = if flying_it { 1 } else { 2 };
        }
        m
    }

    pub(super) fn sys_status(&self) -> MavMessage {
        let fresh = Duration::from_secs_f32(self.param("FS_FC_TIMEOUT").max(0.5));
        let now = self.now();
        let attitude_fresh = self
            .fc
            .attitude
            .as_ref()
            .is_some_and(|(_, at)| now.saturating_sub(*at) <= fresh);
        MavMessage::SYS_STATUS(sys_status(
            &self.sensors,
            Status {
                now,
                fresh,
                attitude_fresh,
                armable: self.fc_fresh(),
                flying: self.mode.flying(),
            },
        ))
    }

    /// The FC's boot time (its latest ATTITUDE), ms; the service's own
    /// before the FC is heard.
    pub(super) fn fc_time_ms(&self) -> u32 {
        self.fc
            .attitude
            .as_ref()
            .map_or(self.now().as_millis() as u32, |(a, _)| a.time_boot_ms)
    }

    /// Mean thrust over full thrust (thrust goes with speed squared), 0 on
    /// the ground with the motors stopped.
    fn thrust_fraction(&self) -> f64 {
        let w_max = self.vehicle.motor.speed_max_rpm * std::f64::consts::TAU / 60.0;
        match self.sensors.motor_w2 {
            Some(w2) if w_max > 0.0 => w2 / (w_max * w_max),
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sitl_like(now: Duration) -> FcSensors {
        type F = HighresImuUpdatedFlags;
        let mut s = FcSensors::default();
        let imu = mavlink::dialects::common::HIGHRES_IMU_DATA {
            fields_updated: F::HIGHRES_IMU_UPDATED_XACC
                | F::HIGHRES_IMU_UPDATED_YACC
                | F::HIGHRES_IMU_UPDATED_ZACC
                | F::HIGHRES_IMU_UPDATED_XGYRO
                | F::HIGHRES_IMU_UPDATED_YGYRO
                | F::HIGHRES_IMU_UPDATED_ZGYRO
                | F::HIGHRES_IMU_UPDATED_PRESSURE_ALT,
            ..Default::default()
        };
        s.on_fc(&MavMessage::HIGHRES_IMU(imu), now);
        s.on_fc(
            &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA::default()),
            now,
        );
        s
    }

    fn status(now: Duration) -> Status {
        Status {
            now,
            fresh: Duration::from_secs(1),
            attitude_fresh: true,
            armable: true,
            flying: false,
        }
    }

    #[test]
    fn sensor_bits_are_what_the_fc_reports_and_no_more() {
        let now = Duration::from_secs(100);
        let s = sys_status(&sitl_like(now), status(now));
        let p = s.onboard_control_sensors_present;
        for bit in [
            Sensor::MAV_SYS_STATUS_SENSOR_3D_GYRO,
            Sensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL,
            Sensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
            Sensor::MAV_SYS_STATUS_SENSOR_GPS,
            Sensor::MAV_SYS_STATUS_AHRS,
            Sensor::MAV_SYS_STATUS_PREARM_CHECK,
        ] {
            assert!(p.contains(bit), "{bit:?}");
            assert!(s.onboard_control_sensors_health.contains(bit), "{bit:?}");
        }
        // No magnetometer in those IMU fields, no fence, no RC, no battery;
        // the missing fence is not a breach.
        assert!(s
            .onboard_control_sensors_health
            .contains(Sensor::MAV_SYS_STATUS_GEOFENCE));
        for bit in [
            Sensor::MAV_SYS_STATUS_SENSOR_3D_MAG,
            Sensor::MAV_SYS_STATUS_GEOFENCE,
            Sensor::MAV_SYS_STATUS_SENSOR_RC_RECEIVER,
            Sensor::MAV_SYS_STATUS_SENSOR_BATTERY,
        ] {
            assert!(!p.contains(bit), "{bit:?}");
        }
        assert_eq!(
            (s.voltage_battery, s.current_battery, s.battery_remaining),
            (u16::MAX, -1, -1)
        );
        // Stale sensors stay present and turn unhealthy.
        let later = now + Duration::from_secs(5);
        let s = sys_status(
            &sitl_like(now),
            Status {
                attitude_fresh: false,
                armable: false,
                ..status(later)
            },
        );
        assert!(s
            .onboard_control_sensors_present
            .contains(Sensor::MAV_SYS_STATUS_SENSOR_GPS));
        assert!(!s
            .onboard_control_sensors_health
            .intersects(Sensor::MAV_SYS_STATUS_SENSOR_GPS | Sensor::MAV_SYS_STATUS_PREARM_CHECK));
    }

    #[test]
    fn a_real_autopilots_sys_status_is_its_account_of_its_sensors() {
        let now = Duration::from_secs(100);
        let mut s = sitl_like(now);
        let fc = SYS_STATUS_DATA {
            onboard_control_sensors_present: Sensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                | Sensor::MAV_SYS_STATUS_GEOFENCE,
            onboard_control_sensors_health: Sensor::empty(),
            voltage_battery: 16_200,
            current_battery: 1200,
            battery_remaining: 80,
            ..Default::default()
        };
        s.on_fc(&MavMessage::SYS_STATUS(fc), now);
        let out = sys_status(&s, status(now));
        let p = out.onboard_control_sensors_present;
        assert!(p.contains(Sensor::MAV_SYS_STATUS_SENSOR_3D_MAG));
        assert!(!out
            .onboard_control_sensors_health
            .contains(Sensor::MAV_SYS_STATUS_SENSOR_3D_MAG));
        // Its fence bit is not ours to report; the IMU inference is off.
        assert!(!p.contains(Sensor::MAV_SYS_STATUS_GEOFENCE));
        assert!(!p.contains(Sensor::MAV_SYS_STATUS_SENSOR_GPS));
        assert_eq!(out.voltage_battery, 16_200);
    }

    #[test]
    fn gps_raw_int_is_a_3d_fix_at_the_fc_position_with_unknown_accuracy() {
        let g = GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 1500,
            lat: 473_977_420,
            lon: 85_455_940,
            alt: 490_000,
            relative_alt: 2_000,
            vx: 0,
            vy: 300,
            vz: -50,
            hdg: 9000,
        };
        let r = gps_raw_int(&g);
        assert_eq!((r.lat, r.lon, r.alt), (g.lat, g.lon, g.alt));
        assert_eq!(r.fix_type, GpsFixType::GPS_FIX_TYPE_3D_FIX);
        assert_eq!((r.vel, r.cog), (300, 9000));
        assert_eq!((r.eph, r.satellites_visible), (u16::MAX, u8::MAX));
        let h = vfr_hud(&g, std::f32::consts::FRAC_PI_2, 0.25);
        assert_eq!((h.groundspeed, h.alt, h.climb), (3.0, 490.0, 0.5));
        assert_eq!((h.heading, h.throttle), (90, 25));
        let a = altitude(&g);
        assert_eq!((a.altitude_amsl, a.altitude_relative), (490.0, 2.0));
        assert!(a.bottom_clearance.is_nan());
    }
}
