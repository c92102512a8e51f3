//! The flight's log: one row per control step (true state, reference,
//! commands, QP outcomes) and its CSV form.

use std::io::Write;

use morphlink_sim::PlantState;
use morphlink_vehicle::{FlatState, Vehicle};
use serde::{Deserialize, Serialize};

use super::FlightLog;
use crate::planner::trajectory::Trajectory;

/// One control step of the log (true state, reference, commands, QP).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlightRow {
    /// Flight time in the plan's time base (plant time + plan start).
    pub t: f64,
    /// Plan time τ flown at this step (= `t` unless the governor held it).
    pub plan_t: f64,
    /// τ̇ of the governor's clock (1 on time).
    pub plan_rate: f64,
    /// True state: x, y, z, vx, vy, vz, roll, pitch, yaw, arm.
    pub state: [f64; 10],
    /// Plan: the same ten, attitude from the flatness map.
    pub reference: [f64; 10],
    /// Attitude target flown (plan + position correction), roll, pitch, yaw.
    pub target_rpy: [f64; 3],
    /// Attitude as the vehicle reports it (true + measurement noise).
    pub reported_rpy: [f64; 3],
    /// Position loop totals φ, θ, T and their moves.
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
    /// True motor speeds, rad/s, and the commanded ones.
    pub w: [f64; 4],
    pub w_cmd: [f64; 4],
    pub servo_angle: f64,
    pub position_updated: bool,
    /// QP outcome codes: 0 solved, 1 infeasible, 2 max iterations, 3 numerical.
    pub qp_pos_status: u8,
    pub qp_pos_iterations: usize,
    pub qp_pos_time_s: f64,
    pub qp_att_status: u8,
    pub qp_att_iterations: usize,
    pub qp_att_time_s: f64,
    pub fallback: bool,
}

pub(super) fn status_code(s: crate::control::qp::QpStatus) -> u8 {
    use crate::control::qp::QpStatus::*;
    match s {
        Solved => 0,
        Infeasible => 1,
        MaxIterations => 2,
        NumericalError => 3,
    }
}

pub(super) fn plan_row(v: &Vehicle, tr: &Trajectory, t: f64) -> [f64; 10] {
    let f = tr.flat_output(t);
    let (r, p, y) = match FlatState::from_flat(v, &f) {
        Ok(s) => (s.roll, s.pitch, s.yaw),
        Err(_) => (0.0, 0.0, tr.yaw),
    };
    let (pos, vel) = (f.pos[0], f.pos[1]);
    [pos.x, pos.y, pos.z, vel.x, vel.y, vel.z, r, p, y, f.arm[0]]
}

pub(super) fn state_row(s: &PlantState) -> [f64; 10] {
    let (r, p, y) = s.euler();
    [
        s.pos.x, s.pos.y, s.pos.z, s.vel.x, s.vel.y, s.vel.z, r, p, y, s.arm,
    ]
}

/// The CSV columns (INTERFACES.md §2 names first).
pub const CSV_HEADER: &str = "t,x,y,z,vx,vy,vz,roll,pitch,yaw,arm,\
x_ref,y_ref,z_ref,vx_ref,vy_ref,vz_ref,roll_ref,pitch_ref,yaw_ref,arm_ref,\
w1,w2,w3,w4,roll_cmd,pitch_cmd,yaw_cmd,\
u_roll,u_pitch,u_thrust,du_roll,du_pitch,du_thrust,\
u_roll_min,u_roll_max,u_thrust_min,u_thrust_max,du_tilt_max,du_thrust_max,\
tau1,tau2,tau3,dtau1,dtau2,dtau3,tau1_max,tau2_max,tau3_max,dtau1_max,dtau2_max,dtau3_max,\
w1_cmd,w2_cmd,w3_cmd,w4_cmd,servo_angle,position_updated,\
qp_pos_status,qp_pos_iterations,qp_pos_time_s,qp_att_status,qp_att_iterations,qp_att_time_s,fallback";

impl FlightLog {
    /// Write the log as CSV (one row per control step).
    pub fn write_csv(&self, w: &mut impl Write) -> std::io::Result<()> {
        writeln!(w, "{CSV_HEADER}")?;
        for r in &self.rows {
            let mut f: Vec<String> = Vec::with_capacity(70);
            f.push(format!("{:.4}", r.t));
            f.extend(r.state.iter().map(|v| format!("{v:.6}")));
            f.extend(r.reference.iter().map(|v| format!("{v:.6}")));
            f.extend(r.w.iter().map(|v| format!("{v:.3}")));
            f.extend(r.target_rpy.iter().map(|v| format!("{v:.6}")));
            f.extend(r.u_pos.iter().map(|v| format!("{v:.6}")));
            f.extend(r.du_pos.iter().map(|v| format!("{v:.6}")));
            for v in [
                r.u_pos_min[0],
                r.u_pos_max[0],
                r.u_pos_min[2],
                r.u_pos_max[2],
                r.du_pos_max[0],
                r.du_pos_max[2],
            ] {
                f.push(format!("{v:.6}"));
            }
            for a in [r.tau, r.dtau, r.tau_max, r.dtau_max] {
                f.extend(a.iter().map(|v| format!("{v:.6e}")));
            }
            f.extend(r.w_cmd.iter().map(|v| format!("{v:.3}")));
            f.push(format!("{:.6}", r.servo_angle));
            f.push((r.position_updated as u8).to_string());
            f.push(r.qp_pos_status.to_string());
            f.push(r.qp_pos_iterations.to_string());
            f.push(format!("{:.3e}", r.qp_pos_time_s));
            f.push(r.qp_att_status.to_string());
            f.push(r.qp_att_iterations.to_string());
            f.push(format!("{:.3e}", r.qp_att_time_s));
            f.push((r.fallback as u8).to_string());
            writeln!(w, "{}", f.join(","))?;
        }
        Ok(())
    }
}
