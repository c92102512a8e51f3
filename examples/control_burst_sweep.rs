//! Robustness sweep (issue 4 §3): the largest position burst after which the
//! paper scenario (planned from `mission/paper_corridor.plan`) still keeps
//! corridor clearance ≥ 0 and no u/Δu violation, for bursts at 3 s and just
//! before the corridor, upward (the seed's Fig. 8 direction) and sideways
//! (horizontal, across the corridor).
//!
//! `cargo run --release --example control_burst_sweep [-- [--no-governor] direct|attitude [TILT_RATE [POSITION_NY]]]`
//! (`ControlConfig::tilt_rate_max`, rad/s, and `position_ny`; default the
//! config's; `--no-governor` flies the plan on time, without the
//! `ReferenceGovernor`).

use morphlink::control::OutputMode;
use morphlink::flight::{fly, CorridorLeg, FlightConfig, FlightSummary};
use morphlink::mission::{Mission, MissionLimits};
use morphlink::planner::{plan, PlannerConfig, StartState};
use morphlink::vehicle::Vehicle;
use morphlink_sim::DisturbanceConfig;
use nalgebra::Vector3;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let no_governor = std::env::args().any(|a| a == "--no-governor");
    let args: Vec<String> = std::env::args().filter(|a| !a.starts_with("--")).collect();
    let mode = match args.get(1).map(String::as_str) {
        Some("attitude") => OutputMode::Attitude,
        _ => OutputMode::Direct,
    };
    let tilt_rate: Option<f64> = match args.get(2) {
        Some(a) => Some(a.parse()?),
        None => None,
    };
    let position_ny: Option<usize> = match args.get(3) {
        Some(a) => Some(a.parse()?),
        None => None,
    };
    let v = Vehicle::paper();
    let mission = Mission::load(
        Path::new("mission/paper_corridor.plan"),
        &MissionLimits::for_vehicle(&v),
    )?;
    let p = plan(
        &v,
        &StartState::hover(mission.start, v.arm.nominal),
        &mission.legs,
        &PlannerConfig::default(),
    )?;
    let legs: Vec<CorridorLeg> = CorridorLeg::of_plan(&p);
    let corridor = legs.first().ok_or("the mission has no corridor leg")?;
    let t0 = p.trajectory.start_time();
    let along = (corridor.to - corridor.from).normalize();
    let side = along.cross(&Vector3::z()).normalize();
    let times = [
        ("3 s", 3.0),
        ("corridor − 0.2 s", corridor.t_start - t0 - 0.2),
    ];
    let dirs = [("up", Vector3::new(0.0, 0.0, -1.0)), ("sideways", side)];
    let speed = |t: f64| {
        let v = p.trajectory.eval(t, 1);
        Vector3::new(v[0], v[1], v[2]).norm()
    };
    println!(
        "plan speed {:.2} m/s 0.2 s before the corridor, {:.2} m/s at its entrance; governor {}",
        speed(corridor.t_start - 0.2),
        speed(corridor.t_start),
        if no_governor { "off" } else { "on" }
    );
    println!(
        "mode {mode:?}, plan {:.2} s, corridor leg {:.2}–{:.2} s, δ {} m, D {} m",
        p.trajectory.duration(),
        corridor.t_start - t0,
        corridor.t_end - t0,
        corridor.corridor.half_width,
        corridor.corridor.physical_half_width
    );
    println!("| burst time | direction | largest amplitude (m) | clearance (m) | recovery (s) | max xy (m) | plan delay (s) | first failure |");
    println!("|---|---|---|---|---|---|---|---|");
    for (tname, time) in times {
        for (dname, dir) in dirs {
            let run = |amp: f64| -> Result<FlightSummary, Box<dyn std::error::Error>> {
                let off = dir * amp;
                let mut cfg = FlightConfig {
                    legs: legs.clone(),
                    disturbance: Some(DisturbanceConfig::at(time, [off.x, off.y, off.z])),
                    ..FlightConfig::default()
                };
                cfg.control.mode = mode;
                if no_governor {
                    cfg.governor = None;
                }
                if position_ny.is_some() {
                    cfg.control.position_ny = position_ny;
                }
                if tilt_rate.is_some() {
                    cfg.control.tilt_rate_max = tilt_rate;
                }
                Ok(fly(&v, &p.trajectory, &cfg)?.summary)
            };
            let ok = |s: &FlightSummary| {
                s.completed
                    && s.min_clearance_m.is_some_and(|c| c >= 0.0)
                    && s.u_violations.count == 0
                    && s.du_violations.count == 0
            };
            // Bisection on [0, 1] m to 1 cm.
            let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
            let mut best = run(0.0)?;
            if !ok(&best) {
                println!(
                    "| {tname} | {dname} | fails without a burst: completed {}, clearance {:?}, violations {}/{} | | | | | |",
                    best.completed,
                    best.min_clearance_m,
                    best.u_violations.count,
                    best.du_violations.count
                );
                continue;
            }
            let top = run(hi)?;
            if ok(&top) {
                lo = hi;
                best = top;
            }
            while hi - lo > 0.01 {
                let mid = 0.5 * (lo + hi);
                let s = run(mid)?;
                if ok(&s) {
                    lo = mid;
                    best = s;
                } else {
                    hi = mid;
                }
            }
            if lo >= hi {
                println!(
                    "| {tname} | {dname} | ≥ {lo:.2} | {:.4} | {:.2} | {:.3} | {:.2} | none up to {hi:.2} m |",
                    best.min_clearance_m.unwrap_or(f64::NAN),
                    best.disturbance_recovery_s.unwrap_or(f64::NAN),
                    best.max_xy_error_m,
                    best.plan_delay_s
                );
                continue;
            }
            let fail = run(hi)?;
            let why = match fail.min_clearance_m {
                _ if !fail.completed => "not completed within max_delay_s".to_string(),
                Some(c) if c < 0.0 => format!("clearance {c:.4} m"),
                _ if fail.u_violations.count > 0 => {
                    format!("u bound exceeded by {:.3}", fail.u_violations.worst)
                }
                _ => format!("Δu bound exceeded by {:.3}", fail.du_violations.worst),
            };
            println!(
                "| {tname} | {dname} | {lo:.2} | {:.4} | {:.2} | {:.3} | {:.2} | {hi:.2}: {why} |",
                best.min_clearance_m.unwrap_or(f64::NAN),
                best.disturbance_recovery_s.unwrap_or(f64::NAN),
                best.max_xy_error_m,
                best.plan_delay_s
            );
        }
    }
    Ok(())
}
