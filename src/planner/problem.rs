//! The planning problem's data: the validated inputs (`Setup`) and each
//! leg's geometry (`LegGeom`), checked once before anything is solved.

use super::{CorridorMode, PlanError, PlannerConfig, StartState};
use crate::mission::{Corridor, Leg};
use morphlink_vehicle::Vehicle;
use nalgebra::{Matrix3, Vector3};

/// One leg with everything the QP needs, validated.
#[derive(Debug, Clone)]
pub(crate) struct LegGeom {
    pub item: u16,
    pub from: Vector3<f64>,
    pub to: Vector3<f64>,
    /// Unit direction from → to.
    pub dir: Vector3<f64>,
    /// I − e·eᵀ: maps r − from to the lateral offset d(t).
    pub lateral: Matrix3<f64>,
    pub corridor: Option<Corridor>,
    pub speed: Option<f64>,
    pub arm_at_end: Option<f64>,
    pub hold: f64,
    pub duration: Option<f64>,
}

/// The validated inputs of one planning problem.
pub(crate) struct Setup<'a> {
    pub vehicle: &'a Vehicle,
    pub start: StartState,
    pub legs: Vec<LegGeom>,
    pub cfg: &'a PlannerConfig,
    pub degree: usize,
    /// Solve as a trial timing: one Clarabel attempt with few iterations
    /// and no retry ladder. A trial the solver cannot settle quickly is
    /// near infeasible and counts as breaking; on long_corridors such
    /// retries were most of the fast timing's time.
    pub quick: bool,
}

impl Setup<'_> {
    pub fn np1(&self) -> usize {
        self.degree + 1
    }

    /// Column of control point `k` of dimension `dim` on segment `seg`.
    pub fn var(&self, seg: usize, dim: usize, k: usize) -> usize {
        (seg * 4 + dim) * self.np1() + k
    }

    pub fn n_vars(&self) -> usize {
        self.legs.len() * 4 * self.np1()
    }

    /// Orders of derivative forced to zero where the vehicle comes to rest
    /// (end of the plan, holds): 1..4, or 1..3 for degree 6 so that a single
    /// leg still has a solution.
    pub fn rest_orders(&self) -> usize {
        4.min(self.degree - 3)
    }

    /// Samples h for a corridor in `Samples` mode (the corridor's own h wins).
    pub fn samples_for(&self, c: &Corridor) -> Option<u32> {
        match self.cfg.corridor {
            CorridorMode::ControlPoints => None,
            CorridorMode::Samples(h) => Some(if c.samples > 0 { c.samples } else { h }),
        }
    }
}

fn finite3(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Check every input and precompute each leg's geometry.
pub(crate) fn validate<'a>(
    vehicle: &'a Vehicle,
    start: &StartState,
    legs: &[Leg],
    cfg: &'a PlannerConfig,
) -> Result<Setup<'a>, PlanError> {
    if legs.is_empty() {
        return Err(PlanError::NoLegs);
    }
    let bad_cfg = |s: &str| Err(PlanError::BadConfig(s.to_string()));
    if !(6..=15).contains(&cfg.degree) {
        return bad_cfg("degree must be between 6 and 15");
    }
    if !(cfg.mu_r.is_finite() && cfg.mu_r > 0.0 && cfg.mu_l.is_finite() && cfg.mu_l > 0.0) {
        return bad_cfg("mu_r and mu_l must be finite and > 0");
    }
    if !(cfg.mass_margin.is_finite() && (0.0..=1.0).contains(&cfg.mass_margin)) {
        return bad_cfg("mass_margin must be in [0, 1]");
    }
    if !(cfg.verify_step.is_finite() && cfg.verify_step > 0.0 && cfg.verify_step <= 1.0) {
        return bad_cfg("verify_step must be in (0, 1] s");
    }
    let arm = &vehicle.arm;
    if !(finite3(&start.pos) && finite3(&start.vel) && finite3(&start.acc) && finite3(&start.jerk))
    {
        return Err(PlanError::BadStart(
            "position, velocity, acceleration and jerk must be finite".into(),
        ));
    }
    if !(start.arm.is_finite() && start.arm >= arm.min && start.arm <= arm.max) {
        return Err(PlanError::BadStart(format!(
            "arm length {} m outside [{}, {}] m",
            start.arm, arm.min, arm.max
        )));
    }
    if !(start.arm_rate.is_finite() && start.arm_rate.abs() <= arm.rate_max) {
        return Err(PlanError::BadStart(format!(
            "arm rate {} m/s beyond ±{} m/s",
            start.arm_rate, arm.rate_max
        )));
    }
    let mut from = start.pos;
    let mut out = Vec::with_capacity(legs.len());
    for (i, l) in legs.iter().enumerate() {
        let bad = |why: String| PlanError::BadLeg {
            leg: i,
            item: l.item,
            why,
        };
        if !finite3(&l.to) {
            return Err(bad("waypoint is not a finite position".into()));
        }
        let delta = l.to - from;
        let len = delta.norm();
        if len < 1e-6 {
            return Err(bad(format!("zero-length leg ({len:.2e} m)")));
        }
        if !(l.hold.is_finite() && l.hold >= 0.0) {
            return Err(bad(format!("hold {} s must be finite and ≥ 0", l.hold)));
        }
        if let Some(d) = l.duration {
            if !(d.is_finite() && d > 0.0) {
                return Err(bad(format!("duration {d} s must be finite and > 0")));
            }
        }
        if let Some(s) = l.speed {
            if !(s.is_finite() && s > 0.0) {
                return Err(bad(format!("speed {s} m/s must be finite and > 0")));
            }
        }
        if let Some(a) = l.arm_at_end {
            if !(a.is_finite() && a >= arm.min && a <= arm.max) {
                return Err(bad(format!(
                    "arm length {a} m at the waypoint outside [{}, {}] m",
                    arm.min, arm.max
                )));
            }
        }
        let corridor = match l.corridor {
            None => None,
            Some(c) => {
                if !(c.half_width.is_finite() && c.half_width > 0.0) {
                    return Err(bad(format!(
                        "corridor half-width {} m must be finite and > 0",
                        c.half_width
                    )));
                }
                if c.half_width < arm.min {
                    return Err(PlanError::CorridorTooNarrow {
                        leg: i,
                        item: l.item,
                        half_width: c.half_width,
                        arm_min: arm.min,
                    });
                }
                let d = c.physical_half_width;
                if !(d.is_finite() && d >= 0.0) {
                    return Err(bad(format!(
                        "corridor physical half-width {d} m is invalid"
                    )));
                }
                let c = Corridor {
                    physical_half_width: if d == 0.0 { c.half_width } else { d },
                    ..c
                };
                if matches!(cfg.corridor, CorridorMode::Samples(0)) && c.samples == 0 {
                    return bad_cfg("Samples(h) needs h ≥ 1 (or the corridor's own h)");
                }
                Some(c)
            }
        };
        // A leg flown from rest to rest (after a hold, up to a hold or the
        // end) has 2 + 2·rest endpoint conditions per axis.
        let rest = 4.min(cfg.degree - 3);
        let starts_at_rest = i > 0 && legs[i - 1].hold > 0.0;
        let ends_at_rest = l.hold > 0.0 || i + 1 == legs.len();
        if starts_at_rest && ends_at_rest && 2 + 2 * rest > cfg.degree + 1 {
            return Err(bad(format!(
                "flown from rest to rest (hold before and after) it needs degree ≥ {}, not {}",
                2 * rest + 1,
                cfg.degree
            )));
        }
        let dir = delta / len;
        out.push(LegGeom {
            item: l.item,
            from,
            to: l.to,
            dir,
            lateral: Matrix3::identity() - dir * dir.transpose(),
            corridor,
            speed: l.speed,
            arm_at_end: l.arm_at_end,
            hold: l.hold,
            duration: l.duration,
        });
        from = l.to;
    }
    Ok(Setup {
        vehicle,
        start: *start,
        legs: out,
        cfg,
        degree: cfg.degree,
        quick: false,
    })
}
