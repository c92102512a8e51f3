//! What the control sweeps share: a flight configured exactly as
//! `morphlink sim` would configure it, and the `CONTROL_JSON` override.

use morphlink::cmd::sim::{flight_config, ModeArg, NoiseModelArg, SimArgs};
use morphlink::control::ControlConfig;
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

/// `morphlink sim MISSION --seed SEED --mode MODE [--disturbance D]
/// [--plant-vehicle P]` with the default (centred seed) noise, then the
/// override's controller settings in the same mode.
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
    if let Some(c) = control {
        cfg.control = ControlConfig {
            mode: cfg.control.mode,
            ..c.clone()
        };
    }
    Ok(cfg)
}
