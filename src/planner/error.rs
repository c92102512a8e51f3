//! Why a plan was refused, and the limits a plan is checked against.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A limit a plan is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Limit {
    /// Tilt of the body z axis from the vertical (bounds |roll| and |pitch|).
    Tilt,
    /// Total thrust within what the motors can give.
    Thrust,
    /// Each motor's speed within its range.
    MotorSpeed,
    /// Per-axis speed (and a leg's cruise speed).
    Velocity,
    /// Per-axis acceleration.
    Acceleration,
    /// Arm length within [l_min, l_max].
    ArmRange,
    /// |l̇| within the rate the planner may ask of the servo.
    ArmRate,
    /// |lateral offset| + l ≤ δ inside a corridor.
    Corridor,
}

impl Limit {
    /// Limits that depend on how fast the mission is flown; with
    /// `ignore_dynamics` they are reported but do not refuse a plan.
    pub fn is_dynamic(self) -> bool {
        matches!(
            self,
            Limit::Tilt | Limit::Thrust | Limit::MotorSpeed | Limit::Velocity | Limit::Acceleration
        )
    }

    /// Order in which refusals name limits: the attitude and thrust the
    /// vehicle cannot give first, then the kinematic bounds.
    pub(crate) fn priority(self) -> u8 {
        match self {
            Limit::Corridor => 0,
            Limit::ArmRange => 1,
            Limit::ArmRate => 2,
            Limit::Tilt => 3,
            Limit::Thrust => 4,
            Limit::MotorSpeed => 5,
            Limit::Velocity => 6,
            Limit::Acceleration => 7,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Limit::Tilt => "tilt",
            Limit::Thrust => "thrust",
            Limit::MotorSpeed => "motor speed",
            Limit::Velocity => "velocity",
            Limit::Acceleration => "acceleration",
            Limit::ArmRange => "arm length",
            Limit::ArmRate => "arm rate",
            Limit::Corridor => "corridor |offset| + arm",
        }
    }
}

/// The worst breach of one limit on one leg, found on the verification grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// Leg index (0-based into the plan's legs).
    pub leg: usize,
    /// Mission item (`seq`) that ends the leg.
    pub item: u16,
    pub limit: Limit,
    /// The value reached (SI units: rad, N, rad/s, m/s, m/s², m).
    pub value: f64,
    /// The bound it crossed.
    pub bound: f64,
    /// When, s in the plan's time base.
    pub t: f64,
}

impl Violation {
    /// How far over, as a ratio ≥ 1 of the allowed excursion.
    pub(crate) fn severity(&self) -> f64 {
        if self.bound.abs() > 0.0 {
            (self.value / self.bound).abs()
        } else {
            f64::INFINITY
        }
    }
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = self.limit.name();
        let (value, bound) = (self.value, self.bound);
        let cmp = if value > bound { ">" } else { "<" };
        let hint = if self.limit.is_dynamic() {
            "; needs slower timing"
        } else {
            ""
        };
        write!(f, "leg {} (item {}): ", self.leg + 1, self.item)?;
        match self.limit {
            Limit::Tilt => write!(
                f,
                "{what} {:.1}° {cmp} {:.1}° limit",
                value.to_degrees(),
                bound.to_degrees()
            )?,
            // Newtons here; `PlanError` adds the figure in units of m·g.
            Limit::Thrust => write!(f, "{what} {value:.2} N {cmp} {bound:.2} N limit")?,
            Limit::MotorSpeed => write!(f, "{what} {value:.0} rad/s {cmp} {bound:.0} rad/s limit")?,
            Limit::Velocity => write!(f, "{what} {value:.2} m/s {cmp} {bound:.2} m/s limit")?,
            Limit::Acceleration => write!(f, "{what} {value:.2} m/s² {cmp} {bound:.2} m/s² limit")?,
            Limit::ArmRange => write!(f, "{what} {value:.4} m {cmp} {bound:.4} m limit")?,
            Limit::ArmRate => write!(f, "{what} {value:.3} m/s {cmp} {bound:.3} m/s limit")?,
            Limit::Corridor => write!(f, "{what} {value:.4} m > δ = {bound:.4} m")?,
        }
        write!(f, " at t = {:.2} s{hint}", self.t)
    }
}

/// Why no plan was made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("the mission has no legs to plan")]
    NoLegs,
    /// The caller stopped the automatic timing (its progress said so).
    #[error("planning cancelled")]
    Cancelled,
    #[error("start state: {0}")]
    BadStart(String),
    #[error("planner settings: {0}")]
    BadConfig(String),
    #[error("leg {} (item {item}): {why}", leg + 1)]
    BadLeg { leg: usize, item: u16, why: String },
    #[error(
        "leg {} (item {item}): corridor half-width δ = {half_width:.3} m is narrower than the \
         shortest arm {arm_min:.3} m",
        leg + 1
    )]
    CorridorTooNarrow {
        leg: usize,
        item: u16,
        half_width: f64,
        arm_min: f64,
    },
    /// The timing given (or found) breaks limits; the first is the binding one.
    #[error("{}", describe_violations(.violations, *.weight))]
    LimitsExceeded {
        violations: Vec<Violation>,
        /// m·g, N, to state thrust in g-units.
        weight: f64,
    },
    /// The QP has no solution; the certificate names the constraint group
    /// that conflicts when it can.
    #[error("{}", describe_infeasible(*.leg, *.item, *.limit))]
    Infeasible {
        leg: Option<usize>,
        item: Option<u16>,
        limit: Option<Limit>,
    },
    #[error("QP solver failed: {status}")]
    NumericalError { status: String },
    #[error("automatic timing found no feasible durations after {iterations} tries: {last}")]
    TimingNotFound { iterations: usize, last: String },
}

fn describe_violations(v: &[Violation], weight: f64) -> String {
    let one = |x: &Violation| {
        if x.limit == Limit::Thrust && weight > 0.0 {
            format!(
                "{x} ({:.2} mg vs {:.2} mg)",
                x.value / weight,
                x.bound / weight
            )
        } else {
            x.to_string()
        }
    };
    // The first (binding) breach, then the worst of each other limit.
    let Some(first) = v.first() else {
        return "limits exceeded".into();
    };
    let mut s = one(first);
    let mut named = vec![first.limit];
    for x in v {
        if named.contains(&x.limit) {
            continue;
        }
        named.push(x.limit);
        s.push_str("; also ");
        s.push_str(&one(x));
    }
    s
}

fn describe_infeasible(leg: Option<usize>, item: Option<u16>, limit: Option<Limit>) -> String {
    let place = match (leg, item) {
        (Some(l), Some(i)) => format!("leg {} (item {i}): ", l + 1),
        (Some(l), None) => format!("leg {}: ", l + 1),
        _ => String::new(),
    };
    match limit {
        Some(Limit::Corridor) => format!(
            "{place}no trajectory keeps |offset| + arm within the corridor with this timing \
             and these waypoints"
        ),
        Some(l) if l.is_dynamic() => format!(
            "{place}no trajectory keeps the {} limit with this timing; needs slower timing",
            l.name()
        ),
        Some(l) => format!("{place}no trajectory keeps the {} limit", l.name()),
        None => format!("{place}the waypoint and continuity constraints admit no trajectory"),
    }
}
