//! The vehicle description and its loading from TOML.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The built-in vehicle: the seed paper's quadrotor.
pub const PAPER_VEHICLE_TOML: &str = include_str!("../../mission/vehicle-paper.toml");

/// Why a vehicle file was refused.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    #[error("cannot read vehicle file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("vehicle file is not valid TOML for a vehicle: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("vehicle field `{field}` = {value} is invalid: {why}")]
    Invalid {
        field: &'static str,
        value: f64,
        why: &'static str,
    },
}

/// Mass properties.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Body {
    /// Total mass, kg.
    pub mass: f64,
    /// Gravitational acceleration, m/s².
    pub gravity: f64,
    /// Mass of one motor pod, a point mass at distance `l` from the centre.
    pub motor_mass: f64,
    /// Principal inertia of the central body without the pods, kg·m².
    pub inertia_body: [f64; 3],
}

/// Arm-length range and the rate the planner may use.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    pub min: f64,
    pub max: f64,
    pub nominal: f64,
    pub rate_max: f64,
}

/// Motor and propeller constants.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Motor {
    pub speed_min_rpm: f64,
    pub speed_max_rpm: f64,
    /// Thrust constant: f = k_f·ω², ω in rad/s.
    pub k_f: f64,
    /// Drag-moment constant: τ = k_m·ω².
    pub k_m: f64,
    /// First-order lag of the motor speed, s.
    pub time_constant: f64,
}

/// Flight-envelope limits used by planner and MPC.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// |roll|, |pitch| bound, rad.
    pub tilt_max: f64,
    /// Per-MPC-step roll/pitch change as a fraction of `tilt_max`.
    pub tilt_step_fraction: f64,
    /// Per-MPC-step thrust change as a fraction of m·g.
    pub thrust_step_fraction_mg: f64,
    /// Per-axis speed bound (N, E, D), m/s.
    pub velocity_max: [f64; 3],
    /// Per-axis acceleration bound (N, E, D), m/s².
    pub acceleration_max: [f64; 3],
    pub yaw_rate_max: f64,
}

/// Arm servo constants of seed eq. 8: l̈ = a·l̇ + b·l + c·α.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Servo {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub angle_min: f64,
    pub angle_max: f64,
    pub angle_rate_max: f64,
}

/// How the real airframe differs from what a controller can know of it:
/// read only by a simulated plant, so that a perturbed vehicle file
/// (`mission/perturbed/`, issue 10 item 3) carries every model error the
/// plant flies. The planner and the controllers ignore it. All off by
/// default.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct PlantEffects {
    /// Added to the arm length the vehicle reports, m (a miscalibrated arm
    /// sensor: the controller builds B(l) and I(l) at the wrong length).
    pub arm_sensor_bias: f64,
    /// Constant wind, NED, m/s (the air's velocity). Non-zero turns the
    /// plant's drag model on with its default coefficients.
    pub wind: [f64; 3],
}

/// A morphing quadrotor: everything the planner, the MPC and the SITL need to
/// know about the airframe.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    pub body: Body,
    pub arm: Arm,
    pub motor: Motor,
    pub limits: Limits,
    pub servo: Servo,
    /// `[plant]`: model errors only a simulated plant applies.
    #[serde(default, skip_serializing_if = "PlantEffects::is_none")]
    pub plant: PlantEffects,
}

impl PlantEffects {
    /// Nothing set.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }
}

const RPM_TO_RAD_S: f64 = std::f64::consts::PI / 30.0;

impl Vehicle {
    /// The seed paper's vehicle (`mission/vehicle-paper.toml`, built in).
    pub fn paper() -> Self {
        Self::from_toml(PAPER_VEHICLE_TOML).expect("the built-in vehicle file is valid")
    }

    /// Parse and validate a vehicle from TOML text.
    pub fn from_toml(text: &str) -> Result<Self, VehicleError> {
        let v: Vehicle = toml::from_str(text)?;
        v.validate()?;
        Ok(v)
    }

    /// Load a vehicle file, or the built-in one when `path` is `None`.
    pub fn load(path: Option<&Path>) -> Result<Self, VehicleError> {
        match path {
            None => Ok(Self::paper()),
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|source| VehicleError::Io {
                    path: p.display().to_string(),
                    source,
                })?;
                Self::from_toml(&text)
            }
        }
    }

    fn validate(&self) -> Result<(), VehicleError> {
        fn positive(field: &'static str, value: f64) -> Result<(), VehicleError> {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(VehicleError::Invalid {
                    field,
                    value,
                    why: "must be a finite number > 0",
                })
            }
        }
        let b = &self.body;
        positive("body.mass", b.mass)?;
        positive("body.gravity", b.gravity)?;
        positive("body.motor_mass", b.motor_mass)?;
        for v in b.inertia_body {
            positive("body.inertia_body", v)?;
        }
        if 4.0 * b.motor_mass >= b.mass {
            return Err(VehicleError::Invalid {
                field: "body.motor_mass",
                value: b.motor_mass,
                why: "four pods must weigh less than the whole vehicle",
            });
        }
        let a = &self.arm;
        positive("arm.min", a.min)?;
        positive("arm.max", a.max)?;
        positive("arm.rate_max", a.rate_max)?;
        if a.min > a.max {
            return Err(VehicleError::Invalid {
                field: "arm.min",
                value: a.min,
                why: "must not exceed arm.max",
            });
        }
        if !(a.nominal >= a.min && a.nominal <= a.max) {
            return Err(VehicleError::Invalid {
                field: "arm.nominal",
                value: a.nominal,
                why: "must lie in [arm.min, arm.max]",
            });
        }
        let m = &self.motor;
        positive("motor.speed_min_rpm", m.speed_min_rpm)?;
        positive("motor.speed_max_rpm", m.speed_max_rpm)?;
        positive("motor.k_f", m.k_f)?;
        positive("motor.k_m", m.k_m)?;
        positive("motor.time_constant", m.time_constant)?;
        if m.speed_min_rpm >= m.speed_max_rpm {
            return Err(VehicleError::Invalid {
                field: "motor.speed_min_rpm",
                value: m.speed_min_rpm,
                why: "must be below motor.speed_max_rpm",
            });
        }
        let hover = self.hover_thrust();
        let (tmin, tmax) = self.thrust_range();
        if !(hover > tmin && hover < tmax) {
            return Err(VehicleError::Invalid {
                field: "motor.k_f",
                value: m.k_f,
                why: "the motors cannot hover this mass inside their speed range",
            });
        }
        let l = &self.limits;
        positive("limits.tilt_max", l.tilt_max)?;
        if l.tilt_max >= std::f64::consts::FRAC_PI_2 {
            return Err(VehicleError::Invalid {
                field: "limits.tilt_max",
                value: l.tilt_max,
                why: "must be below π/2",
            });
        }
        positive("limits.tilt_step_fraction", l.tilt_step_fraction)?;
        positive("limits.thrust_step_fraction_mg", l.thrust_step_fraction_mg)?;
        for v in l.velocity_max {
            positive("limits.velocity_max", v)?;
        }
        for v in l.acceleration_max {
            positive("limits.acceleration_max", v)?;
        }
        positive("limits.yaw_rate_max", l.yaw_rate_max)?;
        let s = &self.servo;
        if !(s.a.is_finite() && s.a < 0.0) {
            return Err(VehicleError::Invalid {
                field: "servo.a",
                value: s.a,
                why: "must be < 0 (damping)",
            });
        }
        if !(s.b.is_finite() && s.b < 0.0) {
            return Err(VehicleError::Invalid {
                field: "servo.b",
                value: s.b,
                why: "must be < 0 (stiffness)",
            });
        }
        positive("servo.c", s.c)?;
        positive("servo.angle_rate_max", s.angle_rate_max)?;
        if !(s.angle_min.is_finite() && s.angle_max.is_finite() && s.angle_min < s.angle_max) {
            return Err(VehicleError::Invalid {
                field: "servo.angle_min",
                value: s.angle_min,
                why: "must be finite and below servo.angle_max",
            });
        }
        let p = &self.plant;
        if !(p.arm_sensor_bias.is_finite() && p.arm_sensor_bias.abs() < a.min) {
            return Err(VehicleError::Invalid {
                field: "plant.arm_sensor_bias",
                value: p.arm_sensor_bias,
                why: "must be finite and smaller than arm.min",
            });
        }
        for w in p.wind {
            if !(w.is_finite() && w.abs() <= 30.0) {
                return Err(VehicleError::Invalid {
                    field: "plant.wind",
                    value: w,
                    why: "must be finite, |v| ≤ 30 m/s per axis",
                });
            }
        }
        let srv = crate::ArmServo::new(self);
        for (field, len) in [("arm.min", a.min), ("arm.max", a.max)] {
            let alpha = srv.static_angle(len);
            if alpha < s.angle_min - 1e-12 || alpha > s.angle_max + 1e-12 {
                return Err(VehicleError::Invalid {
                    field,
                    value: len,
                    why: "the servo angle range cannot hold this arm length",
                });
            }
        }
        Ok(())
    }

    /// m·g, N.
    pub fn weight(&self) -> f64 {
        self.body.mass * self.body.gravity
    }

    /// Motor speed limits in rad/s.
    pub fn speed_range(&self) -> (f64, f64) {
        (
            self.motor.speed_min_rpm * RPM_TO_RAD_S,
            self.motor.speed_max_rpm * RPM_TO_RAD_S,
        )
    }

    /// Squared motor speed limits, (rad/s)².
    pub fn speed_sq_range(&self) -> (f64, f64) {
        let (lo, hi) = self.speed_range();
        (lo * lo, hi * hi)
    }

    /// The thrust the four motors can really give, N (all at min / all at max).
    pub fn thrust_range(&self) -> (f64, f64) {
        let (lo, hi) = self.speed_sq_range();
        (4.0 * self.motor.k_f * lo, 4.0 * self.motor.k_f * hi)
    }

    /// Thrust to hover, N.
    pub fn hover_thrust(&self) -> f64 {
        self.weight()
    }

    /// Motor speed at hover (all four equal), rad/s.
    pub fn hover_speed(&self) -> f64 {
        (self.hover_thrust() / (4.0 * self.motor.k_f)).sqrt()
    }

    /// Inertia I(l): central body plus four point-mass pods at distance l.
    pub fn inertia(&self, l: f64) -> Matrix3<f64> {
        Matrix3::from_diagonal(&self.inertia_diag(l))
    }

    /// Diagonal of I(l).
    pub fn inertia_diag(&self, l: f64) -> Vector3<f64> {
        let [ix, iy, iz] = self.body.inertia_body;
        let ml2 = self.body.motor_mass * l * l;
        // Pods 2 and 4 lie on the y axis (roll inertia), 1 and 3 on x (pitch);
        // all four count for yaw.
        Vector3::new(ix + 2.0 * ml2, iy + 2.0 * ml2, iz + 4.0 * ml2)
    }

    /// İ(l, l̇) = dI/dl · l̇, the term that appears while the arms move.
    pub fn inertia_rate_diag(&self, l: f64, l_dot: f64) -> Vector3<f64> {
        let k = 4.0 * self.body.motor_mass * l * l_dot;
        Vector3::new(k, k, 2.0 * k)
    }

    /// The effectiveness matrix at arm length `l`.
    pub fn effectiveness(&self, l: f64) -> crate::Effectiveness {
        crate::Effectiveness::new(self, l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plant_effects_are_optional_checked_and_left_out_when_unset() {
        let v = Vehicle::paper();
        assert!(v.plant.is_none());
        assert!(!toml::to_string(&v).unwrap().contains("[plant]"));
        let text = format!("{PAPER_VEHICLE_TOML}\n[plant]\narm_sensor_bias = 0.005\n");
        let b = Vehicle::from_toml(&text).unwrap();
        assert_eq!(b.plant.arm_sensor_bias, 0.005);
        assert_eq!(b.plant.wind, [0.0; 3]);
        let bad = format!("{PAPER_VEHICLE_TOML}\n[plant]\nwind = [0.0, 1e9, 0.0]\n");
        let e = Vehicle::from_toml(&bad).unwrap_err().to_string();
        assert!(e.contains("plant.wind"), "{e}");
        let bad = format!("{PAPER_VEHICLE_TOML}\n[plant]\nwnd = [0.0, 1.0, 0.0]\n");
        assert!(Vehicle::from_toml(&bad).is_err());
    }

    #[test]
    fn paper_vehicle_hovers_mid_range_and_has_the_real_thrust_range() {
        let v = Vehicle::paper();
        let (lo, hi) = v.speed_sq_range();
        let w2 = v.hover_speed().powi(2);
        assert!((w2 - 0.5 * (lo + hi)).abs() / w2 < 1e-9);
        let (tmin, tmax) = v.thrust_range();
        assert!((tmin / v.weight() - 0.6008).abs() < 1e-3);
        assert!((tmax / v.weight() - 1.3992).abs() < 1e-3);
    }

    #[test]
    fn inertia_grows_with_arm_length_as_point_masses() {
        let v = Vehicle::paper();
        let a = v.inertia_diag(0.11);
        let b = v.inertia_diag(0.18);
        assert!(b.x > a.x && b.z > a.z);
        let d = 0.08 * (0.18f64.powi(2) - 0.11f64.powi(2));
        assert!((b.x - a.x - 2.0 * d).abs() < 1e-12);
        assert!((b.z - a.z - 4.0 * d).abs() < 1e-12);
        // İ is the derivative of I along l.
        let h = 1e-6;
        let num = (v.inertia_diag(0.15 + h) - v.inertia_diag(0.15 - h)) / (2.0 * h);
        let ana = v.inertia_rate_diag(0.15, 1.0);
        assert!((num - ana).norm() < 1e-8);
    }

    #[test]
    fn bad_vehicle_files_are_refused_with_the_field() {
        let text = PAPER_VEHICLE_TOML.replace("mass = 1.6 ", "mass = -1.6 ");
        let err = Vehicle::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("body.mass"), "{err}");
        let text = PAPER_VEHICLE_TOML.replace("nominal = 0.18", "nominal = 0.30");
        let err = Vehicle::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("arm.nominal"), "{err}");
        let text = PAPER_VEHICLE_TOML.replace("k_f = 2.2472937137027495e-5", "k_f = 1e-6");
        let err = Vehicle::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("cannot hover"), "{err}");
        assert!(Vehicle::from_toml("nonsense = [").is_err());
    }
}
