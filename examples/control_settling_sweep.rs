//! Issue 10's burst sweep: bursts up and sideways, at 3 s, just before the
//! corridor entrance (−0.2 s) and at it, in Direct and Attitude mode, over
//! seeds; for each cell the tumbles, other failures (ground contact, wall
//! strike, not completed), limit cycles (a full swing through the
//! reference 5 s or more after the burst: `Settling::limit_cycle`), settling times (xy < 0.02 m and
//! < 0.02 m peak-to-peak over the next 3 s: `flight::settling`) and the
//! worst clearance. Every flight is configured exactly as `morphlink sim`
//! would (`cmd::sim::flight_config`).
//!
//! `cargo run --release --example control_settling_sweep -- [SEEDS] [AMPS] [MODES] [CELLS]`
//! (MODES: `direct`, `attitude` or `direct,attitude`, the default; CELLS:
//! burst times and directions as `TIME:DIR,…` with TIME `3`, `pre` (entrance
//! − 0.2 s) or `entrance` and DIR `up` or `side`, default all six; e.g.
//! `-- 20 0.1,0.3,0.6,1.0 attitude pre:side` flies only that row)
//! (`CONTROL_JSON='{"thrust_headroom": 0.25}'` flies other controller
//! settings)
//! (default 2 seeds, amplitudes 0.1,0.3,0.6,1.0 m; the full sweep of
//! docs/benchmarks.md is `-- 20 0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0`).

mod common;

use morphlink::cmd::sim::ModeArg;
use morphlink::flight::fly;
use morphlink::flight::outcome::Failure;
use morphlink::flight::settling::settling;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = args.get(1).map_or(Ok(2), |a| a.parse())?;
    let amps: Vec<f64> = args
        .get(2)
        .map_or("0.1,0.3,0.6,1.0", String::as_str)
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let modes: Vec<ModeArg> = args
        .get(3)
        .map_or("direct,attitude", String::as_str)
        .split(',')
        .map(|m| match m {
            "direct" => Ok(ModeArg::Direct),
            "attitude" => Ok(ModeArg::Attitude),
            _ => Err(format!("mode `{m}` is not direct or attitude")),
        })
        .collect::<Result<_, _>>()?;
    let cells: Option<Vec<String>> = args
        .get(4)
        .map(|c| c.split(',').map(str::to_string).collect());
    let control = common::control_override()?;
    let common::PaperMission {
        vehicle: v,
        path,
        plan,
        t0,
        entrance,
    } = common::paper_mission()?;
    let times = [
        ("3", "3 s", 3.0),
        ("pre", "entrance − 0.2 s", entrance - 0.2),
        ("entrance", "entrance", entrance),
    ];
    println!(
        "paper mission, corridor entrance at {entrance:.2} s; {seeds} seeds × amplitudes {amps:?} m per cell"
    );
    println!("| mode | burst at | dir | flights | tumbles | ground/wall/incomplete | limit cycles | settled ≤ 3 s | settling median / max (s) | min clearance (m) |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for mode in modes {
        for (tkey, tname, time) in times {
            for dir in ["up", "side"] {
                let key = format!("{tkey}:{dir}");
                if cells.as_ref().is_some_and(|c| !c.contains(&key)) {
                    continue;
                }
                let (mut n, mut tumbles, mut cycles, mut settled) = (0, 0, 0, 0);
                let mut times_s = Vec::new();
                let mut min_clear = f64::INFINITY;
                let mut lost = [0usize; 3];
                for &amp in &amps {
                    for seed in 1..=seeds {
                        let cfg = common::sim_config(
                            &path,
                            &plan,
                            seed,
                            mode,
                            Some(format!("{amp}@{time}:{dir}")),
                            None,
                            control.as_ref(),
                        )?;
                        let log = fly(&v, &plan.trajectory, &cfg)?;
                        let s = &log.summary;
                        n += 1;
                        let st = settling(&log.rows, t0, time);
                        let tumble = s
                            .failures
                            .iter()
                            .any(|f| matches!(f, Failure::Tumble { .. }));
                        tumbles += tumble as usize;
                        for f in &s.failures {
                            match f {
                                Failure::GroundContact { .. } => lost[0] += 1,
                                Failure::WallStrike { .. } => lost[1] += 1,
                                Failure::NotCompleted { .. } => lost[2] += 1,
                                Failure::Tumble { .. } => {}
                            }
                        }
                        // A lost vehicle is counted as lost; one that ran
                        // out the governor's hold while swinging is both
                        // incomplete and a limit cycle.
                        let lost = s.failures.iter().any(|f| {
                            matches!(f, Failure::Tumble { .. } | Failure::GroundContact { .. })
                        });
                        if !lost && st.limit_cycle() {
                            cycles += 1;
                        }
                        if let Some(ts) = st.settled_after_s {
                            times_s.push(ts);
                            settled += (ts <= 3.0) as usize;
                        }
                        if let Some(c) = s.min_clearance_m {
                            min_clear = min_clear.min(c);
                        }
                    }
                }
                times_s.sort_by(f64::total_cmp);
                let med = times_s.get(times_s.len() / 2).copied().unwrap_or(f64::NAN);
                let max = times_s.last().copied().unwrap_or(f64::NAN);
                println!(
                    "| {mode:?} | {tname} | {dir} | {n} | {tumbles} | {}/{}/{} | {cycles} | {settled} | {med:.2} / {max:.2} | {min_clear:.3} |",
                    lost[0], lost[1], lost[2]
                );
            }
        }
    }
    Ok(())
}
