//! The commander: the flight modes, the moves between them (take-off,
//! landing, return, the braking hold) and every transition, performed on
//! the core's state.

use std::sync::Arc;

use mavlink::dialects::common::{MavCmd, MavSeverity};
use nalgebra::Vector3;

use super::{fc_command, After, Core, Reference, FORCE_DISARM, SETTLE_S};
use crate::control::Estimate;
use crate::planner::trajectory::{Segment, Trajectory};

/// Flight modes; the number is the flight log's `mode` column. Ground
/// stations see PX4 modes instead (`px4_mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightMode {
    /// Disarmed on the ground.
    Standby = 0,
    /// Armed on the ground, motors idle.
    Armed = 1,
    Takeoff = 2,
    Mission = 3,
    Hold = 4,
    Land = 5,
    ReturnToLaunch = 6,
}

impl FlightMode {
    pub fn name(self) -> &'static str {
        match self {
            FlightMode::Standby => "standby",
            FlightMode::Armed => "armed",
            FlightMode::Takeoff => "take-off",
            FlightMode::Mission => "mission",
            FlightMode::Hold => "hold",
            FlightMode::Land => "land",
            FlightMode::ReturnToLaunch => "return to launch",
        }
    }

    pub fn armed(self) -> bool {
        self != FlightMode::Standby
    }

    /// Off the ground (or leaving it): the controller flies.
    pub fn flying(self) -> bool {
        !matches!(self, FlightMode::Standby | FlightMode::Armed)
    }
}

/// Why a command was refused (the STATUSTEXT says it).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("no state from the flight controller")]
    NoFcState,
    #[error("not armed")]
    NotArmed,
    #[error("already {0}")]
    Already(&'static str),
    #[error("no mission plan")]
    NoPlan,
    #[error("not in flight")]
    NotFlying,
    #[error("in flight: land first")]
    InFlight,
    #[error("{0}")]
    Other(String),
}

/// A degree-7 Bernstein segment from `a` to `b` over `duration`: four equal
/// control points at each end make velocity, acceleration and jerk zero at
/// both ends (a "smootherstep"), the shape used for take-off, landing and
/// the return leg, flown by the same controller as the plan.
pub fn smooth_move(
    t0: f64,
    a: Vector3<f64>,
    b: Vector3<f64>,
    arm: f64,
    yaw: f64,
    peak_speed: f64,
) -> Trajectory {
    smooth_move_morph(t0, a, b, [arm, arm], f64::INFINITY, yaw, peak_speed)
}

/// As [`smooth_move`], the arm going from `arm[0]` to `arm[1]` at most at
/// `arm_rate` (m/s) on the way: a plan entered at its start point then
/// finds the arm it starts with (a corridor may need a shorter one).
pub fn smooth_move_morph(
    t0: f64,
    a: Vector3<f64>,
    b: Vector3<f64>,
    arm: [f64; 2],
    arm_rate: f64,
    yaw: f64,
    peak_speed: f64,
) -> Trajectory {
    // Peak rate of the degree-7 smootherstep is 35/16 · distance / T.
    let dist = (b - a).norm();
    let duration = (35.0 / 16.0 * dist / peak_speed.max(1e-3))
        .max(35.0 / 16.0 * (arm[1] - arm[0]).abs() / arm_rate.max(1e-3))
        .max(1.0);
    let ends = |x: f64, y: f64| {
        let mut v = vec![x; 4];
        v.extend([y; 4]);
        v
    };
    let dim = |i: usize| ends(a[i], b[i]);
    Trajectory {
        segments: vec![Segment {
            t0,
            duration,
            control: [dim(0), dim(1), dim(2), ends(arm[0], arm[1])],
        }],
        yaw,
    }
}

/// A degree-7 Bernstein segment that brakes from position `p0` moving at
/// `v0` to rest, decelerating at most `a_max`: hold entered at speed. Its
/// control points are `p0` and three more along `v0·T/7` (velocity `v0`,
/// zero acceleration and jerk at the start), then four at the stop point
/// `p0 + v0·T/2`; the velocity points are v0, v0, v0, v0/2, 0, 0, 0 and
/// the acceleration points at most 3·|v0|/T, so T = 3·|v0|/a_max (at least
/// 1 s) keeps the braking within `a_max`. A reference at rest under a
/// vehicle at mission speed would instead overshoot by metres.
pub fn smooth_stop(
    t0: f64,
    p0: Vector3<f64>,
    v0: Vector3<f64>,
    arm: f64,
    yaw: f64,
    a_max: f64,
) -> Trajectory {
    let duration = (3.0 * v0.norm() / a_max.max(1e-3)).max(1.0);
    let step = v0 * duration / 7.0;
    let stop = p0 + v0 * duration / 2.0;
    let dim = |i: usize| {
        let mut c: Vec<f64> = (0..4).map(|k| p0[i] + step[i] * k as f64).collect();
        c.extend([stop[i]; 4]);
        c
    };
    Trajectory {
        segments: vec![Segment {
            t0,
            duration,
            control: [dim(0), dim(1), dim(2), vec![arm; 8]],
        }],
        yaw,
    }
}

/// The transitions: each command or event that changes the mode, and the
/// end of each move (what follows it, `After`).
impl Core {
    pub(super) fn arm(&mut self) -> Result<(), Refusal> {
        if self.mode.armed() {
            return Ok(());
        }
        if !self.fc_fresh() {
            return Err(Refusal::NoFcState);
        }
        self.build_pilot()
            .map_err(|e| Refusal::Other(format!("controller: {e}")))?;
        self.request_position_stream();
        self.send_fc(&fc_command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
        self.fs_armed();
        self.mode = FlightMode::Armed;
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Armed");
        Ok(())
    }

    pub(super) fn disarm(&mut self, force: bool) -> Result<(), Refusal> {
        // On the ground a disarm always works, whatever the mode says, and
        // is forced: the FC's own land detector may not agree yet (a hover
        // a centimetre up).
        let on_ground = self.mode.flying() && self.fs.land.on_ground();
        if self.mode.flying() && !force && !on_ground {
            return Err(Refusal::InFlight);
        }
        let p2 = if force || on_ground {
            FORCE_DISARM
        } else {
            0.0
        };
        self.send_fc(&fc_command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, p2));
        self.mode = FlightMode::Standby;
        self.reference = None;
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Disarmed");
        Ok(())
    }

    /// Fly `traj` (its time = FC time − `offset`) in `mode`, then `after`.
    /// The governor starts on time with no corridor to guard.
    pub(super) fn fly(&mut self, mode: FlightMode, traj: Trajectory, offset: f64, after: After) {
        // A re-timing of the plan flown is of no use once it is left.
        self.drop_refinement();
        self.set_entrances(&[]);
        self.mode = mode;
        self.reference = Some(Reference {
            traj: Arc::new(traj),
            offset,
            after,
        });
    }

    /// Fly to `target`, the arm going to `arm` on the way.
    pub(super) fn takeoff_to(
        &mut self,
        target: Vector3<f64>,
        arm: f64,
        after: After,
    ) -> Result<(), Refusal> {
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        let t = self.fc_time();
        let v = self.param("TKO_SPEED") as f64;
        let arms = [self.current_arm(), arm];
        let traj = smooth_move_morph(t, pos, target, arms, self.vehicle.arm.rate_max, 0.0, v);
        self.fly(FlightMode::Takeoff, traj, 0.0, after);
        Ok(())
    }

    pub(super) fn takeoff(&mut self, alt: f32) -> Result<(), Refusal> {
        match self.mode {
            FlightMode::Standby => return Err(Refusal::NotArmed),
            FlightMode::Armed => {}
            m => return Err(Refusal::Already(m.name())),
        }
        let alt = if alt.is_finite() && alt > 0.0 {
            alt as f64
        } else {
            self.param("TKO_ALT") as f64
        };
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        let arm = self.current_arm();
        self.takeoff_to(Vector3::new(pos.x, pos.y, -alt), arm, After::Hold)?;
        self.text(
            MavSeverity::MAV_SEVERITY_INFO,
            &format!("Taking off to {alt:.1} m"),
        );
        Ok(())
    }

    pub(super) fn land(&mut self) -> Result<(), Refusal> {
        if !self.mode.flying() {
            return Err(Refusal::NotFlying);
        }
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        self.land_from(pos);
        Ok(())
    }

    pub(super) fn land_from(&mut self, pos: Vector3<f64>) {
        let v = self.param("LND_SPEED") as f64;
        // A vehicle on the move brakes to rest first (failsafe landings).
        let mut traj = self
            .brake_here()
            .filter(|b| b.eval(b.start_time(), 1).norm() > 0.2)
            .unwrap_or(Trajectory {
                segments: Vec::new(),
                yaw: 0.0,
            });
        let (t, pos) = match traj.segments.is_empty() {
            true => (self.fc_time(), pos),
            false => (traj.end_time(), traj.position(traj.end_time())),
        };
        // Aim a little below the ground so the vehicle settles onto it.
        let ground = Vector3::new(pos.x, pos.y, 0.05);
        let down = smooth_move(t, pos, ground, self.current_arm(), traj.yaw, v);
        traj.segments.extend(down.segments);
        self.fly(FlightMode::Land, traj, 0.0, After::Disarm);
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Landing");
    }

    pub(super) fn return_to_launch(&mut self) -> Result<(), Refusal> {
        if !self.mode.flying() {
            return Err(Refusal::NotFlying);
        }
        let pos = self.fc_pos().ok_or(Refusal::NoFcState)?;
        let t = self.fc_time();
        let v = self.param("TKO_SPEED") as f64;
        let traj = smooth_move(
            t,
            pos,
            Vector3::new(0.0, 0.0, pos.z.min(-0.5)),
            self.current_arm(),
            0.0,
            v,
        );
        self.fly(FlightMode::ReturnToLaunch, traj, 0.0, After::Land);
        self.text(MavSeverity::MAV_SEVERITY_INFO, "Returning to launch");
        Ok(())
    }

    /// Brake to a hover (bounded tilt) from the state as it is: the
    /// operator's HOLD and every failsafe hold.
    pub(super) fn hold_here(&mut self) {
        let Some(traj) = self.brake_here() else {
            return;
        };
        self.fly(FlightMode::Hold, traj, 0.0, After::Hold);
    }

    /// A move that ends in hold has ended.
    pub(super) fn settle_hold(&mut self) {
        if self.mode != FlightMode::Hold {
            self.mode = FlightMode::Hold;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "Holding");
        }
    }

    /// The end of moves (and mission progress, in a mission).
    pub(super) fn progress(&mut self, t: f64, tr: f64, r: &Reference, est: &Estimate) {
        if self.mode == FlightMode::Mission {
            self.mission_progress(tr, r, est);
            return;
        }
        if tr < r.traj.end_time() + SETTLE_S {
            return;
        }
        // The mission start this move leads to, if still under way: its
        // plan, or `None` while it is being made.
        let ready = match r.after {
            After::Mission { id } => self
                .starting
                .as_ref()
                .filter(|s| s.id == id)
                .map(|s| s.plan.clone()),
            _ => None,
        };
        match r.after {
            After::Hold => self.settle_hold(),
            // At the start point: fly the plan once it is in (the
            // reference holds the point meanwhile).
            After::Mission { .. } => match ready {
                Some(Some(p)) => self.start_plan(p, t),
                Some(None) => self.wait_for_plan(),
                None => self.settle_hold(),
            },
            After::Land => self.land_from(est.pos),
            After::Disarm => {
                if est.pos.z > -0.1 && est.vel.norm() < 0.3 {
                    self.send_fc(&fc_command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0));
                    self.mode = FlightMode::Standby;
                    self.reference = None;
                    self.target = None;
                    self.text(MavSeverity::MAV_SEVERITY_INFO, "Landed: disarmed");
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_move_ends_at_rest_and_respects_peak_speed() {
        let a = Vector3::new(1.0, 2.0, 0.0);
        let b = Vector3::new(1.0, 2.0, -2.0);
        let tr = smooth_move(3.0, a, b, 0.15, 0.0, 0.5);
        let t1 = tr.end_time();
        assert!((tr.position(3.0) - a).norm() < 1e-12);
        assert!((tr.position(t1) - b).norm() < 1e-12);
        assert!(tr.eval(3.0, 1).norm() < 1e-12 && tr.eval(t1, 1).norm() < 1e-12);
        assert!(tr.eval(3.0, 2).norm() < 1e-9 && tr.eval(t1, 2).norm() < 1e-9);
        let peak = (0..=100)
            .map(|k| tr.eval(3.0 + (t1 - 3.0) * k as f64 / 100.0, 1).norm())
            .fold(0.0, f64::max);
        assert!((peak - 0.5).abs() < 1e-3, "peak {peak}");
        assert!((tr.arm(4.0) - 0.15).abs() < 1e-12);
    }

    #[test]
    fn smooth_move_morph_changes_the_arm_within_its_rate() {
        let a = Vector3::new(0.0, 0.0, -1.0);
        let tr = smooth_move_morph(0.0, a, a, [0.18, 0.12], 0.1, 0.0, 1.0);
        let t1 = tr.end_time();
        assert!((tr.arm(0.0) - 0.18).abs() < 1e-12 && (tr.arm(t1) - 0.12).abs() < 1e-12);
        let peak = (0..=100)
            .map(|k| tr.eval(t1 * k as f64 / 100.0, 1)[3].abs())
            .fold(0.0, f64::max);
        assert!(peak <= 0.1 + 1e-6, "arm rate {peak}");
        assert!((tr.position(t1 / 2.0) - a).norm() < 1e-12);
    }

    #[test]
    fn smooth_stop_continues_the_motion_and_brakes_within_a_max() {
        let p0 = Vector3::new(8.0, 5.6, -2.0);
        let v0 = Vector3::new(2.4, 2.6, -0.3);
        let tr = smooth_stop(10.0, p0, v0, 0.12, 0.0, 2.0);
        let t1 = tr.end_time();
        assert!((tr.position(10.0) - p0).norm() < 1e-12);
        let v = tr.eval(10.0, 1);
        assert!((Vector3::new(v[0], v[1], v[2]) - v0).norm() < 1e-9);
        assert!(tr.eval(10.0, 2).norm() < 1e-9, "no acceleration step");
        assert!(tr.eval(t1, 1).norm() < 1e-12);
        let peak = (0..=200)
            .map(|k| {
                let a = tr.eval(10.0 + (t1 - 10.0) * k as f64 / 200.0, 2);
                Vector3::new(a[0], a[1], a[2]).norm()
            })
            .fold(0.0, f64::max);
        assert!(peak <= 2.0 + 1e-9, "peak deceleration {peak}");
        // Straight on along the motion, to rest.
        let d = tr.position(t1) - p0;
        assert!(d.cross(&v0).norm() < 1e-9 && d.dot(&v0) > 0.0);
        // At rest it is a hold in place.
        let still = smooth_stop(0.0, p0, Vector3::zeros(), 0.12, 0.0, 2.0);
        assert!((still.position(0.5) - p0).norm() < 1e-12);
    }

    #[test]
    fn flight_log_numbers_and_flying() {
        // The flight log's `mode` column (demo analysis reads 3 as mission).
        assert_eq!(FlightMode::Mission as u32, 3);
        assert!(!FlightMode::Armed.flying() && FlightMode::Hold.flying());
    }
}
