//! Issue 10: seeded flights of the paper mission through `morphlink serve`
//! and the lockstep SITL (the demo's three parties over loopback UDP), each
//! with a sideways burst as the vehicle comes within 0.5 m of the corridor's
//! entrance. Per run: completed (every waypoint reached, landed, no tumble,
//! ground contact or wall strike), settled after the burst (xy error
//! < 0.02 m with < 0.02 m peak-to-peak for 3 s), limit cycle (never settled
//! and still swinging beyond 0.02 m p-p), min clearance. Target: every run
//! completes, 0 limit cycles.
//!
//! `cargo run --release --example serve_burst_sweep -- [RUNS] [AMP]`
//! (default 200 runs, seeds 1…RUNS, 0.3 m). Each run takes a few seconds
//! of wall time; the logs of run N are in `$TMPDIR/morphlink-serve-burst/N`.

use std::time::Duration;

use morphlink::demo::{self, DemoConfig};
use morphlink::vehicle::Vehicle;

struct Run {
    seed: u64,
    completed: bool,
    settled_after_s: Option<f64>,
    limit_cycle: bool,
    min_clearance_m: Option<f64>,
    why: String,
}

fn fly(seed: u64, amp: f64, root: &std::path::Path) -> Run {
    let cfg = DemoConfig {
        mission: None,
        out: root.join(seed.to_string()),
        vehicle: Vehicle::paper(),
        seed,
        noise: 0.01,
        noise_bias: false,
        flight_timeout: Duration::from_secs(300),
        side_burst: Some(amp),
        params: None,
        page: false,
    };
    match demo::run(&cfg, &mut ()) {
        Ok(o) => {
            let f = &o.figures;
            let burst = f.burst;
            let all = o.reached.len() == o.legs;
            let why = if !all {
                format!("{} of {} waypoints", o.reached.len(), o.legs)
            } else if burst.is_none() {
                "the burst never fired".into()
            } else {
                f.failures_text()
            };
            Run {
                seed,
                completed: all && burst.is_some() && f.failures.is_empty(),
                settled_after_s: burst.and_then(|b| b.settled_after_s),
                limit_cycle: burst.is_some_and(|b| b.limit_cycle),
                min_clearance_m: f.min_clearance_m,
                why,
            }
        }
        Err(e) => Run {
            seed,
            completed: false,
            settled_after_s: None,
            limit_cycle: false,
            min_clearance_m: None,
            why: e.to_string(),
        },
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let runs: u64 = args.next().map_or(200, |s| s.parse().expect("RUNS"));
    let amp: f64 = args.next().map_or(0.3, |s| s.parse().expect("AMP (m)"));
    let root = std::env::temp_dir().join("morphlink-serve-burst");
    let wall = std::time::Instant::now();
    let mut done = Vec::new();
    for seed in 1..=runs {
        let r = fly(seed, amp, &root);
        println!(
            "seed {:3}: {} settled {} clearance {}{}{}",
            r.seed,
            if r.completed {
                "completed"
            } else {
                "FAILED   "
            },
            r.settled_after_s
                .map_or("never ".to_string(), |s| format!("{s:.2} s")),
            r.min_clearance_m
                .map_or("-".to_string(), |c| format!("{:.1} mm", c * 1e3)),
            if r.limit_cycle { " LIMIT CYCLE" } else { "" },
            if r.why.is_empty() {
                String::new()
            } else {
                format!(" ({})", r.why)
            },
        );
        done.push(r);
    }
    let n = done.len();
    let completed = done.iter().filter(|r| r.completed).count();
    let cycles = done.iter().filter(|r| r.limit_cycle).count();
    let mut settle: Vec<f64> = done.iter().filter_map(|r| r.settled_after_s).collect();
    settle.sort_by(f64::total_cmp);
    let within3 = settle.iter().filter(|s| **s <= 3.0).count();
    let clearance = done
        .iter()
        .filter_map(|r| r.min_clearance_m)
        .fold(f64::INFINITY, f64::min);
    println!(
        "{amp} m sideways burst before the corridor, {n} runs through serve + lockstep SITL \
         ({:.0} s wall): completed {completed}/{n}, limit cycles {cycles}, settled {}/{n} \
         (within 3 s: {within3}; median {:.2} s, max {:.2} s), min clearance {:.1} mm",
        wall.elapsed().as_secs_f64(),
        settle.len(),
        settle.get(settle.len() / 2).copied().unwrap_or(f64::NAN),
        settle.last().copied().unwrap_or(f64::NAN),
        clearance * 1e3,
    );
}
