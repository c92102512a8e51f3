//! The MAVLink mission protocol (mission_type MISSION), vehicle side, as a
//! sans-IO state machine.
//!
//! - Upload: MISSION_COUNT → MISSION_REQUEST_INT(seq) per item →
//!   MISSION_ITEM_INT → (the service validates) → MISSION_ACK. Legacy
//!   MISSION_ITEM is accepted (and then asked for with MISSION_REQUEST).
//! - Download: MISSION_REQUEST_LIST → MISSION_COUNT → MISSION_ITEM_INT on
//!   each MISSION_REQUEST_INT or legacy MISSION_REQUEST → MISSION_ACK.
//! - Clear: MISSION_CLEAR_ALL, or MISSION_COUNT with count 0.
//! - Set current: MISSION_SET_CURRENT → MISSION_CURRENT.
//!
//! One upload at a time: a second sender's MISSION_COUNT is refused with
//! MAV_MISSION_DENIED. The state machine does not accept an upload by
//! itself: when every item has arrived it emits
//! [`MissionEvent::UploadComplete`] and waits for
//! [`MissionProtocol::finish_upload`], so the service can validate and plan
//! first; an error there is sent as the final ACK and the mission held
//! before stays.
//!
//! Here: the state, the message dispatch and the timers; each exchange has
//! its own file (`upload`, `download`, `edits` for clear and set current),
//! and `convert` holds the item conversions to and from the wire.

// MISSION_ITEM, MISSION_REQUEST and MISSION_SET_CURRENT are deprecated in
// the spec but still sent by MAVProxy and older ground stations.
#![allow(deprecated)]

mod convert;
mod download;
mod edits;
mod upload;

use std::collections::HashMap;
use std::time::Duration;

use mavlink::dialects::common::{
    MavMessage, MavMissionResult, MavMissionType, MavSeverity, MISSION_ACK_DATA,
    MISSION_CURRENT_DATA,
};
use thiserror::Error;

use super::{Output, Remote, TextIds, TextSender};
use crate::mission::MissionItem;

pub use convert::{item_from_int, item_from_legacy, item_to_int, mission_count};

/// Timeouts and limits (the spec's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionConfig {
    /// Our system id (the vehicle's).
    pub system_id: u8,
    /// Our component id (1, the autopilot, for ground stations to see us).
    pub component_id: u8,
    /// Wait for the first item after MISSION_COUNT, and idle time after
    /// which a download is forgotten (times retries + 1).
    pub default_timeout: Duration,
    /// Wait for each further item.
    pub item_timeout: Duration,
    /// Re-requests of the wanted item before the upload is cancelled.
    pub max_retries: u8,
    /// Most items accepted (larger counts get MAV_MISSION_NO_SPACE).
    pub max_items: u16,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 1,
            default_timeout: Duration::from_millis(1500),
            item_timeout: Duration::from_millis(250),
            max_retries: 5,
            max_items: 1000,
        }
    }
}

/// What happened, for the service.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionEvent {
    /// Every item of an upload arrived. Validate, then call
    /// [`MissionProtocol::finish_upload`].
    UploadComplete {
        from: Remote,
        items: Vec<MissionItem>,
    },
    /// An upload ended without a new mission (timeout, cancelled by the
    /// sender, an item refused by the protocol). The old mission stays.
    UploadFailed {
        from: Remote,
        result: MavMissionResult,
        reason: String,
    },
    /// An upload was accepted by [`MissionProtocol::finish_upload`].
    MissionReplaced { from: Remote, items: usize },
    /// The mission was cleared (MISSION_CLEAR_ALL or a count of 0).
    MissionCleared { from: Remote },
    /// MISSION_SET_CURRENT moved the current item.
    CurrentChanged { seq: u16 },
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum MissionProtocolError {
    #[error("no upload is waiting for a decision")]
    NoUploadPending,
    #[error("item {seq}: {what} cannot be sent in MISSION_ITEM_INT")]
    Unrepresentable { seq: u16, what: String },
}

#[derive(Debug, Clone)]
enum Phase {
    Receiving {
        next: u16,
        retries: u8,
        deadline: Duration,
        /// The sender answered with legacy MISSION_ITEM: ask with
        /// MISSION_REQUEST from then on.
        legacy: bool,
    },
    /// All items in; the service is deciding.
    Validating,
}

#[derive(Debug, Clone)]
struct Upload {
    from: Remote,
    count: u16,
    items: Vec<MissionItem>,
    phase: Phase,
}

#[derive(Debug, Clone)]
struct Download {
    items: Vec<MissionItem>,
    deadline: Duration,
}

/// The final ACK of the last upload, re-sent if the sender repeats its last
/// item (it did not hear the ACK).
#[derive(Debug, Clone, Copy)]
struct LastAck {
    from: Remote,
    last_seq: u16,
    result: MavMissionResult,
}

/// The vehicle side of the mission protocol.
#[derive(Debug, Clone)]
pub struct MissionProtocol {
    cfg: MissionConfig,
    items: Vec<MissionItem>,
    current: u16,
    /// Changes with every new mission; sent as `opaque_id` so a ground
    /// station can tell whether its copy is still the vehicle's.
    mission_id: u32,
    upload: Option<Upload>,
    downloads: HashMap<Remote, Download>,
    last_ack: Option<LastAck>,
    texts: TextIds,
}

type Out = Output<MissionEvent>;

fn ack(to: Remote, result: MavMissionResult, mission_type: MavMissionType, id: u32) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: to.system_id,
        target_component: to.component_id,
        mavtype: result,
        mission_type,
        opaque_id: id,
    })
}

/// The ACK refusing a mission type this vehicle does not keep (FENCE, RALLY).
fn unsupported(to: Remote, mission_type: MavMissionType) -> MavMessage {
    ack(
        to,
        MavMissionResult::MAV_MISSION_UNSUPPORTED,
        mission_type,
        0,
    )
}

fn is_mission(t: MavMissionType) -> bool {
    t == MavMissionType::MAV_MISSION_TYPE_MISSION
}

impl MissionProtocol {
    pub fn new(cfg: MissionConfig) -> Self {
        Self {
            cfg,
            items: Vec::new(),
            current: 0,
            mission_id: 0,
            upload: None,
            downloads: HashMap::new(),
            last_ack: None,
            texts: TextIds::new(TextSender::Mission),
        }
    }

    /// Most items an upload may have from now on (larger: NO_SPACE).
    pub fn set_max_items(&mut self, n: u16) {
        self.cfg.max_items = n.max(1);
    }

    /// The mission held now: the items as they came, home item included.
    pub fn mission(&self) -> &[MissionItem] {
        &self.items
    }

    /// The current item.
    pub fn current(&self) -> u16 {
        self.current
    }

    /// The id sent as `opaque_id` (0 before any mission was set).
    pub fn mission_id(&self) -> u32 {
        self.mission_id
    }

    /// An upload is in progress (receiving or waiting for a decision).
    pub fn upload_in_progress(&self) -> bool {
        self.upload.is_some()
    }

    /// Hold `items` (e.g. a mission loaded from a file) as if uploaded.
    /// Every item must be sendable in MISSION_ITEM_INT.
    pub fn set_mission(&mut self, items: Vec<MissionItem>) -> Result<(), MissionProtocolError> {
        for it in &items {
            item_to_int(it, 0, 0)?;
        }
        self.items = items;
        for (i, it) in self.items.iter_mut().enumerate() {
            it.seq = i as u16;
        }
        self.current = 0;
        self.bump_id();
        Ok(())
    }

    /// Move the current item (the commander reached a waypoint). Returns
    /// false if there is no such item.
    pub fn set_current(&mut self, seq: u16) -> bool {
        if (seq as usize) < self.items.len() {
            self.current = seq;
            true
        } else {
            false
        }
    }

    /// MISSION_CURRENT for the held mission (for telemetry on change).
    pub fn mission_current(&self) -> MavMessage {
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: self.current,
            total: self.items.len() as u16,
            mission_id: self.mission_id,
            ..Default::default()
        })
    }

    fn bump_id(&mut self) {
        self.mission_id = self.mission_id.wrapping_add(1).max(1);
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.cfg.system_id || target_system == 0)
            && (target_component == self.cfg.component_id || target_component == 0)
    }

    fn text(&mut self, out: &mut Out, to: Remote, severity: MavSeverity, text: &str) {
        for m in self.texts.text(severity, text) {
            out.push(to, m);
        }
    }

    /// The earliest time [`poll`](Self::poll) has something to do.
    pub fn next_deadline(&self) -> Option<Duration> {
        let up = match &self.upload {
            Some(Upload {
                phase: Phase::Receiving { deadline, .. },
                ..
            }) => Some(*deadline),
            _ => None,
        };
        self.downloads.values().map(|d| d.deadline).chain(up).min()
    }

    /// Handle one received message. Messages that are not for us, or not
    /// part of the mission protocol, produce nothing.
    pub fn handle(&mut self, now: Duration, from: Remote, msg: &MavMessage) -> Out {
        let mut out = Out::new();
        match msg {
            MavMessage::MISSION_COUNT(d) if self.for_us(d.target_system, d.target_component) => {
                self.on_count(now, from, d.count, d.mission_type, &mut out)
            }
            MavMessage::MISSION_ITEM_INT(d)
                if self.for_us(d.target_system, d.target_component)
                    && is_mission(d.mission_type) =>
            {
                self.on_item(now, from, item_from_int(d), false, &mut out)
            }
            MavMessage::MISSION_ITEM(d)
                if self.for_us(d.target_system, d.target_component)
                    && is_mission(d.mission_type) =>
            {
                self.on_item(now, from, item_from_legacy(d), true, &mut out)
            }
            MavMessage::MISSION_REQUEST_LIST(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                self.on_request_list(now, from, d.mission_type, &mut out)
            }
            MavMessage::MISSION_REQUEST_INT(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                self.on_request(now, from, d.seq, d.mission_type, &mut out)
            }
            MavMessage::MISSION_REQUEST(d) if self.for_us(d.target_system, d.target_component) => {
                self.on_request(now, from, d.seq, d.mission_type, &mut out)
            }
            MavMessage::MISSION_ACK(d) if self.for_us(d.target_system, d.target_component) => {
                self.on_ack(from, d.mavtype, d.mission_type, &mut out)
            }
            MavMessage::MISSION_CLEAR_ALL(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                self.on_clear(from, d.mission_type, &mut out)
            }
            MavMessage::MISSION_SET_CURRENT(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                self.on_set_current(from, d.seq, &mut out)
            }
            // Partial transfers are not supported: say so rather than let
            // the sender time out.
            MavMessage::MISSION_WRITE_PARTIAL_LIST(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                out.push(from, unsupported(from, d.mission_type))
            }
            MavMessage::MISSION_REQUEST_PARTIAL_LIST(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                out.push(from, unsupported(from, d.mission_type))
            }
            _ => {}
        }
        out
    }

    /// Retries and timeouts due at `now`.
    pub fn poll(&mut self, now: Duration) -> Out {
        let mut out = Out::new();
        self.downloads.retain(|_, d| d.deadline > now);
        let Some(up) = &mut self.upload else {
            return out;
        };
        let Phase::Receiving {
            next,
            retries,
            deadline,
            ..
        } = &mut up.phase
        else {
            return out;
        };
        if *deadline > now {
            return out;
        }
        if *retries < self.cfg.max_retries {
            *retries += 1;
            self.request(now, &mut out);
        } else {
            let (from, seq) = (up.from, *next);
            self.fail_upload(
                from,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                format!(
                    "mission upload timed out waiting for item {seq} after {} retries",
                    self.cfg.max_retries
                ),
                &mut out,
            );
        }
        out
    }

    fn on_ack(
        &mut self,
        from: Remote,
        result: MavMissionResult,
        mission_type: MavMissionType,
        out: &mut Out,
    ) {
        if !is_mission(mission_type) {
            return;
        }
        self.downloads.remove(&from);
        let cancelled = matches!(
            &self.upload,
            Some(Upload { from: f, phase: Phase::Receiving { .. }, .. }) if *f == from
        );
        if cancelled && result != MavMissionResult::MAV_MISSION_ACCEPTED {
            self.upload = None;
            out.events.push(MissionEvent::UploadFailed {
                from,
                result,
                reason: "mission upload cancelled by the ground station".into(),
            });
        }
    }
}

#[cfg(test)]
mod tests;
