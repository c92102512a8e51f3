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

use crate::config::{PlantConfig, PlantConfigError};
use morphlink_vehicle::{frames, ArmServo, Vehicle};
use nalgebra::{Matrix2, Matrix3, Quaternion, UnitQuaternion, Vector2, Vector3, Vector4};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What the flight controller's outputs ask of the actuators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorCommand {
    /// Commanded motor speeds, rad/s. A value ≤ 0 stops the motor (disarmed,
    /// failed); any other value is clamped into the vehicle's speed range.
    /// Non-finite values keep the previous command.
    pub motor_speed: [f64; 4],
    /// Commanded servo angle, rad; clamped to the servo's angle range and
    /// slew-limited. Non-finite keeps the previous command.
    pub servo_angle: f64,
}

impl ActuatorCommand {
    /// All motors stopped, servo holding arm length `arm`.
    pub fn stopped(vehicle: &Vehicle, arm: f64) -> Self {
        Self {
            motor_speed: [0.0; 4],
            servo_angle: ArmServo::new(vehicle).static_angle(arm),
        }
    }

    /// All motors at hover speed, servo holding arm length `arm`.
    pub fn hover(vehicle: &Vehicle, arm: f64) -> Self {
        Self {
            motor_speed: [vehicle.hover_speed(); 4],
            servo_angle: ArmServo::new(vehicle).static_angle(arm),
        }
    }
}

/// The plant's true state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// Simulated time, s.
    pub t: f64,
    /// Position, local NED, m.
    pub pos: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub vel: Vector3<f64>,
    /// Body (FRD) → world (NED).
    pub attitude: UnitQuaternion<f64>,
    /// Body rates p, q, r, rad/s.
    pub body_rate: Vector3<f64>,
    /// Arm length, m (what the vehicle measures and reports).
    pub arm: f64,
    /// Arm rate, m/s.
    pub arm_rate: f64,
    /// Servo angle actually reached (after the slew limit), rad.
    pub servo_angle: f64,
    /// Motor speeds, rad/s.
    pub motor_speed: [f64; 4],
    /// Resting on the ground (held by it; no falling through z = 0).
    pub on_ground: bool,
}

impl PlantState {
    /// ZYX Euler angles (roll, pitch, yaw), rad.
    pub fn euler(&self) -> (f64, f64, f64) {
        frames::euler_from_rotation(self.attitude.to_rotation_matrix().matrix())
    }

    /// Angle of the body's z axis from the vertical, rad (0 level, π upside down).
    pub fn tilt(&self) -> f64 {
        let z = self.attitude * Vector3::z();
        z.z.clamp(-1.0, 1.0).acos()
    }
}

/// One touch-down on the ground, as it hit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Touchdown {
    /// Simulated time, s.
    pub t: f64,
    /// Impact speed (norm of the velocity), m/s.
    pub speed: f64,
    /// Its vertical part, m/s (down positive).
    pub vertical_speed: f64,
    /// Tilt, roll, pitch at contact, rad.
    pub tilt: f64,
    pub roll: f64,
    pub pitch: f64,
    /// Beyond the configured [`crate::config::CrashLimits`].
    pub crashed: bool,
}

/// Why a plant could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    #[error(transparent)]
    Config(#[from] PlantConfigError),
    #[error("initial state field `{0}` is not finite")]
    NotFinite(&'static str),
}

// Integrated state: pos 0..3, vel 3..6, quaternion (w, i, j, k) 6..10,
// body rate 10..13, arm 13, arm rate 14, motor speeds 15..19. Plain arrays:
// RK4's stage sums are then loops the compiler vectorises, with no
// temporaries to zero.
const N: usize = 19;
type X = [f64; N];
const POS: usize = 0;
const VEL: usize = 3;
const QUAT: usize = 6;
const RATE: usize = 10;
const ARM: usize = 13;
const ARM_RATE: usize = 14;
const MOTOR: usize = 15;
/// The body's part of the state, x[0..13]: position, velocity, attitude,
/// rates (same indices).
const BODY: usize = 13;
type Body = [f64; BODY];

/// The exact solution of the arm's linear dynamics (seed eq. 8) over a
/// fraction of the step with the servo angle held.
#[derive(Debug, Clone, Copy)]
struct ArmFlow {
    /// (l, l̇)(t) = `phi`·(l, l̇)(0) + `gamma`·α.
    phi: Matrix2<f64>,
    gamma: Vector2<f64>,
}

impl ArmFlow {
    /// Over `t` seconds.
    fn new(servo: &ArmServo, t: f64) -> Self {
        // e^(M t) of the augmented system d/dt (l, l̇, α) = M·(l, l̇, α) with
        // α held gives Φ and Γ at once.
        #[rustfmt::skip]
        let m = Matrix3::new(
            0.0,     1.0,     0.0,
            servo.b, servo.a, servo.c,
            0.0,     0.0,     0.0,
        );
        let e = (m * t).exp();
        Self {
            phi: e.fixed_view::<2, 2>(0, 0).into_owned(),
            gamma: e.fixed_view::<2, 1>(0, 2).into_owned(),
        }
    }

    fn arm(&self, l: f64, l_dot: f64, angle: f64) -> (f64, f64) {
        let y = self.phi * Vector2::new(l, l_dot) + self.gamma * angle;
        (y.x, y.y)
    }
}

/// RK4 on the motor lag τ_m·ω̇ = ω_cmd − ω with the command held, in closed
/// form: with e = ω − ω_cmd at the start of the step and z = h/τ_m, stage s
/// is at ω_cmd + e·`stage[s − 2]` and the step ends at ω_cmd + e·`step`
/// (1 − z + z²/2 − z³/6 + z⁴/24, RK4's polynomial for e^(−z)). The same
/// numbers as RK4's stages, without their per-stage arithmetic.
#[derive(Debug, Clone, Copy)]
struct MotorStages {
    stage: [f64; 3],
    step: f64,
}

impl MotorStages {
    fn new(dt: f64, time_constant: f64) -> Self {
        let z = dt / time_constant;
        let r2 = 1.0 - 0.5 * z;
        let r3 = 1.0 - 0.5 * z * r2;
        let r4 = 1.0 - z * r3;
        Self {
            stage: [r2, r3, r4],
            step: 1.0 - z / 6.0 * (1.0 + 2.0 * (r2 + r3) + r4),
        }
    }
}

/// What the body's derivative takes from the actuators at one stage time.
/// Euler's equations are divided through by I(l) here, once, rather than at
/// each use: per body axis ω̇_x = τ_x/I_x − (I_z − I_y)/I_x·ω_y·ω_z − İ_x/I_x·ω_x.
#[derive(Clone, Copy)]
struct StageInput {
    /// Arm length within the stops, for the drag model.
    arm: f64,
    motor_speed: [f64; 4],
    /// T/m, m/s².
    thrust_per_mass: f64,
    /// τ/I per axis.
    torque_per_inertia: [f64; 3],
    /// (I_z − I_y)/I_x, (I_x − I_z)/I_y, (I_y − I_x)/I_z.
    gyro: [f64; 3],
    /// İ/I per axis.
    inertia_rate_per_inertia: [f64; 3],
    /// 1/I per axis, for the drag moment.
    inv_inertia: [f64; 3],
}

/// Inputs held over one step.
#[derive(Clone, Copy)]
struct Hold {
    motor_cmd: [f64; 4],
    servo_angle: f64,
    wind: Vector3<f64>,
}

/// B(l)·[ω₁², …, ω₄²] = [T, τx, τy, τz], the rows of
/// `Effectiveness::matrix` without its zero entries (the unit test
/// `wrench_is_the_effectiveness_matrix` holds it to the vehicle crate's).
#[inline(always)]
fn wrench(k_f: f64, k_m: f64, l: f64, w: &[f64; 4]) -> (f64, Vector3<f64>) {
    let [a, b, c, d] = w.map(|s| s * s);
    let fl = k_f * l;
    let thrust = k_f * ((a + b) + (c + d));
    (
        thrust,
        Vector3::new(fl * (d - b), fl * (a - c), k_m * ((a + c) - (b + d))),
    )
}

/// Rotor positions in the body frame at arm length `l` ("+" frame: 1 front,
/// 2 right, 3 back, 4 left).
pub fn rotor_positions(l: f64) -> [Vector3<f64>; 4] {
    [
        Vector3::new(l, 0.0, 0.0),
        Vector3::new(0.0, l, 0.0),
        Vector3::new(-l, 0.0, 0.0),
        Vector3::new(0.0, -l, 0.0),
    ]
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

    /// The state as the vehicle reports it: the true state plus the
    /// configured measurement noise on position and roll/pitch/yaw (the
    /// draw of the latest step) and the vehicle file's arm-sensor bias.
    /// Without either this is the true state.
    pub fn measured(&self) -> PlantState {
        let mut s = self.state;
        s.arm += self.vehicle.plant.arm_sensor_bias;
        if self.cfg.measurement_noise.amplitude > 0.0 {
            let n = &self.noise;
            s.pos += Vector3::new(n[0], n[1], n[2]);
            let (r, p, y) = s.euler();
            s.attitude = UnitQuaternion::from_euler_angles(r + n[3], p + n[4], y + n[5]);
        }
        s
    }

    /// When the configured disturbance fired, s (`None`: not yet).
    pub fn disturbance_time(&self) -> Option<f64> {
        self.disturbance_fired
    }

    /// Total position displacement injected by disturbances so far, m.
    pub fn disturbance_offset(&self) -> Vector3<f64> {
        self.disturbance_offset
    }

    /// Touch-downs since the start (take-offs and landings included).
    pub fn touchdowns(&self) -> u64 {
        self.touchdowns
    }

    /// The latest touch-down, as it hit.
    pub fn last_touchdown(&self) -> Option<Touchdown> {
        self.last_touchdown
    }

    /// The crash, if a touch-down exceeded the crash limits: the vehicle
    /// has stayed where and as it hit since.
    pub fn crash(&self) -> Option<Touchdown> {
        self.crash
    }

    /// Displace the true position now (seed §4.3's burst, applied by hand).
    /// A vehicle resting on the ground is not pushed into it; a crashed one
    /// is not moved at all.
    pub fn apply_position_disturbance(&mut self, offset: Vector3<f64>) {
        if !offset.iter().all(|x| x.is_finite()) || self.crash.is_some() {
            return;
        }
        self.state.pos += offset;
        self.disturbance_offset += offset;
        if self.cfg.ground && self.state.pos.z > 0.0 {
            self.state.pos.z = 0.0;
        }
        if self.state.on_ground && self.state.pos.z < 0.0 {
            self.state.on_ground = false;
        }
    }

    /// Stop motor `motor` (1–4) for good. Other numbers are ignored.
    pub fn fail_motor(&mut self, motor: usize) {
        if (1..=4).contains(&motor) {
            self.failed[motor - 1] = true;
        }
    }

    /// Which motors have failed.
    pub fn failed_motors(&self) -> [bool; 4] {
        self.failed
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

    fn scheduled_events(&mut self) {
        // Events fire at the first step whose start time reaches them.
        let t = self.state.t + 1e-9;
        if let Some(f) = self.cfg.motor_failure {
            if t >= f.time {
                self.fail_motor(f.motor);
            }
        }
        if let Some(d) = self.cfg.disturbance.clone() {
            let near = d
                .near
                .is_none_or(|n| (self.state.pos - Vector3::from(n.point)).norm() <= n.radius);
            if self.disturbance_stage == 0 && t >= d.time && near {
                self.disturbance_stage = 1;
                self.disturbance_fired = Some(self.state.t);
                self.apply_position_disturbance(d.offset());
            }
            if let (Some(dur), Some(fired)) = (d.duration, self.disturbance_fired) {
                if self.disturbance_stage == 1 && t >= fired + dur {
                    self.disturbance_stage = 2;
                    self.apply_position_disturbance(-d.offset());
                }
            }
        }
    }

    fn pack(&self) -> X {
        let s = &self.state;
        let q = s.attitude.quaternion();
        let (p, v, w, m) = (&s.pos, &s.vel, &s.body_rate, &s.motor_speed);
        [
            p.x, p.y, p.z, v.x, v.y, v.z, q.w, q.i, q.j, q.k, w.x, w.y, w.z, s.arm, s.arm_rate,
            m[0], m[1], m[2], m[3],
        ]
    }

    fn unpack(&mut self, x: &X, servo_angle: f64) {
        let s = &mut self.state;
        s.pos = Vector3::new(x[POS], x[POS + 1], x[POS + 2]);
        s.vel = Vector3::new(x[VEL], x[VEL + 1], x[VEL + 2]);
        s.attitude = UnitQuaternion::from_quaternion(Quaternion::new(
            x[QUAT],
            x[QUAT + 1],
            x[QUAT + 2],
            x[QUAT + 3],
        ));
        s.body_rate = Vector3::new(x[RATE], x[RATE + 1], x[RATE + 2]);
        s.arm = x[ARM];
        s.arm_rate = x[ARM_RATE];
        // Hard stops: inelastic, the arm stops at the stop.
        let (lo, hi) = (self.vehicle.arm.min, self.vehicle.arm.max);
        if s.arm >= hi {
            s.arm = hi;
            s.arm_rate = s.arm_rate.min(0.0);
        } else if s.arm <= lo {
            s.arm = lo;
            s.arm_rate = s.arm_rate.max(0.0);
        }
        for i in 0..4 {
            s.motor_speed[i] = x[MOTOR + i].max(0.0);
        }
        s.servo_angle = servo_angle;
    }

    /// One step of the 19 states with `h` held: the arm exactly, the body
    /// and the motors by RK4 with the arm's values at the stage times.
    #[inline(always)]
    fn rk4<const DRAG: bool>(&self, x: &X, h: &Hold, dt: f64) -> X {
        let mut next = *x;
        let (l0, ld0) = (x[ARM], x[ARM_RATE]);
        let (l_mid, ld_mid) = self.half_step.arm(l0, ld0, h.servo_angle);
        let (l_end, ld_end) = self.full_step.arm(l0, ld0, h.servo_angle);
        next[ARM] = l_end;
        next[ARM_RATE] = ld_end;

        // Motor lag, τ_m·ω̇ = ω_cmd − ω: RK4's stage speeds, each the command
        // plus the current offset from it times a fixed factor.
        let r = &self.motor_stages;
        let cmd = &h.motor_cmd;
        let w1 = [x[MOTOR], x[MOTOR + 1], x[MOTOR + 2], x[MOTOR + 3]];
        let e: [f64; 4] = std::array::from_fn(|i| w1[i] - cmd[i]);
        let at = |f: f64| -> [f64; 4] { std::array::from_fn(|i| cmd[i] + e[i] * f) };
        let (w2, w3, w4) = (at(r.stage[0]), at(r.stage[1]), at(r.stage[2]));
        next[MOTOR..MOTOR + 4].copy_from_slice(&at(r.step));
        if self.state.on_ground {
            // Held by the ground: no translation or rotation this step.
            return next;
        }

        // (The I(l) parts of the two mid stages are the same computation,
        // which the compiler does once.)
        let u1 = self.stage_input(l0, ld0, w1);
        let u2 = self.stage_input(l_mid, ld_mid, w2);
        let u3 = self.stage_input(l_mid, ld_mid, w3);
        let u4 = self.stage_input(l_end, ld_end, w4);
        let b0: Body = std::array::from_fn(|i| x[i]);
        // The position feeds no derivative: its stage values are not formed.
        let stage = |k: &Body, c: f64| -> Body {
            std::array::from_fn(|i| if i < VEL { b0[i] } else { b0[i] + k[i] * c })
        };
        let k1 = self.body_deriv::<DRAG>(&b0, &u1, &h.wind);
        let k2 = self.body_deriv::<DRAG>(&stage(&k1, 0.5 * dt), &u2, &h.wind);
        let k3 = self.body_deriv::<DRAG>(&stage(&k2, 0.5 * dt), &u3, &h.wind);
        let k4 = self.body_deriv::<DRAG>(&stage(&k3, dt), &u4, &h.wind);
        let h6 = dt / 6.0;
        for i in 0..BODY {
            next[i] = b0[i] + (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) * h6;
        }
        next
    }

    /// The actuators' part of the derivative at arm `l` (stops applied
    /// here), arm rate `l_dot`, rotor speeds `w`.
    #[inline(always)]
    fn stage_input(&self, l: f64, l_dot: f64, w: [f64; 4]) -> StageInput {
        let v = &self.vehicle;
        let l = l.clamp(v.arm.min, v.arm.max);
        let (thrust, torque) = wrench(v.motor.k_f, v.motor.k_m, l, &w);
        let i = v.inertia_diag(l);
        let i_dot = v.inertia_rate_diag(l, l_dot);
        let inv = [1.0 / i.x, 1.0 / i.y, 1.0 / i.z];
        StageInput {
            arm: l,
            motor_speed: w,
            thrust_per_mass: thrust / v.body.mass,
            torque_per_inertia: [torque.x * inv[0], torque.y * inv[1], torque.z * inv[2]],
            gyro: [
                (i.z - i.y) * inv[0],
                (i.x - i.z) * inv[1],
                (i.y - i.x) * inv[2],
            ],
            inertia_rate_per_inertia: [i_dot.x * inv[0], i_dot.y * inv[1], i_dot.z * inv[2]],
            inv_inertia: inv,
        }
    }

    /// The body's state derivative with the actuators at `u`:
    ///
    /// ```text
    /// v̇ = g·e3 − (T/m)·R·e3 (+ drag/m),  q̇ = ½ q ⊗ (0, ω),
    /// ω̇ = I⁻¹·(τ − ω × I·ω − İ·ω (+ drag moment))
    /// ```
    #[inline(always)]
    fn body_deriv<const DRAG: bool>(&self, b: &Body, u: &StageInput, wind: &Vector3<f64>) -> Body {
        let (qw, qi, qj, qk) = (b[QUAT], b[QUAT + 1], b[QUAT + 2], b[QUAT + 3]);
        let (wx, wy, wz) = (b[RATE], b[RATE + 1], b[RATE + 2]);
        // R·e3 straight from the (not quite unit, mid-step) quaternion,
        // divided by its squared norm: cheaper than normalising and rotating.
        let (ww, ii, jj, kk) = (qw * qw, qi * qi, qj * qj, qk * qk);
        let s = u.thrust_per_mass / (ww + ii + jj + kk);
        let s2 = -2.0 * s;
        let mut acc = [
            s2 * (qi * qk + qw * qj),
            s2 * (qj * qk - qw * qi),
            self.vehicle.body.gravity - s * ((ww + kk) - (ii + jj)),
        ];
        let [tx, ty, tz] = u.torque_per_inertia;
        let [gx, gy, gz] = u.gyro;
        let [dx, dy, dz] = u.inertia_rate_per_inertia;
        let mut omega_dot = [
            tx - gx * (wy * wz) - dx * wx,
            ty - gy * (wz * wx) - dy * wy,
            tz - gz * (wx * wy) - dz * wz,
        ];
        if DRAG {
            let q = Quaternion::new(qw, qi, qj, qk);
            let vel = Vector3::new(b[VEL], b[VEL + 1], b[VEL + 2]);
            let mut moment = Vector3::zeros();
            let f = self.drag(
                q,
                vel,
                Vector3::new(wx, wy, wz),
                u.arm,
                &u.motor_speed,
                wind,
                &mut moment,
            ) / self.vehicle.body.mass;
            for i in 0..3 {
                acc[i] += f[i];
                omega_dot[i] += moment[i] * u.inv_inertia[i];
            }
        }
        let (hx, hy, hz) = (0.5 * wx, 0.5 * wy, 0.5 * wz);
        [
            b[VEL],
            b[VEL + 1],
            b[VEL + 2],
            acc[0],
            acc[1],
            acc[2],
            -(qi * hx + qj * hy + qk * hz),
            qw * hx + qj * hz - qk * hy,
            qw * hy - qi * hz + qk * hx,
            qw * hz + qi * hy - qj * hx,
            omega_dot[0],
            omega_dot[1],
            omega_dot[2],
        ]
    }

    /// Drag force (world) at attitude `q` (not quite unit mid-step),
    /// velocity `vel`, rates `omega`, arm `l`, rotor speeds `w`; the rotors'
    /// drag moments are added to `torque` (body). Out of line so the
    /// drag-free derivative stays lean.
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn drag(
        &self,
        q: Quaternion<f64>,
        vel: Vector3<f64>,
        omega: Vector3<f64>,
        l: f64,
        w: &[f64; 4],
        wind: &Vector3<f64>,
        torque: &mut Vector3<f64>,
    ) -> Vector3<f64> {
        let rot = UnitQuaternion::from_quaternion(q);
        let air_b = rot.inverse() * (vel - wind);
        let c = &self.cfg.drag.body;
        let mut f_b = -Vector3::new(c[0] * air_b.x, c[1] * air_b.y, c[2] * air_b.z);
        for (i, r) in rotor_positions(l).iter().enumerate() {
            let vr = air_b + omega.cross(r);
            let k = self.cfg.drag.rotor * w[i] / self.hover_speed;
            let f = -k * Vector3::new(vr.x, vr.y, 0.0);
            f_b += f;
            *torque += r.cross(&f);
        }
        rot * f_b
    }

    /// Ground contact after a step: touch-down is inelastic. Within the
    /// crash limits it leaves the vehicle level at its heading and it lifts
    /// off again when the thrust exceeds the weight (a landing); beyond
    /// them (a crash) the vehicle stays where and as it hit, for good: a
    /// real one would not take off again either.
    fn contact(&mut self) {
        if !self.cfg.ground {
            return;
        }
        let v = &self.vehicle;
        let s = &mut self.state;
        if s.on_ground {
            if self.crash.is_some() {
                return;
            }
            let w2 = Vector4::from(s.motor_speed).map(|w| w * w);
            let thrust = v.effectiveness(s.arm).wrench(&w2)[0];
            if thrust > v.weight() {
                s.on_ground = false;
            }
            return;
        }
        if s.pos.z >= 0.0 {
            let (roll, pitch, yaw) = s.euler();
            let (speed, tilt) = (s.vel.norm(), s.tilt());
            let lim = &self.cfg.crash;
            let td = Touchdown {
                t: s.t,
                speed,
                vertical_speed: s.vel.z,
                tilt,
                roll,
                pitch,
                crashed: speed > lim.speed || tilt > lim.tilt,
            };
            s.pos.z = 0.0;
            s.vel = Vector3::zeros();
            s.body_rate = Vector3::zeros();
            s.on_ground = true;
            if td.crashed {
                self.crash.get_or_insert(td);
            } else {
                s.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
            }
            self.touchdowns += 1;
            self.last_touchdown = Some(td);
        }
    }

    fn wind_step(&mut self, dt: f64) -> Vector3<f64> {
        let w = self.cfg.wind.clone();
        if !w.enabled {
            return Vector3::zeros();
        }
        let std = w.gust_std;
        if std.iter().any(|s| *s > 0.0) {
            // Exact discretisation of the Gauss–Markov process, stationary
            // standard deviation `std`.
            let a = (-dt / w.gust_time_constant).exp();
            let b = (1.0 - a * a).sqrt();
            for (i, s) in std.iter().enumerate() {
                let n = self.gaussian();
                self.gust[i] = a * self.gust[i] + b * s * n;
            }
        }
        Vector3::from(w.velocity) + self.gust
    }

    /// Process noise: displace the true position and attitude every
    /// `state_noise.interval` (see [`crate::StateNoiseConfig`]).
    fn state_noise_step(&mut self) {
        let cfg = self.cfg.state_noise.clone();
        if cfg.amplitude <= 0.0 {
            return;
        }
        let every = ((cfg.interval / self.cfg.dt).round() as u64).max(1);
        if self.steps % every != 0 {
            return;
        }
        let shift = if cfg.centered { 0.5 } else { 0.0 };
        let mut n = [0.0; 6];
        for v in n.iter_mut() {
            let u: f64 = self.rng.random();
            *v = cfg.amplitude * (u - shift);
        }
        self.state.pos += Vector3::new(n[0], n[1], n[2]);
        let (r, p, y) = self.state.euler();
        self.state.attitude = UnitQuaternion::from_euler_angles(r + n[3], p + n[4], y + n[5]);
    }

    fn draw_measurement_noise(&mut self) {
        let cfg = &self.cfg.measurement_noise;
        if cfg.amplitude <= 0.0 {
            return;
        }
        let (a, shift) = (cfg.amplitude, if cfg.centered { 0.5 } else { 0.0 });
        for i in 0..6 {
            let u: f64 = self.rng.random();
            self.noise[i] = a * (u - shift);
        }
    }

    /// Standard normal draw (Box–Muller; rand_distr is not a dependency).
    fn gaussian(&mut self) -> f64 {
        let u1: f64 = 1.0 - self.rng.random::<f64>();
        let u2: f64 = self.rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motor_stages_are_rk4s_stages_on_the_lag() {
        let v = Vehicle::paper();
        let tau = v.motor.time_constant;
        for dt in [1e-3, 4e-3, 1e-2] {
            let r = MotorStages::new(dt, tau);
            for (w0, cmd) in [(0.0, 2000.0), (1500.0, 0.0), (1234.5, 1300.0)] {
                // RK4 written out on τ·ω̇ = cmd − ω.
                let f = |w: f64| (cmd - w) / tau;
                let k1 = f(w0);
                let w2 = w0 + 0.5 * dt * k1;
                let k2 = f(w2);
                let w3 = w0 + 0.5 * dt * k2;
                let k3 = f(w3);
                let w4 = w0 + dt * k3;
                let k4 = f(w4);
                let end = w0 + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
                let e = w0 - cmd;
                let got = [r.stage[0], r.stage[1], r.stage[2], r.step].map(|f| cmd + e * f);
                for (g, want) in got.iter().zip([w2, w3, w4, end]) {
                    assert!((g - want).abs() < 1e-12 * 2000.0, "dt {dt}: {g} vs {want}");
                }
            }
        }
    }

    #[test]
    fn arm_flow_is_the_servo_step_response() {
        let v = Vehicle::paper();
        let servo = ArmServo::new(&v);
        let (l0, l1) = (0.18, 0.12);
        for t in [5e-4, 1e-3, 0.05, 0.3] {
            let (l, l_dot) = ArmFlow::new(&servo, t).arm(l0, 0.0, servo.static_angle(l1));
            let want = servo.step_response(l0, l1, t);
            assert!((l - want).abs() < 1e-13, "t {t}: {l} vs {want}");
            // The rate by a central difference of the closed form.
            let h = 1e-7;
            let rate = (servo.step_response(l0, l1, t + h) - servo.step_response(l0, l1, t - h))
                / (2.0 * h);
            assert!((l_dot - rate).abs() < 1e-6, "t {t}: {l_dot} vs {rate}");
        }
        // Held at its static angle, an arm at rest stays put.
        let (l, l_dot) = ArmFlow::new(&servo, 1e-3).arm(0.15, 0.0, servo.static_angle(0.15));
        assert!((l - 0.15).abs() < 1e-15 && l_dot.abs() < 1e-12);
    }

    #[test]
    fn wrench_is_the_effectiveness_matrix() {
        let v = Vehicle::paper();
        let (lo, hi) = v.speed_range();
        let speeds = [
            [0.0; 4],
            [lo, hi, 0.5 * (lo + hi), v.hover_speed()],
            [hi, 0.0, lo, 1234.567],
            [v.hover_speed(); 4],
        ];
        for l in [v.arm.min, 0.1234, v.arm.max] {
            for w in &speeds {
                let w2 = Vector4::from(*w).map(|s| s * s);
                let want = v.effectiveness(l).wrench(&w2);
                let (thrust, torque) = wrench(v.motor.k_f, v.motor.k_m, l, w);
                let got = [thrust, torque.x, torque.y, torque.z];
                // Summed in another order: equal to rounding of the largest term.
                let scale = [v.motor.k_f, v.motor.k_f * l, v.motor.k_f * l, v.motor.k_m]
                    .map(|k| k * hi * hi);
                for i in 0..4 {
                    assert!(
                        (got[i] - want[i]).abs() <= 4.0 * f64::EPSILON * scale[i],
                        "l {l}, w {w:?}, row {i}: {} vs {}",
                        got[i],
                        want[i]
                    );
                }
                // A hover is torque-free exactly, not just to rounding.
                if w.iter().all(|s| *s == w[0]) {
                    assert_eq!([got[1], got[2], got[3]], [0.0; 3]);
                }
            }
        }
    }
}
