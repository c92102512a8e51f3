//! `morphlink serve`: the companion service (GCS side, planner, MPC, FC side).

use std::path::PathBuf;

use clap::Args;
use thiserror::Error;

use crate::link::{Endpoint, EndpointError};
use crate::mission::GeoPoint;
use crate::service::{self, ServeConfig, ServeError};
use crate::vehicle::Vehicle;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Ground-station endpoint (repeatable): udpin:HOST:PORT, udpout:, tcpin:, tcpout:.
    #[arg(long, default_value = "udpin:0.0.0.0:14550")]
    pub gcs: Vec<String>,
    /// Flight-controller endpoint (the SITL sends to udpout:127.0.0.1:14580).
    #[arg(long, default_value = "udpin:127.0.0.1:14580")]
    pub fc: String,
    /// Vehicle file (default: the built-in paper vehicle).
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Parameter file (TOML): loaded at start, written on every accepted PARAM_SET.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Log every frame in and out to this .tlog.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    /// MAVLink 2 signing key file (hex, 32 raw bytes or a passphrase): sign
    /// everything, accept only signed frames on the ground-station links.
    #[arg(long)]
    pub signing_key: Option<PathBuf>,
    /// The same for the flight-controller link (unsigned without it).
    #[arg(long)]
    pub fc_signing_key: Option<PathBuf>,
    /// Where signing timestamps are kept across restarts (saved every 10 s
    /// and at shutdown), so a frame captured before a restart is refused
    /// as a replay after it. Default: beside --params (`params.toml` →
    /// `params.signing.toml`); without either, not persisted.
    #[arg(long)]
    pub signing_state: Option<PathBuf>,
    /// MAVLink system id of the vehicle.
    #[arg(long, default_value_t = 1)]
    pub sysid: u8,
    /// Home (origin of local NED for global-frame missions): LAT,LON,ALT.
    /// Default: learnt from the FC (HOME_POSITION, else its first
    /// GLOBAL_POSITION_INT with LOCAL_POSITION_NED); this overrides it.
    #[arg(long)]
    pub home: Option<String>,
    /// CSV of every control step while flying: reference, estimate, inputs
    /// with their bounds, motor commands, QP status (docs/serve.md).
    #[arg(long)]
    pub flight_log: Option<PathBuf>,
    /// Run the service (control loop and links) at this SCHED_FIFO priority
    /// (1–99; Linux, needs CAP_SYS_NICE); mission planning stays at normal
    /// priority. See docs/serve.md, "Real-time scheduling".
    #[arg(long)]
    pub rt_priority: Option<i32>,
}

#[derive(Debug, Error)]
pub enum ServeCmdError {
    #[error("endpoint: {0}")]
    Endpoint(#[from] EndpointError),
    #[error("vehicle: {0}")]
    Vehicle(String),
    #[error("--home must be LAT,LON,ALT (got {0:?})")]
    Home(String),
    #[error(transparent)]
    Serve(#[from] ServeError),
    #[error("runtime: {0}")]
    Runtime(std::io::Error),
    #[error(transparent)]
    Realtime(#[from] morphlink_wire::realtime::RealtimeError),
}

fn parse_home(s: &str) -> Result<GeoPoint, ServeCmdError> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| ServeCmdError::Home(s.into()))?;
    match v[..] {
        [lat, lon, alt] if lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite() => {
            Ok(GeoPoint { lat, lon, alt })
        }
        _ => Err(ServeCmdError::Home(s.into())),
    }
}

pub fn config(args: &ServeArgs) -> Result<ServeConfig, ServeCmdError> {
    let gcs = args
        .gcs
        .iter()
        .map(|s| s.parse::<Endpoint>())
        .collect::<Result<Vec<_>, _>>()?;
    let vehicle = Vehicle::load(args.vehicle.as_deref())
        .map_err(|e| ServeCmdError::Vehicle(e.to_string()))?;
    Ok(ServeConfig {
        gcs,
        fc: args.fc.parse()?,
        vehicle,
        params_file: args.params.clone(),
        tlog: args.tlog.clone(),
        signing_key: args.signing_key.clone(),
        fc_signing_key: args.fc_signing_key.clone(),
        system_id: args.sysid,
        home: args.home.as_deref().map(parse_home).transpose()?,
        flight_log: args.flight_log.clone(),
        signing_state: args.signing_state.clone(),
    })
}

pub fn run(args: &ServeArgs) -> Result<(), ServeCmdError> {
    let cfg = config(args)?;
    // Before the runtime: its threads inherit the scheduling class.
    if let Some(p) = args.rt_priority {
        morphlink_wire::realtime::set_fifo(p)?;
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(ServeCmdError::Runtime)?;
    rt.block_on(service::run(cfg))?;
    Ok(())
}
