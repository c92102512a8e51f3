//! Issue 10 item 3's table: the paper mission flown by a plant that differs
//! from the vehicle the controller models (every `mission/perturbed/*.toml`,
//! or the files given), Direct and Attitude, over seeds. Each flight is
//! configured exactly as `morphlink sim --plant-vehicle FILE` would
//! (`cmd::sim::flight_config`). Per file and mode: the worst max xy error,
//! max z error, min corridor clearance, u/Δu violations and failures.
//!
//! `cargo run --release --example control_model_error -- [SEEDS] [FILE…]`
//! (default 3 seeds; `CONTROL_JSON='{…}'` flies other controller settings).

mod common;

use morphlink::cmd::sim::ModeArg;
use morphlink::flight::fly;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = args.get(1).map_or(Ok(3), |a| a.parse())?;
    let mut files: Vec<PathBuf> = args[2.min(args.len())..]
        .iter()
        .map(PathBuf::from)
        .collect();
    if files.is_empty() {
        for e in std::fs::read_dir("mission/perturbed")? {
            let p = e?.path();
            if p.extension().is_some_and(|x| x == "toml") {
                files.push(p);
            }
        }
        files.sort();
    }
    let control = common::control_override()?;
    let common::PaperMission {
        vehicle: v,
        path,
        plan,
        ..
    } = common::paper_mission()?;
    println!("paper mission, {seeds} seeds per cell; worst over the seeds");
    println!("| plant vehicle | mode | max xy (m) | max z (m) | min clearance (m) | u/Δu violations | failures |");
    println!("|---|---|---|---|---|---|---|");
    for file in &files {
        for mode in [ModeArg::Direct, ModeArg::Attitude] {
            let (mut xy, mut z, mut clear) = (0.0f64, 0.0f64, f64::INFINITY);
            let (mut vu, mut vd, mut failed) = (0, 0, Vec::new());
            for seed in 1..=seeds {
                let cfg = common::sim_config(
                    &path,
                    &plan,
                    seed,
                    mode,
                    None,
                    Some(file.clone()),
                    control.as_ref(),
                )?;
                let s = fly(&v, &plan.trajectory, &cfg)?.summary;
                xy = xy.max(s.max_xy_error_m);
                z = z.max(s.max_z_error_m);
                clear = clear.min(s.min_clearance_m.unwrap_or(f64::INFINITY));
                vu += s.u_violations.count;
                vd += s.du_violations.count;
                failed.extend(s.failures.iter().map(|f| f.kind()));
            }
            failed.sort_unstable();
            failed.dedup();
            let name = file.file_stem().unwrap_or_default().to_string_lossy();
            println!(
                "| `{name}` | {mode:?} | {xy:.4} | {z:.4} | {clear:.3} | {vu}/{vd} | {} |",
                if failed.is_empty() {
                    "none".to_string()
                } else {
                    failed.join(", ")
                }
            );
        }
    }
    Ok(())
}
