//! Issue 10 item 6: what sensor noise does to the actuators. Flies the
//! paper mission as `morphlink sim` does (Direct, centred seed noise) and
//! measures, in hover at full arm (0.2–2.0 s) and in the corridor (the
//! first 1.8 s after its entrance):
//! - motor command jitter: rms of each `w_cmd` minus its centred 0.1 s
//!   moving average, as a % of the motors' speed range (target ≤ 1 %), and
//!   the largest step between two control steps;
//! - the roll and yaw torque rms, the yaw torque's spectral peak (DFT) and
//!   how far it stands above the spectrum's median (a tone shows as a
//!   large ratio), and its power above 5 Hz.
//!
//! `cargo run --release --example control_chatter -- [SEEDS]` (default 3;
//! `CONTROL_JSON='{…}'` flies other controller settings).

mod common;

use morphlink::cmd::sim::ModeArg;
use morphlink::control::pilot::StepRecord;
use morphlink::flight::chatter::{jitter, peak, power_spectrum, rms, share_above};
use morphlink::flight::fly;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seeds: u64 = std::env::args().nth(1).map_or(Ok(3), |a| a.parse())?;
    let control = common::control_override()?;
    let common::PaperMission {
        vehicle: v,
        path,
        plan,
        t0,
        entrance,
    } = common::paper_mission()?;
    let (lo, hi) = v.speed_range();
    let range = hi - lo;
    println!("paper mission, Direct, centred seed noise; motor range {range:.1} rad/s");
    println!("| seed | window | arm (m) | motor jitter rms | largest step / 4 ms | roll τ rms (N·m) | yaw τ rms (N·m) | yaw peak (Hz) | peak / median power | yaw power > 5 Hz | max xy (m) | attitude vs target (rad) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for seed in 1..=seeds {
        let cfg = common::sim_config(
            &path,
            &plan,
            seed,
            ModeArg::Direct,
            None,
            None,
            control.as_ref(),
        )?;
        let log = fly(&v, &plan.trajectory, &cfg)?;
        let s = &log.summary;
        for (name, a, b) in [
            ("full arm 0.2–2.0 s", 0.2, 2.0),
            ("corridor", entrance, entrance + 1.8),
        ] {
            let rows: Vec<&StepRecord> = log
                .rows
                .iter()
                .filter(|r| r.t - t0 >= a && r.t - t0 < b)
                .collect();
            let dt = rows[1].t - rows[0].t;
            let n = (0.1 / dt).round() as usize;
            let mut j2 = 0.0;
            let mut step: f64 = 0.0;
            for m in 0..4 {
                let w: Vec<f64> = rows.iter().map(|r| r.w_cmd[m]).collect();
                j2 += jitter(&w, n).powi(2) / 4.0;
                for p in w.windows(2) {
                    step = step.max((p[1] - p[0]).abs());
                }
            }
            let j = j2.sqrt();
            let roll: Vec<f64> = rows.iter().map(|r| r.tau[0]).collect();
            let yaw: Vec<f64> = rows.iter().map(|r| r.tau[2]).collect();
            let arm = rows
                .iter()
                .map(|r| r.truth.as_ref().expect("sim fills the truth").state[9])
                .sum::<f64>()
                / rows.len() as f64;
            let spec = power_spectrum(&yaw, dt);
            let (fpk, ratio) = peak(&spec, 0.0, f64::INFINITY);
            let above = share_above(&spec, 5.0);
            println!(
                "| {seed} | {name} | {arm:.3} | {j:.2} rad/s = **{:.2} %** | {step:.1} rad/s ({:.1} %) | {:.4} | {:.4} | {fpk:.1} | {ratio:.0} | {:.0} % | {:.4} | {:.4} |",
                100.0 * j / range,
                100.0 * step / range,
                rms(&roll),
                rms(&yaw),
                100.0 * above,
                s.max_xy_error_m,
                s.max_attitude_error_rad,
            );
        }
    }
    Ok(())
}
