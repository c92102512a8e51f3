//! Service benchmarks of issue 5 §7, measured on the real processes:
//! `target/release/morphlink serve` flying `morphlink-sitl --speed 1`
//! (real time) through a timestamping UDP relay, with a Rust ground
//! station on the GCS port. Criterion cannot express 60 s percentile runs,
//! so this is a `harness = false` bench printing its figures.
//!
//! ```text
//! cargo build --release --workspace
//! cargo bench --bench serve                       # everything, ≈ 4 min
//! cargo bench --bench serve -- --only idle,flood --duration 60 --flood-rate 5000
//! cargo bench --bench serve -- --only upload,plan --items 500
//! chrt -f 20 target/release/deps/serve-<hash> --only idle-woken,flood --tlog
//! cargo bench --bench serve -- --write-mission mission/bench_500.waypoints
//! cargo bench --bench serve -- --only idle,flood --rt-priority 20
//! ```
//!
//! - `idle` / `flood`: control-cycle latency (ATTITUDE forwarded to serve →
//!   its SET_ACTUATOR_CONTROL_TARGET group 0 for that `time_boot_ms` back),
//!   p50/p99/max and missed cycles over `--duration` s of flight, and the
//!   service's VmRSS/VmHWM sampled every second in flight. The paper
//!   mission (`mission/paper_corridor.plan` without its landing, so it
//!   ends hovering) is flown again and again: on "Mission complete:
//!   holding" the GCS sends DO_SET_MISSION_CURRENT 0 and MISSION_START, so
//!   the vehicle is airborne and the MPC runs every cycle of the window.
//! - `idle-woken`: `idle` with the relay sending the SITL a HEARTBEAT every
//!   1 ms. The SITL paces real time with socket read timeouts, which this
//!   kernel rounds to 8 ms, so without traffic its ATTITUDEs come in pairs
//!   every 8 ms; the wake-ups make them regular (the flood does the same).
//! - `--tlog`: serve also writes a tlog; its frame stamps give the
//!   service's own reaction time (hub receive → hub send), without the
//!   loopback hops and the relay.
//! - `--rt-priority N`: serve and the SITL run with their own
//!   `--rt-priority N` (SCHED_FIFO), and so does this process (relay, GCS,
//!   flood), as the service would be deployed on a companion computer.
//! - `upload`: the generated `--items`-item mission uploaded over loopback
//!   until the final MISSION_ACK, split into protocol and planning.
//! - `plan`: the same mission validated and planned in-process (no I/O).

use morphlink_test_station::rig as serve_rig;

use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavMissionResult, MavResult};
use morphlink::mission::{GeoPoint, Mission, MissionLimits};
use morphlink::planner::{plan, PlannerConfig, StartState};
use morphlink::vehicle::Vehicle;
use serve_rig::{
    load_average, machine, paper_mission_hovering, percentile, zigzag_mission, Bins, CycleStats,
    Flood, Gcs, Memory, Relay, Serve, Sitl,
};

struct Args {
    duration: f64,
    flood_rate: f64,
    items: usize,
    uploads: usize,
    only: Vec<String>,
    tlog: bool,
    /// SCHED_FIFO priority for serve, the SITL and this process.
    rt_priority: Option<i32>,
    /// Write the generated mission here (.plan or .waypoints) and exit.
    write_mission: Option<std::path::PathBuf>,
}

fn args() -> Result<Args, String> {
    let mut a = Args {
        duration: 60.0,
        flood_rate: 5000.0,
        items: 500,
        uploads: 3,
        tlog: false,
        rt_priority: None,
        write_mission: None,
        only: ["plan", "upload", "idle", "flood"]
            .map(String::from)
            .to_vec(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match k.as_str() {
            "--duration" => a.duration = num(&val("--duration")?)?,
            "--flood-rate" => a.flood_rate = num(&val("--flood-rate")?)?,
            "--items" => a.items = num(&val("--items")?)? as usize,
            "--uploads" => a.uploads = num(&val("--uploads")?)? as usize,
            "--tlog" => a.tlog = true,
            "--rt-priority" => a.rt_priority = Some(num(&val("--rt-priority")?)? as i32),
            "--write-mission" => a.write_mission = Some(val("--write-mission")?.into()),
            "--only" => a.only = val("--only")?.split(',').map(String::from).collect(),
            // cargo bench passes --bench; criterion-style filters are ignored.
            _ => {}
        }
    }
    if a.items < 8 {
        return Err("--items must be at least 8".into());
    }
    Ok(a)
}

fn num(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v >= 0.0)
        .ok_or(format!("not a number ≥ 0: {s}"))
}

fn main() {
    let a = match args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("serve bench: {e}");
            std::process::exit(2);
        }
    };
    if let Some(path) = &a.write_mission {
        match morphlink::mission::save_mission_file(path, &zigzag_mission(a.items)) {
            Ok(()) => println!("wrote {} items to {}", a.items, path.display()),
            Err(e) => {
                eprintln!("serve bench: {}: {e}", path.display());
                std::process::exit(1);
            }
        }
        return;
    }
    if let Some(p) = a.rt_priority {
        // Threads started from here on (relay, GCS, flood) inherit it.
        if let Err(e) = morphlink_wire::realtime::set_fifo(p) {
            eprintln!("serve bench: {e}");
            std::process::exit(2);
        }
        println!("scheduling: SCHED_FIFO {p} for serve, the SITL and the bench");
    }
    println!("machine: {}", machine());
    println!("load average at start: {}", load_average());
    let want = |s: &str| a.only.iter().any(|o| o == s);
    let mut failed = false;
    let mut run = |name: &str, r: Result<(), String>| {
        if let Err(e) = r {
            eprintln!("{name}: FAILED: {e}");
            failed = true;
        }
    };
    if want("plan") {
        run("plan", plan_in_process(a.items));
    }
    let bins = match Bins::find() {
        Ok(b) => b,
        Err(e) => {
            eprintln!("serve bench: {e}");
            std::process::exit(2);
        }
    };
    if want("upload") {
        run("upload", upload(&bins, a.items, a.uploads));
    }
    let f = |wake: bool, rate: f64| Flight {
        duration: a.duration,
        rate,
        wake_sitl: wake,
        tlog: a.tlog,
        rt_priority: a.rt_priority,
    };
    if want("idle") {
        run("idle", flight(&bins, "idle", &f(false, 0.0)));
    }
    if want("idle-woken") {
        run("idle-woken", flight(&bins, "idle-woken", &f(true, 0.0)));
    }
    if want("flood") {
        run("flood", flight(&bins, "flood", &f(false, a.flood_rate)));
    }
    println!("load average at end: {}", load_average());
    if failed {
        std::process::exit(1);
    }
}

/// Validation + planning of the generated mission, in-process, as the
/// service does it (its default planner settings, start in hover at the
/// take-off point).
fn plan_in_process(n: usize) -> Result<(), String> {
    let v = Vehicle::paper();
    let items = zigzag_mission(n);
    let t0 = Instant::now();
    let mission = Mission::from_items_with_home(
        &items,
        GeoPoint::DEFAULT_HOME,
        &MissionLimits::for_vehicle(&v),
    )
    .map_err(|e| e.to_string())?;
    let t_valid = t0.elapsed();
    let start = StartState::hover(mission.start, v.arm.nominal);
    let p =
        plan(&v, &start, &mission.legs, &PlannerConfig::default()).map_err(|e| e.to_string())?;
    let total = t0.elapsed();
    println!(
        "plan (in-process) {n} items, {} legs, {} corridors, {:.1} s of flight: validate {:.2} ms, plan {:.0} ms (Clarabel {:.0} ms, {} solve(s), {} variables, {} equalities, {} inequalities), total {:.0} ms; min arm {:.3} m",
        p.legs.len(),
        mission.legs.iter().filter(|l| l.corridor.is_some()).count(),
        p.duration(),
        t_valid.as_secs_f64() * 1e3,
        p.stats.plan_time_ms,
        p.stats.solve_time_ms,
        p.stats.qp_solves,
        p.stats.variables,
        p.stats.equalities,
        p.stats.inequalities,
        total.as_secs_f64() * 1e3,
        p.report.arm_range.0,
    );
    Ok(())
}

/// Uploads of the generated mission to a fresh `serve`, timed at the GCS.
fn upload(bins: &Bins, n: usize, repeats: usize) -> Result<(), String> {
    let serve = Serve::start(bins, &[])?;
    let mut gcs = Gcs::connect(serve.gcs, 255)?;
    let items = zigzag_mission(n);
    let before = serve.memory().unwrap_or_default();
    for i in 0..repeats {
        let u = gcs.upload(&items, 120.0)?;
        if u.result != MavMissionResult::MAV_MISSION_ACCEPTED {
            return Err(format!(
                "upload refused: {:?}; {:?}",
                u.result,
                gcs.texts.last()
            ));
        }
        let m = serve.memory().unwrap_or_default();
        println!(
            "upload {n} items #{}: total {:.0} ms = protocol {:.0} ms ({} requests) + validate/plan/ACK {:.0} ms (service's planner {:.0} ms); serve VmRSS {:.1} MB, VmHWM {:.1} MB; load {}",
            i + 1,
            ms(u.total),
            ms(u.protocol),
            u.requests,
            ms(u.plan_and_ack),
            u.planned_ms.unwrap_or(f64::NAN),
            mb(m.rss_kb),
            mb(m.hwm_kb),
            load_average()
        );
    }
    println!(
        "serve before the uploads: VmRSS {:.1} MB, VmHWM {:.1} MB",
        mb(before.rss_kb),
        mb(before.hwm_kb)
    );
    Ok(())
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn mb(kb: u64) -> f64 {
    kb as f64 / 1024.0
}

/// One flight: `duration` s of control cycles measured from the first
/// motor command.
struct Flight {
    duration: f64,
    /// GCS flood, messages/s (0 = none).
    rate: f64,
    /// Wake the SITL every 1 ms (`Relay::wake_sitl`).
    wake_sitl: bool,
    /// Run serve with `--tlog` and report its own reaction time too.
    tlog: bool,
    /// `--rt-priority` for serve and the SITL.
    rt_priority: Option<i32>,
}

fn flight(bins: &Bins, name: &str, cfg: &Flight) -> Result<(), String> {
    let (duration, rate) = (cfg.duration, cfg.rate);
    let load0 = load_average();
    let tlog = serve_rig::scratch_dir().join(format!("{name}.tlog"));
    let tlog_arg = tlog.display().to_string();
    let rt_arg = cfg.rt_priority.map(|p| p.to_string());
    let rt: Vec<&str> = match &rt_arg {
        Some(p) => vec!["--rt-priority", p],
        None => vec![],
    };
    let mut extra = rt.clone();
    if cfg.tlog {
        extra.extend(["--tlog", &tlog_arg]);
    }
    let serve = Serve::start(bins, &extra)?;
    let mut relay = Relay::start(serve.fc)?;
    if cfg.wake_sitl {
        relay.wake_sitl(Duration::from_millis(1));
    }
    let sitl = Sitl::start(bins, relay.sitl_side, &rt)?;
    let mut gcs = Gcs::connect(serve.gcs, 255)?;
    let items = paper_mission_hovering()?;
    let up = gcs.upload(&items, 60.0)?;
    if up.result != MavMissionResult::MAV_MISSION_ACCEPTED {
        return Err(format!("paper mission refused: {:?}", up.result));
    }
    // Arming needs fresh FC state; the SITL may still be starting.
    let t_arm = Instant::now();
    loop {
        if gcs.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ) == Some(MavResult::MAV_RESULT_ACCEPTED)
        {
            break;
        }
        if t_arm.elapsed() > Duration::from_secs(10) {
            return Err(format!("arming refused for 10 s: {:?}", gcs.texts.last()));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let flood = if rate > 0.0 {
        Some(Flood::start(serve.gcs, rate, 0x5eed)?)
    } else {
        None
    };
    let start = |g: &mut Gcs| -> Result<(), String> {
        match g.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]) {
            Some(MavResult::MAV_RESULT_ACCEPTED) => Ok(()),
            r => Err(format!("MISSION_START: {r:?}; {:?}", g.texts.last())),
        }
    };
    start(&mut gcs)?;
    let t_wait = Instant::now();
    let w0 = loop {
        if let Some(t) = relay.first_motors() {
            break t;
        }
        if t_wait.elapsed() > Duration::from_secs(20) {
            return Err("no motor command within 20 s of MISSION_START".into());
        }
        gcs.wait(0.05, |_| None::<()>);
    };
    let window = Duration::from_secs_f64(duration);
    let cpu0 = serve.cpu_seconds();
    let mut mem: Vec<Memory> = Vec::new();
    let mut next_sample = Instant::now();
    let mut seen = gcs.texts.len();
    let mut restart: Option<Instant> = None;
    let mut missions = 0;
    let mut failsafes: Vec<(f64, String)> = Vec::new();
    let mut failure = None;
    while Instant::now() < w0 + window {
        gcs.wait(0.1, |_| None::<()>);
        if Instant::now() >= next_sample {
            mem.extend(serve.memory());
            next_sample += Duration::from_secs(1);
        }
        let new: Vec<String> = gcs.texts[seen..].to_vec();
        seen = gcs.texts.len();
        for t in new {
            let at = w0.elapsed().as_secs_f64();
            if t.contains("Failsafe: FC state stale") {
                // The service holds on the next fresh state; fly on.
                failsafes.push((at, t.clone()));
                restart = Some(Instant::now() + Duration::from_millis(500));
            } else if t.contains("Failsafe") || t.contains("disarmed") || t.contains("Landing") {
                // Keep the first: a failsafe's own text comes before "Landing".
                failure.get_or_insert(format!("{t} at {at:.1} s"));
            } else if t.contains("Mission complete: holding") {
                missions += 1;
                restart = Some(Instant::now());
            }
        }
        if restart.is_some_and(|r| Instant::now() >= r) {
            restart = None;
            // Fly the mission again from its first leg, without landing.
            // A bare MISSION_START would resume at the last leg (see
            // docs/benchmarks.md), so this one must have been taken.
            let r = gcs.command(MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT, [0.0; 7]);
            if r != Some(MavResult::MAV_RESULT_ACCEPTED) {
                return Err(format!(
                    "DO_SET_MISSION_CURRENT 0: {r:?}; {:?}",
                    gcs.texts.last()
                ));
            }
            start(&mut gcs)?;
            seen = gcs.texts.len();
        }
        if failure.is_some() {
            break;
        }
    }
    let cpu1 = serve.cpu_seconds();
    let flood_stats = flood.map(Flood::stop);
    let load1 = load_average();
    let landed = if failure.is_none() {
        let r = gcs.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
        let ok = gcs.wait_text(60.0, &["Landed: disarmed"]).is_some();
        if !ok {
            eprintln!(
                "{name}: LAND {r:?}, no \"Landed: disarmed\"; texts {:?}",
                gcs.texts
            );
        }
        ok
    } else {
        false
    };
    relay.shutdown_sitl();
    let summary = sitl.finish(Duration::from_secs(3));
    let log = relay.stop();
    let s = CycleStats::compute(&log, w0, window);
    let rss_max = mem.iter().map(|m| m.rss_kb).max().unwrap_or(0);
    let hwm = mem.last().map_or(0, |m| m.hwm_kb);
    println!("--- control cycle, {name}: {duration:.0} s of flight from the first motor command");
    println!(
        "  states {} ({:.1} Hz), motor answers {}, other answers {}, missed (no answer within 4 ms) {} (never answered {}), answered after the next state {}; missions completed {missions}, landed at the end {landed}",
        s.states,
        s.states as f64 / duration,
        s.motor_cycles,
        s.other_answers,
        s.missed,
        s.unanswered,
        s.after_next_state
    );
    println!(
        "  SITL ATTITUDE spacing at the relay µs: p1 {:.0}  p50 {:.0}  p99 {:.0}  max {:.0}",
        percentile(&s.gap_us, 1.0),
        percentile(&s.gap_us, 50.0),
        percentile(&s.gap_us, 99.0),
        percentile(&s.gap_us, 100.0)
    );
    println!(
        "  latency µs: p50 {:.0}  p90 {:.0}  p99 {:.0}  p99.9 {:.0}  max {:.0};  > 1 ms: {}  > 2 ms: {}",
        s.percentile(50.0),
        s.percentile(90.0),
        s.percentile(99.0),
        s.percentile(99.9),
        s.max(),
        s.over(1000.0),
        s.over(2000.0)
    );
    if let (Some(a), Some(b)) = (cpu0, cpu1) {
        println!(
            "  serve CPU {:.1} % of one core over the window",
            100.0 * (b - a) / duration
        );
    }
    println!(
        "  serve memory in flight: VmRSS max {:.1} MB (samples {}), VmHWM {:.1} MB",
        mb(rss_max),
        mem.len(),
        mb(hwm)
    );
    if let Some((sent, params, secs)) = flood_stats {
        println!(
            "  flood: {sent} messages in {secs:.1} s = {:.0}/s; PARAM_VALUE answers {params} of {} PARAM_REQUEST_READs",
            sent as f64 / secs,
            sent / 3
        );
    }
    // Compare with the SITL's own link counters below: a difference is
    // datagrams lost in a socket buffer while a process was stalled.
    println!(
        "  relay datagrams: SITL→serve {}, serve→SITL {}",
        log.datagrams_up, log.datagrams_down
    );
    println!("  load average: before {load0}, after {load1}");
    if let Some(sum) = summary {
        println!("  SITL SUMMARY {sum}");
    }
    if cfg.tlog {
        let own = serve_rig::tlog_cycle_latencies(&tlog, &s.stamps)?;
        println!(
            "  serve's own reaction (tlog, hub receive → hub send) µs over {} cycles: p50 {:.0}  p90 {:.0}  p99 {:.0}  p99.9 {:.0}  max {:.0}",
            own.len(),
            percentile(&own, 50.0),
            percentile(&own, 90.0),
            percentile(&own, 99.0),
            percentile(&own, 99.9),
            percentile(&own, 100.0)
        );
    }
    for (at, t) in &failsafes {
        println!("  failsafe at {at:.1} s: {t}");
    }
    match failure {
        Some(f) => {
            let n = gcs.texts.len();
            Err(format!(
                "flight ended early: {f}; last texts {:?}",
                &gcs.texts[n.saturating_sub(8)..]
            ))
        }
        None => Ok(()),
    }
}
