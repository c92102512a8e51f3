//! Issue 4 §3 item 1: the paper scenario (`mission/paper_corridor.plan`,
//! Direct mode, seed 0) under each reading of the seed's "0.01×rand(1)
//! added to the morphing quadrotor": sensor noise (`NoiseModel::Measurement`)
//! and process noise on the true state (`NoiseModel::State`, one draw per
//! attitude period, or per position period), one-sided and centred, with
//! and without the estimator. Prints the max errors (true state), the
//! attitude error on the reported state, clearance and violations.
//!
//! `cargo run --release --example control_noise_models`

use morphlink::flight::{fly, CorridorLeg, FlightConfig, NoiseModel};
use morphlink::mission::{Mission, MissionLimits};
use morphlink::planner::{plan, PlannerConfig, StartState};
use morphlink::vehicle::Vehicle;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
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
    println!("| noise | centred | estimator | max xy (m) | max z (m) | attitude, true (rad) | attitude, reported (rad) | clearance (m) | u/Δu violations | fallbacks |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    // State noise once per attitude period (4 ms) and per position period.
    let models = [
        (NoiseModel::Measurement, 0.004),
        (NoiseModel::State, 0.004),
        (NoiseModel::State, 0.02),
    ];
    for (model, interval) in models {
        for centered in [false, true] {
            for est in [Some(0.2), None] {
                let mut cfg = FlightConfig {
                    legs: legs.clone(),
                    noise_model: model,
                    estimator_time_constant: est,
                    ..FlightConfig::default()
                };
                cfg.plant.state_noise.centered = centered;
                cfg.plant.state_noise.interval = interval;
                cfg.plant.measurement_noise.centered = centered;
                let s = fly(&v, &p.trajectory, &cfg)?.summary;
                let name = match model {
                    NoiseModel::State => format!("State every {interval} s"),
                    m => format!("{m:?}"),
                };
                println!(
                    "| {name} | {centered} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {}/{} | {} |",
                    est.map_or("none".to_string(), |t| format!("{t} s")),
                    s.max_xy_error_m,
                    s.max_z_error_m,
                    s.max_attitude_error_rad,
                    s.max_attitude_error_reported_rad,
                    s.min_clearance_m.unwrap_or(f64::NAN),
                    s.u_violations.count,
                    s.du_violations.count,
                    s.fallbacks
                );
            }
        }
    }
    Ok(())
}
