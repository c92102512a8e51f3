//! morphlink-sim: the simulated morphing quadrotor.
//!
//! - [`plant`]: nonlinear 6-DOF physics with quaternion attitude, motor lag,
//!   the arm servo of seed eq. 8, ground contact and the optional effects of
//!   [`config::PlantConfig`], integrated by RK4 at a fixed step. The vehicle's
//!   physics (I(l), İ(l), B(l), servo) comes from `morphlink-vehicle`.
//! - [`attitude`]: the flight controller's own (not morph-aware) attitude
//!   controller.
//!
//! - [`realtime`]: opt-in `SCHED_FIFO` for the processes that run a
//!   control cycle (the SITL and `morphlink serve`).
//!
//! The binary `morphlink-sitl` puts a MAVLink flight-controller face on the
//! plant (see `sim/README.md`).

pub mod attitude;
pub mod codec;
pub mod config;
pub mod estimator;
pub mod fc;
pub mod link;
pub mod plant;
pub mod realtime;
pub mod sitl;

pub use attitude::{AttitudeController, AttitudeGains};
pub use config::{
    BurstDirection, BurstSpec, CrashLimits, DisturbanceConfig, DragConfig, MeasurementNoiseConfig,
    MotorFailure, MotorNoiseConfig, NearTrigger, PlantConfig, PlantConfigError, StateNoiseConfig,
    WindConfig,
};
pub use plant::{rotor_positions, ActuatorCommand, Plant, PlantError, PlantState, Touchdown};
