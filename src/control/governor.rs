//! Reference governor: time scaling of the plan's clock so the vehicle does
//! not enter a corridor while it is far off its reference.
//!
//! The plan is flown at plan time τ(t) instead of t. Normally τ̇ = 1 and the
//! governor is invisible (τ = t exactly). When the position error grows past
//! `hold_error_m` (a burst, a gust) and a corridor entrance lies ahead, the
//! clock is braked — as late as `max_clock_accel` allows — so that τ stops
//! `entry_margin_s` plan-seconds before the entrance; the reference then
//! hovers at that point while the MPC recovers. Once the error is back under
//! `resume_error_m` (and the velocity error under `resume_speed_m_s`) the
//! clock accelerates back to τ̇ = 1 at up to `resume_clock_accel`, its τ̈
//! ramped up and back down at `resume_clock_jerk`: a step in τ̈ is a step of
//! p′·τ̈ in the reference's acceleration, i.e. a step in the tilt it asks,
//! which an FC attitude loop follows only with its lag.
//!
//! The reference stays consistent with its feed-forward: the controller
//! differentiates p(τ(t)) by the chain rule ([`PlanClock::flat_output`]),
//! so velocity scales with τ̇ and acceleration gains p′·τ̈. |τ̈| is bounded,
//! so the extra acceleration the governor asks for is at most
//! |p′|·`max_clock_accel`; τ̇ never leaves [0, 1] (the plan is never flown
//! faster than planned, so its dynamic limits still hold).
//!
//! Why braking late: a burst far from any corridor usually recovers before
//! the entrance, and then the plan is flown on time.

use crate::planner::trajectory::Trajectory;
use morphlink_vehicle::FlatOutput;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Thresholds and clock limits of the [`ReferenceGovernor`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GovernorConfig {
    /// Position error (m, 3-D, estimate vs reference) above which the clock
    /// is held before the next corridor entrance. The planned path leaves
    /// D − δ = 0.05 m of margin at worst in the paper scenario; undisturbed
    /// tracking stays near 0.01 m.
    pub hold_error_m: f64,
    /// Position error (m) under which a held clock resumes.
    pub resume_error_m: f64,
    /// Velocity error (m/s) under which a held clock resumes.
    pub resume_speed_m_s: f64,
    /// Largest |τ̈| while braking, 1/s².
    pub max_clock_accel: f64,
    /// τ̈ while resuming, 1/s² (gentler than braking: nothing is urgent
    /// then). 2.5: at 1.0 the hold after a burst just before an entrance
    /// kept the vehicle from settling within 3 s (3.2–3.4 s, sim and serve);
    /// at 3.0 the faster resume itself disturbs the settling again.
    pub resume_clock_accel: f64,
    /// |τ⃛| while resuming, 1/s³: τ̈ ramps from 0 up (to at most
    /// `resume_clock_accel`) and back to 0 as τ̇ reaches 1, so the
    /// reference's acceleration, and the tilt it asks, change at most by
    /// |p′|·this per second. With the step (an unbounded jerk) the resume
    /// after a burst 0.2 s before the entrance pulled the vehicle 0.05–0.07 m
    /// off again in Attitude mode, whose FC follows a tilt with ~0.17 s of
    /// lag. 2: the resume takes 2/√j = 1.4 s (τ̈ peaks at √j = 1.4 /s², under
    /// the cap); in `control_settling_sweep` (2 seeds, 0.1–1.0 m) 1.5, 2 and
    /// 3 settled those bursts in the same times, 4, 5, 10 and 20 did not
    /// (docs/benchmarks.md).
    pub resume_clock_jerk: f64,
    /// Braking starts once the deceleration needed to stop in time reaches
    /// this fraction of `max_clock_accel` (some left for the discretisation).
    pub brake_fraction: f64,
    /// Plan-seconds before an entrance where the held clock stops.
    pub entry_margin_s: f64,
}

impl Default for GovernorConfig {
    fn default() -> Self {
        Self {
            hold_error_m: 0.04,
            resume_error_m: 0.02,
            resume_speed_m_s: 0.1,
            max_clock_accel: 6.0,
            resume_clock_accel: 2.5,
            resume_clock_jerk: 2.0,
            brake_fraction: 0.8,
            entry_margin_s: 0.03,
        }
    }
}

/// Why a governor could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GovernorError {
    #[error("governor field `{field}` = {value} is invalid: {why}")]
    Invalid {
        field: &'static str,
        value: f64,
        why: &'static str,
    },
}

impl GovernorConfig {
    pub fn validate(&self) -> Result<(), GovernorError> {
        let pos = |field, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(GovernorError::Invalid {
                    field,
                    value,
                    why: "must be a finite number > 0",
                })
            }
        };
        pos("hold_error_m", self.hold_error_m)?;
        pos("resume_error_m", self.resume_error_m)?;
        pos("resume_speed_m_s", self.resume_speed_m_s)?;
        pos("max_clock_accel", self.max_clock_accel)?;
        pos("resume_clock_accel", self.resume_clock_accel)?;
        pos("resume_clock_jerk", self.resume_clock_jerk)?;
        pos("entry_margin_s", self.entry_margin_s)?;
        if self.resume_error_m > self.hold_error_m {
            return Err(GovernorError::Invalid {
                field: "resume_error_m",
                value: self.resume_error_m,
                why: "must not exceed hold_error_m",
            });
        }
        if !(self.brake_fraction > 0.0 && self.brake_fraction <= 1.0) {
            return Err(GovernorError::Invalid {
                field: "brake_fraction",
                value: self.brake_fraction,
                why: "must be in (0, 1]",
            });
        }
        Ok(())
    }
}

/// Plan time and its first two derivatives with respect to flight time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanClock {
    /// τ, plan seconds (the trajectory's time base).
    pub tau: f64,
    /// τ̇ ∈ [0, 1].
    pub rate: f64,
    /// τ̈, 1/s.
    pub accel: f64,
    /// τ⃛, 1/s² (a resume's ramp of τ̈). It enters the chain rule at the
    /// present instant only: [`PlanClock::ahead`] holds τ̈ (the ramp lasts a
    /// fraction of a second and the MPC absorbs the rest).
    #[serde(default)]
    pub jerk: f64,
}

impl PlanClock {
    /// The plan flown on time: τ = t.
    pub fn on_time(t: f64) -> Self {
        Self {
            tau: t,
            rate: 1.0,
            accel: 0.0,
            jerk: 0.0,
        }
    }

    pub fn is_on_time(&self) -> bool {
        self.rate == 1.0 && self.accel == 0.0 && self.jerk == 0.0
    }

    /// τ, τ̇ and τ̈ `h` flight-seconds ahead (h ≥ 0), τ̈ held until τ̇ reaches
    /// 0 or 1 (τ⃛ is kept at h = 0 only).
    pub fn ahead(&self, h: f64) -> PlanClock {
        let h = h.max(0.0);
        if h == 0.0 {
            return *self;
        }
        if self.accel == 0.0 {
            return Self {
                tau: self.tau + self.rate * h,
                jerk: 0.0,
                ..*self
            };
        }
        let bound = if self.accel > 0.0 { 1.0 } else { 0.0 };
        let h_hit = ((bound - self.rate) / self.accel).max(0.0);
        if h < h_hit {
            Self {
                tau: self.tau + self.rate * h + 0.5 * self.accel * h * h,
                rate: self.rate + self.accel * h,
                accel: self.accel,
                jerk: 0.0,
            }
        } else {
            Self {
                tau: self.tau
                    + self.rate * h_hit
                    + 0.5 * self.accel * h_hit * h_hit
                    + bound * (h - h_hit),
                rate: bound,
                accel: 0.0,
                jerk: 0.0,
            }
        }
    }

    /// The flat output of p(τ(t)) `h` flight-seconds ahead, derivatives with
    /// respect to flight time (chain rule with τ⁗ = 0):
    /// ṗ = p′τ̇, p̈ = p″τ̇² + p′τ̈, p⃛ = p‴τ̇³ + 3p″τ̇τ̈ + p′τ⃛,
    /// p⁗ = p⁗τ̇⁴ + 6p‴τ̇²τ̈ + 3p″τ̈² + 4p″τ̇τ⃛ (p′ = dp/dτ); the same for
    /// l and ψ (to second order).
    pub fn flat_output(&self, trajectory: &Trajectory, h: f64) -> FlatOutput {
        let c = self.ahead(h);
        let f = trajectory.flat_output(c.tau);
        if c.is_on_time() {
            return f;
        }
        let (s, a, j) = (c.rate, c.accel, c.jerk);
        let p = f.pos;
        let d2 = |x1: f64, x2: f64| x2 * s * s + x1 * a;
        FlatOutput {
            pos: [
                p[0],
                p[1] * s,
                p[2] * (s * s) + p[1] * a,
                p[3] * (s * s * s) + p[2] * (3.0 * s * a) + p[1] * j,
                p[4] * (s * s * s * s)
                    + p[3] * (6.0 * s * s * a)
                    + p[2] * (3.0 * a * a + 4.0 * s * j),
            ],
            yaw: [f.yaw[0], f.yaw[1] * s, d2(f.yaw[1], f.yaw[2])],
            arm: [f.arm[0], f.arm[1] * s, d2(f.arm[1], f.arm[2])],
        }
    }
}

/// The governor's state: how far the plan's clock lags flight time, and
/// whether it is holding.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceGovernor {
    cfg: GovernorConfig,
    /// Plan times (trajectory time base) of the corridor entrances, sorted.
    entrances: Vec<f64>,
    /// Flight time − plan time, s (0 while never held).
    lag: f64,
    rate: f64,
    accel: f64,
    /// τ⃛ of the last clock (a resume's ramp).
    jerk: f64,
    /// The flight-seconds of the last advance (the ramp's step).
    last_dt: f64,
    holding: bool,
    braked: bool,
    /// τ of the last clock: the caller's t and the advanced dt may differ
    /// by rounding, and τ must never run backwards.
    last_tau: f64,
}

impl ReferenceGovernor {
    /// `entrances`: plan times at which corridor legs start.
    pub fn new(cfg: GovernorConfig, entrances: &[f64]) -> Result<Self, GovernorError> {
        cfg.validate()?;
        let mut entrances: Vec<f64> = entrances
            .iter()
            .copied()
            .filter(|t| t.is_finite())
            .collect();
        entrances.sort_by(f64::total_cmp);
        Ok(Self {
            cfg,
            entrances,
            lag: 0.0,
            rate: 1.0,
            accel: 0.0,
            jerk: 0.0,
            last_dt: 0.0,
            holding: false,
            braked: false,
            last_tau: f64::NEG_INFINITY,
        })
    }

    pub fn config(&self) -> &GovernorConfig {
        &self.cfg
    }

    /// Flight time minus plan time so far, s.
    pub fn delay(&self) -> f64 {
        self.lag
    }

    /// Whether the error is (still) over the hold threshold.
    pub fn holding(&self) -> bool {
        self.holding
    }

    /// Whether the clock has ever been slowed.
    pub fn ever_braked(&self) -> bool {
        self.braked
    }

    /// The clock to fly now. `t`: flight time in the plan's time base (what
    /// τ would be without the governor); the errors: the estimate's position
    /// (m) and velocity (m/s) error to the reference at the previous clock.
    /// Call once per control step, then [`ReferenceGovernor::advance`].
    pub fn clock(&mut self, t: f64, position_error_m: f64, velocity_error_m_s: f64) -> PlanClock {
        let tau = (t - self.lag).max(self.last_tau);
        self.last_tau = tau;
        let c = &self.cfg;
        if position_error_m.is_finite() && velocity_error_m_s.is_finite() {
            if position_error_m > c.hold_error_m {
                self.holding = true;
            } else if position_error_m < c.resume_error_m && velocity_error_m_s < c.resume_speed_m_s
            {
                self.holding = false;
            }
        }
        let (resume, resume_jerk) = self.resume_accel();
        // The next entrance not yet reached by the reference.
        let next = self.entrances.iter().copied().find(|&e| e > tau);
        self.accel = match next {
            Some(e) if self.holding => {
                let d = e - c.entry_margin_s - tau;
                if d <= 1e-9 {
                    // At (or past) the stop point: stop as fast as allowed.
                    if self.rate > 0.0 {
                        -c.max_clock_accel
                    } else {
                        0.0
                    }
                } else {
                    let need = self.rate * self.rate / (2.0 * d);
                    if need >= c.brake_fraction * c.max_clock_accel {
                        -need.min(c.max_clock_accel)
                    } else if self.rate > 0.0 && self.rate < 1.0 && self.accel < 0.0 {
                        // Already braking: keep braking to stop at the point.
                        -need.min(c.max_clock_accel)
                    } else {
                        resume
                    }
                }
            }
            _ => resume,
        };
        if self.accel < 0.0 {
            self.braked = true;
        }
        // The ramp's τ⃛ only while it is the resume that was chosen.
        self.jerk = if self.accel == resume {
            resume_jerk
        } else {
            0.0
        };
        PlanClock {
            tau,
            rate: self.rate,
            accel: self.accel,
            jerk: self.jerk,
        }
    }

    /// τ̈ of the resume for this step and its τ⃛: up from the last τ̈ (0
    /// after braking or holding) at `resume_clock_jerk`, capped at
    /// `resume_clock_accel`, and at √(2·j·(1 − τ̇)) so that τ̈ is back at 0
    /// as τ̇ reaches 1.
    fn resume_accel(&self) -> (f64, f64) {
        let c = &self.cfg;
        if self.rate >= 1.0 {
            return (0.0, 0.0);
        }
        let j = c.resume_clock_jerk;
        let from = self.accel.max(0.0);
        // Before any step has been advanced, ramp as at the 250 Hz default.
        let dt = if self.last_dt > 0.0 {
            self.last_dt
        } else {
            0.004
        };
        let taper = (2.0 * j * (1.0 - self.rate)).sqrt();
        let a = (from + j * dt).min(c.resume_clock_accel).min(taper);
        (a, (a - from) / dt)
    }

    /// [`ReferenceGovernor::clock`] with the errors measured here: the
    /// estimated position `pos` and velocity `vel` against the reference
    /// p(τ), ṗ(τ)·τ̇ of the previous clock (on time at the first call).
    pub fn clock_for(
        &mut self,
        t: f64,
        pos: &Vector3<f64>,
        vel: &Vector3<f64>,
        trajectory: &Trajectory,
    ) -> PlanClock {
        let prev = PlanClock {
            tau: (t - self.lag).max(self.last_tau),
            rate: self.rate,
            accel: 0.0,
            jerk: 0.0,
        };
        if self.rate == 1.0 && !self.entrances.iter().any(|&e| e > prev.tau) {
            // No entrance ahead and on time: nothing to decide, skip the
            // reference evaluation (the error would not be used).
            self.holding = false;
            self.accel = 0.0;
            self.jerk = 0.0;
            self.last_tau = prev.tau;
            return PlanClock::on_time(prev.tau);
        }
        let f = prev.flat_output(trajectory, 0.0);
        self.clock(t, (pos - f.pos[0]).norm(), (vel - f.pos[1]).norm())
    }

    /// Advance the clock by `dt` flight-seconds with the τ̈ chosen by the
    /// last [`ReferenceGovernor::clock`].
    pub fn advance(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        self.last_dt = dt;
        if self.rate == 1.0 && self.accel == 0.0 {
            return;
        }
        let next = (self.rate + self.accel * dt).clamp(0.0, 1.0);
        self.lag += (1.0 - 0.5 * (self.rate + next)) * dt;
        self.rate = next;
        if self.rate >= 1.0 {
            self.rate = 1.0;
            self.accel = 0.0;
            self.jerk = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::trajectory::Segment;

    fn line() -> Trajectory {
        // One degree-7 piece, rest to rest over 4 s, with the arm moving.
        let ramp =
            |a: f64, b: f64| -> Vec<f64> { (0..8).map(|i| if i < 4 { a } else { b }).collect() };
        Trajectory {
            segments: vec![Segment {
                t0: 0.0,
                duration: 4.0,
                control: [
                    ramp(0.0, 4.0),
                    ramp(0.0, -2.0),
                    ramp(-1.0, -2.0),
                    ramp(0.18, 0.11),
                ],
            }],
            yaw: 0.0,
        }
    }

    /// The chain rule against central differences of p(τ(t)).
    #[test]
    fn scaled_derivatives_match_finite_differences_of_the_composed_path() {
        let tr = line();
        let c = PlanClock {
            tau: 1.3,
            rate: 0.6,
            accel: -0.8,
            jerk: 0.0,
        };
        let pos = |h: f64| tr.flat_output(c.ahead(h).tau).pos[0];
        let arm = |h: f64| tr.flat_output(c.ahead(h).tau).arm[0];
        let f = c.flat_output(&tr, 0.2);
        let (h0, e) = (0.2, 1e-3);
        let v = (pos(h0 + e) - pos(h0 - e)) / (2.0 * e);
        let acc = (pos(h0 + e) - 2.0 * pos(h0) + pos(h0 - e)) / (e * e);
        let jerk = (pos(h0 + 2.0 * e) - 2.0 * pos(h0 + e) + 2.0 * pos(h0 - e) - pos(h0 - 2.0 * e))
            / (2.0 * e * e * e);
        assert!((f.pos[1] - v).norm() < 1e-5, "{} vs {}", f.pos[1], v);
        assert!((f.pos[2] - acc).norm() < 1e-4, "{} vs {}", f.pos[2], acc);
        assert!((f.pos[3] - jerk).norm() < 1e-2, "{} vs {}", f.pos[3], jerk);
        let la = (arm(h0 + e) - 2.0 * arm(h0) + arm(h0 - e)) / (e * e);
        assert!((f.arm[2] - la).abs() < 1e-4, "{} vs {la}", f.arm[2]);
        // On time it is the plan itself.
        assert_eq!(
            PlanClock::on_time(1.0).flat_output(&tr, 0.5),
            tr.flat_output(1.5)
        );
    }

    #[test]
    fn the_clock_saturates_at_a_standstill_and_at_full_rate() {
        let c = PlanClock {
            tau: 2.0,
            rate: 0.5,
            accel: -1.0,
            jerk: 0.0,
        };
        let a = c.ahead(2.0);
        assert_eq!((a.rate, a.accel), (0.0, 0.0));
        assert!((a.tau - 2.125).abs() < 1e-12, "{}", a.tau);
        let up = PlanClock { accel: 1.0, ..c }.ahead(1.0);
        assert_eq!((up.rate, up.accel), (1.0, 0.0));
        assert!((up.tau - (2.0 + 0.5 * 0.5 + 0.125 + 0.5)).abs() < 1e-12);
    }

    fn run(g: &mut ReferenceGovernor, t: &mut f64, dt: f64, err: f64, n: usize) -> PlanClock {
        let mut last = PlanClock::on_time(*t);
        for _ in 0..n {
            last = g.clock(*t, err, 0.0);
            g.advance(dt);
            *t += dt;
        }
        last
    }

    #[test]
    fn a_small_error_never_touches_the_clock() {
        let mut g = ReferenceGovernor::new(GovernorConfig::default(), &[5.0]).unwrap();
        let mut t = 0.0;
        let c = run(&mut g, &mut t, 0.004, 0.01, 2000);
        assert!(c.is_on_time());
        assert_eq!(g.delay(), 0.0);
        assert!(!g.ever_braked());
        assert!((c.tau - (t - 0.004)).abs() < 1e-9);
    }

    #[test]
    fn a_large_error_stops_the_clock_before_the_entrance_and_it_resumes_after() {
        let cfg = GovernorConfig::default();
        let entrance = 5.0;
        let mut g = ReferenceGovernor::new(cfg, &[entrance]).unwrap();
        let (mut t, dt) = (0.0, 0.004);
        // Far from the entrance a large error changes nothing yet.
        let c = run(&mut g, &mut t, dt, 0.3, 500);
        assert!(c.is_on_time() && g.holding());
        // Held error: the clock stops short of the entrance, within the margin.
        let c = run(&mut g, &mut t, dt, 0.3, 1500);
        assert_eq!(c.rate, 0.0);
        assert!(c.tau < entrance, "{}", c.tau);
        assert!(c.tau > entrance - cfg.entry_margin_s - 0.01, "{}", c.tau);
        // The braking never exceeded the bound.
        assert!(g.ever_braked());
        // Error back: the clock resumes, reaches full rate, passes the entrance.
        let c = run(&mut g, &mut t, dt, 0.005, 1000);
        assert!(c.is_on_time(), "{c:?}");
        assert!(c.tau > entrance);
        assert!(g.delay() > 1.0);
    }

    /// The resume ramps τ̈ at about `resume_clock_jerk` per second, up and
    /// back down, and reaches full rate with τ̈ ≈ 0 (no step in the
    /// reference's acceleration at either end); the reported τ⃛ is that ramp.
    #[test]
    fn the_resume_ramps_the_clock_acceleration_up_and_down() {
        let cfg = GovernorConfig::default();
        let mut g = ReferenceGovernor::new(cfg, &[5.0]).unwrap();
        let (mut t, dt) = (0.0, 0.004);
        let c = run(&mut g, &mut t, dt, 0.3, 2000);
        assert_eq!(c.rate, 0.0);
        let (mut prev, mut peak, mut steps) = (0.0f64, 0.0f64, 0);
        loop {
            let c = g.clock(t, 0.005, 0.0);
            if c.is_on_time() {
                break;
            }
            let slack = 1e-9;
            // The taper's discrete steps grow a little past j·dt as τ̈ → 0.
            let step = (c.accel - prev).abs();
            assert!(step <= 2.0 * cfg.resume_clock_jerk * dt, "Δτ̈ {step}");
            assert!((c.jerk * dt - (c.accel - prev)).abs() <= slack);
            assert!(c.accel >= 0.0 && c.accel <= cfg.resume_clock_accel);
            // Ramping down: τ̈ ≤ √(2j(1 − τ̇)), so it is small at the end.
            assert!(c.accel <= (2.0 * cfg.resume_clock_jerk * (1.0 - c.rate)).sqrt() + slack);
            (prev, peak) = (c.accel, peak.max(c.accel));
            g.advance(dt);
            t += dt;
            steps += 1;
            assert!(steps < 10_000, "never back on time");
        }
        assert!(prev < 0.2, "τ̈ {prev} at full rate");
        assert!(peak > 0.5 * cfg.resume_clock_jerk.sqrt(), "peak τ̈ {peak}");
        let secs = steps as f64 * dt;
        let expect = 2.0 / cfg.resume_clock_jerk.sqrt();
        assert!(
            (secs - expect).abs() < 0.1 * expect,
            "{secs} s vs {expect} s"
        );
    }

    #[test]
    fn braking_is_bounded_and_rate_stays_in_range() {
        let cfg = GovernorConfig::default();
        let mut g = ReferenceGovernor::new(cfg, &[1.0]).unwrap();
        let (mut t, dt) = (0.8, 0.004);
        let mut prev_tau = f64::NEG_INFINITY;
        for _ in 0..500 {
            let c = g.clock(t, 1.0, 1.0);
            assert!(c.accel.abs() <= cfg.max_clock_accel + 1e-12);
            assert!((0.0..=1.0).contains(&c.rate));
            assert!(c.tau >= prev_tau);
            prev_tau = c.tau;
            g.advance(dt);
            t += dt;
        }
        // A burst 0.2 s before the entrance still stops short of it.
        assert!(prev_tau < 1.0, "{prev_tau}");
    }

    #[test]
    fn clock_for_measures_the_error_to_the_reference_now() {
        let tr = line();
        let mut g = ReferenceGovernor::new(GovernorConfig::default(), &[2.0]).unwrap();
        let (mut t, dt) = (1.0, 0.004);
        // On the reference: on time.
        for _ in 0..50 {
            let f = tr.flat_output(t);
            let c = g.clock_for(t, &f.pos[0], &f.pos[1], &tr);
            assert!(c.is_on_time() && c.tau == t);
            g.advance(dt);
            t += dt;
        }
        // 0.3 m off it, an entrance 0.8 s ahead: braked to a stop short of it.
        for _ in 0..500 {
            let f = tr.flat_output(t - g.delay());
            let off = f.pos[0] + Vector3::new(0.0, 0.3, 0.0);
            g.clock_for(t, &off, &f.pos[1], &tr);
            g.advance(dt);
            t += dt;
        }
        let f = tr.flat_output(t - g.delay());
        let c = g.clock_for(t, &(f.pos[0] + Vector3::new(0.0, 0.3, 0.0)), &f.pos[1], &tr);
        assert_eq!(c.rate, 0.0);
        assert!(c.tau < 2.0 && g.holding());
    }

    #[test]
    fn bad_settings_are_refused() {
        let bad = GovernorConfig {
            resume_error_m: 0.1,
            hold_error_m: 0.05,
            ..Default::default()
        };
        assert!(ReferenceGovernor::new(bad, &[])
            .unwrap_err()
            .to_string()
            .contains("resume_error_m"));
        let bad = GovernorConfig {
            max_clock_accel: f64::NAN,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
    }
}
