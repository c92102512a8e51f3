//! The commander: the flight modes and which transitions are allowed.
//! Pure state (no I/O): the service asks it, then acts.

use nalgebra::Vector3;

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
