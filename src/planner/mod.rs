//! The morph-aware minimum-snap planner (seed §3).
//!
//! σ(t) = [x, y, z, l] is one Bernstein polynomial per leg on normalized
//! time. The cost μr∫‖r⁽⁴⁾‖² + μl∫l̈² has an exact Hessian (Bernstein Gram
//! matrices); waypoints, the start state, continuity of derivatives 0..4 and
//! a hover at the end are equalities; arm range and rate, per-axis velocity
//! and acceleration and the corridor condition |e_a·d(t)| + l(t) ≤ δ are
//! written on control points, which bounds them for every t (convex hull),
//! not only at samples. Clarabel solves it ("solve, check, add": only the
//! bound rows a solution breaks are added and the QP re-solved).
//!
//! Leg durations come from the mission or from [`timing`]: the shortest
//! durations whose plan keeps tilt, thrust, motor speeds, velocity and
//! acceleration on a 1 ms grid through the flatness map.
//!
//! Holds (`Leg::hold` > 0) are modelled: the vehicle comes to rest at that
//! waypoint (derivatives 1..4 zero, arm too) and a stationary segment of the
//! hold's length follows in the trajectory. Per-leg yaw is not planned: the
//! trajectory flies ψ = 0 as the seed does.

pub mod bernstein;
mod cost;
mod eliminate;
pub mod error;
mod poly;
mod problem;
mod qp;
mod rows;
mod solver;
mod timing;
pub mod trajectory;
mod verify;

pub use error::{Limit, PlanError, Violation};
pub use timing::TimingMethod;
pub use trajectory::{Segment, Trajectory};

use crate::mission::{Corridor, Leg};
use crate::qp_json::QpJson;
use morphlink_vehicle::Vehicle;
use nalgebra::Vector3;
use problem::{validate, Setup};
use qp::SolveError;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::time::Instant;

/// How corridor constraints are imposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CorridorMode {
    /// On the Bernstein control points of the offset and arm: holds for
    /// every t of the leg (the default).
    ControlPoints,
    /// The paper's h sample points per corridor (a corridor's own nonzero h
    /// overrides this one); then checked on the verification grid and
    /// refined with a sample at each breach until none is left.
    Samples(u32),
}

/// Planner settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannerConfig {
    /// Polynomial degree per segment, 6..=15. 11 by default: with
    /// continuity up to snap a degree-7 piece has almost no freedom left,
    /// and its smooth stops need ~2.3× the average speed, so automatic
    /// timing is much slower; 7 reproduces the seed's shapes; the paper's 6
    /// is selectable (its snap is then left free at rest points).
    pub degree: usize,
    /// Weight of ∫‖r⁽⁴⁾‖² (position snap).
    pub mu_r: f64,
    /// Weight of ∫ l̈² (arm acceleration).
    pub mu_l: f64,
    pub corridor: CorridorMode,
    /// Report tilt, thrust, motor, velocity and acceleration breaches
    /// without refusing the plan (and do not impose velocity/acceleration
    /// rows): the paper's problem.
    pub ignore_dynamics: bool,
    /// Verification grid step, s.
    pub verify_step: f64,
    /// Keep the final QP (as JSON) in [`Plan::qp`].
    pub export_qp: bool,
    /// How durations the mission leaves open are chosen.
    #[serde(default)]
    pub timing: TimingMethod,
    /// How much heavier than its file the vehicle may be for the plans the
    /// automatic timing makes (durations it chooses keep thrust and motor
    /// speeds for a vehicle this fraction heavier; given durations are held
    /// to the file's own). Timed to the file's limits alone, a plan leaves
    /// no thrust for what the model does not know: the paper mission timed
    /// that way drops 0.3–0.9 m in the corridor on a vehicle 15 % heavier.
    #[serde(default = "default_mass_margin")]
    pub mass_margin: f64,
}

fn default_mass_margin() -> f64 {
    0.15
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            degree: 11,
            mu_r: 1.0,
            mu_l: 1.0,
            corridor: CorridorMode::ControlPoints,
            ignore_dynamics: false,
            verify_step: 1e-3,
            export_qp: false,
            timing: TimingMethod::Fast,
            mass_margin: default_mass_margin(),
        }
    }
}

/// Where the plan starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StartState {
    /// Position, NED, m.
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub acc: Vector3<f64>,
    /// Jerk, m/s³: through flatness the body rates, so a vehicle at rest
    /// starts with zero jerk (else the plan would ask for a rate step).
    pub jerk: Vector3<f64>,
    /// Arm length, m.
    pub arm: f64,
    /// Arm rate, m/s.
    pub arm_rate: f64,
}

impl StartState {
    /// At rest at `pos` with the arms at `arm`.
    pub fn hover(pos: Vector3<f64>, arm: f64) -> Self {
        Self {
            pos,
            vel: Vector3::zeros(),
            acc: Vector3::zeros(),
            jerk: Vector3::zeros(),
            arm,
            arm_rate: 0.0,
        }
    }
}

/// One planned leg, in the trajectory's time base.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LegPlan {
    pub item: u16,
    pub from: Vector3<f64>,
    pub to: Vector3<f64>,
    /// Departure from `from`, s.
    pub t_start: f64,
    /// Arrival at `to`, s (a hold, if any, follows).
    pub t_end: f64,
    pub corridor: Option<Corridor>,
}

/// Clearance of one corridor leg on the verification grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorridorReport {
    /// Leg index (0-based).
    pub leg: usize,
    /// min over the leg of D − |offset_axis| − l, worst axis, m.
    pub min_clearance: f64,
    /// The same against δ, m (≥ 0 when the corridor holds).
    pub min_margin: f64,
    /// Grid points with |offset| + l > δ.
    pub violations: usize,
}

/// Everything the plan reaches on the verification grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeasibilityReport {
    /// Largest |v| per axis (N, E, D), m/s.
    pub max_speed: [f64; 3],
    /// Largest |a| per axis, m/s².
    pub max_accel: [f64; 3],
    /// Largest tilt from vertical, rad.
    pub max_tilt: f64,
    /// (min, max) total thrust, N.
    pub thrust_range: (f64, f64),
    /// (min, max) motor speed, rad/s.
    pub motor_speed_range: (f64, f64),
    /// (min, max) arm length, m.
    pub arm_range: (f64, f64),
    /// Largest |l̇|, m/s.
    pub max_arm_rate: f64,
    pub corridors: Vec<CorridorReport>,
    /// Worst breach per leg and limit, sorted by leg.
    pub violations: Vec<Violation>,
}

/// Size and cost of the planning work.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanStats {
    /// Wall time of the whole `plan` call, ms.
    pub plan_time_ms: f64,
    /// Time inside Clarabel, ms, all solves.
    pub solve_time_ms: f64,
    pub qp_solves: usize,
    /// Of the final QP.
    pub variables: usize,
    pub equalities: usize,
    pub inequalities: usize,
}

/// A planned mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub trajectory: Trajectory,
    pub legs: Vec<LegPlan>,
    pub report: FeasibilityReport,
    pub stats: PlanStats,
    /// The final QP, with `export_qp`.
    pub qp: Option<QpJson>,
}

impl Plan {
    /// min over corridors of D − |offset| − l, m; `None` without corridors.
    pub fn min_clearance(&self) -> Option<f64> {
        self.report
            .corridors
            .iter()
            .map(|c| c.min_clearance)
            .reduce(f64::min)
    }

    /// Total duration, s.
    pub fn duration(&self) -> f64 {
        self.trajectory.duration()
    }
}

/// How far the automatic timing has got (for a progress display).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanProgress {
    /// Trial timings solved and verified so far.
    pub trials: usize,
    /// The most the method will try.
    pub max_trials: usize,
    /// Total duration of the shortest timing that kept every limit so far, s.
    pub best_total_s: Option<f64>,
}

/// Plan `legs` from `start` for `vehicle`.
pub fn plan(
    vehicle: &Vehicle,
    start: &StartState,
    legs: &[Leg],
    cfg: &PlannerConfig,
) -> Result<Plan, PlanError> {
    plan_with_progress(
        vehicle,
        start,
        legs,
        cfg,
        &mut |_| ControlFlow::Continue(()),
    )
}

/// [`plan`], calling `progress` after each trial timing of the automatic
/// timing (fixed timing has none). `progress` returning `Break` stops the
/// timing before its next solve: the result is [`PlanError::Cancelled`].
pub fn plan_with_progress(
    vehicle: &Vehicle,
    start: &StartState,
    legs: &[Leg],
    cfg: &PlannerConfig,
    progress: &mut dyn FnMut(PlanProgress) -> ControlFlow<()>,
) -> Result<Plan, PlanError> {
    let t0 = Instant::now();
    let setup = validate(vehicle, start, legs, cfg)?;
    let mut out = if setup.legs.iter().all(|l| l.duration.is_some()) {
        let durations: Vec<f64> = setup.legs.iter().filter_map(|l| l.duration).collect();
        fixed_timing(&setup, &durations)?
    } else {
        timing::allocate(&setup, progress)?
    };
    out.stats.plan_time_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok(out)
}

/// Plan with every duration given; refuse a timing that breaks a limit.
fn fixed_timing(setup: &Setup, durations: &[f64]) -> Result<Plan, PlanError> {
    let kinematic = !setup.cfg.ignore_dynamics;
    let mut counts = Counts::default();
    let refuse = |plan: Plan| {
        let bad = refusals(setup, &plan.report);
        if bad.is_empty() {
            Ok(plan)
        } else {
            Err(PlanError::LimitsExceeded {
                violations: bad,
                weight: setup.vehicle.weight(),
            })
        }
    };
    match evaluate(setup, durations, kinematic, false, &mut counts) {
        Ok((plan, _)) => refuse(plan),
        Err(e @ SolveError::Infeasible { .. }) if kinematic => {
            // No trajectory keeps the velocity/acceleration bounds (with the
            // rest) in this time: say what the plan without them would
            // need instead, or why even that has no solution.
            let err = to_plan_error(setup, e);
            match evaluate(setup, durations, false, false, &mut counts) {
                Ok((plan, _)) => refuse(plan).and(Err(err)),
                Err(e) => Err(to_plan_error(setup, e)),
            }
        }
        Err(e) => Err(to_plan_error(setup, e)),
    }
}

/// Solver calls made so far for one `plan` call (timing trials included).
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Counts {
    pub solves: usize,
    pub solve_ms: f64,
}

/// Solve, build the trajectory and verify it; also returns, per leg, the
/// factors by which it would have to be slowed to meet its tightest limits
/// (with `factors`, else zeros).
pub(crate) fn evaluate(
    setup: &Setup,
    durations: &[f64],
    kinematic: bool,
    factors: bool,
    counts: &mut Counts,
) -> Result<(Plan, verify::Factors), SolveError> {
    evaluate_warm(
        setup,
        durations,
        kinematic,
        factors,
        counts,
        &mut Vec::new(),
    )
}

/// [`evaluate`] starting from the grid rows `warm` (a previous trial's),
/// which it replaces with this solve's (on success, or when the QP has no
/// solution: the rows its rounds added).
pub(crate) fn evaluate_warm(
    setup: &Setup,
    durations: &[f64],
    kinematic: bool,
    factors: bool,
    counts: &mut Counts,
    warm: &mut Vec<rows::GridRow>,
) -> Result<(Plan, verify::Factors), SolveError> {
    let sol = match qp::solve(setup, durations, kinematic, warm) {
        Ok(s) => s,
        Err(e) => {
            match &e {
                SolveError::Infeasible {
                    solves,
                    solve_ms,
                    grid_rows,
                    ..
                } => {
                    counts.solves += solves;
                    counts.solve_ms += solve_ms;
                    // The rows its rounds found hold at longer durations
                    // too: the next trial (a stretched timing) starts from
                    // them rather than finding them again a round at a time.
                    warm.clone_from(grid_rows);
                }
                SolveError::Numerical {
                    solves, solve_ms, ..
                } => {
                    counts.solves += solves;
                    counts.solve_ms += solve_ms;
                }
            }
            return Err(e);
        }
    };
    counts.solves += sol.solves;
    counts.solve_ms += sol.solve_ms;
    warm.clone_from(&sol.grid_rows);
    let (trajectory, legs, leg_of_segment) = build(setup, durations, &sol.control);
    let ver = verify::verify(
        setup,
        &trajectory,
        &leg_of_segment,
        setup.cfg.verify_step,
        factors,
    );
    let plan = Plan {
        trajectory,
        legs,
        report: ver.report,
        stats: PlanStats {
            plan_time_ms: 0.0,
            solve_time_ms: counts.solve_ms,
            qp_solves: counts.solves,
            variables: sol.variables,
            equalities: sol.equalities,
            inequalities: sol.inequalities,
        },
        qp: sol.qp,
    };
    Ok((plan, ver.factors))
}

/// Breaches that refuse a plan under the configuration, binding one first.
pub(crate) fn refusals(setup: &Setup, rep: &FeasibilityReport) -> Vec<Violation> {
    let mut bad: Vec<Violation> = rep
        .violations
        .iter()
        .filter(|v| !(setup.cfg.ignore_dynamics && v.limit.is_dynamic()))
        .copied()
        .collect();
    bad.sort_by(|a, b| {
        a.limit
            .priority()
            .cmp(&b.limit.priority())
            .then(b.severity().total_cmp(&a.severity()))
    });
    bad
}

pub(crate) fn to_plan_error(setup: &Setup, e: SolveError) -> PlanError {
    match e {
        SolveError::Infeasible { leg, limit, .. } => PlanError::Infeasible {
            leg,
            item: leg.map(|l| setup.legs[l].item),
            limit,
        },
        SolveError::Numerical { status, .. } => PlanError::NumericalError { status },
    }
}

/// Trajectory segments (legs, then a stationary segment per hold), the
/// legs' times, and the leg each segment belongs to.
fn build(
    setup: &Setup,
    durations: &[f64],
    control: &[[Vec<f64>; 4]],
) -> (Trajectory, Vec<LegPlan>, Vec<usize>) {
    let mut segments = Vec::new();
    let mut legs = Vec::new();
    let mut owner = Vec::new();
    let mut t = 0.0;
    for (i, g) in setup.legs.iter().enumerate() {
        segments.push(Segment {
            t0: t,
            duration: durations[i],
            control: control[i].clone(),
        });
        owner.push(i);
        legs.push(LegPlan {
            item: g.item,
            from: g.from,
            to: g.to,
            t_start: t,
            t_end: t + durations[i],
            corridor: g.corridor,
        });
        t += durations[i];
        if g.hold > 0.0 {
            let end: [Vec<f64>; 4] = std::array::from_fn(|d| {
                let c = &control[i][d];
                vec![c[c.len() - 1]; c.len()]
            });
            segments.push(Segment {
                t0: t,
                duration: g.hold,
                control: end,
            });
            owner.push(i);
            t += g.hold;
        }
    }
    (Trajectory { segments, yaw: 0.0 }, legs, owner)
}

#[cfg(test)]
mod regression {
    use super::*;

    /// Collinear legs along one world axis with a corridor: once a
    /// degenerate (duplicated-row) QP that Clarabel could not solve.
    #[test]
    fn axis_aligned_corridor_leg_solves() {
        let v = Vehicle::paper();
        let s = StartState::hover(Vector3::new(0.0, 0.0, -3.0), 0.18);
        let pts = [2.852910331057186, 0.0, -2.7641981379334806, 0.0];
        let durations = [
            1.8054988754849897,
            2.553165129976887,
            2.215665451956795,
            3.394370922525219,
        ];
        let legs: Vec<Leg> = pts
            .iter()
            .zip(durations)
            .enumerate()
            .map(|(i, (&e, d))| Leg {
                item: i as u16 + 1,
                to: Vector3::new(0.0, e, -3.0),
                hold: 0.0,
                yaw: None,
                corridor: (i == 2).then_some(Corridor {
                    half_width: 0.25,
                    physical_half_width: 0.3,
                    samples: 0,
                }),
                duration: Some(d),
                arm_at_end: None,
                speed: None,
            })
            .collect();
        let cfg = PlannerConfig {
            ignore_dynamics: true,
            ..PlannerConfig::default()
        };
        let p = plan(&v, &s, &legs, &cfg).unwrap();
        assert_eq!(p.report.corridors[0].violations, 0);
    }

    /// Large enough for the equalities to be eliminated: the same plan as
    /// the full QP (which `export_qp` solves), to solver tolerance, with the
    /// waypoints met exactly.
    #[test]
    fn eliminated_equalities_give_the_full_problems_plan() {
        let v = Vehicle::paper();
        let s = StartState::hover(Vector3::new(0.0, 0.0, -3.0), 0.18);
        let legs = zigzag(30);
        let cfg = PlannerConfig {
            ignore_dynamics: true,
            ..PlannerConfig::default()
        };
        assert!(30 * 4 * (cfg.degree + 1) >= qp::ELIMINATE_FROM_VARS);
        let reduced = plan(&v, &s, &legs, &cfg).unwrap();
        let full = plan(
            &v,
            &s,
            &legs,
            &PlannerConfig {
                export_qp: true,
                ..cfg.clone()
            },
        )
        .unwrap();
        // On the full QP: the reduced solution is feasible and at least as
        // good (the arm's ∫l̈² is a small part of the cost, so the full
        // solve's arm is only resolved to a few mm; the position to µm).
        let qp = full.qp.as_ref().unwrap();
        let x: Vec<f64> = reduced
            .trajectory
            .segments
            .iter()
            .flat_map(|s| s.control.iter().flatten().copied())
            .collect();
        assert_eq!(x.len(), qp.n);
        assert!(qp.max_violation(&x) < 1e-9, "{}", qp.max_violation(&x));
        let (jr, jf) = (qp.objective(&x), qp.objective(&qp.x));
        assert!(jr <= jf * (1.0 + 1e-7), "cost {jr} vs {jf}");
        let (tr, tf) = (&reduced.trajectory, &full.trajectory);
        let mut worst = [0.0f64; 4];
        let mut t = 0.0;
        while t <= tr.end_time() {
            let (a, b) = (tr.eval(t, 0), tf.eval(t, 0));
            for d in 0..4 {
                worst[d] = worst[d].max((a[d] - b[d]).abs());
            }
            t += 0.01;
        }
        assert!(worst[..3].iter().all(|&w| w < 1e-4), "position {worst:?}");
        assert!(worst[3] < 0.02, "arm {worst:?}");
        for (i, l) in reduced.legs.iter().enumerate() {
            let end = tr.position(l.t_end);
            assert!((end - legs[i].to).norm() < 1e-9, "waypoint {i}: {end}");
        }
        let (cr, cf) = (
            reduced.min_clearance().unwrap(),
            full.min_clearance().unwrap(),
        );
        assert!((cr - cf).abs() < 1e-3, "clearance {cr} vs {cf}");
        assert!(reduced.report.corridors.iter().all(|c| c.violations == 0));
    }

    fn zigzag(n: usize) -> Vec<Leg> {
        (0..n)
            .map(|k| {
                let k_f = k as f64;
                Leg {
                    item: k as u16 + 1,
                    to: Vector3::new(
                        3.0 * k_f.cos() + 0.5 * k_f,
                        2.5 * (1.3 * k_f).sin(),
                        -3.0 - (0.7 * k_f).sin(),
                    ),
                    hold: 0.0,
                    yaw: None,
                    corridor: (k % 5 == 2).then_some(Corridor {
                        half_width: 0.25,
                        physical_half_width: 0.3,
                        samples: 0,
                    }),
                    duration: Some(2.5),
                    arm_at_end: None,
                    speed: None,
                }
            })
            .collect()
    }

    /// A long zig-zag (the benchmark's mission): once a numerical failure.
    #[test]
    fn long_zigzag_with_corridors_solves() {
        let v = Vehicle::paper();
        let s = StartState::hover(Vector3::new(0.0, 0.0, -3.0), 0.18);
        let legs = zigzag(20);
        let cfg = PlannerConfig {
            ignore_dynamics: true,
            ..PlannerConfig::default()
        };
        let p = plan(&v, &s, &legs, &cfg).unwrap();
        assert!(p.report.corridors.iter().all(|c| c.violations == 0));
    }
}
