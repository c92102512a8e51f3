//! What a flight through the service achieved, judged on the SITL's truth.
//!
//! Two logs meet here, joined on FC time: the service's `--flight-log`
//! (reference, estimate, inputs with their bounds, QP status: what it knew
//! and did) and the SITL's `--truth-log` (the true state at 1 kHz). Every
//! error and clearance below is measured on the truth.

use nalgebra::Vector3;
use serde::Serialize;
use std::path::Path;

use crate::control::pilot::record::Truth;
use crate::control::pilot::StepRecord;
use crate::flight::outcome::{self, Failure, OutcomeMonitor};
use crate::flight::settling;
use crate::flight::{Timing, Violations};
use crate::mission::Mission;
use crate::report::CsvTable;

/// Mode numbers of the flight log (`service::commander::FlightMode`).
pub const MODE_MISSION: f64 = 3.0;

#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    #[error("{path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: no column {column}")]
    Column { path: String, column: String },
    #[error("the flight log has no rows: the vehicle never flew")]
    Empty,
    #[error("the truth log does not cover t = {0:.3} s of the flight log")]
    NoTruth(f64),
}

/// A table and the path it came from (for errors).
struct Log {
    path: String,
    table: CsvTable,
}

impl Log {
    fn read(path: &Path) -> Result<Self, AnalysisError> {
        let table = CsvTable::read(path).map_err(|source| AnalysisError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Ok(Self {
            path: path.display().to_string(),
            table,
        })
    }

    fn col(&self, name: &str) -> Result<Vec<f64>, AnalysisError> {
        self.table
            .column(name)
            .ok_or_else(|| AnalysisError::Column {
                path: self.path.clone(),
                column: name.into(),
            })
    }
}

/// One corridor of the mission in local NED.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CorridorGeometry {
    /// Index of the leg in the mission (and in the flight log's `leg`).
    pub leg: usize,
    pub from: [f64; 3],
    pub to: [f64; 3],
    /// D, the physical half-width, m.
    pub half_width: f64,
}

impl CorridorGeometry {
    /// The mission's corridors; legs run from the previous point.
    pub fn of(mission: &Mission) -> Vec<Self> {
        let mut from = mission.start;
        let mut out = Vec::new();
        for (i, leg) in mission.legs.iter().enumerate() {
            if let Some(c) = leg.corridor {
                let d = if c.physical_half_width > 0.0 {
                    c.physical_half_width
                } else {
                    c.half_width
                };
                out.push(Self {
                    leg: i,
                    from: from.into(),
                    to: leg.to.into(),
                    half_width: d,
                });
            }
            from = leg.to;
        }
        out
    }

    /// D − per-axis max |lateral offset| − arm: the box-corridor measure
    /// the planner guarantees (seed §3.3).
    pub fn clearance(&self, p: &Vector3<f64>, arm: f64) -> f64 {
        let (a, b) = (Vector3::from(self.from), Vector3::from(self.to));
        let d = b - a;
        let rel = p - a;
        let off = if d.norm() > 1e-12 {
            let u = d.normalize();
            rel - u * rel.dot(&u)
        } else {
            rel
        };
        self.half_width - off.amax() - arm
    }
}

/// The figures of one flight (the report's table and `summary.json`).
#[derive(Debug, Clone, Serialize)]
pub struct FlightFigures {
    /// FC time of the first and last control step flown, s.
    pub flight_start_s: f64,
    pub flight_end_s: f64,
    /// Time in mission mode, s.
    pub mission_s: f64,
    pub control_steps: usize,
    /// In mission mode, truth against the reference at the same instant.
    pub max_xy_error_m: f64,
    pub rms_xy_error_m: f64,
    pub max_z_error_m: f64,
    pub rms_z_error_m: f64,
    /// Largest |roll|, |pitch| or |yaw| of truth minus the attitude target
    /// flown, in mission mode.
    pub max_attitude_error_rad: f64,
    /// The same over the whole flight (take-off and landing moves too).
    pub max_xy_error_whole_flight_m: f64,
    /// min over corridor legs of D − |offset| − l (truth), if any corridor.
    pub min_clearance_m: Option<f64>,
    pub min_arm_m: f64,
    pub u_violations: Violations,
    pub du_violations: Violations,
    pub qp_position: Timing,
    pub qp_attitude: Timing,
    pub fallbacks: usize,
    /// Largest tilt of the truth over the whole flight, rad.
    pub max_tilt_rad: f64,
    /// Tumble (whole flight), ground contact in mission mode, wall strike
    /// (truth); empty when the flight went well.
    pub failures: Vec<Failure>,
    /// How the flight came back from the SITL's burst, if one fired.
    pub burst: Option<BurstFigures>,
}

impl FlightFigures {
    /// The failures in words, `; `-separated (empty: none).
    pub fn failures_text(&self) -> String {
        let words: Vec<String> = self.failures.iter().map(|x| x.to_string()).collect();
        words.join("; ")
    }
}

/// Settling after the SITL's burst (`flight::settling`, on the truth).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct BurstFigures {
    /// FC time the burst fired, s.
    pub at_s: f64,
    /// From the burst until xy error stays < 0.02 m with < 0.02 m
    /// peak-to-peak for 3 s; `None`: not within the log.
    pub settled_after_s: Option<f64>,
    /// Largest 3 s peak-to-peak of the xy error from 1 s after the burst, m.
    pub max_late_pp_m: f64,
    pub limit_cycle: bool,
}

/// Joined series for the plots: one entry per control step.
#[derive(Debug, Clone, Default)]
pub struct Series {
    pub t: Vec<f64>,
    pub mode: Vec<f64>,
    pub reference: Vec<[f64; 3]>,
    pub truth: Vec<[f64; 3]>,
    pub ref_arm: Vec<f64>,
    pub truth_arm: Vec<f64>,
    pub truth_rpy: Vec<[f64; 3]>,
    pub target_rpy: Vec<[f64; 3]>,
    /// Position loop φ, θ, T with bounds (min, max).
    pub u_pos: Vec<[f64; 3]>,
    pub u_pos_min: Vec<[f64; 3]>,
    pub u_pos_max: Vec<[f64; 3]>,
    pub du_pos: Vec<[f64; 3]>,
    pub du_pos_max: Vec<[f64; 3]>,
    pub tau: Vec<[f64; 3]>,
    pub tau_max: Vec<[f64; 3]>,
    /// Corridor clearance (truth) where a corridor leg is flown, else NaN.
    pub clearance: Vec<f64>,
}

/// Read both logs and measure the flight.
pub fn analyse(
    flight_log: &Path,
    truth_log: &Path,
    corridors: &[CorridorGeometry],
) -> Result<(FlightFigures, Series), AnalysisError> {
    let f = Log::read(flight_log)?;
    let tr = Log::read(truth_log)?;
    if f.table.rows.is_empty() {
        return Err(AnalysisError::Empty);
    }
    let fc = |n: &str| f.col(n);
    let tc = |n: &str| tr.col(n);
    let t = fc("t")?;
    let mode = fc("mode")?;
    let leg = fc("leg")?;
    let three = |a: &str, b: &str, c: &str, log: &Log| -> Result<Vec<[f64; 3]>, AnalysisError> {
        let (x, y, z) = (log.col(a)?, log.col(b)?, log.col(c)?);
        Ok((0..x.len()).map(|i| [x[i], y[i], z[i]]).collect())
    };
    let reference = three("x_ref", "y_ref", "z_ref", &f)?;
    let target_rpy = three("target_roll", "target_pitch", "target_yaw", &f)?;
    let u_pos = three("roll_cmd", "pitch_cmd", "thrust_cmd", &f)?;
    let u_pos_min = three("roll_min", "pitch_min", "thrust_min", &f)?;
    let u_pos_max = three("roll_max", "pitch_max", "thrust_max", &f)?;
    let du_pos = three("droll", "dpitch", "dthrust", &f)?;
    let du_pos_max = three("droll_max", "dpitch_max", "dthrust_max", &f)?;
    let tau = three("tau1", "tau2", "tau3", &f)?;
    let dtau = three("dtau1", "dtau2", "dtau3", &f)?;
    let tau_max = three("tau1_max", "tau2_max", "tau3_max", &f)?;
    let dtau_max = three("dtau1_max", "dtau2_max", "dtau3_max", &f)?;
    let ref_arm = fc("arm_ref")?;
    let pos_updated = fc("position_updated")?;
    let (qp_pos_t, qp_att_t, qp_att_status) = (
        fc("qp_pos_time_s")?,
        fc("qp_att_time_s")?,
        fc("qp_att_status")?,
    );
    let fallback = fc("fallback")?;

    let truth_t = tc("t")?;
    let truth_pos = three("x", "y", "z", &tr)?;
    let truth_rpy_all = three("roll", "pitch", "yaw", &tr)?;
    let truth_arm_all = tc("arm")?;
    // Truth rows come every physics step (1 ms): index by millisecond.
    let t0_ms = truth_t.first().map_or(0, |t| (t * 1000.0).round() as i64);
    let truth_at = |ts: f64| -> Result<usize, AnalysisError> {
        let k = (ts * 1000.0).round() as i64 - t0_ms;
        let k = usize::try_from(k).map_err(|_| AnalysisError::NoTruth(ts))?;
        match truth_t.get(k) {
            Some(tt) if (tt - ts).abs() < 5e-4 => Ok(k),
            _ => truth_t
                .iter()
                .position(|tt| (tt - ts).abs() < 5e-4)
                .ok_or(AnalysisError::NoTruth(ts)),
        }
    };

    let mut s = Series::default();
    let mut fig = FlightFigures {
        flight_start_s: t[0],
        flight_end_s: *t.last().unwrap_or(&t[0]),
        mission_s: 0.0,
        control_steps: t.len(),
        max_xy_error_m: 0.0,
        rms_xy_error_m: 0.0,
        max_z_error_m: 0.0,
        rms_z_error_m: 0.0,
        max_attitude_error_rad: 0.0,
        max_xy_error_whole_flight_m: 0.0,
        min_clearance_m: None,
        min_arm_m: f64::INFINITY,
        u_violations: Violations::default(),
        du_violations: Violations::default(),
        qp_position: Timing::default(),
        qp_attitude: Timing::default(),
        fallbacks: 0,
        max_tilt_rad: 0.0,
        failures: Vec::new(),
        burst: None,
    };
    let mut monitor = OutcomeMonitor::default();
    let truth_vel = three("vx", "vy", "vz", &tr)?;
    let crash = morphlink_sim::CrashLimits::default();
    let (mut sum_xy, mut sum_z, mut n_mission) = (0.0, 0.0, 0usize);
    let (mut pos_times, mut att_times) = (Vec::new(), Vec::new());
    for i in 0..t.len() {
        let k = truth_at(t[i])?;
        let p = truth_pos[k];
        let r = reference[i];
        let exy = ((p[0] - r[0]).powi(2) + (p[1] - r[1]).powi(2)).sqrt();
        let ez = (p[2] - r[2]).abs();
        fig.max_xy_error_whole_flight_m = fig.max_xy_error_whole_flight_m.max(exy);
        fig.min_arm_m = fig.min_arm_m.min(truth_arm_all[k]);
        let in_mission = mode[i] == MODE_MISSION;
        if in_mission {
            n_mission += 1;
            fig.max_xy_error_m = fig.max_xy_error_m.max(exy);
            fig.max_z_error_m = fig.max_z_error_m.max(ez);
            sum_xy += exy * exy;
            sum_z += ez * ez;
            for a in 0..3 {
                let e = angle_diff(truth_rpy_all[k][a], target_rpy[i][a]).abs();
                fig.max_attitude_error_rad = fig.max_attitude_error_rad.max(e);
            }
        }
        if pos_updated[i] != 0.0 {
            pos_times.push(qp_pos_t[i]);
            for a in 0..3 {
                fig.u_violations
                    .add((u_pos[i][a] - u_pos_max[i][a]).max(u_pos_min[i][a] - u_pos[i][a]));
                fig.du_violations.add(du_pos[i][a].abs() - du_pos_max[i][a]);
            }
        }
        // Direct mode only: the attitude loop's bounds are all zero in
        // attitude mode (the FC allocates).
        if tau_max[i].iter().any(|&m| m > 0.0) {
            att_times.push(qp_att_t[i]);
            for a in 0..3 {
                fig.u_violations.add(tau[i][a].abs() - tau_max[i][a]);
                fig.du_violations.add(dtau[i][a].abs() - dtau_max[i][a]);
            }
        } else if qp_att_status[i] != 0.0 {
            att_times.push(qp_att_t[i]);
        }
        fig.fallbacks += (fallback[i] != 0.0) as usize;
        let clearance = corridors
            .iter()
            .filter(|c| in_mission && leg[i] == c.leg as f64)
            .map(|c| c.clearance(&Vector3::from(p), truth_arm_all[k]))
            .fold(f64::NAN, f64::min);
        if clearance.is_finite() {
            fig.min_clearance_m = Some(fig.min_clearance_m.map_or(clearance, |m| m.min(clearance)));
        }
        let [roll, pitch, _] = truth_rpy_all[k];
        let tilt = outcome::tilt_of(roll, pitch);
        fig.max_tilt_rad = fig.max_tilt_rad.max(tilt);
        monitor.sample(t[i], tilt, clearance.is_finite().then_some(clearance));
        if in_mission && p[2] >= 0.0 {
            // The mission is flown in the air: on the ground is a loss. The
            // plant stops the vehicle at contact, so the impact is the
            // velocity of the step before.
            let v = truth_vel[k.saturating_sub(1)];
            let speed = Vector3::from(v).norm();
            let crashed = speed > crash.speed || tilt > crash.tilt;
            monitor.ground_contact(t[i], speed, tilt, crashed);
        }
        s.t.push(t[i]);
        s.mode.push(mode[i]);
        s.reference.push(r);
        s.truth.push(p);
        s.ref_arm.push(ref_arm[i]);
        s.truth_arm.push(truth_arm_all[k]);
        s.truth_rpy.push(truth_rpy_all[k]);
        s.target_rpy.push(target_rpy[i]);
        s.u_pos.push(u_pos[i]);
        s.u_pos_min.push(u_pos_min[i]);
        s.u_pos_max.push(u_pos_max[i]);
        s.du_pos.push(du_pos[i]);
        s.du_pos_max.push(du_pos_max[i]);
        s.tau.push(tau[i]);
        s.tau_max.push(tau_max[i]);
        s.clearance.push(clearance);
    }
    if n_mission > 0 {
        fig.rms_xy_error_m = (sum_xy / n_mission as f64).sqrt();
        fig.rms_z_error_m = (sum_z / n_mission as f64).sqrt();
        // Control steps are evenly spaced: count × period.
        let period = (fig.flight_end_s - fig.flight_start_s) / (t.len().max(2) - 1) as f64;
        fig.mission_s = n_mission as f64 * period;
    }
    fig.burst = burst_figures(&tc("t")?, &tc("disturbance")?, &s);
    fig.qp_position = Timing::of(pos_times);
    fig.qp_attitude = Timing::of(att_times);
    // Completion is the ground station's to judge (waypoints reached).
    fig.failures = monitor.failures(true, 0.0);
    Ok((fig, s))
}

/// Settling after the first truth row with a burst applied (its
/// `disturbance`, the offset's size, above 0), on the joined series.
fn burst_figures(truth_t: &[f64], offset: &[f64], s: &Series) -> Option<BurstFigures> {
    let at = truth_t[offset.iter().position(|d| *d > 0.0)?];
    let rows: Vec<StepRecord> = (0..s.t.len())
        .map(|i| {
            let (r, p) = (s.reference[i], s.truth[i]);
            let mut truth = Truth::default();
            truth.state[..3].copy_from_slice(&p);
            let mut row = StepRecord {
                t: s.t[i],
                truth: Some(truth),
                ..StepRecord::default()
            };
            row.reference[..3].copy_from_slice(&r);
            row
        })
        .collect();
    let st = settling::settling(&rows, 0.0, at);
    Some(BurstFigures {
        at_s: at,
        settled_after_s: st.settled_after_s,
        max_late_pp_m: st.max_late_pp_m,
        limit_cycle: st.limit_cycle(),
    })
}

/// a − b wrapped to (−π, π].
fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else {
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clearance_is_half_width_minus_offset_minus_arm() {
        let c = CorridorGeometry {
            leg: 0,
            from: [0.0, 0.0, -1.0],
            to: [2.0, 0.0, -1.0],
            half_width: 0.2,
        };
        // 0.05 m east of the centreline, 0.03 m low: the worse axis counts.
        let p = Vector3::new(1.0, 0.05, -0.97);
        assert!((c.clearance(&p, 0.11) - (0.2 - 0.05 - 0.11)).abs() < 1e-12);
        // Along the axis does not count.
        let p = Vector3::new(5.0, 0.0, -1.0);
        assert!((c.clearance(&p, 0.11) - 0.09).abs() < 1e-12);
    }

    #[test]
    fn angle_difference_wraps() {
        assert!((angle_diff(3.1, -3.1) - (6.2 - std::f64::consts::TAU)).abs() < 1e-12);
        assert!((angle_diff(0.1, 0.05) - 0.05).abs() < 1e-12);
    }

    fn write(path: &Path, text: &str) {
        std::fs::write(path, text).unwrap();
    }

    #[test]
    fn joins_the_logs_on_fc_time_and_measures_on_the_truth() {
        let dir = std::env::temp_dir().join(format!("morphlink-analysis-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cols = crate::service::flight_log::LAYOUT.columns();
        let mut flight = cols.join(",") + "\n";
        for (i, t) in [0.004, 0.008].iter().enumerate() {
            let row: Vec<String> = cols
                .iter()
                .map(|c| match *c {
                    "t" => t.to_string(),
                    "mode" => "3".into(),
                    "leg" => "0".into(),
                    "x_ref" => (i as f64).to_string(),
                    "z_ref" => "-1".into(),
                    "roll_max" | "pitch_max" => "0.6".into(),
                    "roll_min" | "pitch_min" => "-0.6".into(),
                    "thrust_min" => "9".into(),
                    "thrust_max" => "22".into(),
                    "thrust_cmd" => "15.7".into(),
                    "droll_max" | "dpitch_max" => "0.3".into(),
                    "dthrust_max" => "9".into(),
                    "roll_cmd" => "0.7".into(), // over its bound by 0.1
                    "position_updated" => "1".into(),
                    _ => "0".into(),
                })
                .collect();
            flight += &(row.join(",") + "\n");
        }
        let mut truth = String::from(
            "t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,arm,arm_rate,w1,w2,w3,w4,disturbance\n",
        );
        for k in 0..10 {
            let t = k as f64 * 0.001;
            // 3 cm east, 1 cm low of a reference that moves north.
            let x = if k >= 8 { 1.0 } else { 0.0 };
            truth += &format!("{t},{x},0.03,-0.99,0,0,0,0.002,0,0,0,0,0,0.12,0,0,0,0,0,0\n");
        }
        let (fp, tp) = (dir.join("flight.csv"), dir.join("truth.csv"));
        write(&fp, &flight);
        write(&tp, &truth);
        let corridor = CorridorGeometry {
            leg: 0,
            from: [0.0, 0.0, -1.0],
            to: [1.0, 0.0, -1.0],
            half_width: 0.2,
        };
        let (fig, s) = analyse(&fp, &tp, &[corridor]).unwrap();
        assert_eq!(fig.control_steps, 2);
        assert!((fig.max_xy_error_m - 0.03).abs() < 1e-12);
        assert!((fig.max_z_error_m - 0.01).abs() < 1e-12);
        assert!((fig.max_attitude_error_rad - 0.002).abs() < 1e-12);
        assert!((fig.min_clearance_m.unwrap() - (0.2 - 0.03 - 0.12)).abs() < 1e-12);
        assert_eq!(fig.u_violations.count, 2);
        assert!((fig.u_violations.worst - 0.1).abs() < 1e-12);
        assert_eq!(s.truth[1], [1.0, 0.03, -0.99]);
        assert!(fig.failures.is_empty(), "{:?}", fig.failures);
        // A flight log beyond the truth is an error, not a silent zero.
        write(&tp, &truth.lines().take(5).collect::<Vec<_>>().join("\n"));
        assert!(matches!(
            analyse(&fp, &tp, &[corridor]),
            Err(AnalysisError::NoTruth(_))
        ));
        std::fs::remove_dir_all(&dir).ok();
    }
}
