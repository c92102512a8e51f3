//! Switches of the plant: integration step, seed, optional effects and
//! disturbances. Serde so a scenario can keep them in a file; every field has
//! a default, and every optional effect is off by default.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Why a plant configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantConfigError {
    #[error("plant field `{field}` = {value} is invalid: {why}")]
    Invalid {
        field: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error("wind acts through the drag model: enable `drag` too")]
    WindWithoutDrag,
}

/// Everything about the plant that is not the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Fixed RK4 step, s (default 1 ms).
    pub dt: f64,
    /// Seed of every random draw (noise, gusts), so a run is reproducible.
    pub seed: u64,
    /// Ground contact at z = 0 (NED down = 0). Off: free space.
    pub ground: bool,
    /// What touch-down counts as a crash (a crashed vehicle stays down).
    pub crash: CrashLimits,
    pub drag: DragConfig,
    pub wind: WindConfig,
    pub motor_noise: MotorNoiseConfig,
    pub measurement_noise: MeasurementNoiseConfig,
    /// Noise added to the true state itself (off by default).
    pub state_noise: StateNoiseConfig,
    /// Position disturbance of seed §4.3 (none by default).
    pub disturbance: Option<DisturbanceConfig>,
    /// A motor that stops at a given time (none by default).
    pub motor_failure: Option<MotorFailure>,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            dt: 1e-3,
            seed: 0,
            ground: true,
            crash: CrashLimits::default(),
            drag: DragConfig::default(),
            wind: WindConfig::default(),
            motor_noise: MotorNoiseConfig::default(),
            measurement_noise: MeasurementNoiseConfig::default(),
            state_noise: StateNoiseConfig::default(),
            disturbance: None,
            motor_failure: None,
        }
    }
}

/// A touch-down faster than `speed` or more tilted than `tilt` is a crash:
/// the vehicle stays where and as it hit, and never lifts off again.
/// Defaults: 1 m/s, 45° (issue 10's "no crash" bounds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CrashLimits {
    /// Impact speed, m/s (norm of the velocity at contact).
    pub speed: f64,
    /// Tilt at contact, rad (angle of the body's z axis from the vertical).
    pub tilt: f64,
}

impl Default for CrashLimits {
    fn default() -> Self {
        Self {
            speed: 1.0,
            tilt: std::f64::consts::FRAC_PI_4,
        }
    }
}

/// Linear drag of the body and of the rotors (blade flapping), off by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DragConfig {
    pub enabled: bool,
    /// Body drag per body axis (FRD), N per m/s of airspeed.
    pub body: [f64; 3],
    /// Rotor drag, N per m/s of in-plane airspeed at the rotor, per rotor at
    /// hover speed (scales with rotor speed). It acts at the rotor, so it
    /// also gives a moment that grows with the arm length.
    pub rotor: f64,
}

impl Default for DragConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            body: [0.10, 0.10, 0.20],
            rotor: 0.03,
        }
    }
}

/// Constant wind plus gusts (first-order Gauss–Markov per axis), off by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindConfig {
    pub enabled: bool,
    /// Mean wind, NED, m/s (the air's velocity).
    pub velocity: [f64; 3],
    /// Gust standard deviation per axis, m/s.
    pub gust_std: [f64; 3],
    /// Gust correlation time, s.
    pub gust_time_constant: f64,
}

impl Default for WindConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            velocity: [0.0; 3],
            gust_std: [0.0; 3],
            gust_time_constant: 1.0,
        }
    }
}

/// Zero-mean Gaussian noise on each motor's speed command, every step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotorNoiseConfig {
    pub enabled: bool,
    /// Standard deviation, rad/s.
    pub std: f64,
}

impl Default for MotorNoiseConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            std: 5.0,
        }
    }
}

/// The seed's "random noise of 0.01×rand(1)" (§4.2.1), on what the vehicle
/// reports ([`crate::Plant::measured`]), not on the true state: position
/// (m) and roll, pitch, yaw (rad) each get `amplitude·u`, u drawn afresh every
/// physics step. By default u is uniform in [−½, ½): the seed's noise read as
/// zero-mean (INTERFACES.md §1). `centered = false` keeps MATLAB's one-sided
/// `rand(1)` in [0, 1), whose mean amplitude/2 is a sensor bias (0.005 rad
/// for the seed's 0.01) that no controller can see.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeasurementNoiseConfig {
    /// 0 (default) disables it; `morphlink sim` uses the seed's 0.01.
    pub amplitude: f64,
    /// Zero-mean (default true) or one-sided [0, amplitude).
    pub centered: bool,
}

impl Default for MeasurementNoiseConfig {
    fn default() -> Self {
        Self {
            amplitude: 0.0,
            centered: true,
        }
    }
}

/// The seed's "random noise of 0.01×rand(1) added to the morphing
/// quadrotor" read as process noise: every `interval` seconds the TRUE
/// position (m) and roll, pitch, yaw (rad) are each displaced by
/// `amplitude·u`, u uniform in [−½, ½) (default, `centered`) or in [0, 1)
/// (the one-sided reading), and the
/// dynamics go on from the displaced state. Unlike
/// [`MeasurementNoiseConfig`] the vehicle really is where the noise puts it,
/// so what it reports (and a controller feeds back) is the truth.
/// Velocities and body rates are not displaced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StateNoiseConfig {
    /// 0 (default) disables it.
    pub amplitude: f64,
    /// Zero-mean (default true) or one-sided [0, amplitude).
    pub centered: bool,
    /// Seconds between draws, a whole number of plant steps (rounded, at
    /// least one).
    pub interval: f64,
}

impl Default for StateNoiseConfig {
    fn default() -> Self {
        Self {
            amplitude: 0.0,
            centered: true,
            interval: 0.004,
        }
    }
}

/// A position disturbance (seed §4.3): the true position is displaced by
/// `offset` at `time`; a burst (`duration` set) displaces it back by
/// −`offset` after `duration` (the seed's "bidirectional burst"). With
/// `near`, `time` is the earliest moment and the burst waits for the
/// vehicle to come near a point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// s of simulated time.
    pub time: f64,
    /// NED displacement, m.
    pub offset: [f64; 3],
    #[serde(default)]
    pub duration: Option<f64>,
    /// Fire only once the true position is within `radius` of `point`
    /// (e.g. just before a corridor entrance: a plant that does not know
    /// the plan cannot time a burst by it).
    #[serde(default)]
    pub near: Option<NearTrigger>,
}

/// Where a [`DisturbanceConfig`] waits for the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NearTrigger {
    /// NED, m.
    pub point: [f64; 3],
    /// m, > 0.
    pub radius: f64,
}

/// Motor `motor` (1–4) stops at `time` and stays stopped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorFailure {
    pub motor: usize,
    pub time: f64,
}

impl DisturbanceConfig {
    /// A displacement by `offset` at `time`, no return, no trigger.
    pub fn at(time: f64, offset: [f64; 3]) -> Self {
        Self {
            time,
            offset,
            duration: None,
            near: None,
        }
    }

    pub fn offset(&self) -> Vector3<f64> {
        Vector3::from(self.offset)
    }
}

/// Which way a burst pushes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BurstDirection {
    Up,
    /// Horizontal, across the leg being flown (to its right): only who
    /// knows the plan can resolve it.
    Side,
    /// A unit NED vector.
    Ned(Vector3<f64>),
}

/// A burst as the command lines write it, `AMP@T[:DIR]`: AMP metres at T
/// seconds, DIR `up` (default), `side` or an NED vector `n,e,d`
/// (normalised).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BurstSpec {
    pub amplitude: f64,
    pub time: f64,
    pub direction: BurstDirection,
}

impl BurstSpec {
    /// `None` when `spec` is not of that form.
    pub fn parse(spec: &str) -> Option<Self> {
        let (head, dir) = match spec.split_once(':') {
            Some((h, d)) => (h, Some(d.trim())),
            None => (spec, None),
        };
        let (a, t) = head.split_once('@')?;
        let amplitude: f64 = a.trim().parse().ok()?;
        let time: f64 = t.trim().parse().ok()?;
        if !amplitude.is_finite() || !time.is_finite() || time < 0.0 {
            return None;
        }
        let direction = match dir {
            None | Some("up") => BurstDirection::Up,
            Some("side") => BurstDirection::Side,
            Some(v) => {
                let c: Vec<f64> = v
                    .split(',')
                    .map(|x| x.trim().parse::<f64>())
                    .collect::<Result<_, _>>()
                    .ok()?;
                let [n, e, d] = c[..] else {
                    return None;
                };
                let u = Vector3::new(n, e, d);
                let norm = u.norm();
                if !(norm.is_finite() && norm > 1e-9) {
                    return None;
                }
                BurstDirection::Ned(u / norm)
            }
        };
        Some(Self {
            amplitude,
            time,
            direction,
        })
    }

    /// The plant's disturbance; `side` is pushed along `across` (a unit
    /// horizontal vector) and is `None` without it.
    pub fn to_disturbance(&self, across: Option<Vector3<f64>>) -> Option<DisturbanceConfig> {
        let u = match self.direction {
            BurstDirection::Up => Vector3::new(0.0, 0.0, -1.0),
            BurstDirection::Ned(u) => u,
            BurstDirection::Side => across?,
        };
        Some(DisturbanceConfig::at(
            self.time,
            (u * self.amplitude).into(),
        ))
    }
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    why: &'static str,
) -> Result<(), PlantConfigError> {
    if ok {
        Ok(())
    } else {
        Err(PlantConfigError::Invalid { field, value, why })
    }
}

fn nonneg(field: &'static str, v: f64) -> Result<(), PlantConfigError> {
    check(
        field,
        v,
        v.is_finite() && v >= 0.0,
        "must be a finite number ≥ 0",
    )
}

impl PlantConfig {
    /// The seed's noise as zero-mean (`true`, the default) or one-sided
    /// (`false`, `--noise-bias`), for both the measurement and the state
    /// noise.
    pub fn set_noise_centered(&mut self, centered: bool) {
        self.measurement_noise.centered = centered;
        self.state_noise.centered = centered;
    }

    /// Refuse numbers the integrator cannot use.
    pub fn validate(&self) -> Result<(), PlantConfigError> {
        check(
            "dt",
            self.dt,
            self.dt.is_finite() && self.dt > 0.0 && self.dt <= 0.01,
            "must be in (0, 0.01] s",
        )?;
        check(
            "crash.speed",
            self.crash.speed,
            self.crash.speed.is_finite() && self.crash.speed > 0.0,
            "must be a finite number > 0",
        )?;
        check(
            "crash.tilt",
            self.crash.tilt,
            self.crash.tilt.is_finite() && self.crash.tilt > 0.0,
            "must be a finite number > 0",
        )?;
        for v in self.drag.body {
            nonneg("drag.body", v)?;
        }
        nonneg("drag.rotor", self.drag.rotor)?;
        for v in self.wind.velocity {
            check("wind.velocity", v, v.is_finite(), "must be finite")?;
        }
        for v in self.wind.gust_std {
            nonneg("wind.gust_std", v)?;
        }
        check(
            "wind.gust_time_constant",
            self.wind.gust_time_constant,
            self.wind.gust_time_constant.is_finite() && self.wind.gust_time_constant > 0.0,
            "must be a finite number > 0",
        )?;
        if self.wind.enabled && !self.drag.enabled {
            return Err(PlantConfigError::WindWithoutDrag);
        }
        nonneg("motor_noise.std", self.motor_noise.std)?;
        nonneg(
            "measurement_noise.amplitude",
            self.measurement_noise.amplitude,
        )?;
        nonneg("state_noise.amplitude", self.state_noise.amplitude)?;
        check(
            "state_noise.interval",
            self.state_noise.interval,
            self.state_noise.interval.is_finite() && self.state_noise.interval > 0.0,
            "must be a finite number > 0",
        )?;
        if let Some(d) = &self.disturbance {
            nonneg("disturbance.time", d.time)?;
            for v in d.offset {
                check("disturbance.offset", v, v.is_finite(), "must be finite")?;
            }
            if let Some(n) = d.near {
                for v in n.point {
                    check("disturbance.near.point", v, v.is_finite(), "must be finite")?;
                }
                check(
                    "disturbance.near.radius",
                    n.radius,
                    n.radius.is_finite() && n.radius > 0.0,
                    "must be a finite number > 0",
                )?;
            }
            if let Some(dur) = d.duration {
                check(
                    "disturbance.duration",
                    dur,
                    dur.is_finite() && dur > 0.0,
                    "must be a finite number > 0",
                )?;
            }
        }
        if let Some(f) = &self.motor_failure {
            check(
                "motor_failure.motor",
                f.motor as f64,
                (1..=4).contains(&f.motor),
                "must be 1, 2, 3 or 4",
            )?;
            nonneg("motor_failure.time", f.time)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_everything_optional_is_off() {
        let c = PlantConfig::default();
        c.validate().unwrap();
        assert!(!c.drag.enabled && !c.wind.enabled && !c.motor_noise.enabled);
        assert_eq!(c.measurement_noise.amplitude, 0.0);
        // The seed's noise is read as zero-mean unless told otherwise.
        assert!(c.measurement_noise.centered && c.state_noise.centered);
        assert!(c.disturbance.is_none() && c.motor_failure.is_none());
        assert_eq!(c.dt, 1e-3);
    }

    #[test]
    fn config_round_trips_through_json_and_partial_files_fill_defaults() {
        let c: PlantConfig = serde_json::from_str(
            r#"{"seed": 7, "measurement_noise": {"amplitude": 0.01},
                "disturbance": {"time": 3.0, "offset": [0.1, 0, 0], "duration": 0.05}}"#,
        )
        .unwrap();
        assert_eq!(c.seed, 7);
        assert_eq!(c.dt, 1e-3);
        assert_eq!(c.disturbance.as_ref().unwrap().duration, Some(0.05));
        let back: PlantConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        assert!(serde_json::from_str::<PlantConfig>(r#"{"dtt": 1}"#).is_err());
    }

    #[test]
    fn bad_numbers_are_refused_with_the_field() {
        let c = PlantConfig {
            dt: 0.0,
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("dt"));
        let mut c = PlantConfig::default();
        c.wind.enabled = true;
        assert_eq!(c.validate().unwrap_err(), PlantConfigError::WindWithoutDrag);
        let c = PlantConfig {
            motor_failure: Some(MotorFailure {
                motor: 5,
                time: 1.0,
            }),
            ..Default::default()
        };
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("motor_failure.motor"));
        let mut c = PlantConfig::default();
        c.measurement_noise.amplitude = f64::NAN;
        assert!(c.validate().is_err());
    }
}
