//! morphlink-sitl: the simulated morphing quadrotor and its flight
//! controller, speaking MAVLink 2 as system 1, component 1.
//! Messages, scalings and the lockstep protocol: sim/README.md.

use clap::Parser;
use morphlink_sim::fc::FcConfig;
use morphlink_sim::link::Endpoint;
use morphlink_sim::sitl::{Home, Rates, Sitl, SitlOptions, Stall};
use morphlink_sim::{MotorFailure, PlantConfig};
use morphlink_vehicle::Vehicle;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "morphlink-sitl",
    version,
    about = "Simulated morphing quadrotor + flight controller over MAVLink 2"
)]
struct Cli {
    /// Link to the offboard computer: udpout:HOST:PORT, udpin:HOST:PORT or
    /// serial:DEVICE:BAUD (a UART or pty, raw 8N1).
    #[arg(long, default_value = "udpout:127.0.0.1:14580")]
    fc: Endpoint,
    /// Vehicle file (TOML); default: the built-in seed vehicle.
    #[arg(long)]
    vehicle: Option<PathBuf>,
    /// Plant configuration (JSON, PlantConfig); default: ideal plant.
    #[arg(long)]
    plant: Option<PathBuf>,
    /// Home (local NED origin): LAT,LON,ALT (deg, deg, m AMSL).
    #[arg(long, default_value = "47.397742,8.545594,488")]
    home: String,
    /// Advance simulated time only as the step setpoints arrive.
    #[arg(long)]
    lockstep: bool,
    /// Run this many times faster than real time (ignored in lockstep).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Fraction of datagrams dropped each way (seeded).
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// Delay of every incoming message before the FC acts on it, ms
    /// (simulated time).
    #[arg(long, default_value_t = 0.0)]
    latency: f64,
    /// Seed of every random draw (noise, gusts, loss).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// CSV of the true state at every physics step.
    #[arg(long)]
    truth_log: Option<PathBuf>,
    /// Position burst AMP@T[:DIR] (overrides the plant file's): AMP metres
    /// at T s of simulated time, DIR `up` (default) or an NED vector
    /// `n,e,d`. (`side` needs the plan: `morphlink sim` only.) The plant's
    /// vehicle is `--vehicle`: give it a perturbed file while the service
    /// keeps the nominal one to fly with model error.
    #[arg(long)]
    disturbance: Option<String>,
    /// Stop motor N (1–4) at T s: N@T.
    #[arg(long)]
    motor_failure: Option<String>,
    /// Offboard loss: seconds without a setpoint before the failsafe.
    #[arg(long, default_value_t = 1.0)]
    offboard_timeout: f64,
    /// Amplitude X of the seed's 0.01·rand measurement noise on reported
    /// position and attitude (0 = none): zero-mean, in [−X/2, X/2).
    #[arg(long)]
    noise: Option<f64>,
    /// One-sided noise in [0, X) (the seed's literal rand): its mean is a
    /// sensor bias no controller can see. Overrides the plant file.
    #[arg(long)]
    noise_bias: bool,
    /// Time constant (s) of the FC's state estimator on the noisy sensors
    /// (a complementary filter at the physics rate, as a real autopilot's
    /// EKF): ATTITUDE and LOCAL_POSITION_NED report its estimate. 0: the
    /// raw sensor readings.
    #[arg(long, default_value_t = 0.2)]
    estimator_tau: f64,
    /// Stop after this many simulated seconds (default: run until told).
    #[arg(long)]
    duration: Option<f64>,
    /// ATTITUDE rate, Hz (also the lockstep step).
    #[arg(long, default_value_t = 250.0)]
    attitude_rate: f64,
    /// LOCAL_POSITION_NED (+ ARM_LEN, GLOBAL_POSITION_INT) rate, Hz.
    #[arg(long, default_value_t = 50.0)]
    position_rate: f64,
    /// HIGHRES_IMU rate, Hz.
    #[arg(long, default_value_t = 250.0)]
    imu_rate: f64,
    /// ACTUATOR_OUTPUT_STATUS rate, Hz.
    #[arg(long, default_value_t = 50.0)]
    actuator_rate: f64,
    /// Lockstep: wall-clock ms without the step's setpoint before the state
    /// is sent again.
    #[arg(long, default_value_t = 10)]
    lockstep_resend_ms: u64,
    /// Run the simulation loop at this SCHED_FIFO priority (1–99; Linux,
    /// needs CAP_SYS_NICE), as a flight controller's scheduler would.
    #[arg(long)]
    rt_priority: Option<i32>,
    /// Fault injection: send nothing for D s from T s after arming
    /// (simulated), T:D, while the vehicle and the FC fly on (lockstep: at
    /// real-time pace).
    #[arg(long, value_parser = Stall::parse)]
    stall: Option<Stall>,
}

fn parse_home(s: &str) -> Result<Home, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--home `{s}`: expected LAT,LON,ALT numbers"))?;
    match v.as_slice() {
        [lat, lon, alt] if lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite() => Ok(Home {
            lat_deg: *lat,
            lon_deg: *lon,
            alt_m: *alt,
        }),
        _ => Err(format!(
            "--home `{s}`: expected LAT,LON,ALT with |LAT| ≤ 90, |LON| ≤ 180"
        )),
    }
}

fn parse_failure(s: &str) -> Result<MotorFailure, String> {
    let (n, t) = s
        .split_once('@')
        .ok_or_else(|| format!("--motor-failure `{s}`: expected N@T"))?;
    let motor: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("--motor-failure `{s}`: N must be 1–4"))?;
    let time: f64 = t
        .trim()
        .parse()
        .map_err(|_| format!("--motor-failure `{s}`: T must be seconds"))?;
    Ok(MotorFailure { motor, time })
}

fn options(cli: Cli) -> Result<SitlOptions, String> {
    let vehicle = Vehicle::load(cli.vehicle.as_deref()).map_err(|e| e.to_string())?;
    let mut plant = match &cli.plant {
        None => PlantConfig::default(),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| format!("cannot read plant file {}: {e}", p.display()))?;
            serde_json::from_str(&text)
                .map_err(|e| format!("plant file {} is not a PlantConfig: {e}", p.display()))?
        }
    };
    if let Some(n) = cli.noise {
        plant.measurement_noise.amplitude = n;
    }
    if cli.noise_bias {
        plant.set_noise_centered(false);
    }
    if let Some(d) = &cli.disturbance {
        let bad = || format!("--disturbance `{d}`: expected AMP@T[:up|n,e,d]");
        let spec = morphlink_sim::BurstSpec::parse(d).ok_or_else(bad)?;
        plant.disturbance = Some(spec.to_disturbance(None).ok_or_else(bad)?);
    }
    if let Some(f) = &cli.motor_failure {
        plant.motor_failure = Some(parse_failure(f)?);
    }
    plant.validate().map_err(|e| e.to_string())?;
    let mut o = SitlOptions::new(cli.fc, vehicle);
    o.plant = plant;
    o.fc_config = FcConfig {
        offboard_timeout: cli.offboard_timeout,
        ..FcConfig::default()
    };
    o.home = parse_home(&cli.home)?;
    o.lockstep = cli.lockstep;
    o.speed = cli.speed;
    o.loss = cli.loss;
    o.latency = cli.latency / 1000.0;
    o.seed = cli.seed;
    o.truth_log = cli.truth_log;
    o.duration = cli.duration;
    o.rates = Rates {
        attitude: cli.attitude_rate,
        position: cli.position_rate,
        imu: cli.imu_rate,
        actuator: cli.actuator_rate,
    };
    o.estimator_time_constant = (cli.estimator_tau != 0.0).then_some(cli.estimator_tau);
    o.lockstep_resend = Duration::from_millis(cli.lockstep_resend_ms.max(1));
    o.stall = cli.stall;
    Ok(o)
}

/// Ctrl-C / SIGTERM set `stop`, so the loop ends cleanly and the truth log
/// is flushed.
fn watch_signals(stop: Arc<AtomicBool>) {
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        else {
            return;
        };
        rt.block_on(async move {
            #[cfg(unix)]
            {
                use tokio::signal::unix::{signal, SignalKind};
                let Ok(mut term) = signal(SignalKind::terminate()) else {
                    return;
                };
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            #[cfg(not(unix))]
            {
                let _ = tokio::signal::ctrl_c().await;
            }
            stop.store(true, Ordering::Relaxed);
        });
    });
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let rt_priority = cli.rt_priority;
    let opts = match options(cli) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("morphlink-sitl: {e}");
            return ExitCode::from(2);
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    watch_signals(stop.clone());
    // After the signal thread (which need not be real-time), before the
    // loop; a refusal stops here rather than run with timing it was told
    // not to have.
    if let Some(p) = rt_priority {
        if let Err(e) = morphlink_sim::realtime::set_fifo(p) {
            eprintln!("morphlink-sitl: {e}");
            return ExitCode::from(2);
        }
    }
    let sitl = match Sitl::new(opts) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("morphlink-sitl: {e}");
            return ExitCode::from(2);
        }
    };
    match sitl.local_addr() {
        Ok(a) => tracing::info!("MAVLink on {a}"),
        Err(e) => tracing::warn!("no local address: {e}"),
    }
    match sitl.run(&stop) {
        Ok(summary) => {
            let json = serde_json::to_string(&summary).unwrap_or_default();
            eprintln!("SUMMARY {json}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("morphlink-sitl: {e}");
            ExitCode::from(1)
        }
    }
}
