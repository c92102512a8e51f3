//! The paper mission through `morphlink serve` and a real-time
//! `morphlink-sitl` while two busy processes hold the machine's cores (the
//! service at normal priority): does a loaded companion computer trip the
//! stale-FC failsafe, and does every mission complete? Machine-speed
//! dependent, so a documented command, not a test (issue 10, item 1).
//!
//! ```text
//! cargo build --release --workspace
//! cargo bench --bench serve_load                 # 10 runs, 2 busy processes
//! cargo bench --bench serve_load -- --runs 3 --busy 0
//! ```
//!
//! Per run: upload `mission/paper_corridor.plan`, arm, MISSION_START, wait
//! for `Landed: disarmed`. A run completes when it lands with no
//! `Failsafe`/`Crash` STATUSTEXT on the way; the truth log gives the
//! largest tilt and the touch-down speed.

use morphlink_test_station::rig as serve_rig;

use std::process::{Child, Command, Stdio};

use mavlink::dialects::common::{MavCmd, MavMissionResult, MavResult};
use serve_rig::{load_average, machine, scratch_dir, Bins, Gcs, Serve, Sitl};

/// Busy processes: a shell spinning forever, killed on drop.
struct Busy(Vec<Child>);

impl Busy {
    fn start(n: usize) -> Result<Busy, String> {
        let spin = |_| {
            Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .stdout(Stdio::null())
                .spawn()
                .map_err(|e| e.to_string())
        };
        Ok(Busy((0..n).map(spin).collect::<Result<_, _>>()?))
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

struct Outcome {
    completed: bool,
    failsafe: Vec<String>,
    max_tilt_deg: f64,
    touchdown: f64,
    wall_s: f64,
}

fn one_run(bins: &Bins, k: usize) -> Result<Outcome, String> {
    let started = std::time::Instant::now();
    let serve = Serve::start(bins, &[])?;
    let truth = scratch_dir().join(format!("truth-{k}.csv"));
    let truth_s = truth.to_string_lossy().into_owned();
    let sitl = Sitl::start(bins, serve.fc, &["--truth-log", &truth_s])?;
    let mut g = Gcs::connect(serve.gcs, 255)?;
    g.wait(10.0, |m| {
        matches!(
            m,
            mavlink::dialects::common::MavMessage::LOCAL_POSITION_NED(_)
        )
        .then_some(())
    })
    .ok_or("no FC state")?;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("mission/paper_corridor.plan");
    let items = morphlink::mission::load_mission_file(&path).map_err(|e| e.to_string())?;
    let up = g.upload(&items, 120.0)?;
    if up.result != MavMissionResult::MAV_MISSION_ACCEPTED {
        return Err(format!("upload: {:?}", up.result));
    }
    for (c, p1) in [
        (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
        (MavCmd::MAV_CMD_MISSION_START, 0.0),
    ] {
        if g.command(c, [p1, 0., 0., 0., 0., 0., 0.]) != Some(MavResult::MAV_RESULT_ACCEPTED) {
            return Err(format!("{c:?} not accepted"));
        }
    }
    let end = g.wait_text(120.0, &["Landed", "Crash"]);
    drop(sitl);
    drop(serve);
    let failsafe: Vec<String> = g
        .texts
        .iter()
        .filter(|t| t.contains("Failsafe") || t.contains("Crash") || t.contains("stale"))
        .cloned()
        .collect();
    let rows = truth_rows(&truth)?;
    let max_tilt = rows
        .iter()
        .map(|r| (r[7].cos() * r[8].cos()).clamp(-1.0, 1.0).acos())
        .fold(0.0, f64::max);
    let touchdown = rows
        .windows(2)
        .filter(|w| w[0][3] < 0.0 && w[1][3] >= 0.0)
        .map(|w| (w[0][4].powi(2) + w[0][5].powi(2) + w[0][6].powi(2)).sqrt())
        .fold(0.0, f64::max);
    Ok(Outcome {
        completed: end.is_some_and(|t| t.starts_with("Landed: disarmed")) && failsafe.is_empty(),
        failsafe,
        max_tilt_deg: max_tilt.to_degrees(),
        touchdown,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

fn truth_rows(path: &std::path::Path) -> Result<Vec<Vec<f64>>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            l.split(',')
                .map(|v| v.parse().ok())
                .collect::<Option<Vec<f64>>>()
        })
        .filter(|r| r.len() >= 7)
        .collect())
}

fn main() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let (mut runs, mut busy) = (10usize, 2usize);
    while let Some(a) = args.next() {
        let mut num = |what: &str| -> Result<usize, String> {
            args.next()
                .and_then(|v| v.parse().ok())
                .ok_or(format!("{what} needs a number"))
        };
        match a.as_str() {
            "--runs" => runs = num("--runs")?,
            "--busy" => busy = num("--busy")?,
            "--bench" => {}
            other => return Err(format!("unknown argument {other}")),
        }
    }
    let bins = Bins::find()?;
    println!("{}", machine());
    let _busy = Busy::start(busy)?;
    println!("{busy} busy processes; load before: {}", load_average());
    let mut done = 0;
    for k in 0..runs {
        match one_run(&bins, k) {
            Ok(o) => {
                done += o.completed as usize;
                println!(
                    "run {k}: {} in {:.0} s wall, max tilt {:.1} deg, touch-down {:.2} m/s, failsafe texts {:?}",
                    if o.completed { "completed" } else { "NOT completed" },
                    o.wall_s,
                    o.max_tilt_deg,
                    o.touchdown,
                    o.failsafe
                );
            }
            Err(e) => println!("run {k}: error {e}"),
        }
    }
    println!(
        "{done} of {runs} completed with no failsafe; load after: {}",
        load_average()
    );
    Ok(())
}
