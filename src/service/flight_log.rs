//! `--flight-log FILE`: one CSV row per control step while flying.
//!
//! The service only knows its estimate; the truth is the SITL's
//! `--truth-log`. Both carry the FC time (`t`, s since FC boot), so a report
//! joins them row by row (`morphlink demo` does).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::control::{ControlOutput, Estimate, LoopDiagnostics};

/// Column names, in row order.
pub const COLUMNS: &[&str] = &[
    "t",
    "t_plan",
    "mode",
    "leg",
    "ref_x",
    "ref_y",
    "ref_z",
    "ref_vx",
    "ref_vy",
    "ref_vz",
    "ref_arm",
    "est_x",
    "est_y",
    "est_z",
    "est_vx",
    "est_vy",
    "est_vz",
    "est_roll",
    "est_pitch",
    "est_yaw",
    "est_arm",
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
    "w1_cmd",
    "w2_cmd",
    "w3_cmd",
    "w4_cmd",
    "servo_angle",
    "position_updated",
    "qp_pos_status",
    "qp_pos_time_s",
    "qp_att_status",
    "qp_att_time_s",
    "fallback",
];

/// What the service knew and did in one control step.
#[derive(Debug, Clone)]
pub struct StepRecord {
    /// FC time, s.
    pub t: f64,
    /// Time in the reference trajectory's base, s.
    pub t_plan: f64,
    /// Commander state (`FlightMode` as a number; not the HEARTBEAT custom_mode).
    pub mode: u32,
    /// Mission leg being flown (index into the plan's legs), in a mission.
    pub leg: Option<usize>,
    /// Reference position, velocity (NED) and arm length.
    pub reference: ([f64; 3], [f64; 3], f64),
    pub estimate: Estimate,
    pub output: ControlOutput,
}

/// Writes rows; a write error is reported once and stops the log, never
/// the control loop.
pub struct FlightLogWriter {
    out: Option<BufWriter<File>>,
    line: String,
}

fn status_code(d: &LoopDiagnostics) -> u8 {
    use crate::control::qp::QpStatus::*;
    match d.status {
        Solved => 0,
        Infeasible => 1,
        MaxIterations => 2,
        NumericalError => 3,
    }
}

impl FlightLogWriter {
    /// Create (truncate) the file and write the header.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut out = BufWriter::new(File::create(path)?);
        writeln!(out, "{}", COLUMNS.join(","))?;
        Ok(Self {
            out: Some(out),
            line: String::with_capacity(1024),
        })
    }

    pub fn write(&mut self, r: &StepRecord) {
        use std::fmt::Write as _;
        let Some(out) = self.out.as_mut() else { return };
        let e = &r.estimate;
        let d = &r.output.diagnostics;
        let p = &d.position;
        let (roll, pitch, yaw) = e.attitude.euler_angles();
        let att = d.attitude;
        let a = |f: fn(&LoopDiagnostics) -> [f64; 3]| att.as_ref().map_or([0.0; 3], f);
        let (tau, dtau, tau_max, dtau_max) =
            (a(|l| l.u), a(|l| l.du), a(|l| l.u_max), a(|l| l.du_max));
        let (rp, rv, rarm) = r.reference;
        let mut v: Vec<f64> = Vec::with_capacity(COLUMNS.len());
        v.extend([
            r.t,
            r.t_plan,
            r.mode as f64,
            r.leg.map_or(-1.0, |l| l as f64),
        ]);
        v.extend(rp);
        v.extend(rv);
        v.push(rarm);
        v.extend([e.pos.x, e.pos.y, e.pos.z, e.vel.x, e.vel.y, e.vel.z]);
        v.extend([roll, pitch, yaw, e.arm]);
        v.extend(d.target_rpy);
        v.extend(p.u);
        v.extend(p.du);
        for k in 0..3 {
            v.extend([p.u_min[k], p.u_max[k]]);
        }
        v.extend(p.du_max);
        v.extend(tau);
        v.extend(dtau);
        v.extend(tau_max);
        v.extend(dtau_max);
        v.extend(r.output.motor_speed);
        v.push(r.output.servo_angle);
        v.push(d.position_updated as u8 as f64);
        v.extend([status_code(p) as f64, p.solve_time_s]);
        v.extend([
            att.as_ref().map_or(0.0, |l| status_code(l) as f64),
            att.as_ref().map_or(0.0, |l| l.solve_time_s),
        ]);
        let fallback = d.bad_estimate || p.fallback || att.is_some_and(|l| l.fallback);
        v.push(fallback as u8 as f64);
        debug_assert_eq!(v.len(), COLUMNS.len());
        self.line.clear();
        for (i, x) in v.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            let _ = write!(self.line, "{x}");
        }
        self.line.push('\n');
        if let Err(err) = out.write_all(self.line.as_bytes()) {
            tracing::error!("flight log: {err}; no more rows will be written");
            self.out = None;
        }
    }

    pub fn flush(&mut self) {
        if let Some(out) = self.out.as_mut() {
            if let Err(err) = out.flush() {
                tracing::error!("flight log: {err}");
                self.out = None;
            }
        }
    }
}

impl Drop for FlightLogWriter {
    fn drop(&mut self) {
        self.flush();
    }
}
