//! The nonlinear 6-DOF plant of the morphing quadrotor, integrated at a fixed
//! step: RK4 for the body and motors, the arm's linear servo solved exactly.
//!
//! Equations (NED world, FRD body, thrust along −z_body), seed eqs. 1, 4 and 8
//! without the small-angle shortcuts:
//!
//! ```text
//! m·v̇   = m·g·e3 − T·R·e3 + F_drag                (eq. 1, R from the quaternion)
//! q̇     = ½ q ⊗ (0, ω)
//! I(l)·ω̇ = τ − ω × I(l)·ω − İ(l, l̇)·ω + τ_drag    (eq. 4, plus İω while the arms move)
//! l̈     = a·l̇ + b·l + c·α                         (eq. 8, hard stops at [l_min, l_max])
//! τ_m·ω̇ᵢ = ω_cmd,i − ωᵢ                           (motor lag)
//! [T, τ] = B(l)·[ω₁², …, ω₄²]                       (from `morphlink-vehicle`)
//! ```
//!
//! The vehicle's physics (I(l), İ, B(l), servo) is the one copy in
//! `morphlink-vehicle`; this module only integrates it.
//!
//! Held constant over one step (zero-order hold, as a flight controller's
//! outputs are): the motor speed commands, the servo angle (after its
//! slew-rate limit), the wind.
//!
//! The arm is linear, does not depend on the body and sees a held servo
//! angle, so over a step it is solved exactly (the 2×2 matrix exponential of
//! eq. 8, fixed once the step is); RK4 integrates the body and the motor lag
//! together, taking the arm's exact values at its stage times t, t + h/2 and
//! t + h (the two stages at t + h/2 share one I(l)). The motors stay in the
//! RK4 stages: with their exact solution instead, a motor transient costs
//! the body an order of magnitude more accuracy (Simpson's rule on the
//! thrust's fast exponential), which the consistent RK4 stages cancel.
mod disturbance;
mod dynamics;
mod ground;
mod integrator;
mod noise;
mod state;

pub use dynamics::rotor_positions;
pub use ground::Touchdown;
pub use state::{ActuatorCommand, PlantState};

use crate::config::{PlantConfig, PlantConfigError};
use integrator::{ArmFlow, Hold, MotorStages};
use morphlink_vehicle::{ArmServo, Vehicle};
use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Why a plant could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error(transparent)]
    Config(#[from] PlantConfigError),
    #[error("initial state field `{0}` is not finite")]
    NotFinite(&'static str),
}

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Plant {
    vehicle: Vehicle,
    servo: ArmServo,
    cfg: PlantConfig,
    state: PlantState,
    steps: u64,
    motor_cmd: [f64; 4],
    servo_cmd: f64,
    failed: [bool; 4],
    rng: ChaCha8Rng,
    gust: Vector3<f64>,
    /// Per-step draw of the measurement noise: position then roll, pitch, yaw.
    noise: [f64; 6],
    disturbance_offset: Vector3<f64>,
    disturbance_stage: u8,
    /// When the disturbance fired (its `time`, or later with `near`).
    disturbance_fired: Option<f64>,
    /// Touch-downs since the start, the latest, and the crash (if any):
    /// after a crash the vehicle stays down.
    touchdowns: u64,
    last_touchdown: Option<Touchdown>,
    crash: Option<Touchdown>,
    hover_speed: f64,
    /// The arm's exact flow over half a step and a whole one.
    half_step: ArmFlow,
    full_step: ArmFlow,
    motor_stages: MotorStages,
}

impl Plant {
    /// At rest on the ground at the origin, arm at its nominal length, motors
    /// stopped, servo holding the nominal arm.
    ///
    /// # Panics
    /// If `cfg` is invalid; use [`Plant::try_new`] for untrusted configs.
    pub fn new(vehicle: Vehicle, cfg: PlantConfig) -> Self {
        Self::try_new(vehicle, cfg).expect("valid plant configuration")
    }

    /// [`Plant::new`] with the configuration checked.
    pub fn try_new(vehicle: Vehicle, cfg: PlantConfig) -> Result<Self, PlantError> {
        let arm = vehicle.arm.nominal;
        let servo = ArmServo::new(&vehicle);
        let s = PlantState {
            t: 0.0,
            pos: Vector3::zeros(),
            vel: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rate: Vector3::zeros(),
            arm,
            arm_rate: 0.0,
            servo_angle: servo.static_angle(arm),
            motor_speed: [0.0; 4],
            on_ground: cfg.ground,
        };
        Self::try_with_state(vehicle, cfg, s)
    }

    /// Start from a given state (e.g. [`Plant::hover_state`]). The commands
    /// held until the first [`Plant::step`] are the state's own motor speeds
    /// and servo angle.
    ///
    /// # Panics
    /// If `cfg` or `s` is invalid; use [`Plant::try_with_state`].
    pub fn with_state(vehicle: Vehicle, cfg: PlantConfig, s: PlantState) -> Self {
        Self::try_with_state(vehicle, cfg, s).expect("valid plant configuration and state")
    }

    /// [`Plant::with_state`] with configuration and state checked.
    pub fn try_with_state(
        vehicle: Vehicle,
        mut cfg: PlantConfig,
        mut s: PlantState,
    ) -> Result<Self, PlantError> {
        // The vehicle file's model errors (`[plant]`): its wind adds to the
        // configured one and blows through the drag model.
        let wind = Vector3::from(vehicle.plant.wind);
        if wind != Vector3::zeros() {
            cfg.wind.enabled = true;
            cfg.drag.enabled = true;
            cfg.wind.velocity = (Vector3::from(cfg.wind.velocity) + wind).into();
        }
        cfg.validate()?;
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(s.pos.as_slice()) {
            return Err(PlantError::NotFinite("pos"));
        }
        if !finite(s.vel.as_slice()) {
            return Err(PlantError::NotFinite("vel"));
        }
        if !finite(s.attitude.coords.as_slice()) {
            return Err(PlantError::NotFinite("attitude"));
        }
        if !finite(s.body_rate.as_slice()) {
            return Err(PlantError::NotFinite("body_rate"));
        }
        if !finite(&[s.t, s.arm, s.arm_rate, s.servo_angle]) {
            return Err(PlantError::NotFinite("t/arm/arm_rate/servo_angle"));
        }
        if !finite(&s.motor_speed) {
            return Err(PlantError::NotFinite("motor_speed"));
        }
        let servo = ArmServo::new(&vehicle);
        s.arm = s.arm.clamp(vehicle.arm.min, vehicle.arm.max);
        s.servo_angle = s.servo_angle.clamp(servo.angle_min, servo.angle_max);
        if cfg.ground && s.pos.z >= 0.0 {
            s.pos.z = 0.0;
        }
        if !cfg.ground {
            s.on_ground = false;
        }
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let steps = (s.t / cfg.dt).round() as u64;
        let hover_speed = vehicle.hover_speed();
        let half_step = ArmFlow::new(&servo, 0.5 * cfg.dt);
        let full_step = ArmFlow::new(&servo, cfg.dt);
        let motor_stages = MotorStages::new(cfg.dt, vehicle.motor.time_constant);
        Ok(Self {
            servo,
            motor_cmd: s.motor_speed,
            servo_cmd: s.servo_angle,
            vehicle,
            cfg,
            state: s,
            steps,
            failed: [false; 4],
            rng,
            gust: Vector3::zeros(),
            noise: [0.0; 6],
            disturbance_offset: Vector3::zeros(),
            disturbance_stage: 0,
            disturbance_fired: None,
            touchdowns: 0,
            last_touchdown: None,
            crash: None,
            hover_speed,
            half_step,
            full_step,
            motor_stages,
        })
    }

    /// Trim: hovering at `pos` with arm length `arm`, all motors at hover
    /// speed, servo at the angle that holds `arm`, level, yaw 0. On the ground
    /// (z ≥ 0) the vehicle is marked as resting there.
    pub fn hover_state(vehicle: &Vehicle, pos: Vector3<f64>, arm: f64) -> PlantState {
        let arm = arm.clamp(vehicle.arm.min, vehicle.arm.max);
        PlantState {
            t: 0.0,
            pos,
            vel: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rate: Vector3::zeros(),
            arm,
            arm_rate: 0.0,
            servo_angle: ArmServo::new(vehicle).static_angle(arm),
            motor_speed: [vehicle.hover_speed(); 4],
            on_ground: pos.z >= 0.0,
        }
    }

    pub fn state(&self) -> &PlantState {
        &self.state
    }

    pub fn time(&self) -> f64 {
        self.state.t
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// Physics steps taken since t = 0.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Run whole steps for `duration` seconds with `cmd` held.
    pub fn advance(&mut self, cmd: &ActuatorCommand, duration: f64) {
        if !(duration.is_finite() && duration > 0.0) {
            return;
        }
        let n = (duration / self.cfg.dt + 1e-9).floor() as u64;
        for _ in 0..n {
            self.step(cmd);
        }
    }

    /// One fixed step of `cfg.dt`.
    pub fn step(&mut self, cmd: &ActuatorCommand) {
        let dt = self.cfg.dt;
        self.scheduled_events();
        let (w_lo, w_hi) = self.vehicle.speed_range();
        for i in 0..4 {
            let c = cmd.motor_speed[i];
            if c.is_finite() {
                self.motor_cmd[i] = if c <= 0.0 { 0.0 } else { c.clamp(w_lo, w_hi) };
            }
        }
        if cmd.servo_angle.is_finite() {
            self.servo_cmd = cmd
                .servo_angle
                .clamp(self.servo.angle_min, self.servo.angle_max);
        }
        let mut motor_cmd = self.motor_cmd;
        if self.cfg.motor_noise.enabled && self.cfg.motor_noise.std > 0.0 {
            for c in motor_cmd.iter_mut() {
                if *c > 0.0 {
                    let n = self.gaussian() * self.cfg.motor_noise.std;
                    *c = (*c + n).clamp(w_lo, w_hi);
                }
            }
        }
        for (c, failed) in motor_cmd.iter_mut().zip(self.failed) {
            if failed {
                *c = 0.0;
            }
        }
        let servo_angle = self.servo.slew(self.state.servo_angle, self.servo_cmd, dt);
        let wind = self.wind_step(dt);
        let hold = Hold {
            motor_cmd,
            servo_angle,
            wind,
        };

        // Two copies of the step: the drag-free one has no call in its
        // stages, so nothing is spilled around one.
        let x = self.pack();
        let next = if self.cfg.drag.enabled {
            self.rk4::<true>(&x, &hold, dt)
        } else {
            self.rk4::<false>(&x, &hold, dt)
        };

        self.steps += 1;
        self.unpack(&next, servo_angle);
        self.state.t = self.steps as f64 * dt;
        self.state_noise_step();
        self.contact();
        self.draw_measurement_noise();
    }
}

#[cfg(test)]
mod tests;
