//! The pilot's step record: what one control step flew on and did (the
//! reference, the estimate the controller used, its commands, bounds and
//! QP outcomes), with two optional parts: the true state, which only a
//! simulated flight (`morphlink sim`) knows, and the commander's phase,
//! which only the service has. One CSV form serves `morphlink sim`'s
//! flight.csv and the service's `--flight-log` (the demo's flight.csv).

use morphlink_vehicle::{FlatState, Vehicle};
use serde::{Deserialize, Serialize};

use super::PilotStep;
use crate::control::qp::QpStatus;
use crate::control::Estimate;
use crate::planner::trajectory::Trajectory;

/// One control step of the log.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepRecord {
    /// Time of the step: plan time base in `sim` (plant time + plan
    /// start), FC time (s since FC boot, the SITL truth log's `t`) in the
    /// service.
    pub t: f64,
    /// Plan time τ flown at this step (the governor may hold it).
    pub plan_t: f64,
    /// τ̇ of the governor's clock (1 on time).
    pub plan_rate: f64,
    /// Reference at τ: x, y, z, vx, vy, vz (× τ̇), roll, pitch, yaw (from
    /// the flatness map), arm.
    pub reference: [f64; 10],
    /// The estimate the controller flew on, the same ten.
    pub estimate: [f64; 10],
    /// Attitude target flown (plan + position correction), roll, pitch, yaw.
    pub target_rpy: [f64; 3],
    /// Position loop totals φ, θ, T, their moves and bounds.
    pub u_pos: [f64; 3],
    pub du_pos: [f64; 3],
    pub u_pos_min: [f64; 3],
    pub u_pos_max: [f64; 3],
    pub du_pos_max: [f64; 3],
    /// Attitude loop torques, moves and the moving bounds (zero in `Attitude` mode).
    pub tau: [f64; 3],
    pub dtau: [f64; 3],
    pub tau_max: [f64; 3],
    pub dtau_max: [f64; 3],
    /// Commanded motor speeds, rad/s, and servo angle, rad.
    pub w_cmd: [f64; 4],
    pub servo_angle: f64,
    pub position_updated: bool,
    /// QP outcome codes ([`status_code`]).
    pub qp_pos_status: u8,
    pub qp_pos_iterations: usize,
    pub qp_pos_time_s: f64,
    pub qp_att_status: u8,
    pub qp_att_iterations: usize,
    pub qp_att_time_s: f64,
    pub fallback: bool,
    /// The plant's truth (`sim` only).
    pub truth: Option<Truth>,
    /// The commander's phase (service only).
    pub phase: Option<Phase>,
}

impl StepRecord {
    /// The record of `step`, flown at time `t` on `reference` (neither
    /// truth nor phase: the caller adds what it knows).
    pub fn of_step(vehicle: &Vehicle, reference: &Trajectory, t: f64, step: &PilotStep) -> Self {
        let (clock, out) = (step.clock, &step.output);
        let d = out.diagnostics;
        let (p, att) = (d.position, d.attitude);
        let mut r = reference_row(vehicle, reference, clock.tau);
        for v in &mut r[3..6] {
            *v *= clock.rate;
        }
        let a =
            |f: fn(&crate::control::LoopDiagnostics) -> [f64; 3]| att.as_ref().map_or([0.0; 3], f);
        StepRecord {
            t,
            plan_t: clock.tau,
            plan_rate: clock.rate,
            reference: r,
            estimate: estimate_row(&step.estimate),
            target_rpy: d.target_rpy,
            u_pos: p.u,
            du_pos: p.du,
            u_pos_min: p.u_min,
            u_pos_max: p.u_max,
            du_pos_max: p.du_max,
            tau: a(|l| l.u),
            dtau: a(|l| l.du),
            tau_max: a(|l| l.u_max),
            dtau_max: a(|l| l.du_max),
            w_cmd: out.motor_speed,
            servo_angle: out.servo_angle,
            position_updated: d.position_updated,
            qp_pos_status: status_code(p.status),
            qp_pos_iterations: p.iterations,
            qp_pos_time_s: p.solve_time_s,
            qp_att_status: att.map_or(0, |l| status_code(l.status)),
            qp_att_iterations: att.map_or(0, |l| l.iterations),
            qp_att_time_s: att.map_or(0.0, |l| l.solve_time_s),
            fallback: d.bad_estimate || p.fallback || att.is_some_and(|l| l.fallback),
            truth: None,
            phase: None,
        }
    }
}

/// The plan at `t` as the ten logged values (attitude from the flatness
/// map; the plan's yaw where it is singular).
fn reference_row(v: &Vehicle, tr: &Trajectory, t: f64) -> [f64; 10] {
    let f = tr.flat_output(t);
    let (r, p, y) = match FlatState::from_flat(v, &f) {
        Ok(s) => (s.roll, s.pitch, s.yaw),
        Err(_) => (0.0, 0.0, tr.yaw),
    };
    let (pos, vel) = (f.pos[0], f.pos[1]);
    [pos.x, pos.y, pos.z, vel.x, vel.y, vel.z, r, p, y, f.arm[0]]
}

fn estimate_row(e: &Estimate) -> [f64; 10] {
    let (r, p, y) = e.attitude.euler_angles();
    let (pos, vel) = (e.pos, e.vel);
    [pos.x, pos.y, pos.z, vel.x, vel.y, vel.z, r, p, y, e.arm]
}

/// What only a simulated flight knows.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Truth {
    /// True x, y, z, vx, vy, vz, roll, pitch, yaw, arm.
    pub state: [f64; 10],
    /// Attitude as the vehicle reports it (true + measurement noise).
    pub reported_rpy: [f64; 3],
    /// True motor speeds, rad/s.
    pub w: [f64; 4],
}

/// Where the service's commander was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Phase {
    /// Commander state (`FlightMode` as a number; not the HEARTBEAT custom_mode).
    pub mode: u32,
    /// Mission leg being flown (index into the plan's legs), in a mission.
    pub leg: Option<usize>,
}

/// QP outcome as logged: 0 solved, 1 infeasible, 2 max iterations, 3 numerical.
pub fn status_code(s: QpStatus) -> u8 {
    match s {
        QpStatus::Solved => 0,
        QpStatus::Infeasible => 1,
        QpStatus::MaxIterations => 2,
        QpStatus::NumericalError => 3,
    }
}

/// Which optional parts a CSV carries (fixed for a file: its header).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CsvLayout {
    pub truth: bool,
    pub phase: bool,
}

impl CsvLayout {
    /// `morphlink sim`'s flight.csv: the truth, no commander.
    pub const SIM: CsvLayout = CsvLayout {
        truth: true,
        phase: false,
    };
    /// The service's `--flight-log`: the commander, no truth (that is the
    /// SITL's `--truth-log`, joined on `t`).
    pub const SERVICE: CsvLayout = CsvLayout {
        truth: false,
        phase: true,
    };

    /// The column names, in row order. INTERFACES.md §2 names: the truth
    /// (when present) right after `t`, the reference with `_ref`.
    pub fn columns(self) -> Vec<&'static str> {
        let mut c = vec!["t"];
        if self.truth {
            c.extend(STATE.map(|s| s.0));
        }
        c.extend(STATE.map(|s| s.1));
        c.extend(["t_plan", "plan_rate"]);
        if self.phase {
            c.extend(["mode", "leg"]);
        }
        c.extend(STATE.map(|s| s.2));
        c.extend(COMMANDS);
        if self.truth {
            c.extend(["w1", "w2", "w3", "w4"]);
        }
        c.extend(TAIL);
        c
    }

    /// The header line (no newline).
    pub fn header(self) -> String {
        self.columns().join(",")
    }

    /// Append `r` as one CSV line (with its newline) to `line`. A part the
    /// layout has and the record lacks is written as NaN.
    pub fn write_row(self, line: &mut String, r: &StepRecord) {
        use std::fmt::Write as _;
        let mut first = true;
        let mut put = |s: std::fmt::Arguments| {
            if !std::mem::take(&mut first) {
                line.push(',');
            }
            let _ = line.write_fmt(s);
        };
        put(format_args!("{:.4}", r.t));
        if self.truth {
            let s = r.truth.map_or([f64::NAN; 10], |t| t.state);
            s.iter().for_each(|v| put(format_args!("{v:.6}")));
        }
        r.reference.iter().for_each(|v| put(format_args!("{v:.6}")));
        put(format_args!("{:.6}", r.plan_t));
        put(format_args!("{:.6}", r.plan_rate));
        if self.phase {
            match r.phase {
                Some(p) => {
                    put(format_args!("{}", p.mode));
                    put(format_args!("{}", p.leg.map_or(-1, |l| l as i64)));
                }
                None => (0..2).for_each(|_| put(format_args!("NaN"))),
            }
        }
        r.estimate.iter().for_each(|v| put(format_args!("{v:.6}")));
        for a in [r.target_rpy, r.u_pos, r.du_pos] {
            a.iter().for_each(|v| put(format_args!("{v:.6}")));
        }
        for k in 0..3 {
            put(format_args!("{:.6}", r.u_pos_min[k]));
            put(format_args!("{:.6}", r.u_pos_max[k]));
        }
        r.du_pos_max
            .iter()
            .for_each(|v| put(format_args!("{v:.6}")));
        for a in [r.tau, r.dtau, r.tau_max, r.dtau_max] {
            a.iter().for_each(|v| put(format_args!("{v:.6e}")));
        }
        if self.truth {
            let w = r.truth.map_or([f64::NAN; 4], |t| t.w);
            w.iter().for_each(|v| put(format_args!("{v:.3}")));
        }
        r.w_cmd.iter().for_each(|v| put(format_args!("{v:.3}")));
        put(format_args!("{:.6}", r.servo_angle));
        put(format_args!("{}", r.position_updated as u8));
        put(format_args!("{}", r.qp_pos_status));
        put(format_args!("{}", r.qp_pos_iterations));
        put(format_args!("{:.3e}", r.qp_pos_time_s));
        put(format_args!("{}", r.qp_att_status));
        put(format_args!("{}", r.qp_att_iterations));
        put(format_args!("{:.3e}", r.qp_att_time_s));
        put(format_args!("{}", r.fallback as u8));
        line.push('\n');
    }
}

/// The ten-value state's names: as the truth, as the reference, as the estimate.
const STATE: [(&str, &str, &str); 10] = [
    ("x", "x_ref", "est_x"),
    ("y", "y_ref", "est_y"),
    ("z", "z_ref", "est_z"),
    ("vx", "vx_ref", "est_vx"),
    ("vy", "vy_ref", "est_vy"),
    ("vz", "vz_ref", "est_vz"),
    ("roll", "roll_ref", "est_roll"),
    ("pitch", "pitch_ref", "est_pitch"),
    ("yaw", "yaw_ref", "est_yaw"),
    ("arm", "arm_ref", "est_arm"),
];

/// Attitude target, position-loop inputs with moves and bounds, attitude-loop
/// torques with moves and bounds.
const COMMANDS: [&str; 30] = [
    "target_roll",
    "target_pitch",
    "target_yaw",
    "roll_cmd",
    "pitch_cmd",
    "thrust_cmd",
    "droll",
    "dpitch",
    "dthrust",
    "roll_min",
    "roll_max",
    "pitch_min",
    "pitch_max",
    "thrust_min",
    "thrust_max",
    "droll_max",
    "dpitch_max",
    "dthrust_max",
    "tau1",
    "tau2",
    "tau3",
    "dtau1",
    "dtau2",
    "dtau3",
    "tau1_max",
    "tau2_max",
    "tau3_max",
    "dtau1_max",
    "dtau2_max",
    "dtau3_max",
];

/// Commanded motors and servo, QP outcomes.
const TAIL: [&str; 13] = [
    "w1_cmd",
    "w2_cmd",
    "w3_cmd",
    "w4_cmd",
    "servo_angle",
    "position_updated",
    "qp_pos_status",
    "qp_pos_iterations",
    "qp_pos_time_s",
    "qp_att_status",
    "qp_att_iterations",
    "qp_att_time_s",
    "fallback",
];

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> StepRecord {
        let k = |b: f64| [b, b + 1.0, b + 2.0];
        StepRecord {
            t: 1.004,
            plan_t: 0.5,
            plan_rate: 0.25,
            reference: std::array::from_fn(|i| 10.0 + i as f64),
            estimate: std::array::from_fn(|i| 20.0 + i as f64),
            target_rpy: k(30.0),
            u_pos: k(40.0),
            du_pos: k(50.0),
            u_pos_min: k(60.0),
            u_pos_max: k(70.0),
            du_pos_max: k(80.0),
            tau: k(1.0),
            dtau: k(2.0),
            tau_max: k(3.0),
            dtau_max: k(4.0),
            w_cmd: [900.0, 901.0, 902.0, 903.0],
            servo_angle: 0.3,
            position_updated: true,
            qp_pos_status: 1,
            qp_pos_iterations: 7,
            qp_pos_time_s: 1e-4,
            qp_att_status: 2,
            qp_att_iterations: 9,
            qp_att_time_s: 2e-4,
            fallback: false,
            truth: Some(Truth {
                state: std::array::from_fn(|i| 100.0 + i as f64),
                reported_rpy: [0.0; 3],
                w: [800.0, 801.0, 802.0, 803.0],
            }),
            phase: Some(Phase { mode: 3, leg: None }),
        }
    }

    /// The value under each column name of a layout's one-row CSV.
    fn fields(layout: CsvLayout, r: &StepRecord) -> Vec<(&'static str, f64)> {
        let mut line = String::new();
        layout.write_row(&mut line, r);
        assert!(line.ends_with('\n'));
        let values: Vec<f64> = line
            .trim_end()
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        let names = layout.columns();
        assert_eq!(names.len(), values.len(), "{layout:?}");
        names.into_iter().zip(values).collect()
    }

    fn get(f: &[(&str, f64)], name: &str) -> Option<f64> {
        f.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }

    #[test]
    fn each_column_carries_the_value_its_name_says() {
        let r = record();
        for layout in [CsvLayout::SIM, CsvLayout::SERVICE] {
            let f = fields(layout, &r);
            for (name, want) in [
                ("t", 1.004),
                ("x_ref", 10.0),
                ("arm_ref", 19.0),
                ("t_plan", 0.5),
                ("plan_rate", 0.25),
                ("est_x", 20.0),
                ("est_arm", 29.0),
                ("target_roll", 30.0),
                ("roll_cmd", 40.0),
                ("thrust_cmd", 42.0),
                ("dpitch", 51.0),
                ("pitch_min", 61.0),
                ("pitch_max", 71.0),
                ("dthrust_max", 82.0),
                ("tau3_max", 5.0),
                ("w4_cmd", 903.0),
                ("position_updated", 1.0),
                ("qp_att_iterations", 9.0),
                ("qp_att_time_s", 2e-4),
            ] {
                assert_eq!(get(&f, name), Some(want), "{layout:?} {name}");
            }
            assert_eq!(get(&f, "x").is_some(), layout.truth);
            assert_eq!(get(&f, "mode").is_some(), layout.phase);
        }
        // The truth under INTERFACES.md's plain names, right after `t`.
        let sim = fields(CsvLayout::SIM, &r);
        let head: Vec<&str> = sim.iter().take(12).map(|(n, _)| *n).collect();
        assert_eq!(head.join(","), "t,x,y,z,vx,vy,vz,roll,pitch,yaw,arm,x_ref");
        assert_eq!(get(&sim, "yaw"), Some(108.0));
        assert_eq!(get(&sim, "w1"), Some(800.0));
        let svc = fields(CsvLayout::SERVICE, &r);
        assert_eq!(
            (get(&svc, "mode"), get(&svc, "leg")),
            (Some(3.0), Some(-1.0))
        );
    }

    #[test]
    fn a_part_the_record_lacks_is_written_as_nan() {
        let mut r = record();
        r.truth = None;
        r.phase = None;
        for layout in [CsvLayout::SIM, CsvLayout::SERVICE] {
            let f = fields(layout, &r);
            let missing = if layout.truth { "w2" } else { "leg" };
            assert!(get(&f, missing).unwrap().is_nan(), "{layout:?}");
            assert_eq!(get(&f, "est_y"), Some(21.0));
        }
    }
}
