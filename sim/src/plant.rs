//! The nonlinear 6-DOF plant of the morphing quadrotor, integrated with RK4 at
//! a fixed step.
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

use crate::config::{PlantConfig, PlantConfigError};
use morphlink_vehicle::{frames, ArmServo, Vehicle};
use nalgebra::{Quaternion, SVector, UnitQuaternion, Vector3, Vector4};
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
// body rate 10..13, arm 13, arm rate 14, motor speeds 15..19.
type X = SVector<f64, 19>;
const POS: usize = 0;
const VEL: usize = 3;
const QUAT: usize = 6;
const RATE: usize = 10;
const ARM: usize = 13;
const ARM_RATE: usize = 14;
const MOTOR: usize = 15;

/// Inputs held over one step.
#[derive(Clone, Copy)]
struct Hold {
    motor_cmd: Vector4<f64>,
    servo_angle: f64,
    wind: Vector3<f64>,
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
    hover_speed: f64,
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
        cfg: PlantConfig,
        mut s: PlantState,
    ) -> Result<Self, PlantError> {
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
            hover_speed,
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
    /// draw of the latest step). Without noise this is the true state.
    pub fn measured(&self) -> PlantState {
        let mut s = self.state;
        if self.cfg.measurement_noise.amplitude > 0.0 {
            let n = &self.noise;
            s.pos += Vector3::new(n[0], n[1], n[2]);
            let (r, p, y) = s.euler();
            s.attitude = UnitQuaternion::from_euler_angles(r + n[3], p + n[4], y + n[5]);
        }
        s
    }

    /// Total position displacement injected by disturbances so far, m.
    pub fn disturbance_offset(&self) -> Vector3<f64> {
        self.disturbance_offset
    }

    /// Displace the true position now (seed §4.3's burst, applied by hand).
    /// A vehicle resting on the ground is not pushed into it.
    pub fn apply_position_disturbance(&mut self, offset: Vector3<f64>) {
        if !offset.iter().all(|x| x.is_finite()) {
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
        let mut motor_cmd = Vector4::from(self.motor_cmd);
        if self.cfg.motor_noise.enabled && self.cfg.motor_noise.std > 0.0 {
            for i in 0..4 {
                if motor_cmd[i] > 0.0 {
                    let n = self.gaussian() * self.cfg.motor_noise.std;
                    motor_cmd[i] = (motor_cmd[i] + n).clamp(w_lo, w_hi);
                }
            }
        }
        for i in 0..4 {
            if self.failed[i] {
                motor_cmd[i] = 0.0;
            }
        }
        let servo_angle = self.servo.slew(self.state.servo_angle, self.servo_cmd, dt);
        let wind = self.wind_step(dt);
        let hold = Hold {
            motor_cmd,
            servo_angle,
            wind,
        };

        let x = self.pack();
        let k1 = self.deriv(&x, &hold);
        let k2 = self.deriv(&(x + k1 * (0.5 * dt)), &hold);
        let k3 = self.deriv(&(x + k2 * (0.5 * dt)), &hold);
        let k4 = self.deriv(&(x + k3 * dt), &hold);
        let next = x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);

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
            if self.disturbance_stage == 0 && t >= d.time {
                self.disturbance_stage = 1;
                self.apply_position_disturbance(d.offset());
            }
            if let Some(dur) = d.duration {
                if self.disturbance_stage == 1 && t >= d.time + dur {
                    self.disturbance_stage = 2;
                    self.apply_position_disturbance(-d.offset());
                }
            }
        }
    }

    fn pack(&self) -> X {
        let s = &self.state;
        let mut x = X::zeros();
        x.fixed_rows_mut::<3>(POS).copy_from(&s.pos);
        x.fixed_rows_mut::<3>(VEL).copy_from(&s.vel);
        let q = s.attitude.quaternion();
        x[QUAT] = q.w;
        x[QUAT + 1] = q.i;
        x[QUAT + 2] = q.j;
        x[QUAT + 3] = q.k;
        x.fixed_rows_mut::<3>(RATE).copy_from(&s.body_rate);
        x[ARM] = s.arm;
        x[ARM_RATE] = s.arm_rate;
        for i in 0..4 {
            x[MOTOR + i] = s.motor_speed[i];
        }
        x
    }

    fn unpack(&mut self, x: &X, servo_angle: f64) {
        let s = &mut self.state;
        s.pos = x.fixed_rows::<3>(POS).into_owned();
        s.vel = x.fixed_rows::<3>(VEL).into_owned();
        s.attitude = UnitQuaternion::from_quaternion(Quaternion::new(
            x[QUAT],
            x[QUAT + 1],
            x[QUAT + 2],
            x[QUAT + 3],
        ));
        s.body_rate = x.fixed_rows::<3>(RATE).into_owned();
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

    /// The state derivative for held inputs `h`.
    fn deriv(&self, x: &X, h: &Hold) -> X {
        let v = &self.vehicle;
        let mut d = X::zeros();
        let l = x[ARM].clamp(v.arm.min, v.arm.max);
        let l_dot = x[ARM_RATE];
        let w = x.fixed_rows::<4>(MOTOR);
        let w2 = w.map(|s| s * s);
        let wrench = v.effectiveness(l).wrench(&w2);
        let thrust = wrench[0];
        let mut torque = Vector3::new(wrench[1], wrench[2], wrench[3]);

        // Motor lag and servo run whether flying or resting.
        for i in 0..4 {
            d[MOTOR + i] = (h.motor_cmd[i] - w[i]) / v.motor.time_constant;
        }
        d[ARM] = l_dot;
        d[ARM_RATE] = self.servo.acceleration(x[ARM], l_dot, h.servo_angle);
        if self.state.on_ground {
            // Held by the ground: no translation or rotation this step.
            return d;
        }

        let q = Quaternion::new(x[QUAT], x[QUAT + 1], x[QUAT + 2], x[QUAT + 3]);
        let omega = x.fixed_rows::<3>(RATE).into_owned();
        let vel = x.fixed_rows::<3>(VEL).into_owned();
        let m = v.body.mass;
        // Body z in NED, R·e3, straight from the (not quite unit, mid-step)
        // quaternion: cheaper than normalising and rotating.
        let (qw, qi, qj, qk) = (q.w, q.i, q.j, q.k);
        let n2 = qw * qw + qi * qi + qj * qj + qk * qk;
        let z_body = Vector3::new(
            2.0 * (qi * qk + qw * qj),
            2.0 * (qj * qk - qw * qi),
            qw * qw - qi * qi - qj * qj + qk * qk,
        ) / n2;
        let mut force = m * v.body.gravity * frames::down() - z_body * thrust;

        if self.cfg.drag.enabled {
            let rot = UnitQuaternion::from_quaternion(q);
            let air_b = rot.inverse() * (vel - h.wind);
            let c = &self.cfg.drag.body;
            let mut f_b = -Vector3::new(c[0] * air_b.x, c[1] * air_b.y, c[2] * air_b.z);
            for (i, r) in rotor_positions(l).iter().enumerate() {
                let vr = air_b + omega.cross(r);
                let k = self.cfg.drag.rotor * w[i] / self.hover_speed;
                let f = -k * Vector3::new(vr.x, vr.y, 0.0);
                f_b += f;
                torque += r.cross(&f);
            }
            force += rot * f_b;
        }

        d.fixed_rows_mut::<3>(POS).copy_from(&vel);
        d.fixed_rows_mut::<3>(VEL).copy_from(&(force / m));
        let q_dot = q * Quaternion::from_imag(omega) * 0.5;
        d[QUAT] = q_dot.w;
        d[QUAT + 1] = q_dot.i;
        d[QUAT + 2] = q_dot.j;
        d[QUAT + 3] = q_dot.k;
        let inertia = v.inertia_diag(l);
        let inertia_rate = v.inertia_rate_diag(l, l_dot);
        let i_omega = inertia.component_mul(&omega);
        let omega_dot = (torque - omega.cross(&i_omega) - inertia_rate.component_mul(&omega))
            .component_div(&inertia);
        d.fixed_rows_mut::<3>(RATE).copy_from(&omega_dot);
        d
    }

    /// Ground contact after a step: touch-down is inelastic and leaves the
    /// vehicle level at its heading; it lifts off when the thrust exceeds
    /// the weight.
    fn contact(&mut self) {
        if !self.cfg.ground {
            return;
        }
        let v = &self.vehicle;
        let s = &mut self.state;
        if s.on_ground {
            let w2 = Vector4::from(s.motor_speed).map(|w| w * w);
            let thrust = v.effectiveness(s.arm).wrench(&w2)[0];
            if thrust > v.weight() {
                s.on_ground = false;
            }
            return;
        }
        if s.pos.z >= 0.0 {
            let (_, _, yaw) = s.euler();
            s.pos.z = 0.0;
            s.vel = Vector3::zeros();
            s.body_rate = Vector3::zeros();
            s.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
            s.on_ground = true;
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
