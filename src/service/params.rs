//! The service's parameters (PARAM protocol names, ≤ 16 characters).

use crate::gcs::params::{ParamError, ParamKind, ParamSpec, ParamTable};

/// GCS-loss failsafe actions (`FS_GCS_ACT`).
pub const FS_CONTINUE: f32 = 0.0;
pub const FS_HOLD: f32 = 1.0;
pub const FS_RTL: f32 = 2.0;

/// Every parameter the service reads, with its default and range.
pub fn table() -> Result<ParamTable, ParamError> {
    let mut t = ParamTable::new();
    let specs = [
        ParamSpec::new("PLN_MU_R", ParamKind::F32, 1.0)
            .range(0.0, 1e6)
            .describe("planner weight of the position snap"),
        ParamSpec::new("PLN_MU_L", ParamKind::F32, 1.0)
            .range(0.0, 1e6)
            .describe("planner weight of the arm-length term"),
        ParamSpec::new("PLN_DEGREE", ParamKind::U8, 11.0)
            .range(6.0, 15.0)
            .describe("Bernstein degree per leg"),
        ParamSpec::new("MPC_MODE", ParamKind::U8, 0.0)
            .range(0.0, 1.0)
            .describe("output mode: 0 direct (motors), 1 attitude (SET_ATTITUDE_TARGET)"),
        ParamSpec::new("MPC_NY", ParamKind::U16, 20.0)
            .range(1.0, 100.0)
            .describe("MPC prediction horizon, steps"),
        ParamSpec::new("MPC_NU", ParamKind::U16, 3.0)
            .range(1.0, 20.0)
            .describe("MPC control horizon, moves"),
        ParamSpec::new("MPC_POS_HZ", ParamKind::F32, 50.0)
            .range(1.0, 500.0)
            .describe("position loop rate, Hz (divides MPC_ATT_HZ)"),
        ParamSpec::new("MPC_ATT_HZ", ParamKind::F32, 250.0)
            .range(1.0, 1000.0)
            .describe("attitude loop rate, Hz (the FC's ATTITUDE rate)"),
        // PX4's "normal" mode on a UDP GCS link streams ATTITUDE at 15 Hz,
        // positions at 1-5 Hz: about 50 frames/s. At 50 Hz here (~330
        // frames/s) MAVProxy on a loaded machine fell behind and dropped.
        ParamSpec::new("TEL_RATE_HZ", ParamKind::F32, 10.0)
            .range(0.1, 250.0)
            .describe("rate of the fast telemetry to the GCS (and cap per FC stream passed on)"),
        ParamSpec::new("FS_FC_TIMEOUT", ParamKind::F32, 0.3)
            .range(0.01, 10.0)
            .describe(
                "FC state gap (s, and at least FS_FC_MISSED periods) after which it is stale",
            ),
        ParamSpec::new("FS_FC_MISSED", ParamKind::U16, 10.0)
            .range(2.0, 1000.0)
            .describe(
                "missed periods of the FC's ATTITUDE stream (measured) before its state is stale",
            ),
        ParamSpec::new("FS_TILT_MAX", ParamKind::F32, 60.0)
            .range(10.0, 180.0)
            .describe("tilt (deg) reported as lost attitude; on the ground it stops the motors"),
        ParamSpec::new("FS_GCS_TIMEOUT", ParamKind::F32, 5.0)
            .range(0.5, 600.0)
            .describe("GCS heartbeat lost after this (s)"),
        ParamSpec::new("FS_GCS_ACT", ParamKind::U8, FS_CONTINUE)
            .range(0.0, 2.0)
            .describe("on GCS loss in flight: 0 continue, 1 hold, 2 return to launch"),
        ParamSpec::new("FS_TRACK_ERR", ParamKind::F32, 2.0)
            .range(0.1, 100.0)
            .describe("position error from the reference (m) that aborts to a landing"),
        ParamSpec::new("EST_TAU", ParamKind::F32, 0.2)
            .range(0.0, 5.0)
            .describe(
                "complementary filter time constant on FC position and attitude, s (0 = raw)",
            ),
        ParamSpec::new("GOV_ENABLE", ParamKind::U8, 1.0)
            .range(0.0, 1.0)
            .describe(
                "reference governor: hold the plan's clock before a corridor while far off it (1 on)",
            ),
        ParamSpec::new("GOV_HOLD_MAX", ParamKind::F32, 5.0)
            .range(0.1, 600.0)
            .describe("longest governor hold (s) before the mission gives up to HOLD"),
        ParamSpec::new("TKO_ALT", ParamKind::F32, 1.0)
            .range(0.2, 100.0)
            .describe("take-off altitude when NAV_TAKEOFF gives none, m"),
        ParamSpec::new("TKO_SPEED", ParamKind::F32, 0.5)
            .range(0.05, 5.0)
            .describe("peak vertical speed of take-off, m/s"),
        ParamSpec::new("LND_SPEED", ParamKind::F32, 0.4)
            .range(0.05, 5.0)
            .describe("peak vertical speed of landing, m/s"),
    ];
    for s in specs.into_iter().chain(access_specs()) {
        t.register(s)?;
    }
    Ok(t)
}

/// Slots of the list parameters `GCS_SYSID_n` and `FWD_MSG_ID_n`.
pub const LIST_SLOTS: usize = 4;

/// Who may command, peers, and the bounds on hostile input
/// (docs/reliability.md).
fn access_specs() -> Vec<ParamSpec> {
    let mut v = Vec::new();
    for i in 1..=LIST_SLOTS {
        v.push(
            ParamSpec::new(&format!("GCS_SYSID_{i}"), ParamKind::U8, 0.0)
                .range(0.0, 255.0)
                .describe("a system id that may command (0 unused; all 0: any sender)"),
        );
    }
    for i in 1..=LIST_SLOTS {
        v.push(
            ParamSpec::new(&format!("FWD_MSG_ID_{i}"), ParamKind::U32, 0.0)
                .range(0.0, 16_777_215.0)
                .describe("a commanding message id passed on to the FC (0 unused)"),
        );
    }
    v.extend([
        ParamSpec::new("LNK_PEER_TMO", ParamKind::F32, 10.0)
            .range(1.0, 3600.0)
            .describe("a UDP peer silent this long (s) is forgotten"),
        ParamSpec::new("LNK_PEER_MAX", ParamKind::U16, 16.0)
            .range(1.0, 1024.0)
            .describe("UDP peers per link; the longest silent is dropped for a new one"),
        ParamSpec::new("MIS_MAX_ITEMS", ParamKind::U16, 500.0)
            .range(1.0, 1000.0)
            .describe("largest mission upload accepted (more: NO_SPACE)"),
        ParamSpec::new("TKO_ALT_MAX", ParamKind::F32, 120.0)
            .range(0.2, 1000.0)
            .describe("highest take-off altitude accepted, m"),
    ]);
    v
}
