//! `morphlink plan MISSION`: plan a mission file offline and leave the
//! results on disk: `trajectory.csv`, `summary.json` and plots mirroring the
//! seed's Figs. 4–5 (the plan with and without its corridors).

use crate::mission::{self, Mission, MissionLimits};
use crate::planner::{
    self, CorridorMode, Plan, PlanProgress, PlannerConfig, StartState, TimingMethod,
};
use crate::report::plot;
use crate::report::CsvTable;
use crate::vehicle::{FlatState, Vehicle};
use nalgebra::Vector3;
use serde_json::json;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// Options of `morphlink plan`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlanArgs {
    /// Mission file: QGC `.plan` or `QGC WPL 110` `.waypoints`.
    pub mission: PathBuf,
    /// Vehicle file (default: the built-in mission/vehicle-paper.toml).
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Output directory.
    #[arg(long, default_value = "out/plan")]
    pub out: PathBuf,
    /// Print the summary as JSON on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the QP handed to Clarabel as JSON (INTERFACES.md §1).
    #[arg(long)]
    pub export_qp: Option<PathBuf>,
    /// Plan even when the timing breaks the dynamic limits (tilt, thrust,
    /// motor speeds, velocity, acceleration); violations are still reported.
    #[arg(long)]
    pub ignore_dynamics: bool,
    /// Polynomial degree per leg (the paper uses 6).
    #[arg(long)]
    pub degree: Option<usize>,
    /// Corridor samples per leg, the paper's h; without it the Bernstein
    /// control points guarantee the corridor for every t.
    #[arg(long)]
    pub samples: Option<u32>,
    /// Weight of the snap term μr.
    #[arg(long)]
    pub mu_r: Option<f64>,
    /// Weight of the arm-acceleration term μl.
    #[arg(long)]
    pub mu_l: Option<f64>,
    /// How durations the mission leaves open are chosen: `fast` (the
    /// default: sequential convex programming, a few QP solves), `search`
    /// (the reference search, hundreds of solves) or `first` (the fast
    /// method's first timing that keeps every limit, without its steps).
    #[arg(long, default_value_t = TimingMethod::Fast)]
    pub timing: TimingMethod,
}

/// Why `plan` failed.
#[derive(Debug, thiserror::Error)]
pub enum PlanCmdError {
    #[error(transparent)]
    Vehicle(#[from] crate::vehicle::VehicleError),
    #[error("{path}: {source}")]
    Mission {
        path: String,
        source: mission::MissionError,
    },
    #[error("mission refused by the planner: {0}")]
    Plan(#[from] planner::PlanError),
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> PlanCmdError + '_ {
    move |source| PlanCmdError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The planner configuration the options ask for.
pub fn planner_config(args: &PlanArgs) -> PlannerConfig {
    let mut cfg = PlannerConfig::default();
    if let Some(d) = args.degree {
        cfg.degree = d;
    }
    if let Some(h) = args.samples {
        cfg.corridor = CorridorMode::Samples(h);
    }
    if let Some(m) = args.mu_r {
        cfg.mu_r = m;
    }
    if let Some(m) = args.mu_l {
        cfg.mu_l = m;
    }
    cfg.ignore_dynamics = args.ignore_dynamics;
    cfg.export_qp = args.export_qp.is_some();
    cfg.timing = args.timing;
    cfg
}

/// Load and validate a mission file against a vehicle.
pub fn load_mission(path: &Path, vehicle: &Vehicle) -> Result<Mission, PlanCmdError> {
    let wrap = |source| PlanCmdError::Mission {
        path: path.display().to_string(),
        source,
    };
    Mission::load(path, &MissionLimits::for_vehicle(vehicle)).map_err(wrap)
}

/// Plan `mission` for `vehicle` from a hover at its start point.
pub fn plan_mission(
    vehicle: &Vehicle,
    mission: &Mission,
    cfg: &PlannerConfig,
) -> Result<Plan, planner::PlanError> {
    plan_mission_with_progress(vehicle, mission, cfg, &mut |_| ControlFlow::Continue(()))
}

/// [`plan_mission`], reporting the automatic timing's trials to `progress`.
pub fn plan_mission_with_progress(
    vehicle: &Vehicle,
    mission: &Mission,
    cfg: &PlannerConfig,
    progress: &mut dyn FnMut(PlanProgress) -> ControlFlow<()>,
) -> Result<Plan, planner::PlanError> {
    let start = StartState::hover(mission.start, vehicle.arm.nominal);
    planner::plan_with_progress(vehicle, &start, &mission.legs, cfg, progress)
}

/// Planning this long shows a progress bar (a fast plan stays quiet).
const PROGRESS_AFTER: std::time::Duration = std::time::Duration::from_secs(1);

/// A progress bar on stderr while planning, shown only once planning has
/// taken [`PROGRESS_AFTER`] (a fast plan prints nothing): a spinner with the
/// elapsed time, and the automatic timing's trials when there are any.
struct PlanBar {
    bar: indicatif::ProgressBar,
    done: std::sync::mpsc::Sender<()>,
    shower: std::thread::JoinHandle<()>,
}

impl PlanBar {
    fn start() -> Self {
        let bar =
            indicatif::ProgressBar::with_draw_target(None, indicatif::ProgressDrawTarget::hidden());
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} planning {elapsed} {pos}/{len} timing trials {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        let (done, wait) = std::sync::mpsc::channel();
        let shown = bar.clone();
        let shower = std::thread::spawn(move || {
            if wait.recv_timeout(PROGRESS_AFTER).is_err() {
                shown.set_draw_target(indicatif::ProgressDrawTarget::stderr());
                shown.enable_steady_tick(std::time::Duration::from_millis(100));
            }
        });
        Self { bar, done, shower }
    }

    fn update(&self, p: PlanProgress) {
        self.bar.set_length(p.max_trials as u64);
        self.bar.set_position(p.trials as u64);
        self.bar.set_message(match p.best_total_s {
            Some(s) => format!("(best {s:.2} s)"),
            None => "(no timing kept every limit yet)".into(),
        });
    }

    fn finish(self) {
        let _ = self.done.send(());
        let _ = self.shower.join();
        self.bar.finish_and_clear();
    }
}

/// The same legs without corridors, flown on `timing`'s leg durations: the
/// seed's black dashed "corridor-free" curve.
pub fn plan_without_corridors(
    vehicle: &Vehicle,
    mission: &Mission,
    timing: &Plan,
    cfg: &PlannerConfig,
) -> Option<Plan> {
    if mission.legs.iter().all(|l| l.corridor.is_none()) {
        return None;
    }
    let legs: Vec<_> = mission
        .legs
        .iter()
        .zip(&timing.legs)
        .map(|(l, p)| mission::Leg {
            corridor: None,
            duration: Some(p.t_end - p.t_start),
            ..*l
        })
        .collect();
    let start = StartState::hover(mission.start, vehicle.arm.nominal);
    let cfg = PlannerConfig {
        ignore_dynamics: true,
        export_qp: false,
        ..cfg.clone()
    };
    planner::plan(vehicle, &start, &legs, &cfg).ok()
}

/// Sample a plan for `trajectory.csv` (INTERFACES.md §2: plain names, rows
/// every `dt` ≤ 10 ms).
pub fn trajectory_table(vehicle: &Vehicle, plan: &Plan, dt: f64) -> CsvTable {
    let mut t = CsvTable::new([
        "t", "x", "y", "z", "arm", "vx", "vy", "vz", "arm_rate", "roll", "pitch", "yaw", "thrust",
        "w1", "w2", "w3", "w4",
    ]);
    let tr = &plan.trajectory;
    let t0 = tr.start_time();
    let n = (tr.duration() / dt).round() as usize;
    for k in 0..=n {
        let time = (t0 + k as f64 * dt).min(tr.end_time());
        let f = tr.flat_output(time);
        let (p, v) = (f.pos[0], f.pos[1]);
        let mut row = vec![time - t0, p.x, p.y, p.z, f.arm[0], v.x, v.y, v.z, f.arm[1]];
        match FlatState::from_flat(vehicle, &f) {
            Ok(s) => {
                row.extend([s.roll, s.pitch, s.yaw, s.thrust]);
                row.extend(s.motor_speed.iter());
            }
            Err(_) => row.extend([f64::NAN; 8]),
        }
        t.push(row);
    }
    t
}

fn vec3(v: &Vector3<f64>) -> serde_json::Value {
    json!([v.x, v.y, v.z])
}

/// `summary.json` (INTERFACES.md §3) with the feasibility report.
pub fn summary_json(vehicle: &Vehicle, plan: &Plan) -> serde_json::Value {
    let t0 = plan.trajectory.start_time();
    let legs: Vec<_> = plan
        .legs
        .iter()
        .map(|l| {
            json!({
                "item": l.item,
                "from": vec3(&l.from),
                "to": vec3(&l.to),
                "t_start": l.t_start - t0,
                "t_end": l.t_end - t0,
                "corridor": l.corridor.map(|c| json!({
                    "half_width": c.half_width,
                    "physical_half_width": c.physical_half_width,
                    "samples": c.samples,
                })),
            })
        })
        .collect();
    let r = &plan.report;
    let (tmin, tmax) = vehicle.thrust_range();
    let (wmin, wmax) = vehicle.speed_range();
    json!({
        "legs": legs,
        "total_time_s": plan.duration(),
        "plan_time_ms": plan.stats.plan_time_ms,
        "solve_time_ms": plan.stats.solve_time_ms,
        "qp_solves": plan.stats.qp_solves,
        "qp": {
            "variables": plan.stats.variables,
            "equalities": plan.stats.equalities,
            "inequalities": plan.stats.inequalities,
        },
        "min_clearance_m": plan.min_clearance(),
        "min_arm_m": r.arm_range.0,
        "max_arm_m": r.arm_range.1,
        "limits": {
            "max_speed_m_s": { "value": r.max_speed, "bound": vehicle.limits.velocity_max },
            "max_accel_m_s2": { "value": r.max_accel, "bound": vehicle.limits.acceleration_max },
            "max_tilt_rad": { "value": r.max_tilt, "bound": vehicle.limits.tilt_max },
            "thrust_n": { "value": [r.thrust_range.0, r.thrust_range.1], "bound": [tmin, tmax] },
            "motor_speed_rad_s": { "value": [r.motor_speed_range.0, r.motor_speed_range.1], "bound": [wmin, wmax] },
            "arm_rate_m_s": { "value": r.max_arm_rate, "bound": vehicle.arm.rate_max },
        },
        "corridors": r.corridors.iter().map(|c| json!({
            "leg": c.leg,
            "min_clearance_m": c.min_clearance,
            "min_margin_m": c.min_margin,
            "violations": c.violations,
        })).collect::<Vec<_>>(),
        "violations": r.violations.iter().map(|v| json!({
            "leg": v.leg,
            "item": v.item,
            "limit": format!("{:?}", v.limit),
            "value": v.value,
            "bound": v.bound,
            "t": v.t - t0,
        })).collect::<Vec<_>>(),
    })
}

/// Run `morphlink plan`.
pub fn run(args: &PlanArgs) -> Result<(), PlanCmdError> {
    let vehicle = Vehicle::load(args.vehicle.as_deref())?;
    let mission = load_mission(&args.mission, &vehicle)?;
    let cfg = planner_config(args);
    let bar = PlanBar::start();
    let plan = plan_mission_with_progress(&vehicle, &mission, &cfg, &mut |p| {
        bar.update(p);
        ControlFlow::Continue(())
    });
    bar.finish();
    let plan = plan?;
    tracing::info!(
        legs = plan.legs.len(),
        total_s = plan.duration(),
        ms = plan.stats.plan_time_ms,
        "planned"
    );

    std::fs::create_dir_all(&args.out).map_err(io_err(&args.out))?;
    let csv = args.out.join("trajectory.csv");
    trajectory_table(&vehicle, &plan, 0.005)
        .write(&csv)
        .map_err(io_err(&csv))?;
    let summary = summary_json(&vehicle, &plan);
    let sj = args.out.join("summary.json");
    std::fs::write(
        &sj,
        serde_json::to_string_pretty(&summary).expect("JSON values serialize"),
    )
    .map_err(io_err(&sj))?;
    if let (Some(path), Some(qp)) = (&args.export_qp, &plan.qp) {
        qp.write(path).map_err(io_err(path))?;
    }
    let free = plan_without_corridors(&vehicle, &mission, &plan, &cfg);
    crate::report::figures::draw_plan_plots(&args.out, &vehicle, &mission, &plan, free.as_ref())?;

    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&summary).expect("JSON values serialize")
        );
    } else {
        print_summary(&vehicle, &plan, &args.out);
    }
    Ok(())
}

fn print_summary(vehicle: &Vehicle, plan: &Plan, out: &Path) {
    let r = &plan.report;
    let t0 = plan.trajectory.start_time();
    println!(
        "planned {} legs, {:.2} s in all, in {:.2} ms ({} QP solves)",
        plan.legs.len(),
        plan.duration(),
        plan.stats.plan_time_ms,
        plan.stats.qp_solves
    );
    for (i, l) in plan.legs.iter().enumerate() {
        let c = l
            .corridor
            .map(|c| {
                format!(
                    "  corridor δ = {:.3} m, D = {:.3} m",
                    c.half_width, c.physical_half_width
                )
            })
            .unwrap_or_default();
        println!(
            "  leg {} (item {:>3}): {:6.2} → {:6.2} s{c}",
            i + 1,
            l.item,
            l.t_start - t0,
            l.t_end - t0
        );
    }
    let (tmin, tmax) = vehicle.thrust_range();
    println!(
        "  arm length      {:.4} .. {:.4} m",
        r.arm_range.0, r.arm_range.1
    );
    println!(
        "  max tilt        {:.1}° (limit {:.1}°)",
        r.max_tilt.to_degrees(),
        vehicle.limits.tilt_max.to_degrees()
    );
    println!(
        "  thrust          {:.2} .. {:.2} N (limits {:.2} .. {:.2})",
        r.thrust_range.0, r.thrust_range.1, tmin, tmax
    );
    let rpm = 30.0 / std::f64::consts::PI;
    println!(
        "  motor speed     {:.0} .. {:.0} rpm (limits {:.0} .. {:.0})",
        r.motor_speed_range.0 * rpm,
        r.motor_speed_range.1 * rpm,
        vehicle.motor.speed_min_rpm,
        vehicle.motor.speed_max_rpm
    );
    for c in &r.corridors {
        println!("  corridor leg {}: min clearance D − |offset| − l = {:.4} m, δ margin {:.4} m, {} violations", c.leg + 1, c.min_clearance, c.min_margin, c.violations);
    }
    for v in &r.violations {
        println!(
            "  VIOLATION leg {} (item {}): {:?} {:.4} > {:.4} at t = {:.3} s",
            v.leg + 1,
            v.item,
            v.limit,
            v.value,
            v.bound,
            v.t - t0
        );
    }
    println!("results in {}/ (trajectory.csv, summary.json, path.png, path_3d.png, arm.png, corridor.png)", out.display());
}
