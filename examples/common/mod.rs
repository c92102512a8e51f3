//! What the control sweeps share: a flight configured exactly as
//! `morphlink sim` would configure it, and the `CONTROL_JSON` override.

// Each example compiles its own copy and uses part of it.
#![allow(dead_code)]

use morphlink::cmd::sim::{flight_config, ModeArg, NoiseModelArg, SimArgs};
use morphlink::control::{ControlConfig, GovernorConfig};
use morphlink::flight::FlightConfig;
use morphlink::planner::Plan;
use std::path::{Path, PathBuf};

/// `CONTROL_JSON`: a ControlConfig (partial, JSON) to fly instead of the
/// default, for trying settings.
pub fn control_override() -> Result<Option<ControlConfig>, serde_json::Error> {
    match std::env::var("CONTROL_JSON") {
        Ok(j) => Ok(Some(serde_json::from_str(&j)?)),
        Err(_) => Ok(None),
    }
}

/// `GOVERNOR_JSON`: a GovernorConfig (partial, JSON) to fly instead of the
/// default, for trying settings.
pub fn governor_override() -> Result<Option<GovernorConfig>, serde_json::Error> {
    match std::env::var("GOVERNOR_JSON") {
        Ok(j) => Ok(Some(serde_json::from_str(&j)?)),
        Err(_) => Ok(None),
    }
}

/// `morphlink sim MISSION --seed SEED --mode MODE [--disturbance D]
/// [--plant-vehicle P]` with the default (centred seed) noise, then the
/// override's controller settings in the same mode, and `GOVERNOR_JSON`'s
/// governor if set.
pub fn sim_config(
    mission: &Path,
    plan: &Plan,
    seed: u64,
    mode: ModeArg,
    disturbance: Option<String>,
    plant_vehicle: Option<PathBuf>,
    control: Option<&ControlConfig>,
) -> Result<FlightConfig, Box<dyn std::error::Error>> {
    let a = SimArgs {
        mission: mission.to_path_buf(),
        vehicle: None,
        out: PathBuf::new(),
        seed,
        noise: 0.01,
        noise_bias: false,
        noise_model: NoiseModelArg::Measurement,
        no_governor: false,
        disturbance,
        plant_vehicle,
        mode,
        export_mpc_qp: None,
    };
    let mut cfg = flight_config(&a, plan)?;
    if let Some(g) = governor_override()? {
        cfg.governor = Some(g);
    }
    if let Some(c) = control {
        cfg.control = ControlConfig {
            mode: cfg.control.mode,
            ..c.clone()
        };
    }
    Ok(cfg)
}

/// The paper mission as the sweeps fly it.
pub struct PaperMission {
    pub vehicle: morphlink::vehicle::Vehicle,
    pub path: PathBuf,
    pub plan: Plan,
    /// The plan's start time (flight time 0).
    pub t0: f64,
    /// Flight time of the corridor entrance, s.
    pub entrance: f64,
}

/// Plan `mission/paper_corridor.plan` for the paper vehicle.
pub fn paper_mission() -> Result<PaperMission, Box<dyn std::error::Error>> {
    use morphlink::cmd::plan::{load_mission, plan_mission};
    let vehicle = morphlink::vehicle::Vehicle::paper();
    let path = PathBuf::from("mission/paper_corridor.plan");
    let mission = load_mission(&path, &vehicle)?;
    let plan = plan_mission(
        &vehicle,
        &mission,
        &morphlink::planner::PlannerConfig::default(),
    )?;
    let t0 = plan.trajectory.start_time();
    let entrance = morphlink::flight::CorridorLeg::of_plan(&plan)
        .first()
        .ok_or("no corridor leg")?
        .t_start
        - t0;
    Ok(PaperMission {
        vehicle,
        path,
        plan,
        t0,
        entrance,
    })
}
