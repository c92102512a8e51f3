//! The plan's figures, mirroring seed Figs. 4–5: the path from above and in
//! 3-D, the arm length against the corridors, and each corridor's clearance
//! (with the corridor-free plan on the same timing when there is one).

use crate::mission::Mission;
use crate::planner::Plan;
use crate::report::plot::{self, palette, Panel, PlotError, Series, Series3};
use crate::vehicle::Vehicle;
use nalgebra::Vector3;
use std::path::Path;

/// Plots mirroring seed Figs. 4–5.
pub fn draw_plan_plots(
    out: &Path,
    vehicle: &Vehicle,
    mission: &Mission,
    plan: &Plan,
    free: Option<&Plan>,
) -> Result<(), PlotError> {
    let tr = &plan.trajectory;
    let t0 = tr.start_time();
    let samples = |p: &Plan, dt: f64| -> Vec<(f64, Vector3<f64>, f64)> {
        let t = &p.trajectory;
        let n = (t.duration() / dt).ceil() as usize;
        (0..=n)
            .map(|k| {
                let time = (t.start_time() + k as f64 * dt).min(t.end_time());
                (time - t.start_time(), t.position(time), t.arm(time))
            })
            .collect()
    };
    let s = samples(plan, 0.01);
    let sf = free.map(|f| samples(f, 0.01));
    // Top view: east on x, north on y (a map). 3-D: east, north, up.
    let en = |p: &Vector3<f64>| (p.y, p.x);
    let mut top = Panel {
        title: "Path, top view (drone drawn ×5 every 0.5 s)".into(),
        x_label: "east [m]".into(),
        y_label: "north [m]".into(),
        equal_aspect: true,
        ..Default::default()
    };
    let mut s3 = Vec::new();
    if let Some(sf) = &sf {
        top.series.push(Series::dashed(
            "without corridor",
            sf.iter().map(|(_, p, _)| en(p)).collect(),
            palette::FREE,
        ));
        s3.push(Series3 {
            name: "without corridor".into(),
            points: sf.iter().map(|(_, p, _)| (p.y, p.x, -p.z)).collect(),
            color: palette::FREE,
            kind: plot::SeriesKind::Dashed,
        });
    }
    top.series.push(Series::line(
        "plan",
        s.iter().map(|(_, p, _)| en(p)).collect(),
        palette::PLAN,
    ));
    s3.push(Series3 {
        name: "plan".into(),
        points: s.iter().map(|(_, p, _)| (p.y, p.x, -p.z)).collect(),
        color: palette::PLAN,
        kind: plot::SeriesKind::Line,
    });
    // The drone as a "+" of its current arm length (exaggerated to be seen).
    let mut glyphs = Vec::new();
    for (_, p, l) in s.iter().step_by(50) {
        let (e, n) = en(p);
        let g = 5.0 * l;
        glyphs.extend([(e - g, n), (e + g, n), (e, n - g), (e, n + g)]);
    }
    top.series
        .push(Series::segments("drone size", glyphs, palette::DRONE));
    let mut walls = Vec::new();
    for leg in plan.legs.iter().filter(|l| l.corridor.is_some()) {
        let c = leg.corridor.expect("filtered");
        let d = leg.to - leg.from;
        let horiz = Vector3::new(-d.y, d.x, 0.0);
        let side = if horiz.norm() > 1e-9 {
            horiz.normalize()
        } else {
            Vector3::new(0.0, 1.0, 0.0)
        };
        for (w, _) in [(c.physical_half_width, "D"), (c.half_width, "δ")] {
            for sign in [-1.0, 1.0] {
                let a = leg.from + sign * w * side;
                let b = leg.to + sign * w * side;
                walls.push(en(&a));
                walls.push(en(&b));
            }
        }
    }
    if !walls.is_empty() {
        top.series
            .push(Series::segments("corridor (D, δ)", walls, palette::WALL));
    }
    let mut wps = vec![en(&mission.start)];
    wps.extend(mission.legs.iter().map(|l| en(&l.to)));
    top.series
        .push(Series::points("waypoints", wps.clone(), palette::FLIGHT));
    plot::draw(&out.join("path.png"), (1100, 1000), 1, &[top])?;
    s3.push(Series3 {
        name: "waypoints".into(),
        points: std::iter::once(&mission.start)
            .chain(mission.legs.iter().map(|l| &l.to))
            .map(|p| (p.y, p.x, -p.z))
            .collect(),
        color: palette::FLIGHT,
        kind: plot::SeriesKind::Points,
    });
    plot::draw_3d(
        &out.join("path_3d.png"),
        (1000, 800),
        "Path (east, north, up) [m]",
        &s3,
    )?;

    // Fig. 5: position and arm length against time.
    let mut pos = Panel {
        title: "Position (NED) [m]".into(),
        x_label: "t [s]".into(),
        y_label: "m".into(),
        ..Default::default()
    };
    for (k, name) in ["north x", "east y", "down z"].iter().enumerate() {
        pos.series.push(Series::line(
            name,
            s.iter().map(|(t, p, _)| (*t, p[k])).collect(),
            palette::AXES[k],
        ));
    }
    let mut arm = Panel {
        title: "Arm length [m]".into(),
        x_label: "t [s]".into(),
        y_label: "l [m]".into(),
        ..Default::default()
    };
    if let Some(sf) = &sf {
        arm.series.push(Series::dashed(
            "without corridor",
            sf.iter().map(|(t, _, l)| (*t, *l)).collect(),
            palette::FREE,
        ));
    }
    arm.series.push(Series::line(
        "plan",
        s.iter().map(|(t, _, l)| (*t, *l)).collect(),
        palette::PLAN,
    ));
    let tend = tr.duration();
    arm.series.push(Series::dashed(
        "limits",
        vec![(0.0, vehicle.arm.min), (tend, vehicle.arm.min)],
        palette::BOUND,
    ));
    arm.series.push(Series::dashed(
        "",
        vec![(0.0, vehicle.arm.max), (tend, vehicle.arm.max)],
        palette::BOUND,
    ));
    for leg in plan.legs.iter().filter(|l| l.corridor.is_some()) {
        let c = leg.corridor.expect("filtered");
        arm.series.push(Series::dashed(
            "corridor δ",
            vec![
                (leg.t_start - t0, c.half_width),
                (leg.t_end - t0, c.half_width),
            ],
            palette::SAFETY,
        ));
    }
    plot::draw(&out.join("arm.png"), (1100, 900), 1, &[pos, arm])?;

    // Corridor detail (seed Fig. 4c): worst-axis |offset| + l against δ and D.
    let mut panels = Vec::new();
    for (i, leg) in plan.legs.iter().enumerate() {
        let Some(c) = leg.corridor else { continue };
        let e = (leg.to - leg.from).normalize();
        let mut reach = Vec::new();
        let mut offset = Vec::new();
        for (t, p, l) in s
            .iter()
            .filter(|(t, _, _)| *t + t0 >= leg.t_start - 1e-9 && *t + t0 <= leg.t_end + 1e-9)
        {
            let r = p - leg.from;
            let d = r - r.dot(&e) * e;
            let worst = d.abs().max();
            offset.push((*t, worst));
            reach.push((*t, worst + l));
        }
        let (a, b) = (leg.t_start - t0, leg.t_end - t0);
        panels.push(Panel {
            title: format!("Corridor on leg {}: worst-axis |offset| + arm", i + 1),
            x_label: "t [s]".into(),
            y_label: "m".into(),
            series: vec![
                Series::line("|offset| + l", reach, palette::PLAN),
                Series::line("|offset|", offset, palette::FLIGHT),
                Series::dashed(
                    "δ (safety)",
                    vec![(a, c.half_width), (b, c.half_width)],
                    palette::SAFETY,
                ),
                Series::dashed(
                    "D (wall)",
                    vec![(a, c.physical_half_width), (b, c.physical_half_width)],
                    palette::WALL,
                ),
            ],
            equal_aspect: false,
        });
    }
    if !panels.is_empty() {
        let h = 450 * panels.len() as u32;
        plot::draw(&out.join("corridor.png"), (1100, h), 1, &panels)?;
    }
    Ok(())
}
