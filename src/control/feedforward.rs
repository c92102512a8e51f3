//! The plan's flat output turned into the attitude, thrust, torques and
//! rates that fly it (the feed-forward both loops correct around).

use super::Controller;
use crate::planner::trajectory::Trajectory;
use morphlink_vehicle::FlatState;
use nalgebra::Vector3;

/// Feed-forward at one instant.
#[derive(Debug, Clone, Copy)]
pub(super) struct Feedforward {
    pub(super) pos: Vector3<f64>,
    pub(super) vel: Vector3<f64>,
    pub(super) roll: f64,
    pub(super) pitch: f64,
    pub(super) yaw: f64,
    pub(super) thrust: f64,
    pub(super) torque: Vector3<f64>,
    pub(super) body_rate: Vector3<f64>,
    pub(super) ok: bool,
}

impl Controller {
    /// The plan's feed-forward at `t`, with roll/pitch and thrust sampled
    /// `ff_lead` ahead (position, velocity and torques stay at `t`).
    pub(super) fn feedforward(&self, reference: &Trajectory, t: f64) -> Feedforward {
        let mut f = self.feedforward_at(reference, t);
        let [la, lt] = self.ff_lead;
        if la > 0.0 {
            let a = self.feedforward_at(reference, t + la);
            (f.roll, f.pitch) = (a.roll, a.pitch);
        }
        if lt > 0.0 {
            f.thrust = self.feedforward_at(reference, t + lt).thrust;
        }
        f
    }

    /// The reference's flat output at plan-time-base instant `t` of the
    /// current step's horizon, through the step's plan clock (`t` is the
    /// clock's τ plus flight seconds ahead).
    pub(super) fn flat_at(&self, reference: &Trajectory, t: f64) -> morphlink_vehicle::FlatOutput {
        if self.clock.is_on_time() {
            return reference.flat_output(t);
        }
        self.clock.flat_output(reference, t - self.clock.tau)
    }

    pub(super) fn feedforward_at(&self, reference: &Trajectory, t: f64) -> Feedforward {
        let flat = self.flat_at(reference, t);
        match FlatState::from_flat(&self.vehicle, &flat) {
            Ok(s) => Feedforward {
                pos: flat.pos[0],
                vel: flat.pos[1],
                roll: s.roll,
                pitch: s.pitch,
                yaw: s.yaw,
                thrust: s.thrust,
                torque: s.torque,
                body_rate: s.body_rate,
                ok: true,
            },
            Err(_) => Feedforward {
                pos: flat.pos[0],
                vel: flat.pos[1],
                roll: 0.0,
                pitch: 0.0,
                yaw: reference.yaw,
                thrust: self.vehicle.hover_thrust(),
                torque: Vector3::zeros(),
                body_rate: Vector3::zeros(),
                ok: false,
            },
        }
    }
}
