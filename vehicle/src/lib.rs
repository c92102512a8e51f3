//! The morphing quadrotor's physics, in one place.
//!
//! Planner, MPC and SITL all read the vehicle through this crate, so there is
//! exactly one copy of mass, inertia, effectiveness and servo dynamics as
//! functions of the arm length `l`. The SITL's integrator and noise live in
//! `morphlink-sim`; everything here is pure and allocation-free.
//!
//! # Layout
//! - [`params`]: the [`Vehicle`] type, loaded from TOML (`mission/vehicle-paper.toml`
//!   is the built-in default), with inertia `I(l)` and its rate.
//! - [`effectiveness`]: the effectiveness matrix `B(l)` (squared motor speeds
//!   to thrust and torques), its inverse and the saturating allocator.
//! - [`servo`]: the arm servo of seed eq. 8, forward and inverse.
//! - [`flatness`]: the differential-flatness map of seed §2.2, from
//!   `(x, y, z, ψ, l)` and derivatives to attitude, rates, thrust, torques and
//!   motor speeds.
//! - [`frames`]: NED/FRD conventions and ZYX Euler angles.
//! - [`actuator`]: how motor speeds, thrust and the servo are scaled on MAVLink.
//!
//! # Conventions
//! World frame: local NED. Body frame: FRD. Thrust acts along −z_body. Motor
//! numbering ("+" configuration, seed eq. 6): 1 front, 2 right, 3 back,
//! 4 left; 1 and 3 spin counter-clockwise seen from above.

pub mod actuator;
pub mod effectiveness;
pub mod flatness;
pub mod frames;
pub mod params;
pub mod servo;

pub use actuator::ActuatorScaling;
pub use effectiveness::{Allocation, Effectiveness};
pub use flatness::{FlatInputs, FlatOutput, FlatState};
pub use params::{PlantEffects, Vehicle, VehicleError};
pub use servo::ArmServo;
