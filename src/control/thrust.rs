//! The collective thrust's limits: the headroom kept for the torques, the
//! thrust at which the torques in flight stay feasible, and the attitude
//! priority band.

use super::{Controller, Estimate};

impl Controller {
    /// The thrust range the position loop may use (motor range less the
    /// headroom in force).
    pub fn thrust_bounds(&self) -> (f64, f64) {
        let (lo, hi) = self.vehicle.thrust_range();
        let h = self.headroom * (hi - lo);
        (lo + h, hi - h)
    }

    /// The thrust closest to `want` at which the torques in flight can still
    /// be brought inside the torque bounds `torque_limits(T)` within one Δτ
    /// move (`torque_step_fraction`). The bounds shrink toward either end of
    /// the thrust range; a large thrust step (a burst) could otherwise pull
    /// them in faster than Δτ may follow, and the torque would have to jump.
    pub(super) fn torque_feasible_thrust(&self, est: &Estimate, want: f64) -> f64 {
        let Some(prev) = self.last_output.map(|o| o.thrust) else {
            return want;
        };
        let l = est.arm.clamp(self.vehicle.arm.min, self.vehicle.arm.max);
        let eff = self.vehicle.effectiveness(l);
        let grow = 1.0 + self.cfg.torque_step_fraction;
        let ok = |t: f64| {
            let lim = eff.torque_limits(t);
            (0..3).all(|k| lim[k] * grow >= self.att_applied[k].abs() - 1e-12)
        };
        if ok(want) || !ok(prev) {
            return want;
        }
        let (mut good, mut bad) = (prev, want);
        for _ in 0..40 {
            let mid = 0.5 * (good + bad);
            if ok(mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        good
    }

    /// Attitude priority (PX4's airmode idea, as a thrust band): the torque
    /// bounds `torque_limits(T)` are a tent in T, largest mid-range, so
    /// collective thrust near either end of its range leaves the attitude
    /// loop too little torque to brake a large rotation (a burst with the
    /// short arm: ±0.10 N·m at the thrust bound, a tumble). When the
    /// attitude is far off its target (rotation error plus 0.1 s of
    /// body-rate error, from 0.05 rad up to 0.2 rad), the thrust band is
    /// narrowed about mid-range so the torque bounds grow from the
    /// headroom's to `attitude_priority` of their mid-range value; the
    /// position loop's thrust waits until the attitude is back.
    pub(super) fn attitude_priority_thrust(
        &self,
        attitude_error: f64,
        rate_error: f64,
        want: f64,
    ) -> f64 {
        let Some(keep) = self.cfg.attitude_priority else {
            return want;
        };
        let (lo, hi) = self.vehicle.thrust_range();
        let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        let base = 2.0 * self.headroom;
        let e = attitude_error + 0.1 * rate_error;
        let w = ((e - 0.05) / 0.15).clamp(0.0, 1.0);
        let reserve = base + (keep - base).max(0.0) * w;
        let band = (1.0 - reserve) * half;
        want.clamp(mid - band, mid + band)
    }
}
