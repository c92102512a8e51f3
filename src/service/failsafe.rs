//! The service's failsafes: when the FC's state goes stale, what the
//! service does while it is and when it comes back; the braking move every
//! hold and landing starts with (`commander::smooth_stop`); landing and crash detection.
//!
//! The pure parts ([`StaleWatch`], [`LandDetector`]) are unit-tested here;
//! the `impl Core` block at the end wires them into the core (whose tests
//! drive each failsafe path end to end).
//!
//! The policy, as PX4 has it with COM_OF_LOSS_T: the service never flies on
//! state it does not have. Its control step runs once per FC ATTITUDE, so
//! while nothing arrives it commands nothing and the FC's own offboard-loss
//! failsafe takes over after its timeout. When state comes back after a gap,
//! the controller starts afresh and the reference is a braking move from the
//! state as it really is (never the stale reference, never a step); if the
//! FC has meanwhile taken over (its HEARTBEAT no longer says OFFBOARD), the
//! service leaves it the vehicle, follows its landing and reports it.

use std::time::Duration;

use mavlink::dialects::common::{MavCmd, MavSeverity, ATTITUDE_DATA, HEARTBEAT_DATA};
use nalgebra::Vector3;

use super::commander::{smooth_stop, FlightMode};
use super::{fc_command, params, Core, FORCE_DISARM};
use crate::planner::trajectory::Trajectory;

/// A tick later than this after the previous one means the service itself
/// was not running (a loaded companion computer): it does not judge the FC.
const LATE_TICK_S: f64 = 0.05;

/// PX4's main mode OFFBOARD in HEARTBEAT `custom_mode` (bits 16–23).
const PX4_MAIN_OFFBOARD: u32 = 6;

/// Is the FC's state stale? Judged two ways, both against the same
/// threshold: max(the timeout parameter, `missed` periods of the FC's
/// ATTITUDE stream as measured in FC time).
///
/// - On each ATTITUDE, in FC time: a gap in `time_boot_ms` above the
///   threshold means this state follows a stall (exact in lockstep too,
///   where wall time means nothing).
/// - On the service's tick, in wall time: nothing for longer than the
///   threshold, judged only when the tick itself came on time, so a service
///   woken late by a busy CPU (its queue full of states it has not read
///   yet) does not take its own lateness for a stale FC.
#[derive(Debug, Clone, Default)]
pub struct StaleWatch {
    /// Measured ATTITUDE period, s of FC time.
    period: Option<f64>,
    /// FC time (s) and wall time (s) of the last ATTITUDE.
    last: Option<(f64, f64)>,
    last_tick: Option<f64>,
    stale: bool,
}

impl StaleWatch {
    /// The stale threshold, s, for a timeout parameter `timeout` and a
    /// number of missed periods `missed`.
    pub fn threshold(&self, timeout: f64, missed: f64) -> f64 {
        timeout.max(missed * self.period.unwrap_or(0.0))
    }

    /// The measured ATTITUDE period, s (FC time), once known.
    pub fn period(&self) -> Option<f64> {
        self.period
    }

    /// Declared stale by the watchdog and not back yet.
    pub fn stale(&self) -> bool {
        self.stale
    }

    /// An ATTITUDE stamped `fc_t` (s) arrived at wall time `wall` (s).
    /// `Some(gap)` (s, FC time; 0 if unknown) when it ends a stale spell.
    pub fn on_state(&mut self, fc_t: f64, wall: f64, timeout: f64, missed: f64) -> Option<f64> {
        let threshold = self.threshold(timeout, missed);
        let gap = self.last.map(|(t, _)| fc_t - t);
        if let Some(g) = gap.filter(|g| *g > 0.0) {
            // The period from ordinary gaps only: a stall is not a rate.
            match self.period {
                None => self.period = Some(g),
                Some(p) if g < 3.0 * p => self.period = Some(p + 0.05 * (g - p)),
                Some(_) => {}
            }
        }
        self.last = Some((fc_t, wall));
        let after_gap = gap.is_some_and(|g| g > threshold);
        if std::mem::take(&mut self.stale) || after_gap {
            return Some(gap.unwrap_or(0.0).max(0.0));
        }
        None
    }

    /// The service's tick at wall time `wall` (s): `Some(age)` (s since the
    /// last ATTITUDE) when the FC's state has just become stale.
    pub fn on_tick(&mut self, wall: f64, timeout: f64, missed: f64) -> Option<f64> {
        let on_time = self.last_tick.is_some_and(|t| wall - t <= LATE_TICK_S);
        self.last_tick = Some(wall);
        let (_, at) = self.last?;
        let age = wall - at;
        if self.stale || !on_time || age <= self.threshold(timeout, missed) {
            return None;
        }
        self.stale = true;
        Some(age)
    }
}

/// Limits of the land detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LandLimits {
    /// Height above the ground (m) and speed (m/s) below which the vehicle
    /// counts as on the ground (a disarm may stop the motors: it drops no
    /// further than this).
    pub height: f64,
    pub speed: f64,
    /// Landed: within `contact_height` (m) of the ground, slower than
    /// `still_speed` (m/s), for `dwell` s (FC time): down, not descending.
    pub contact_height: f64,
    pub still_speed: f64,
    pub dwell: f64,
    /// Speed at ground contact (m/s) above which it was an impact.
    pub impact_speed: f64,
    /// Tilt (rad) beyond which the attitude is lost.
    pub tilt: f64,
}

impl Default for LandLimits {
    fn default() -> Self {
        Self {
            height: 0.1,
            speed: 0.3,
            contact_height: 0.03,
            still_speed: 0.1,
            dwell: 0.5,
            impact_speed: 1.5,
            tilt: 60f64.to_radians(),
        }
    }
}

/// What the land detector saw in one state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LandEvents {
    /// On the ground for `dwell` (reported once per touch-down).
    pub landed: bool,
    /// Reached the ground at this speed (m/s), above `impact_speed`.
    pub impact: Option<f64>,
    /// Tilted beyond the limit (reported once until it recovers).
    pub tilt: Option<f64>,
}

/// Landing and crash detection from the FC's state (local NED, ground at
/// z = 0, as home is).
#[derive(Debug, Clone, Default)]
pub struct LandDetector {
    limits: LandLimits,
    /// FC time since which the vehicle has been on the ground.
    since: Option<f64>,
    landed: bool,
    /// Speed of the last state clear of the ground, m/s.
    approach: Option<f64>,
    tilted: bool,
    /// Last state: on the ground now.
    on_ground: bool,
}

/// Where contact with the ground begins, m above it.
const CONTACT_HEIGHT: f64 = 0.05;

impl LandDetector {
    pub fn new(limits: LandLimits) -> Self {
        Self {
            limits,
            ..Self::default()
        }
    }

    pub fn limits(&self) -> LandLimits {
        self.limits
    }

    /// On the ground in the last state seen (no dwell).
    pub fn on_ground(&self) -> bool {
        self.on_ground
    }

    /// Landed: down and still for the dwell time.
    pub fn landed(&self) -> bool {
        self.landed
    }

    /// One state: FC time `t` (s), position and velocity (NED), tilt (rad).
    pub fn on_state(
        &mut self,
        t: f64,
        pos: Vector3<f64>,
        vel: Vector3<f64>,
        tilt: f64,
    ) -> LandEvents {
        let l = self.limits;
        let mut ev = LandEvents::default();
        let height = -pos.z;
        let speed = vel.norm();
        if height > CONTACT_HEIGHT {
            self.approach = Some(speed);
        } else if let Some(v) = self.approach.take() {
            // First state in contact: how fast it came down.
            if v > l.impact_speed {
                ev.impact = Some(v);
            }
        }
        if tilt > l.tilt && !self.tilted {
            self.tilted = true;
            ev.tilt = Some(tilt);
        } else if tilt < 0.8 * l.tilt {
            self.tilted = false;
        }
        self.on_ground = height < l.height && speed < l.speed;
        if height < l.contact_height && speed < l.still_speed {
            let since = *self.since.get_or_insert(t);
            if !self.landed && t - since >= l.dwell {
                self.landed = true;
                ev.landed = true;
            }
        } else {
            self.since = None;
            self.landed = false;
        }
        ev
    }
}

/// Tilt (rad) of roll and pitch: the angle between body down and NED down.
pub fn tilt(roll: f64, pitch: f64) -> f64 {
    (roll.cos() * pitch.cos()).clamp(-1.0, 1.0).acos()
}

/// The failsafe state of the service.
#[derive(Debug, Clone, Default)]
pub struct Failsafe {
    pub watch: StaleWatch,
    pub land: LandDetector,
    /// The FC has flown offboard since arming.
    offboard_seen: bool,
    /// The FC took the vehicle over (offboard lost): the service follows.
    pub fc_led: bool,
    /// The FC disarmed itself: said with the next state.
    pub fc_disarmed: bool,
    /// State came back after a gap of this long (s) at this FC time (ms):
    /// the resume waits for a position measured since.
    resume: Option<(f64, u32)>,
}

impl Core {
    fn fs_limits(&self) -> (f64, f64) {
        (
            self.param("FS_FC_TIMEOUT") as f64,
            self.param("FS_FC_MISSED") as f64,
        )
    }

    fn wall_s(&self) -> f64 {
        self.now().as_secs_f64()
    }

    /// Braking deceleration of every hold and landing: what half the tilt
    /// limit gives, m/s².
    pub(super) fn brake_accel(&self) -> f64 {
        self.vehicle.body.gravity * (0.5 * self.vehicle.limits.tilt_max).tan()
    }

    /// At arming: a new flight.
    pub(super) fn fs_armed(&mut self) {
        self.fs.offboard_seen = false;
        self.fs.fc_led = false;
        // The detector keeps what it has seen (on the ground, most likely):
        // a disarm right after arming need not wait for the next state.
        self.fs.land.limits.tilt = (self.param("FS_TILT_MAX") as f64).to_radians();
    }

    /// On every tick: the FC watchdog, and the ground stations' heartbeat
    /// (FS_GCS_TIMEOUT, then FS_GCS_ACT in flight).
    pub(super) fn failsafes(&mut self) {
        let now = self.now();
        self.fs_tick();
        let gcs_timeout = Duration::from_secs_f32(self.param("FS_GCS_TIMEOUT"));
        if let Some(at) = self.gcs_heartbeat {
            if now.saturating_sub(at) > gcs_timeout && !self.gcs_lost {
                self.gcs_lost = true;
                if self.mode.flying() {
                    let act = self.param("FS_GCS_ACT");
                    if act == params::FS_HOLD {
                        self.text(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            "Failsafe: GCS lost, holding",
                        );
                        self.hold_here();
                    } else if act == params::FS_RTL {
                        self.text(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            "Failsafe: GCS lost, returning",
                        );
                        let _ = self.return_to_launch();
                    } else {
                        self.text(MavSeverity::MAV_SEVERITY_WARNING, "GCS lost, continuing");
                    }
                } else {
                    self.text(MavSeverity::MAV_SEVERITY_WARNING, "GCS lost");
                }
            }
        }
    }

    /// The watchdog, on every tick.
    pub(super) fn fs_tick(&mut self) {
        let (timeout, missed) = self.fs_limits();
        let wall = self.wall_s();
        let Some(age) = self.fs.watch.on_tick(wall, timeout, missed) else {
            return;
        };
        self.fc.stale_reported = true;
        if self.mode.flying() && !self.fs.fc_led {
            // Nothing is commanded until state comes back (the control step
            // runs only on FC state); the stale reference is not flown again.
            self.reference = None;
            self.text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("Failsafe: FC state stale ({age:.2} s), not commanding"),
            );
        }
    }

    /// On each FC ATTITUDE, before the filter and the control step: a state
    /// after a stale spell restarts the estimate and the controller and
    /// flies a braking move from where the vehicle really is.
    pub(super) fn fs_on_attitude(&mut self, a: &ATTITUDE_DATA) {
        let (timeout, missed) = self.fs_limits();
        let fc_t = a.time_boot_ms as f64 / 1000.0;
        if let Some(gap) = self.fs.watch.on_state(fc_t, self.wall_s(), timeout, missed) {
            self.fc.stale_reported = false;
            self.pilot.reset_estimator();
            // Nothing is flown on the state from before the gap.
            self.reference = None;
            self.fs.resume = Some((gap, a.time_boot_ms));
        }
        let Some((gap, since)) = self.fs.resume else {
            return;
        };
        let fresh = self
            .fc
            .position
            .as_ref()
            .is_some_and(|(p, _)| p.time_boot_ms >= since);
        if !fresh {
            return;
        }
        self.fs.resume = None;
        self.pilot.reset_estimator();
        if !self.mode.flying() || self.fs.fc_led {
            return;
        }
        // The controller as built at arming, the estimate afresh.
        self.pilot.restart();
        let landing = self.mode == FlightMode::Land;
        self.starting = None;
        if landing {
            if let Some(pos) = self.fc_pos() {
                self.land_from(pos);
            }
        } else {
            self.hold_here();
        }
        let what = if landing { "landing" } else { "holding" };
        self.text(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!("FC state back after {gap:.2} s: {what}"),
        );
    }

    /// The FC's HEARTBEAT: has it taken the vehicle over?
    pub(super) fn fs_on_fc_heartbeat(&mut self, h: &HEARTBEAT_DATA, armed: bool) {
        let offboard = armed && (h.custom_mode >> 16) & 0xff == PX4_MAIN_OFFBOARD;
        if offboard {
            self.fs.offboard_seen = true;
            return;
        }
        if armed && self.fs.offboard_seen && self.mode.flying() && !self.fs.fc_led {
            self.fs.fc_led = true;
            self.mode = FlightMode::Land;
            self.reference = None;
            self.starting = None;
            self.text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Failsafe: offboard lost, the FC is landing",
            );
        }
    }

    /// The land detector on each state while armed: disarm after a
    /// touch-down in any landing, report (and stop the motors after) an
    /// impact or a tip-over.
    pub(super) fn fs_land_check(&mut self, a: &ATTITUDE_DATA) {
        let Some((p, _)) = self.fc.position.as_ref() else {
            return;
        };
        let pos = Vector3::new(p.x as f64, p.y as f64, p.z as f64);
        let vel = Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64);
        let t = a.time_boot_ms as f64 / 1000.0;
        let tilt = tilt(a.roll as f64, a.pitch as f64);
        let ev = self.fs.land.on_state(t, pos, vel, tilt);
        if std::mem::take(&mut self.fs.fc_disarmed) {
            if self.fs.land.on_ground() {
                self.text(MavSeverity::MAV_SEVERITY_INFO, "Landed: disarmed by the FC");
            } else {
                self.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Flight controller disarmed",
                );
            }
        }
        if !self.mode.armed() {
            return;
        }
        if let Some(v) = ev.impact {
            self.text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("Crash: ground impact at {v:.1} m/s, motors stopped"),
            );
            self.stop_motors(true);
            return;
        }
        if let Some(tl) = ev.tilt {
            let on_ground = -pos.z < 2.0 * self.fs.land.limits().height;
            let what = if on_ground {
                ", tipped over: motors stopped"
            } else {
                ""
            };
            self.text(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!(
                    "Failsafe: tilt {:.0} deg beyond the limit{what}",
                    tl.to_degrees()
                ),
            );
            if on_ground {
                self.stop_motors(true);
                return;
            }
        }
        if ev.landed && self.mode == FlightMode::Land {
            // Forced: the FC's own land detector may lag the service's.
            self.stop_motors(true);
            self.text(MavSeverity::MAV_SEVERITY_INFO, "Landed: disarmed");
        }
    }

    /// Disarm the FC (forced: whatever it thinks of the landing) and end
    /// the flight.
    fn stop_motors(&mut self, force: bool) {
        let p2 = if force { FORCE_DISARM } else { 0.0 };
        self.send_fc(&fc_command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, p2));
        self.mode = FlightMode::Standby;
        self.reference = None;
        self.target = None;
        self.starting = None;
    }

    /// The braking move from the FC's state now (position, velocity).
    pub(super) fn brake_here(&self) -> Option<Trajectory> {
        let (p, _) = self.fc.position.as_ref()?;
        let pos = self
            .pilot
            .filtered_position()
            .unwrap_or(Vector3::new(p.x as f64, p.y as f64, p.z as f64));
        let vel = Vector3::new(p.vx as f64, p.vy as f64, p.vz as f64);
        Some(smooth_stop(
            self.fc_time(),
            pos,
            vel,
            self.current_arm(),
            self.reference.as_ref().map_or(0.0, |r| r.traj.yaw),
            self.brake_accel(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_threshold_follows_the_measured_stream_and_the_parameter() {
        let mut w = StaleWatch::default();
        // 250 Hz: 10 missed periods (40 ms) are below a 0.3 s timeout.
        for k in 0..100 {
            assert_eq!(
                w.on_state(k as f64 * 0.004, k as f64 * 0.004, 0.3, 10.0),
                None
            );
        }
        assert!((w.period().unwrap() - 0.004).abs() < 1e-9);
        assert!((w.threshold(0.3, 10.0) - 0.3).abs() < 1e-12);
        // A 10 Hz stream: ten periods (1 s) beat the parameter.
        let mut slow = StaleWatch::default();
        for k in 0..20 {
            assert_eq!(slow.on_state(k as f64 * 0.1, 0.0, 0.3, 10.0), None);
        }
        assert!((slow.threshold(0.3, 10.0) - 1.0).abs() < 1e-9);
        // A gap within the threshold is not a stall (and leaves the rate
        // alone); one beyond it is, once.
        let t = 99.0 * 0.004;
        assert_eq!(w.on_state(t + 0.2, 0.0, 0.3, 10.0), None);
        assert!((w.period().unwrap() - 0.004).abs() < 1e-9);
        let gap = w.on_state(t + 0.7, 0.0, 0.3, 10.0).unwrap();
        assert!((gap - 0.5).abs() < 1e-9, "{gap}");
        assert_eq!(w.on_state(t + 0.704, 0.0, 0.3, 10.0), None);
    }

    #[test]
    fn the_watchdog_does_not_take_a_late_service_for_a_stale_fc() {
        let mut w = StaleWatch::default();
        let ticks = |w: &mut StaleWatch, from: f64, to: f64| {
            let mut t = from;
            let mut fired = None;
            while t < to {
                fired = fired.or(w.on_tick(t, 0.3, 10.0).map(|age| (t, age)));
                t += 0.01;
            }
            fired
        };
        w.on_state(0.0, 0.0, 0.3, 10.0);
        assert_eq!(ticks(&mut w, 0.0, 0.3), None);
        // The service sleeps 0.5 s (a busy CPU), its first tick is late:
        // not judged; the states that waited for it come in.
        assert_eq!(w.on_tick(0.8, 0.3, 10.0), None);
        for k in 0..200 {
            w.on_state(k as f64 * 0.004, 0.805, 0.3, 10.0);
        }
        assert_eq!(ticks(&mut w, 0.81, 1.0), None);
        // Nothing at all while the service runs on time: stale once, after
        // the threshold; the next state ends it.
        let (at, age) = ticks(&mut w, 1.0, 2.0).unwrap();
        assert!(at > 1.1 && at < 1.13 && age > 0.3, "{at} {age}");
        assert!(w.stale());
        assert_eq!(ticks(&mut w, 1.2, 1.5), None);
        assert!(w.on_state(0.8, 1.5, 0.3, 10.0).is_some());
        assert!(!w.stale());
    }

    fn descend(d: &mut LandDetector, speed: f64, t0: f64) -> (f64, LandEvents) {
        // From 1 m at `speed`, 50 Hz, then resting on the ground 1 s.
        let (mut t, mut z, mut all) = (t0, -1.0, LandEvents::default());
        while t < t0 + 1.0 / speed + 1.0 {
            let v = if z < 0.0 { speed } else { 0.0 };
            let e = d.on_state(t, Vector3::new(0.0, 0.0, z), Vector3::new(0.0, 0.0, v), 0.0);
            all.landed |= e.landed;
            all.impact = all.impact.or(e.impact);
            t += 0.02;
            z = (z + v * 0.02).min(0.0);
        }
        (t, all)
    }

    #[test]
    fn land_detector_tells_a_landing_from_an_impact_and_a_tip_over() {
        let mut d = LandDetector::new(LandLimits::default());
        assert!(!d.on_ground());
        let (t, e) = descend(&mut d, 0.3, 0.0);
        assert!(e.landed && e.impact.is_none() && d.landed(), "{e:?}");
        // Lifts off: no longer landed; comes down at 4 m/s: an impact.
        d.on_state(
            t,
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(0.0, 0.0, -1.0),
            0.0,
        );
        assert!(!d.landed() && !d.on_ground());
        let (_, e) = descend(&mut d, 4.0, t + 0.02);
        assert!((e.impact.unwrap() - 4.0).abs() < 1e-9, "{e:?}");
        // Hovering at 5 cm, still: on the ground (disarm allowed) at once,
        // never landed; at 1 cm landed after the dwell.
        let mut d = LandDetector::new(LandLimits::default());
        let z = |h: f64| Vector3::new(2.0, 0.0, -h);
        let e = d.on_state(0.0, z(0.05), Vector3::zeros(), 0.0);
        assert!(d.on_ground() && !e.landed);
        assert!(!d.on_state(0.6, z(0.05), Vector3::zeros(), 0.0).landed);
        assert!(!d.on_state(0.7, z(0.01), Vector3::zeros(), 0.0).landed);
        assert!(d.on_state(1.2, z(0.01), Vector3::zeros(), 0.0).landed);
        // Tilt: once beyond the limit, again only after recovering.
        let mut d = LandDetector::new(LandLimits::default());
        let z = Vector3::new(0.0, 0.0, -2.0);
        let e = d.on_state(0.0, z, Vector3::zeros(), tilt(1.2, 0.0));
        assert!((e.tilt.unwrap() - 1.2).abs() < 1e-9);
        assert!(d.on_state(0.1, z, Vector3::zeros(), 1.3).tilt.is_none());
        assert!(d.on_state(0.2, z, Vector3::zeros(), 0.1).tilt.is_none());
        assert!(d.on_state(0.3, z, Vector3::zeros(), 1.1).tilt.is_some());
    }
}
