//! Whether a flight went well: the failures a user would not forgive,
//! judged on the true state. `morphlink sim`, `morphlink demo` and their
//! summaries count them, print them and exit non-zero on any.

use serde::{Deserialize, Serialize};

/// Tilt beyond which a flight counts as a tumble, rad (60°): well past the
/// planner's and the position loop's π/5 bound, so only a loss of attitude
/// control gets there.
pub const TUMBLE_TILT_RAD: f64 = std::f64::consts::FRAC_PI_3;

/// One way a flight failed (the first occurrence of each kind).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Failure {
    /// Tilt beyond [`TUMBLE_TILT_RAD`]: first at `t`, worst `max_tilt_rad`.
    Tumble { t: f64, max_tilt_rad: f64 },
    /// The vehicle touched the ground during the flight (`crashed`: beyond
    /// the plant's crash limits, so it stayed there).
    GroundContact {
        t: f64,
        speed_m_s: f64,
        tilt_rad: f64,
        crashed: bool,
    },
    /// The arm tip crossed a corridor's physical wall (clearance < 0):
    /// first at `t`, worst `min_clearance_m`.
    WallStrike { t: f64, min_clearance_m: f64 },
    /// The plan was not flown to its end (the governor's holds outgrew the
    /// allowed delay, or the vehicle was lost first).
    NotCompleted { plan_delay_s: f64 },
}

impl Failure {
    /// Its name, as in the JSON `kind`.
    pub fn kind(&self) -> &'static str {
        match self {
            Failure::Tumble { .. } => "tumble",
            Failure::GroundContact { .. } => "ground_contact",
            Failure::WallStrike { .. } => "wall_strike",
            Failure::NotCompleted { .. } => "not_completed",
        }
    }
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Failure::Tumble { t, max_tilt_rad } => write!(
                f,
                "TUMBLE: tilt beyond {:.0}° at t = {t:.2} s (worst {:.0}°)",
                TUMBLE_TILT_RAD.to_degrees(),
                max_tilt_rad.to_degrees()
            ),
            Failure::GroundContact {
                t,
                speed_m_s,
                tilt_rad,
                crashed,
            } => write!(
                f,
                "GROUND CONTACT in flight at t = {t:.2} s: {speed_m_s:.2} m/s, tilt {:.0}°{}",
                tilt_rad.to_degrees(),
                if crashed { " (crash)" } else { "" }
            ),
            Failure::WallStrike { t, min_clearance_m } => write!(
                f,
                "WALL STRIKE: corridor clearance below 0 at t = {t:.2} s (worst {:.1} mm)",
                min_clearance_m * 1e3
            ),
            Failure::NotCompleted { plan_delay_s } => write!(
                f,
                "NOT COMPLETED: the plan was not flown to its end ({plan_delay_s:.2} s of delay)"
            ),
        }
    }
}

/// Tilt of a ZYX roll/pitch attitude: the angle of the body z axis from
/// the vertical (cos tilt = cos φ · cos θ).
pub fn tilt_of(roll: f64, pitch: f64) -> f64 {
    (roll.cos() * pitch.cos()).clamp(-1.0, 1.0).acos()
}

/// Watches a flight sample by sample and keeps the first of each failure.
#[derive(Debug, Clone, Default)]
pub struct OutcomeMonitor {
    tumble: Option<(f64, f64)>,
    wall: Option<(f64, f64)>,
    ground: Option<Failure>,
}

impl OutcomeMonitor {
    /// One true-state sample at `t`: its tilt, and its corridor clearance if
    /// a corridor leg is being flown.
    pub fn sample(&mut self, t: f64, tilt: f64, clearance: Option<f64>) {
        if tilt > TUMBLE_TILT_RAD || self.tumble.is_some() {
            let worst = &mut self.tumble.get_or_insert((t, tilt)).1;
            *worst = worst.max(tilt);
        }
        if let Some(c) = clearance {
            if c < 0.0 || self.wall.is_some() {
                let worst = &mut self.wall.get_or_insert((t, c)).1;
                *worst = worst.min(c);
            }
        }
    }

    /// A touch-down during the flight (the first one is kept).
    pub fn ground_contact(&mut self, t: f64, speed_m_s: f64, tilt_rad: f64, crashed: bool) {
        self.ground.get_or_insert(Failure::GroundContact {
            t,
            speed_m_s,
            tilt_rad,
            crashed,
        });
    }

    /// The failures seen, in a fixed order; `completed` false adds
    /// [`Failure::NotCompleted`].
    pub fn failures(&self, completed: bool, plan_delay_s: f64) -> Vec<Failure> {
        let mut v = Vec::new();
        if let Some((t, max_tilt_rad)) = self.tumble {
            v.push(Failure::Tumble { t, max_tilt_rad });
        }
        v.extend(self.ground);
        if let Some((t, min_clearance_m)) = self.wall {
            v.push(Failure::WallStrike { t, min_clearance_m });
        }
        if !completed {
            v.push(Failure::NotCompleted { plan_delay_s });
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_first_of_each_failure_and_its_worst() {
        let mut m = OutcomeMonitor::default();
        m.sample(1.0, 0.5, Some(0.05));
        assert!(m.failures(true, 0.0).is_empty());
        m.sample(2.0, 1.2, Some(-0.01));
        m.sample(2.1, 2.0, Some(-0.03));
        m.sample(2.2, 0.1, Some(0.02));
        m.ground_contact(3.0, 4.5, 1.5, true);
        m.ground_contact(4.0, 0.1, 0.0, false);
        let f = m.failures(false, 1.5);
        assert_eq!(
            f,
            vec![
                Failure::Tumble {
                    t: 2.0,
                    max_tilt_rad: 2.0
                },
                Failure::GroundContact {
                    t: 3.0,
                    speed_m_s: 4.5,
                    tilt_rad: 1.5,
                    crashed: true
                },
                Failure::WallStrike {
                    t: 2.0,
                    min_clearance_m: -0.03
                },
                Failure::NotCompleted { plan_delay_s: 1.5 },
            ]
        );
        assert!(f[0].to_string().starts_with("TUMBLE"));
        assert!(f[1].to_string().contains("4.50 m/s") && f[1].to_string().contains("crash"));
        let json = serde_json::to_value(f[2]).unwrap();
        assert_eq!(json["kind"], "wall_strike");
        assert_eq!(f[2].kind(), "wall_strike");
    }

    #[test]
    fn tilt_is_the_body_z_angle_from_vertical() {
        assert!((tilt_of(0.3, 0.0) - 0.3).abs() < 1e-12);
        assert!((tilt_of(0.0, -0.4) - 0.4).abs() < 1e-12);
        assert!((tilt_of(std::f64::consts::PI, 0.0) - std::f64::consts::PI).abs() < 1e-9);
    }
}
