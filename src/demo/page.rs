//! The demo's report: PNG plots, `summary.json` and `report.html` beside
//! the logs.

use std::path::Path;

use nalgebra::Vector3;
use serde::Serialize;

use super::analysis::{CorridorGeometry, FlightFigures, Series, MODE_MISSION};
use super::{files, DemoConfig, DemoOutcome};
use crate::mission::Mission;
use crate::report::html::{Block, Page};
use crate::report::plot::{draw, palette};
use crate::report::{Panel, PlotError, Series as Line};

#[derive(Debug, thiserror::Error)]
pub enum PageError {
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error("{path}: {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
}

/// `summary.json`.
#[derive(Debug, Serialize)]
struct Summary<'a> {
    mission: String,
    legs: usize,
    reached: &'a [u16],
    figures: &'a FlightFigures,
    wall_time_s: f64,
    texts: &'a [String],
}

fn panel(title: &str, y: &str, series: Vec<Line>) -> Panel {
    Panel {
        title: title.into(),
        x_label: "t (s)".into(),
        y_label: y.into(),
        series,
        equal_aspect: false,
    }
}

fn over_t(s: &Series, f: impl Fn(usize) -> f64) -> Vec<(f64, f64)> {
    (0..s.t.len()).map(|i| (s.t[i], f(i))).collect()
}

/// Corridor walls in a plane: the two lines at ±D beside the centreline,
/// drawn as segments in (a, b) = (north, east) or (north, −down).
fn walls(c: &CorridorGeometry, a: usize, b: usize, sign_b: f64) -> Vec<(f64, f64)> {
    let (p, q) = (Vector3::from(c.from), Vector3::from(c.to));
    let d = q - p;
    let (da, db) = (d[a], sign_b * d[b]);
    let n = (da * da + db * db).sqrt();
    if n < 1e-9 {
        return Vec::new();
    }
    let (na, nb) = (-db / n * c.half_width, da / n * c.half_width);
    let (pa, pb, qa, qb) = (p[a], sign_b * p[b], q[a], sign_b * q[b]);
    vec![
        (pa + na, pb + nb),
        (qa + na, qb + nb),
        (pa - na, pb - nb),
        (qa - na, qb - nb),
    ]
}

fn plots(out: &Path, s: &Series, corridors: &[CorridorGeometry]) -> Result<(), PlotError> {
    let xy = |v: &[[f64; 3]], a: usize, b: usize, sb: f64| -> Vec<(f64, f64)> {
        v.iter().map(|p| (p[a], sb * p[b])).collect()
    };
    // Map views: north–east from above, north–altitude from the side.
    let mut top = vec![
        Line::dashed("plan", xy(&s.reference, 0, 1, 1.0), palette::PLAN),
        Line::line("flight (truth)", xy(&s.truth, 0, 1, 1.0), palette::FLIGHT),
    ];
    let mut side = vec![
        Line::dashed("plan", xy(&s.reference, 0, 2, -1.0), palette::PLAN),
        Line::line("flight (truth)", xy(&s.truth, 0, 2, -1.0), palette::FLIGHT),
    ];
    for c in corridors {
        top.push(Line::segments(
            "corridor wall (D)",
            walls(c, 0, 1, 1.0),
            palette::WALL,
        ));
        side.push(Line::segments(
            "corridor wall (D)",
            walls(c, 0, 2, -1.0),
            palette::WALL,
        ));
    }
    let map = |title: &str, y: &str, series| Panel {
        title: title.into(),
        x_label: "north (m)".into(),
        y_label: y.into(),
        series,
        equal_aspect: true,
    };
    draw(
        &out.join("path.png"),
        (1400, 650),
        2,
        &[
            map("from above", "east (m)", top),
            map("from the side", "altitude (m)", side),
        ],
    )?;

    let axes = ["north x (m)", "east y (m)", "down z (m)"];
    let mut pos: Vec<Panel> = (0..3)
        .map(|k| {
            panel(
                axes[k],
                "m",
                vec![
                    Line::dashed("plan", over_t(s, |i| s.reference[i][k]), palette::PLAN),
                    Line::line("truth", over_t(s, |i| s.truth[i][k]), palette::FLIGHT),
                ],
            )
        })
        .collect();
    let exy = |i: usize| {
        ((s.truth[i][0] - s.reference[i][0]).powi(2) + (s.truth[i][1] - s.reference[i][1]).powi(2))
            .sqrt()
    };
    pos.push(panel(
        "xy error (truth − plan)",
        "m",
        vec![
            Line::line("|xy error|", over_t(s, exy), palette::FLIGHT),
            Line::dashed("0.02 m", over_t(s, |_| 0.02), palette::BOUND),
        ],
    ));
    draw(&out.join("position.png"), (1400, 800), 2, &pos)?;

    let in_corridor: Vec<(f64, f64)> = over_t(s, |i| s.clearance[i])
        .into_iter()
        .filter(|p| p.1.is_finite())
        .collect();
    let mut arm = vec![panel(
        "arm length",
        "m",
        vec![
            Line::dashed("plan", over_t(s, |i| s.ref_arm[i]), palette::PLAN),
            Line::line("truth", over_t(s, |i| s.truth_arm[i]), palette::FLIGHT),
        ],
    )];
    if !in_corridor.is_empty() {
        let zero = in_corridor.iter().map(|p| (p.0, 0.0)).collect();
        arm.push(panel(
            "corridor clearance D − |offset| − l (truth)",
            "m",
            vec![
                Line::points("clearance", in_corridor, palette::DRONE),
                Line::dashed("wall", zero, palette::WALL),
            ],
        ));
    }
    draw(&out.join("arm.png"), (1400, 450), 2, &arm)?;

    let names = ["roll φ (rad)", "pitch θ (rad)", "thrust T (N)"];
    let mut inputs = Vec::new();
    for (k, name) in names.iter().enumerate() {
        inputs.push(panel(
            name,
            "",
            vec![
                Line::line("command", over_t(s, |i| s.u_pos[i][k]), palette::FLIGHT),
                Line::dashed("min", over_t(s, |i| s.u_pos_min[i][k]), palette::BOUND),
                Line::dashed("max", over_t(s, |i| s.u_pos_max[i][k]), palette::BOUND),
            ],
        ));
    }
    for (k, name) in ["Δφ per step", "Δθ per step", "ΔT per step"]
        .iter()
        .enumerate()
    {
        inputs.push(panel(
            name,
            "",
            vec![
                Line::line("move", over_t(s, |i| s.du_pos[i][k]), palette::FLIGHT),
                Line::dashed("+max", over_t(s, |i| s.du_pos_max[i][k]), palette::BOUND),
                Line::dashed("−max", over_t(s, |i| -s.du_pos_max[i][k]), palette::BOUND),
            ],
        ));
    }
    draw(&out.join("inputs.png"), (1500, 800), 3, &inputs)?;

    let mut torques = Vec::new();
    for (k, name) in ["τ1 roll (N·m)", "τ2 pitch (N·m)", "τ3 yaw (N·m)"]
        .iter()
        .enumerate()
    {
        torques.push(panel(
            name,
            "",
            vec![
                Line::line("attitude MPC", over_t(s, |i| s.tau[i][k]), palette::FLIGHT),
                Line::dashed(
                    "+bound (B(l))",
                    over_t(s, |i| s.tau_max[i][k]),
                    palette::BOUND,
                ),
                Line::dashed("−bound", over_t(s, |i| -s.tau_max[i][k]), palette::BOUND),
            ],
        ));
    }
    for (k, name) in ["roll", "pitch"].iter().enumerate() {
        torques.push(panel(
            &format!("{name}: target vs truth"),
            "rad",
            vec![
                Line::dashed("target", over_t(s, |i| s.target_rpy[i][k]), palette::PLAN),
                Line::line("truth", over_t(s, |i| s.truth_rpy[i][k]), palette::FLIGHT),
            ],
        ));
    }
    draw(&out.join("attitude.png"), (1500, 800), 3, &torques)?;
    Ok(())
}

fn mm(v: f64) -> String {
    format!("{:.1} mm", v * 1000.0)
}

fn us(v: f64) -> String {
    format!("{:.1} µs", v * 1e6)
}

/// A summary row for one loop's QP solve times (target p99 ≤ 100 µs).
fn qp_row(loop_name: &str, t: &crate::flight::Timing) -> (String, String, String, bool) {
    (
        format!("{loop_name} QP solve median / p99 / max"),
        format!("{} / {} / {}", us(t.median_s), us(t.p99_s), us(t.max_s)),
        "p99 ≤ 100 µs".into(),
        t.p99_s > 100e-6,
    )
}

/// Write `summary.json` into the output directory (`legs`: the mission's).
pub fn write_summary(
    cfg: &DemoConfig,
    legs: usize,
    outcome: &DemoOutcome,
) -> Result<(), PageError> {
    let summary = Summary {
        mission: cfg.mission_name(),
        legs,
        reached: &outcome.reached,
        figures: &outcome.figures,
        wall_time_s: outcome.wall_time_s,
        texts: &outcome.texts,
    };
    let path = cfg.out.join(files::SUMMARY);
    let json = serde_json::to_string_pretty(&summary).unwrap_or_default();
    std::fs::write(&path, json + "\n").map_err(|source| PageError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// Write the plots, `summary.json` and `report.html` into the output
/// directory.
pub fn write(
    cfg: &DemoConfig,
    mission: &Mission,
    corridors: &[CorridorGeometry],
    series: &Series,
    outcome: &DemoOutcome,
) -> Result<(), PageError> {
    let out = &cfg.out;
    plots(out, series, corridors)?;
    let f = &outcome.figures;
    let mission_name = cfg.mission_name();
    write_summary(cfg, mission.legs.len(), outcome)?;

    let mut page = Page::new(&format!("morphlink demo: {mission_name}"));
    page.push(Block::Paragraph(format!(
        "The mission was uploaded through the MAVLink mission protocol to `morphlink serve`, \
         planned there, and flown with the augmented MPC against the morphing-quadrotor SITL \
         in lockstep. Errors and clearance come from the SITL's truth log, joined with the \
         service's flight log on FC time. Flight {:.1}–{:.1} s of FC time, {:.1} s in mission \
         mode; the whole demo took {:.1} s of wall time.",
        f.flight_start_s, f.flight_end_s, f.mission_s, outcome.wall_time_s
    )));
    let all_reached = outcome.reached.len() == mission.legs.len();
    let rows: Vec<(String, String, String, bool)> = vec![
        (
            "outcome (tumble, ground contact in flight, wall strike)".into(),
            if f.failures.is_empty() {
                "ok".into()
            } else {
                f.failures_text()
            },
            "none".into(),
            !f.failures.is_empty(),
        ),
        (
            "max tilt (truth)".into(),
            format!("{:.1}°", f.max_tilt_rad.to_degrees()),
            format!(
                "≤ {:.0}°",
                crate::flight::outcome::TUMBLE_TILT_RAD.to_degrees()
            ),
            f.max_tilt_rad > crate::flight::outcome::TUMBLE_TILT_RAD,
        ),
        (
            "waypoints reached (MISSION_ITEM_REACHED)".into(),
            format!("{} of {}", outcome.reached.len(), mission.legs.len()),
            "all".into(),
            !all_reached,
        ),
        (
            "max xy error, mission (truth − plan)".into(),
            mm(f.max_xy_error_m),
            "≤ 20 mm".into(),
            f.max_xy_error_m > 0.02,
        ),
        (
            "RMS xy error, mission".into(),
            mm(f.rms_xy_error_m),
            String::new(),
            false,
        ),
        (
            "max z error, mission".into(),
            mm(f.max_z_error_m),
            String::new(),
            false,
        ),
        (
            "RMS z error, mission".into(),
            mm(f.rms_z_error_m),
            String::new(),
            false,
        ),
        (
            "max attitude error, mission (truth − target)".into(),
            format!("{:.4} rad", f.max_attitude_error_rad),
            "≤ 0.006 rad".into(),
            f.max_attitude_error_rad > 0.006,
        ),
        (
            "max xy error, whole flight (take-off and landing too)".into(),
            mm(f.max_xy_error_whole_flight_m),
            String::new(),
            false,
        ),
        (
            "min corridor clearance D − |offset| − l".into(),
            f.min_clearance_m.map_or("no corridor".into(), mm),
            "≥ 0".into(),
            f.min_clearance_m.is_some_and(|c| c < 0.0),
        ),
        (
            "min arm length (truth)".into(),
            mm(f.min_arm_m),
            String::new(),
            false,
        ),
        (
            "input bound violations u (count, worst)".into(),
            format!("{}, {:.2e}", f.u_violations.count, f.u_violations.worst),
            "0".into(),
            f.u_violations.count > 0,
        ),
        (
            "input rate violations Δu (count, worst)".into(),
            format!("{}, {:.2e}", f.du_violations.count, f.du_violations.worst),
            "0".into(),
            f.du_violations.count > 0,
        ),
        qp_row("position", &f.qp_position),
        qp_row("attitude", &f.qp_attitude),
        (
            "QP fallbacks".into(),
            f.fallbacks.to_string(),
            "0".into(),
            f.fallbacks > 0,
        ),
        (
            "control steps logged".into(),
            f.control_steps.to_string(),
            String::new(),
            false,
        ),
    ];
    page.push(Block::Heading("Summary".into()));
    page.push(Block::Table {
        header: vec!["figure".into(), "value".into(), "target".into()],
        failing: rows.iter().map(|r| r.3).collect(),
        rows: rows.into_iter().map(|r| vec![r.0, r.1, r.2]).collect(),
    });
    let mission_rows = series.mode.iter().filter(|&&m| m == MODE_MISSION).count();
    page.push(Block::Paragraph(format!(
        "Mission-mode figures cover {mission_rows} control steps; take-off to the start point \
         and the landing are flown by the same controller and shown in the plots."
    )));
    for (src, caption) in [
        ("path.png", "Plan and flight from above and from the side, with the corridor walls at ±D."),
        ("position.png", "Position against the plan, and the horizontal error."),
        ("arm.png", "Arm length against the plan, and the clearance to the corridor wall while in it."),
        ("inputs.png", "Position-loop inputs (roll, pitch, thrust) and their moves, with the bounds the MPC enforces."),
        ("attitude.png", "Attitude-loop torques with their bounds, which move with the arm length through B(l); attitude target vs truth."),
    ] {
        page.push(Block::Image {
            src: src.into(),
            caption: caption.into(),
        });
    }
    page.push(Block::Heading("Messages from the vehicle".into()));
    page.push(Block::Pre(outcome.texts.join("\n")));
    page.push(Block::Heading("Files".into()));
    page.push(Block::Links(vec![
        (
            "flight log (service: reference, estimate, inputs, bounds, QP)".into(),
            files::FLIGHT_LOG.into(),
        ),
        (
            "truth log (SITL, every 1 ms step)".into(),
            files::TRUTH_LOG.into(),
        ),
        (
            "MAVLink tlog (mavlogdump.py, MAVExplorer)".into(),
            files::TLOG.into(),
        ),
        ("summary.json".into(), files::SUMMARY.into()),
    ]));
    let path = out.join(files::REPORT);
    page.write(&path).map_err(|source| PageError::Write {
        path: path.display().to_string(),
        source,
    })?;
    Ok(())
}
