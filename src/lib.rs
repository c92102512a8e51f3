//! morphlink: a companion-computer service that plans and flies a morphing
//! quadrotor (arms that change length in flight) over MAVLink.
//!
//! # Layout
//! The data flow is mission in → plan → control → commands out → telemetry
//! back (see `ARCHITECTURE.md`); one module per step:
//!
//! - [`mission`]: mission items, file readers (QGC `.plan`, `QGC WPL 110`),
//!   validation and the interpreted [`mission::Mission`].
//! - [`link`]: MAVLink endpoints and transport: link tasks with their own
//!   peer tables, MAVLink 1/2 framing, counters, raw forwarding, `.tlog`.
//! - [`gcs`]: the ground-station protocols as sans-IO state machines
//!   (mission upload/download, parameters, command de-duplication).
//! - [`planner`]: the morph-aware minimum-snap planner (Bernstein QP solved
//!   with Clarabel), time allocation and the feasibility report.
//! - [`control`]: the dual-loop augmented MPC (position LTI, attitude LPV in
//!   the arm length) with flatness feed-forward, its dense QP solver, the
//!   allocation through B(l) and the arm servo command.
//! - [`flight`]: the closed loop in one process: the controller flying the
//!   SITL plant (`morphlink-sim`) along a trajectory, with its log and summary.
//! - [`qp_json`]: the exact QP handed to a solver, exported as JSON.
//! - [`report`]: CSV tables and PNG plots that runs leave behind.
//! - [`service`]: `morphlink serve`: commander, telemetry, missions, control loop.
//! - [`demo`]: `morphlink demo`: SITL + service + a ground station on loopback,
//!   one mission flown, judged on the truth, `report.html`.
//!
//! The vehicle model (mass, inertia, effectiveness B(l), servo, flatness) is
//! the `morphlink-vehicle` crate, re-exported as [`vehicle`]; the SITL plant
//! is `morphlink-sim`.

pub mod cmd;
pub mod control;
pub mod demo;
pub mod flight;
pub mod gcs;
pub mod link;
pub mod mission;
pub mod planner;
pub mod qp_json;
pub mod report;
pub mod service;

pub use morphlink_vehicle as vehicle;
