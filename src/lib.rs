//! morphlink: a companion-computer service that plans and flies a morphing
//! quadrotor (arms that change length in flight) over MAVLink.
//!
//! # Layout
//! The data flow is mission in → plan → control → commands out → telemetry
//! back (see `ARCHITECTURE.md`); one module per step:
//!
//! - [`mission`]: mission items, file readers (QGC `.plan`, `QGC WPL 110`),
//!   validation and the interpreted [`mission::Mission`].
//! - [`link`]: MAVLink transport: link tasks (UDP, TCP, serial) with their
//!   own peer tables, signing, counters, raw forwarding, `.tlog`; framing and
//!   endpoint strings come from the wire layer (`morphlink-wire`), which the
//!   SITL shares.
//! - [`gcs`]: the ground-station protocols as sans-IO state machines
//!   (mission upload/download, parameters, command de-duplication).
//! - [`planner`]: the morph-aware minimum-snap planner (Bernstein QP solved
//!   with Clarabel), time allocation and the feasibility report.
//! - [`control`]: the dual-loop augmented MPC (position LTI, attitude LPV in
//!   the arm length) with flatness feed-forward, its dense QP solver, the
//!   allocation through B(l) and the arm servo command; [`control::pilot::Pilot`]
//!   (estimator + reference governor + controller + actuator scaling) is the
//!   one pilot that both `morphlink sim` and `serve` fly.
//! - [`flight`]: the closed loop in one process: the pilot flying the SITL
//!   plant (`morphlink-sim`) along a trajectory, with its log and summary.
//! - [`qp_json`]: the exact QP handed to a solver, exported as JSON.
//! - [`report`]: CSV tables, PNG plots and the seed's figures that runs leave
//!   behind.
//! - [`service`]: `morphlink serve`: a sans-IO core
//!   (`Core::handle(now, Input) -> Vec<Effect>`: commander, commands,
//!   telemetry, missions and re-plans, failsafes, the control step) inside a
//!   tokio shell that only moves bytes and time.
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
