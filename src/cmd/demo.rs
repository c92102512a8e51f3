//! `morphlink demo`: SITL + service + ground station on loopback, one
//! mission flown end to end, then `report.html`.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use crate::demo::{self, DemoConfig, DemoError, Progress};
use crate::vehicle::Vehicle;

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Mission to upload (QGC .plan or QGC WPL 110 .waypoints; default:
    /// the built-in copy of mission/paper_corridor.plan).
    #[arg(long)]
    pub mission: Option<PathBuf>,
    /// Output directory: report.html, plots, flight.csv, truth.csv, flight.tlog.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Vehicle file (default: the built-in paper vehicle).
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Seed of the SITL's random draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Measurement noise of the SITL: X·(rand − ½) on position and attitude
    /// (the seed's 0.01, zero-mean; 0 = ideal sensors).
    #[arg(long, default_value_t = 0.01)]
    pub noise: f64,
    /// The seed's one-sided X·rand instead: its mean X/2 is a sensor bias
    /// (0.005 rad) no controller can see.
    #[arg(long)]
    pub noise_bias: bool,
    /// A sideways burst of AMP m as the vehicle comes within 0.5 m of the
    /// first corridor's entrance (across the corridor, to its right); the
    /// summary then says how the flight settled after it.
    #[arg(long, value_name = "AMP")]
    pub side_burst: Option<f64>,
    /// Wall-clock limit for the flight, s (it runs in lockstep, far faster).
    #[arg(long, default_value_t = 300.0)]
    pub timeout: f64,
    /// The service's parameter file, as `serve --params` takes it (TOML,
    /// `MPC_MODE = 1` flies Attitude mode); written on every accepted
    /// PARAM_SET.
    #[arg(long)]
    pub params: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum DemoCmdError {
    #[error("vehicle: {0}")]
    Vehicle(String),
    #[error("--timeout must be a positive number of seconds")]
    Timeout,
    #[error("--noise must be a finite number ≥ 0 (got {0})")]
    Noise(f64),
    #[error("--side-burst must be a finite number of metres > 0 (got {0})")]
    SideBurst(f64),
    #[error(transparent)]
    Demo(#[from] DemoError),
    #[error("the flight FAILED: {0} (report: {1})")]
    Failed(String, String),
}

/// A progress bar on a terminal; nothing otherwise.
struct Bar(Option<indicatif::ProgressBar>);

impl Progress for Bar {
    fn update(&mut self, done: usize, total: usize, text: &str) {
        if let Some(b) = &self.0 {
            b.set_length(total as u64);
            b.set_position(done as u64);
            b.set_message(text.to_string());
        }
    }
}

pub fn run(args: &DemoArgs) -> Result<(), DemoCmdError> {
    let vehicle =
        Vehicle::load(args.vehicle.as_deref()).map_err(|e| DemoCmdError::Vehicle(e.to_string()))?;
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        return Err(DemoCmdError::Timeout);
    }
    if !(args.noise.is_finite() && args.noise >= 0.0) {
        return Err(DemoCmdError::Noise(args.noise));
    }
    if let Some(b) = args.side_burst.filter(|b| !(b.is_finite() && *b > 0.0)) {
        return Err(DemoCmdError::SideBurst(b));
    }
    let cfg = DemoConfig {
        mission: args.mission.clone(),
        out: args.out.clone(),
        vehicle,
        seed: args.seed,
        noise: args.noise,
        noise_bias: args.noise_bias,
        flight_timeout: Duration::from_secs_f64(args.timeout),
        side_burst: args.side_burst,
        params: args.params.clone(),
        page: true,
    };
    let mut bar = Bar(std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(1);
        b.set_style(
            indicatif::ProgressStyle::with_template("legs {pos}/{len} {bar:30} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    }));
    let outcome = demo::run(&cfg, &mut bar);
    if let Some(b) = &bar.0 {
        b.finish_and_clear();
    }
    let o = outcome?;
    let f = &o.figures;
    println!(
        "flew {} in {:.1} s of FC time ({:.1} s wall): {} of {} waypoints reached",
        cfg.mission_name(),
        f.flight_end_s - f.flight_start_s,
        o.wall_time_s,
        o.reached.len(),
        o.legs,
    );
    println!(
        "mission: max xy error {:.1} mm, max z error {:.1} mm, max attitude error {:.4} rad, \
         min corridor clearance {}, violations u {} du {}, fallbacks {}",
        f.max_xy_error_m * 1e3,
        f.max_z_error_m * 1e3,
        f.max_attitude_error_rad,
        f.min_clearance_m
            .map_or("-".to_string(), |c| format!("{:.1} mm", c * 1e3)),
        f.u_violations.count,
        f.du_violations.count,
        f.fallbacks
    );
    if let Some(b) = &f.burst {
        println!(
            "burst at {:.2} s: settled after {}, late peak-to-peak {:.1} mm{}",
            b.at_s,
            b.settled_after_s
                .map_or("never".to_string(), |s| format!("{s:.2} s")),
            b.max_late_pp_m * 1e3,
            if b.limit_cycle { ", LIMIT CYCLE" } else { "" }
        );
    }
    for x in &f.failures {
        println!("FAILED: {x}");
    }
    println!("report: {}", o.report.display());
    if !f.failures.is_empty() {
        let kinds: Vec<&str> = f.failures.iter().map(|x| x.kind()).collect();
        return Err(DemoCmdError::Failed(
            kinds.join(", "),
            o.report.display().to_string(),
        ));
    }
    Ok(())
}
