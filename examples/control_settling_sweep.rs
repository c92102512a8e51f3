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
//! `-- 20 0.1,0.3,0.6,1.0 attitude pre:side` flies only that row; a fifth
//! argument `per-amp` adds a row per amplitude before each cell's)
//! (`CONTROL_JSON='{"thrust_headroom": 0.25}'` flies other controller
//! settings)
//! (default 2 seeds, amplitudes 0.1,0.3,0.6,1.0 m; the full sweep of
//! docs/benchmarks.md is `-- 20 0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0`).

mod common;

use morphlink::cmd::sim::ModeArg;
use morphlink::flight::fly;
use morphlink::flight::outcome::Failure;
use morphlink::flight::settling::{settling, Settling};
use morphlink::flight::FlightSummary;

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
    let per_amp = args.get(5).is_some_and(|a| a == "per-amp");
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
                let mut cell = Stats::default();
                for &amp in &amps {
                    let mut one = Stats::default();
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
                        one.add(&log.summary, &settling(&log.rows, t0, time));
                    }
                    if per_amp {
                        one.print(&format!("{mode:?} | {tname} | {dir} {amp} m"));
                    }
                    cell.merge(one);
                }
                cell.print(&format!("{mode:?} | {tname} | {dir}"));
            }
        }
    }
    Ok(())
}

/// One cell's (or one amplitude's) flights.
#[derive(Default)]
struct Stats {
    n: usize,
    tumbles: usize,
    /// Ground contacts, wall strikes, not completed.
    lost: [usize; 3],
    cycles: usize,
    settled: usize,
    times_s: Vec<f64>,
    min_clear: Option<f64>,
}

impl Stats {
    fn add(&mut self, s: &FlightSummary, st: &Settling) {
        self.n += 1;
        let tumble = s
            .failures
            .iter()
            .any(|f| matches!(f, Failure::Tumble { .. }));
        self.tumbles += tumble as usize;
        for f in &s.failures {
            match f {
                Failure::GroundContact { .. } => self.lost[0] += 1,
                Failure::WallStrike { .. } => self.lost[1] += 1,
                Failure::NotCompleted { .. } => self.lost[2] += 1,
                Failure::Tumble { .. } => {}
            }
        }
        // A lost vehicle is counted as lost; one that ran out the
        // governor's hold while swinging is both incomplete and a limit
        // cycle.
        let lost = s
            .failures
            .iter()
            .any(|f| matches!(f, Failure::Tumble { .. } | Failure::GroundContact { .. }));
        if !lost && st.limit_cycle() {
            self.cycles += 1;
        }
        if let Some(ts) = st.settled_after_s {
            self.times_s.push(ts);
            self.settled += (ts <= 3.0) as usize;
        }
        if let Some(c) = s.min_clearance_m {
            self.min_clear = Some(self.min_clear.map_or(c, |m| m.min(c)));
        }
    }

    fn merge(&mut self, o: Stats) {
        self.n += o.n;
        self.tumbles += o.tumbles;
        for k in 0..3 {
            self.lost[k] += o.lost[k];
        }
        self.cycles += o.cycles;
        self.settled += o.settled;
        self.times_s.extend(o.times_s);
        if let Some(c) = o.min_clear {
            self.min_clear = Some(self.min_clear.map_or(c, |m| m.min(c)));
        }
    }

    /// The table row, `what` its first three columns.
    fn print(&mut self, what: &str) {
        self.times_s.sort_by(f64::total_cmp);
        let t = &self.times_s;
        let med = t.get(t.len() / 2).copied().unwrap_or(f64::NAN);
        let max = t.last().copied().unwrap_or(f64::NAN);
        let clear = self.min_clear.unwrap_or(f64::INFINITY);
        println!(
            "| {what} | {} | {} | {}/{}/{} | {} | {} | {med:.2} / {max:.2} | {clear:.3} |",
            self.n,
            self.tumbles,
            self.lost[0],
            self.lost[1],
            self.lost[2],
            self.cycles,
            self.settled
        );
    }
}
