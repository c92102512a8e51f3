//! The simulated flight controller's logic, without I/O: arming, offboard
//! setpoints in both output modes, the offboard-loss failsafe, and the
//! actuator outputs it gives the plant every control period.

use crate::attitude::{AttitudeController, AttitudeGains};
use crate::plant::{ActuatorCommand, PlantState};
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavMessage, MavResult, COMMAND_ACK_DATA, COMMAND_LONG_DATA,
    SET_ACTUATOR_CONTROL_TARGET_DATA, SET_ATTITUDE_TARGET_DATA,
};
use morphlink_vehicle::actuator::{MOTOR_GROUP, SERVO_GROUP};
use morphlink_vehicle::{ActuatorScaling, ArmServo, Vehicle};
use nalgebra::{Quaternion, UnitQuaternion};

/// PX4's magic param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm
/// in flight.
pub const FORCE_DISARM: f32 = 21196.0;

/// What the FC is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightMode {
    /// Disarmed, or armed without any setpoint yet (motors idle).
    Idle,
    /// SET_ATTITUDE_TARGET stream: the FC's own attitude controller flies.
    OffboardAttitude,
    /// SET_ACTUATOR_CONTROL_TARGET group 0 stream: motors as commanded.
    OffboardDirect,
    /// Offboard lost: braking to a stop, descending, disarming on touch-down.
    Failsafe,
}

/// Tunables of the FC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FcConfig {
    /// No setpoint for this long (s, simulated) → failsafe (PX4 COM_OF_LOSS_T).
    pub offboard_timeout: f64,
    /// Failsafe descent speed, m/s.
    pub failsafe_descent: f64,
}

impl Default for FcConfig {
    fn default() -> Self {
        Self {
            offboard_timeout: 1.0,
            failsafe_descent: 0.5,
        }
    }
}

/// An event worth a STATUSTEXT.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    pub warning: bool,
    pub text: String,
}

/// Incoming messages the FC refused, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Refusals {
    /// Setpoints with NaN/∞ or a zero quaternion.
    pub invalid_setpoints: u64,
    /// Setpoints of a kind the FC does not fly (e.g. body rates only).
    pub unsupported_setpoints: u64,
}

/// The outcome of one incoming message.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Handled {
    /// Replies to send (COMMAND_ACK).
    pub replies: Vec<MavMessage>,
    /// The FC was asked to shut down (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, p1 = 2).
    pub shutdown: bool,
}

#[derive(Debug, Clone, Copy)]
struct AttitudeSetpoint {
    q: UnitQuaternion<f64>,
    thrust: f64,
}

/// The flight controller.
#[derive(Debug, Clone)]
pub struct FlightController {
    vehicle: Vehicle,
    scaling: ActuatorScaling,
    cfg: FcConfig,
    att: AttitudeController,
    armed: bool,
    mode: FlightMode,
    attitude_sp: Option<AttitudeSetpoint>,
    motor_sp: Option<[f64; 4]>,
    servo_sp: f64,
    last_setpoint: Option<f64>,
    refusals: Refusals,
    events: Vec<Event>,
    landed: bool,
}

impl FlightController {
    pub fn new(vehicle: &Vehicle, cfg: FcConfig) -> Self {
        Self {
            vehicle: vehicle.clone(),
            scaling: ActuatorScaling::new(vehicle),
            cfg,
            att: AttitudeController::new(vehicle, AttitudeGains::default()),
            armed: false,
            mode: FlightMode::Idle,
            attitude_sp: None,
            motor_sp: None,
            servo_sp: ArmServo::new(vehicle).static_angle(vehicle.arm.nominal),
            last_setpoint: None,
            refusals: Refusals::default(),
            events: Vec::new(),
            landed: true,
        }
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    pub fn mode(&self) -> FlightMode {
        self.mode
    }

    pub fn refusals(&self) -> Refusals {
        self.refusals
    }

    /// Commanded servo angle, rad.
    pub fn servo_setpoint(&self) -> f64 {
        self.servo_sp
    }

    /// Events since the last call (armed, offboard lost, landed, …).
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    fn event(&mut self, warning: bool, text: impl Into<String>) {
        let text = text.into();
        if warning {
            tracing::warn!("{text}");
        } else {
            tracing::info!("{text}");
        }
        self.events.push(Event { warning, text });
    }

    /// The plant hit the ground beyond its crash limits: say so (a
    /// STATUSTEXT warning), once, with the impact.
    pub fn report_crash(&mut self, c: &crate::plant::Touchdown) {
        self.event(
            true,
            format!(
                "Crash: ground impact at {:.1} m/s, tilt {:.0} deg",
                c.speed,
                c.tilt.to_degrees()
            ),
        );
    }

    /// Is `msg` a setpoint that starts a lockstep step, and for what stamp
    /// (ms of simulated time)? SET_ATTITUDE_TARGET (its `time_boot_ms`) and
    /// SET_ACTUATOR_CONTROL_TARGET group 0 (its `time_usec` / 1000) are.
    pub fn step_stamp_ms(msg: &MavMessage) -> Option<u64> {
        match msg {
            MavMessage::SET_ATTITUDE_TARGET(d) => Some(u64::from(d.time_boot_ms)),
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) if d.group_mlx == MOTOR_GROUP => {
                Some(d.time_usec / 1000)
            }
            _ => None,
        }
    }

    /// Act on one message received at simulated time `t`.
    pub fn handle(&mut self, t: f64, from_sys: u8, from_comp: u8, msg: &MavMessage) -> Handled {
        let mut out = Handled::default();
        match msg {
            MavMessage::SET_ATTITUDE_TARGET(d) => self.attitude_target(t, d),
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) => self.actuator_target(t, d),
            MavMessage::COMMAND_LONG(c) => {
                let (result, shutdown) = self.command(c);
                out.shutdown = shutdown;
                out.replies.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: from_sys,
                    target_component: from_comp,
                }));
            }
            _ => {}
        }
        out
    }

    fn attitude_target(&mut self, t: f64, d: &SET_ATTITUDE_TARGET_DATA) {
        let m = d.type_mask;
        let tick = AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE;
        if m.contains(tick) {
            // Everything ignored: a lockstep tick, not a setpoint.
            return;
        }
        if m.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE) {
            self.refusals.unsupported_setpoints += 1;
            return;
        }
        let q = Quaternion::new(d.q[0] as f64, d.q[1] as f64, d.q[2] as f64, d.q[3] as f64);
        let norm = q.norm();
        if !(norm.is_finite() && norm > 0.5 && norm < 1.5) {
            self.refusals.invalid_setpoints += 1;
            return;
        }
        let keep_thrust =
            m.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE);
        let thrust = if keep_thrust {
            match self.attitude_sp {
                Some(sp) => sp.thrust,
                None => self.vehicle.weight(),
            }
        } else {
            if !(d.thrust.is_finite() && (0.0..=1.0).contains(&d.thrust)) {
                self.refusals.invalid_setpoints += 1;
                return;
            }
            self.att.thrust_of(d.thrust)
        };
        self.attitude_sp = Some(AttitudeSetpoint {
            q: UnitQuaternion::from_quaternion(q),
            thrust,
        });
        self.setpoint(t, FlightMode::OffboardAttitude);
    }

    fn actuator_target(&mut self, t: f64, d: &SET_ACTUATOR_CONTROL_TARGET_DATA) {
        if d.group_mlx == MOTOR_GROUP {
            let c = &d.controls[..4];
            if !c.iter().all(|x| x.is_finite()) {
                self.refusals.invalid_setpoints += 1;
                return;
            }
            let s = &self.scaling;
            self.motor_sp = Some([
                s.control_to_motor(c[0]),
                s.control_to_motor(c[1]),
                s.control_to_motor(c[2]),
                s.control_to_motor(c[3]),
            ]);
            self.setpoint(t, FlightMode::OffboardDirect);
        } else if d.group_mlx == SERVO_GROUP {
            let c = d.controls[0];
            if !c.is_finite() {
                self.refusals.invalid_setpoints += 1;
                return;
            }
            self.servo_sp = self.scaling.control_to_servo(c);
        } else {
            self.refusals.unsupported_setpoints += 1;
        }
    }

    fn setpoint(&mut self, t: f64, mode: FlightMode) {
        self.last_setpoint = Some(t);
        if self.armed && self.mode != FlightMode::Failsafe && self.mode != mode {
            self.mode = mode;
            let what = match mode {
                FlightMode::OffboardAttitude => "attitude",
                _ => "direct",
            };
            self.event(false, format!("Offboard ({what}) active"));
        }
    }

    fn command(&mut self, c: &COMMAND_LONG_DATA) -> (MavResult, bool) {
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.param1 == 1.0 {
                    if !self.armed {
                        self.armed = true;
                        self.att.reset();
                        // Idle until the next setpoint picks the mode.
                        self.mode = FlightMode::Idle;
                        self.event(false, "Armed");
                    }
                    (MavResult::MAV_RESULT_ACCEPTED, false)
                } else if c.param1 == 0.0 {
                    (self.disarm(c.param2 == FORCE_DISARM), false)
                } else {
                    (MavResult::MAV_RESULT_DENIED, false)
                }
            }
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN if c.param1 == 2.0 => {
                (MavResult::MAV_RESULT_ACCEPTED, true)
            }
            _ => (MavResult::MAV_RESULT_UNSUPPORTED, false),
        }
    }

    fn disarm(&mut self, force: bool) -> MavResult {
        if !self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && !self.landed {
            return MavResult::MAV_RESULT_DENIED;
        }
        self.armed = false;
        self.mode = FlightMode::Idle;
        self.event(false, "Disarmed");
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// The actuator outputs for the next control period of `dt` s, given
    /// the FC's view of the vehicle.
    pub fn output(&mut self, state: &PlantState, t: f64, dt: f64) -> ActuatorCommand {
        self.landed = state.on_ground;
        let servo_angle = self.servo_sp;
        if !self.armed {
            self.att.reset();
            return ActuatorCommand {
                motor_speed: [0.0; 4],
                servo_angle,
            };
        }
        let stale = match self.last_setpoint {
            Some(ts) => t - ts > self.cfg.offboard_timeout,
            None => false,
        };
        if stale
            && matches!(
                self.mode,
                FlightMode::OffboardAttitude | FlightMode::OffboardDirect
            )
        {
            self.mode = FlightMode::Failsafe;
            self.event(
                true,
                format!(
                    "Offboard lost ({} s without setpoint): braking, down at {} m/s",
                    self.cfg.offboard_timeout, self.cfg.failsafe_descent
                ),
            );
        }
        let (w_min, _) = self.vehicle.speed_range();
        let motor_speed = match self.mode {
            FlightMode::Idle => [w_min; 4],
            FlightMode::OffboardDirect => self.motor_sp.unwrap_or([w_min; 4]),
            FlightMode::OffboardAttitude => match self.attitude_sp {
                Some(sp) => self.att.update(state, &sp.q, sp.thrust, dt),
                None => [w_min; 4],
            },
            FlightMode::Failsafe => {
                if state.on_ground {
                    self.armed = false;
                    self.mode = FlightMode::Idle;
                    self.event(true, "Landed (failsafe): disarmed");
                    return ActuatorCommand {
                        motor_speed: [0.0; 4],
                        servo_angle,
                    };
                }
                let (_, _, yaw) = state.euler();
                let g = self.vehicle.body.gravity;
                let (q, cos_tilt) = braking_attitude(&state.vel, yaw, g);
                // Vertical speed P loop (NED: +z is down).
                let v = &self.vehicle;
                let accel_down = 2.0 * (self.cfg.failsafe_descent - state.vel.z);
                let thrust = v.body.mass * (v.body.gravity - accel_down) / cos_tilt;
                self.att.update(state, &q, thrust, dt)
            }
        };
        ActuatorCommand {
            motor_speed,
            servo_angle,
        }
    }
}

/// The failsafe's attitude at heading `yaw`: tilted to brake the horizontal
/// velocity (1/s, at most 15°) rather than level, so a vehicle that lost
/// offboard at speed comes down where it stopped, as PX4's land mode holds
/// its position, instead of drifting into the ground at cruise speed.
/// Returns the attitude and the cosine of its tilt.
fn braking_attitude(vel: &nalgebra::Vector3<f64>, yaw: f64, g: f64) -> (UnitQuaternion<f64>, f64) {
    let a_max = g * 15f64.to_radians().tan();
    let mut a = nalgebra::Vector2::new(-vel.x, -vel.y);
    if a.norm() > a_max {
        a *= a_max / a.norm();
    }
    let (s, c) = yaw.sin_cos();
    let (fwd, right) = (a.x * c + a.y * s, -a.x * s + a.y * c);
    let (pitch, roll) = ((-fwd / g).atan(), (right / g).atan());
    (
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        (roll.cos() * pitch.cos()).max(0.5),
    )
}
