//! A flight's figures, mirroring seed Figs. 6–9: position against the plan,
//! the position loop's inputs and their rates with their bounds, attitude,
//! and the torques with theirs, all on the plant's true state.

use crate::control::pilot::StepRecord;
use crate::flight::FlightLog;
use crate::report::plot::{self, palette, Panel, PlotError, Series};
use std::path::Path;

/// The true state of a row (NaN, drawn as a gap, where it has none).
fn state(r: &StepRecord) -> [f64; 10] {
    r.truth.map_or([f64::NAN; 10], |t| t.state)
}

/// Plots mirroring seed Figs. 6–9.
pub fn draw_flight_plots(out: &Path, log: &FlightLog) -> Result<(), PlotError> {
    let rows = &log.rows;
    let t: Vec<f64> = rows.iter().map(|r| r.t).collect();
    let series = |name: &str, f: &dyn Fn(&StepRecord) -> f64, color| {
        Series::line(
            name,
            rows.iter().zip(&t).map(|(r, t)| (*t, f(r))).collect(),
            color,
        )
    };
    let dashed = |name: &str, f: &dyn Fn(&StepRecord) -> f64, color| {
        Series::dashed(
            name,
            rows.iter().zip(&t).map(|(r, t)| (*t, f(r))).collect(),
            color,
        )
    };
    let panel = |title: &str, y: &str, series: Vec<Series>| Panel {
        title: title.into(),
        x_label: "t [s]".into(),
        y_label: y.into(),
        series,
        equal_aspect: false,
    };

    // Fig. 6a: position tracking, and the xy error.
    let names = ["north x", "east y", "down z"];
    let mut panels: Vec<Panel> = (0..3)
        .map(|k| {
            panel(
                &format!("{} [m]", names[k]),
                "m",
                vec![
                    series("plan", &|r| r.reference[k], palette::PLAN),
                    dashed("flight", &|r| state(r)[k], palette::FLIGHT),
                ],
            )
        })
        .collect();
    panels.push(panel(
        "tracking error [m]",
        "m",
        vec![
            series(
                "xy",
                &|r| (state(r)[0] - r.reference[0]).hypot(state(r)[1] - r.reference[1]),
                palette::AXES[0],
            ),
            series(
                "z",
                &|r| (state(r)[2] - r.reference[2]).abs(),
                palette::AXES[2],
            ),
        ],
    ));
    panels.push(panel(
        "arm length [m]",
        "m",
        vec![
            series("plan", &|r| r.reference[9], palette::PLAN),
            dashed("flight", &|r| state(r)[9], palette::FLIGHT),
        ],
    ));
    plot::draw(&out.join("position.png"), (1200, 1500), 1, &panels)?;

    // Fig. 6b/c: position-loop inputs and their rates with their bounds.
    let inputs = vec![
        panel(
            "roll, pitch [rad]",
            "rad",
            vec![
                series("roll", &|r| r.u_pos[0], palette::AXES[0]),
                series("pitch", &|r| r.u_pos[1], palette::AXES[1]),
                dashed("bounds", &|r| r.u_pos_max[0], palette::BOUND),
                dashed("", &|r| r.u_pos_min[0], palette::BOUND),
            ],
        ),
        panel(
            "thrust [N]",
            "N",
            vec![
                series("T", &|r| r.u_pos[2], palette::AXES[2]),
                dashed("bounds", &|r| r.u_pos_max[2], palette::BOUND),
                dashed("", &|r| r.u_pos_min[2], palette::BOUND),
            ],
        ),
    ];
    plot::draw(&out.join("inputs.png"), (1200, 900), 1, &inputs)?;
    let rates = vec![
        panel(
            "Δroll, Δpitch per position step [rad]",
            "rad",
            vec![
                series("Δroll", &|r| r.du_pos[0], palette::AXES[0]),
                series("Δpitch", &|r| r.du_pos[1], palette::AXES[1]),
                dashed("bounds", &|r| r.du_pos_max[0], palette::BOUND),
                dashed("", &|r| -r.du_pos_max[0], palette::BOUND),
            ],
        ),
        panel(
            "ΔT per position step [N]",
            "N",
            vec![
                series("ΔT", &|r| r.du_pos[2], palette::AXES[2]),
                dashed("bounds", &|r| r.du_pos_max[2], palette::BOUND),
                dashed("", &|r| -r.du_pos_max[2], palette::BOUND),
            ],
        ),
    ];
    plot::draw(&out.join("input_rates.png"), (1200, 900), 1, &rates)?;

    // Fig. 7a: attitude tracking.
    let att: Vec<Panel> = ["roll", "pitch", "yaw"]
        .iter()
        .enumerate()
        .map(|(k, name)| {
            panel(
                &format!("{name} [rad]"),
                "rad",
                vec![
                    series("target", &|r| r.target_rpy[k], palette::PLAN),
                    dashed("flight", &|r| state(r)[6 + k], palette::FLIGHT),
                ],
            )
        })
        .collect();
    plot::draw(&out.join("attitude.png"), (1200, 1100), 1, &att)?;

    // Fig. 7b/c: torques and their rates, with bounds that move with l.
    let mut tq = Vec::new();
    for k in 0..3 {
        tq.push(panel(
            &format!("τ{} [N·m] (bounds from B(l))", k + 1),
            "N·m",
            vec![
                series("τ", &|r| r.tau[k], palette::AXES[k]),
                dashed("bounds", &|r| r.tau_max[k], palette::BOUND),
                dashed("", &|r| -r.tau_max[k], palette::BOUND),
            ],
        ));
        tq.push(panel(
            &format!("Δτ{} per attitude step [N·m]", k + 1),
            "N·m",
            vec![
                series("Δτ", &|r| r.dtau[k], palette::AXES[k]),
                dashed("bounds", &|r| r.dtau_max[k], palette::BOUND),
                dashed("", &|r| -r.dtau_max[k], palette::BOUND),
            ],
        ));
    }
    plot::draw(&out.join("torques.png"), (1600, 1300), 2, &tq)?;
    Ok(())
}
