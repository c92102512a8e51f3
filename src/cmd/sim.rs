//! `morphlink sim MISSION`: plan a mission and fly it in one process — the
//! controller against the SITL plant library, faster than real time — then
//! leave `flight.csv`, `summary.json` and plots mirroring seed Figs. 6–9.

use super::plan::{load_mission, plan_mission, PlanCmdError};
use crate::control::{ControlConfig, OutputMode};
use crate::flight::{self, CorridorLeg, FlightConfig, FlightLog, FlightSummary};
use crate::planner::{Plan, PlannerConfig};
use crate::report::plot;
use crate::vehicle::Vehicle;
use std::path::{Path, PathBuf};

/// Output mode of the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Both MPC loops here (the morph-aware LPV attitude loop); motor speeds out.
    Direct,
    /// Position MPC here; the flight controller's fixed-arm attitude controller flies.
    Attitude,
}

/// Where `--noise` acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum NoiseModelArg {
    /// On what the vehicle reports (position, attitude): a sensor noise.
    Measurement,
    /// On the true position and attitude, every 4 ms: process noise.
    State,
}

/// Options of `morphlink sim`.
#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    /// Mission file: QGC `.plan` or `QGC WPL 110` `.waypoints`.
    pub mission: PathBuf,
    /// Vehicle file (default: the built-in mission/vehicle-paper.toml).
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Output directory.
    #[arg(long, default_value = "out/sim")]
    pub out: PathBuf,
    /// Seed of the plant's random draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Noise amplitude X (the seed's 0.01·rand): zero-mean, uniform in
    /// [−X/2, X/2).
    #[arg(long, default_value_t = 0.01)]
    pub noise: f64,
    /// The seed's one-sided reading instead, uniform in [0, X): its mean
    /// X/2 (0.005 rad) is a sensor bias no controller can see.
    #[arg(long)]
    pub noise_bias: bool,
    /// Where the noise acts (docs/benchmarks.md, Control: why measurement).
    #[arg(long, value_enum, default_value_t = NoiseModelArg::Measurement)]
    pub noise_model: NoiseModelArg,
    /// Fly the plan on time whatever the error: no reference governor
    /// holding the plan's clock before a corridor entrance.
    #[arg(long)]
    pub no_governor: bool,
    /// Position burst AMP@T[:DIR]: AMP metres at T seconds (seed §4.3),
    /// DIR `up` (default), `side` (horizontal, across the current leg, to
    /// its right) or an NED vector `n,e,d`; e.g. 0.1@3, 0.3@3:side.
    #[arg(long)]
    pub disturbance: Option<String>,
    /// Vehicle file the plant flies, when it differs from the one the
    /// controller models (`--vehicle`): model error, e.g.
    /// mission/perturbed/mass_plus15.toml.
    #[arg(long)]
    pub plant_vehicle: Option<PathBuf>,
    /// Controller output mode.
    #[arg(long, value_enum, default_value_t = ModeArg::Direct)]
    pub mode: ModeArg,
    /// Write one step's position-MPC QP as JSON (INTERFACES.md §1); the
    /// attitude loop's goes beside it with `-attitude` in its name.
    #[arg(long)]
    pub export_mpc_qp: Option<PathBuf>,
}

/// Why `sim` failed.
#[derive(Debug, thiserror::Error)]
pub enum SimCmdError {
    #[error(transparent)]
    Plan(#[from] PlanCmdError),
    #[error(transparent)]
    Flight(#[from] flight::FlightError),
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
    #[error("the flight FAILED ({0}); results in {1}")]
    Failed(String, String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SimCmdError + '_ {
    move |source| SimCmdError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The flight configuration the options ask for.
pub fn flight_config(args: &SimArgs, plan: &Plan) -> Result<FlightConfig, SimCmdError> {
    let mut cfg = FlightConfig {
        control: ControlConfig {
            mode: match args.mode {
                ModeArg::Direct => OutputMode::Direct,
                ModeArg::Attitude => OutputMode::Attitude,
            },
            ..ControlConfig::default()
        },
        seed: args.seed,
        noise: args.noise,
        noise_model: match args.noise_model {
            NoiseModelArg::Measurement => flight::NoiseModel::Measurement,
            NoiseModelArg::State => flight::NoiseModel::State,
        },
        legs: CorridorLeg::of_plan(plan),
        ..FlightConfig::default()
    };
    cfg.plant.set_noise_centered(!args.noise_bias);
    if args.no_governor {
        cfg.governor = None;
    }
    if let Some(spec) = &args.disturbance {
        cfg.disturbance = Some(flight::parse_disturbance_along(spec, &plan.trajectory)?);
    }
    if let Some(path) = &args.plant_vehicle {
        cfg.plant_vehicle = Some(Vehicle::load(Some(path)).map_err(PlanCmdError::from)?);
    }
    Ok(cfg)
}

/// Fly with a progress bar on a terminal, quietly otherwise.
fn fly_with_bar(
    vehicle: &Vehicle,
    plan: &Plan,
    cfg: &FlightConfig,
) -> Result<FlightLog, SimCmdError> {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return Ok(flight::fly(vehicle, &plan.trajectory, cfg)?);
    }
    let bar = indicatif::ProgressBar::new(1000);
    bar.set_style(
        indicatif::ProgressStyle::with_template("flying {bar:40} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut last = 0;
    let log = flight::fly_with_progress(vehicle, &plan.trajectory, cfg, &mut |t, total| {
        let k = if total > 0.0 {
            (1000.0 * t / total) as u64
        } else {
            1000
        };
        if k != last {
            last = k;
            bar.set_position(k);
            bar.set_message(format!("{t:.1} / {total:.1} s simulated"));
        }
    });
    bar.finish_and_clear();
    Ok(log?)
}

/// Run `morphlink sim`.
pub fn run(args: &SimArgs) -> Result<(), SimCmdError> {
    let vehicle = Vehicle::load(args.vehicle.as_deref()).map_err(PlanCmdError::from)?;
    let mission = load_mission(&args.mission, &vehicle)?;
    let plan =
        plan_mission(&vehicle, &mission, &PlannerConfig::default()).map_err(PlanCmdError::from)?;
    let cfg = flight_config(args, &plan)?;
    let log = fly_with_bar(&vehicle, &plan, &cfg)?;

    std::fs::create_dir_all(&args.out).map_err(io_err(&args.out))?;
    let csv = args.out.join("flight.csv");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&csv).map_err(io_err(&csv))?);
    log.write_csv(&mut w).map_err(io_err(&csv))?;
    drop(w);
    let mut summary = super::plan::summary_json(&vehicle, &plan);
    summary["flight"] = serde_json::to_value(&log.summary).expect("the summary serializes");
    let sj = args.out.join("summary.json");
    std::fs::write(
        &sj,
        serde_json::to_string_pretty(&summary).expect("JSON values serialize"),
    )
    .map_err(io_err(&sj))?;
    if let Some(path) = &args.export_mpc_qp {
        if let Some(qp) = &log.position_qp {
            qp.write(path).map_err(io_err(path))?;
        }
        if let Some(qp) = &log.attitude_qp {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let att = path.with_file_name(format!("{stem}-attitude.json"));
            qp.write(&att).map_err(io_err(&att))?;
        }
    }
    crate::report::figures::draw_flight_plots(&args.out, &log)?;
    print_summary(&log.summary, &plan, &args.out);
    if log.summary.failed() {
        let kinds: Vec<String> = log
            .summary
            .failures
            .iter()
            .map(|f| f.kind().to_string())
            .collect();
        return Err(SimCmdError::Failed(
            kinds.join(", "),
            args.out.display().to_string(),
        ));
    }
    Ok(())
}

fn print_summary(s: &FlightSummary, plan: &Plan, out: &Path) {
    let us = |t: f64| t * 1e6;
    println!(
        "flew {} legs ({:.2} s plan, {:?} mode) at {:.0}× real time",
        plan.legs.len(),
        plan.duration(),
        s.mode,
        s.real_time_factor
    );
    println!(
        "  xy error        max {:.4} m   rms {:.4} m",
        s.max_xy_error_m, s.rms_xy_error_m
    );
    println!(
        "  z error         max {:.4} m   rms {:.4} m",
        s.max_z_error_m, s.rms_z_error_m
    );
    println!(
        "  attitude error  max {:.4} rad (true state)   {:.4} rad (reported state)",
        s.max_attitude_error_rad, s.max_attitude_error_reported_rad
    );
    println!(
        "  max tilt        {:.1}° (tumble beyond {:.0}°)",
        s.max_tilt_rad.to_degrees(),
        flight::outcome::TUMBLE_TILT_RAD.to_degrees()
    );
    if s.plan_delay_s > 0.0 {
        println!(
            "  plan delayed    {:.3} s by the reference governor",
            s.plan_delay_s
        );
    }
    match s.min_clearance_m {
        Some(c) => println!("  corridor clearance (true state, D − |offset| − l)  min {c:.4} m"),
        None => println!("  corridor clearance  no corridor"),
    }
    println!(
        "  u violations    {} (worst {:.3e})",
        s.u_violations.count, s.u_violations.worst
    );
    println!(
        "  Δu violations   {} (worst {:.3e})",
        s.du_violations.count, s.du_violations.worst
    );
    println!(
        "  QP position     median {:.1} µs  p99 {:.1} µs  max {:.1} µs",
        us(s.qp_position.median_s),
        us(s.qp_position.p99_s),
        us(s.qp_position.max_s)
    );
    println!(
        "  QP attitude     median {:.1} µs  p99 {:.1} µs  max {:.1} µs",
        us(s.qp_attitude.median_s),
        us(s.qp_attitude.p99_s),
        us(s.qp_attitude.max_s)
    );
    println!("  QP fallbacks    {}", s.fallbacks);
    match s.disturbance_recovery_s {
        Some(r) => println!("  burst recovery  {r:.3} s to < 0.02 m"),
        None if s.failed() => println!("  burst recovery  never"),
        None => {}
    }
    if s.failures.is_empty() {
        println!("  outcome         ok: no tumble, no ground contact, no wall strike, completed");
    }
    for f in &s.failures {
        println!("  FAILED          {f}");
    }
    println!("results in {}/ (flight.csv, summary.json, position.png, inputs.png, input_rates.png, attitude.png, torques.png)", out.display());
}
