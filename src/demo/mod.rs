//! `morphlink demo`: the whole product on one machine, as a user would run
//! it, then a report.
//!
//! Three parties talk MAVLink over loopback UDP, exactly as they would as
//! separate programs:
//! - the SITL (`morphlink_sim::sitl::Sitl`, the library behind
//!   `morphlink-sitl`) in lockstep on its own thread, writing the truth log;
//! - the service (`service::run_until`, the code behind `morphlink serve`)
//!   on a tokio runtime, writing the flight log and the tlog;
//! - a small ground station ([`station`]) that uploads the mission through
//!   the mission protocol, arms, starts the mission and watches it to the
//!   landing.
//!
//! Running them in one process keeps the README's main command a single
//! `cargo run` (cargo builds one package's binaries) while every byte still
//! crosses a socket. Lockstep makes the flight as fast as the messages go
//! and the result the same on every run. [`analysis`] then judges the flight
//! on the truth, and [`page`] writes `report.html` with its plots.

pub mod analysis;
pub mod page;
pub mod station;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavCmd;
use thiserror::Error;

use crate::link::Endpoint;
use crate::mission::{self, GeoPoint, Mission, MissionLimits};
use crate::service::{self, ServeConfig, ServeError};
use crate::vehicle::Vehicle;
use analysis::{AnalysisError, CorridorGeometry, FlightFigures};
use station::{Notice, Station, StationError};

/// What to fly and where to put the results.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    /// The mission file; `None` flies the built-in paper mission
    /// ([`mission::PAPER_CORRIDOR_PLAN`]), so the demo runs from any directory.
    pub mission: Option<PathBuf>,
    pub out: PathBuf,
    pub vehicle: Vehicle,
    /// Seed of the SITL's random draws.
    pub seed: u64,
    /// Measurement noise amplitude of the SITL (the seed's 0.01·rand).
    pub noise: f64,
    /// One-sided noise (the seed's literal rand) instead of zero-mean.
    pub noise_bias: bool,
    /// Wall-clock limit for the whole flight, from MISSION_START to the
    /// landing (the flight itself runs in lockstep, much faster).
    pub flight_timeout: Duration,
    /// A sideways burst of this many metres as the vehicle comes within
    /// [`SIDE_BURST_RADIUS_M`] of the first corridor's entrance (the SITL's
    /// `near` trigger), across the corridor to its right.
    pub side_burst: Option<f64>,
    /// The service's parameter file (`serve --params`), if any.
    pub params: Option<PathBuf>,
    /// Write report.html and its plots (the logs and summary.json always).
    pub page: bool,
}

/// How close to the first corridor's entrance a `side_burst` fires, m:
/// about 0.2 s before it at the paper mission's approach speed.
pub const SIDE_BURST_RADIUS_M: f64 = 0.5;

/// The burst `amp` m sideways (horizontal, to the right of the corridor's
/// direction) just before the first of `corridors`; `None` without one.
pub fn side_burst_before(
    corridors: &[CorridorGeometry],
    amp: f64,
) -> Option<morphlink_sim::DisturbanceConfig> {
    let c = corridors.first()?;
    let d = nalgebra::Vector3::from(c.to) - nalgebra::Vector3::from(c.from);
    // Right of the direction of travel, level: d × down.
    let side = nalgebra::Vector3::new(-d.y, d.x, 0.0).try_normalize(1e-9)?;
    let mut burst = morphlink_sim::DisturbanceConfig::at(0.0, (side * amp).into());
    burst.near = Some(morphlink_sim::NearTrigger {
        point: c.from,
        radius: SIDE_BURST_RADIUS_M,
    });
    Some(burst)
}

impl DemoConfig {
    /// The mission's name for people: its path, or the built-in one's.
    pub fn mission_name(&self) -> String {
        self.mission.as_ref().map_or_else(
            || mission::PAPER_CORRIDOR_NAME.to_string(),
            |p| p.display().to_string(),
        )
    }
}

#[derive(Debug, Error)]
pub enum DemoError {
    #[error("cannot create {path}: {source}")]
    OutDir {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Mission(#[from] crate::mission::MissionError),
    #[error("service: {0}")]
    Serve(#[from] ServeError),
    #[error("the service stopped before its links were open")]
    ServeStart,
    #[error("SITL: {0}")]
    Sitl(#[from] morphlink_sim::sitl::SitlError),
    #[error("SITL endpoint: {0}")]
    SitlEndpoint(String),
    #[error("ground station: {0}")]
    Station(#[from] StationError),
    #[error("the flight failed: {0}")]
    Flight(String),
    #[error("a sideways burst before the corridor needs a mission with a corridor")]
    NoCorridor,
    #[error("report: {0}")]
    Analysis(#[from] AnalysisError),
    #[error("report: {0}")]
    Page(#[from] page::PageError),
    #[error("runtime: {0}")]
    Runtime(std::io::Error),
}

/// What the demo produced.
#[derive(Debug, Clone)]
pub struct DemoOutcome {
    pub report: PathBuf,
    pub figures: FlightFigures,
    /// Legs of the mission (waypoints to reach).
    pub legs: usize,
    /// MISSION_ITEM_REACHED in the order received.
    pub reached: Vec<u16>,
    /// Every STATUSTEXT the ground station received.
    pub texts: Vec<String>,
    pub wall_time_s: f64,
}

/// Files the demo writes into `out`.
pub mod files {
    pub const FLIGHT_LOG: &str = "flight.csv";
    pub const TRUTH_LOG: &str = "truth.csv";
    pub const TLOG: &str = "flight.tlog";
    pub const SUMMARY: &str = "summary.json";
    pub const REPORT: &str = "report.html";
}

/// Progress of the flight, for a terminal bar.
pub trait Progress {
    /// `done` of `total` legs reached; `text` is the latest vehicle message.
    fn update(&mut self, done: usize, total: usize, text: &str);
}

impl Progress for () {
    fn update(&mut self, _: usize, _: usize, _: &str) {}
}

/// Fly the mission through SITL + service + ground station and write the
/// report.
pub fn run(cfg: &DemoConfig, progress: &mut dyn Progress) -> Result<DemoOutcome, DemoError> {
    let wall = Instant::now();
    std::fs::create_dir_all(&cfg.out).map_err(|source| DemoError::OutDir {
        path: cfg.out.display().to_string(),
        source,
    })?;
    let items = match &cfg.mission {
        Some(path) => mission::load_mission_file(path)?,
        None => mission::paper_corridor(),
    };
    // The SITL's home is the local origin; the same one the service uses.
    let sitl_home = morphlink_sim::sitl::Home::default();
    let home = GeoPoint {
        lat: sitl_home.lat_deg,
        lon: sitl_home.lon_deg,
        alt: sitl_home.alt_m,
    };
    let interpreted =
        Mission::from_items_with_home(&items, home, &MissionLimits::for_vehicle(&cfg.vehicle))?;
    let corridors = CorridorGeometry::of(&interpreted);
    let legs = interpreted.legs.len();

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(DemoError::Runtime)?;
    let out = &cfg.out;
    let burst = match cfg.side_burst {
        Some(amp) => Some(side_burst_before(&corridors, amp).ok_or(DemoError::NoCorridor)?),
        None => None,
    };
    let flown = rt.block_on(fly(cfg, burst, &items, home, legs, progress));
    let (reached, texts) = flown?;
    let (figures, series) = analysis::analyse(
        &out.join(files::FLIGHT_LOG),
        &out.join(files::TRUTH_LOG),
        &corridors,
    )?;
    let wall_time_s = wall.elapsed().as_secs_f64();
    let outcome = DemoOutcome {
        report: out.join(files::REPORT),
        figures,
        legs,
        reached,
        texts,
        wall_time_s,
    };
    if cfg.page {
        page::write(cfg, &interpreted, &corridors, &series, &outcome)?;
    } else {
        page::write_summary(cfg, legs, &outcome)?;
    }
    Ok(outcome)
}

/// The flight itself: start the service and the SITL, run the ground
/// station's script, stop both. Returns the items reached and the texts.
async fn fly(
    cfg: &DemoConfig,
    burst: Option<morphlink_sim::DisturbanceConfig>,
    items: &[mission::MissionItem],
    home: GeoPoint,
    legs: usize,
    progress: &mut dyn Progress,
) -> Result<(Vec<u16>, Vec<String>), DemoError> {
    let out = &cfg.out;
    // Port 0: the OS picks free ports; the service reports them once bound.
    let loopback = Endpoint::UdpIn {
        host: "127.0.0.1".into(),
        port: 0,
    };
    let serve_cfg = ServeConfig {
        gcs: vec![loopback.clone()],
        fc: loopback,
        vehicle: cfg.vehicle.clone(),
        params_file: cfg.params.clone(),
        tlog: Some(out.join(files::TLOG)),
        signing_key: None,
        fc_signing_key: None,
        system_id: 1,
        // The SITL's home, given rather than learnt: the analysis plans the
        // same mission offline in the same frame.
        home: Some(home),
        flight_log: Some(out.join(files::FLIGHT_LOG)),
        signing_state: None,
    };
    let (stop_serve, stopped) = tokio::sync::oneshot::channel::<()>();
    let (bound_tx, bound_rx) = tokio::sync::oneshot::channel();
    let serve = tokio::spawn(service::run_until(
        serve_cfg,
        async move {
            let _ = stopped.await;
        },
        move |b| {
            let _ = bound_tx.send(b.clone());
        },
    ));
    let bound = match bound_rx.await {
        Ok(b) => b,
        Err(_) => {
            return Err(match serve.await {
                Ok(Err(e)) => DemoError::Serve(e),
                _ => DemoError::ServeStart,
            })
        }
    };
    let (Some(gcs_addr), Some(fc_addr)) = (bound.gcs.first().copied().flatten(), bound.fc) else {
        return Err(DemoError::ServeStart);
    };

    let mut opts = morphlink_sim::sitl::SitlOptions::new(
        format!("udpout:{fc_addr}")
            .parse()
            .map_err(|e| DemoError::SitlEndpoint(format!("{e}")))?,
        cfg.vehicle.clone(),
    );
    opts.lockstep = true;
    opts.seed = cfg.seed;
    opts.plant.measurement_noise.amplitude = cfg.noise;
    opts.plant.set_noise_centered(!cfg.noise_bias);
    opts.plant.disturbance = burst;
    opts.truth_log = Some(out.join(files::TRUTH_LOG));
    let sitl = morphlink_sim::sitl::Sitl::new(opts)?;
    let stop_sitl = Arc::new(AtomicBool::new(false));
    let sitl_thread = {
        let stop = stop_sitl.clone();
        std::thread::spawn(move || sitl.run(&stop))
    };

    let script = ground_station(
        Endpoint::UdpOut {
            host: gcs_addr.ip().to_string(),
            port: gcs_addr.port(),
        },
        items,
        legs,
        cfg.flight_timeout,
        progress,
    )
    .await;

    // Stop in order: the plant first (its truth log is complete up to the
    // last step the service saw), then the service (flushes its logs).
    stop_sitl.store(true, Ordering::Relaxed);
    let sitl_result = tokio::task::spawn_blocking(move || sitl_thread.join())
        .await
        .ok()
        .and_then(|j| j.ok());
    let _ = stop_serve.send(());
    let serve_result = serve.await;
    let flown = script?;
    if let Some(Err(e)) = sitl_result {
        return Err(e.into());
    }
    if let Ok(Err(e)) = serve_result {
        return Err(e.into());
    }
    Ok(flown)
}

/// The ground station's part: what a person at QGroundControl would do.
async fn ground_station(
    endpoint: Endpoint,
    items: &[mission::MissionItem],
    legs: usize,
    flight_timeout: Duration,
    progress: &mut dyn Progress,
) -> Result<(Vec<u16>, Vec<String>), DemoError> {
    let mut gcs = Station::connect(&endpoint).await?;
    gcs.wait_heartbeat(Duration::from_secs(10)).await?;
    let mut reached = Vec::new();
    let mut last_text = String::from("uploading the mission");
    progress.update(0, legs, &last_text);
    let mut watch = |n: &Notice| match n {
        Notice::Text(t) => {
            last_text = t.clone();
            progress.update(reached.len(), legs, t);
        }
        Notice::Reached(seq) => {
            reached.push(*seq);
            progress.update(reached.len(), legs, &last_text);
        }
        Notice::Position(..) => {}
    };
    gcs.upload(items, Duration::from_secs(60), &mut watch)
        .await?;
    let p = |p1: f32| [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    gcs.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, p(1.0), &mut watch)
        .await?;
    gcs.command(MavCmd::MAV_CMD_MISSION_START, p(0.0), &mut watch)
        .await?;
    let end = gcs
        .wait_for(
            "the landing (\"Landed: disarmed\")",
            flight_timeout,
            &mut watch,
            |m| match m {
                mavlink::dialects::common::MavMessage::STATUSTEXT(s) => {
                    let t = s.text.to_str().unwrap_or("").trim_end_matches('\0');
                    (t == "Landed: disarmed" || t.starts_with("Failsafe")).then(|| t.to_string())
                }
                _ => None,
            },
        )
        .await?;
    let texts: Vec<String> = gcs
        .notices
        .iter()
        .filter_map(|n| match n {
            Notice::Text(t) => Some(t.clone()),
            _ => None,
        })
        .collect();
    if end != "Landed: disarmed" {
        return Err(DemoError::Flight(end));
    }
    Ok((reached, texts))
}
