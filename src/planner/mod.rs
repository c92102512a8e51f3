//! The morph-aware minimum-snap planner (seed §3).

pub mod trajectory;

pub use trajectory::{Segment, Trajectory};
