//! The truth log: the plant's true state, one CSV row per physics step.

use std::fs::File;
use std::io::{BufWriter, Write};

use super::SitlError;
use crate::plant::PlantState;

/// Truth-log columns (INTERFACES.md §2 names first).
pub const TRUTH_HEADER: &str =
    "t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,arm,arm_rate,w1,w2,w3,w4,disturbance";

pub(super) struct TruthLog {
    pub(super) out: BufWriter<File>,
    pub(super) path: String,
}

impl TruthLog {
    pub(super) fn row(&mut self, s: &PlantState, disturbance: f64) -> Result<(), SitlError> {
        let (roll, pitch, yaw) = s.euler();
        let w = s.motor_speed;
        writeln!(
            self.out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.t,
            s.pos.x,
            s.pos.y,
            s.pos.z,
            s.vel.x,
            s.vel.y,
            s.vel.z,
            roll,
            pitch,
            yaw,
            s.body_rate.x,
            s.body_rate.y,
            s.body_rate.z,
            s.arm,
            s.arm_rate,
            w[0],
            w[1],
            w[2],
            w[3],
            disturbance
        )
        .map_err(|source| SitlError::TruthLog {
            path: self.path.clone(),
            source,
        })
    }
}
