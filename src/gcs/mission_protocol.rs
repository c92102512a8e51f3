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

// MISSION_ITEM, MISSION_REQUEST and MISSION_SET_CURRENT are deprecated in
// the spec but still sent by MAVProxy and older ground stations.
#![allow(deprecated)]

use std::collections::HashMap;
use std::time::Duration;

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MavSeverity, MISSION_ACK_DATA,
    MISSION_COUNT_DATA, MISSION_CURRENT_DATA, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA,
};
use num_traits::FromPrimitive;
use thiserror::Error;

use super::{status_text, Output, Remote};
use crate::mission::{MissionItem, MissionItemFloat, MissionItemInt};
use morphlink_wire::payload::MissionItemView;
use morphlink_wire::{RawFrame, Unparsed};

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
    text_id: u16,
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
            text_id: 0,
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
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for m in status_text(severity, text, self.text_id) {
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

    /// Handle a frame the dialect could not parse. A MISSION_ITEM(_INT)
    /// with an unknown command or frame, the wanted item of the running
    /// upload, is refused with MAV_MISSION_UNSUPPORTED /
    /// MAV_MISSION_UNSUPPORTED_FRAME (instead of a silent timeout).
    pub fn handle_unparsed(&mut self, now: Duration, from: Remote, raw: &RawFrame) -> Out {
        let mut out = Out::new();
        let Some(item) = MissionItemView::of(raw) else {
            return out;
        };
        if !matches!(raw.reason, Unparsed::InvalidEnum { .. }) {
            return out;
        }
        let MissionItemView {
            seq,
            command,
            frame,
            ..
        } = item;
        if !self.for_us(item.target_system, item.target_component) || item.mission_type != 0 {
            return out;
        }
        let next = match &self.upload {
            Some(Upload {
                from: f,
                phase: Phase::Receiving { next, .. },
                ..
            }) if *f == from => *next,
            _ => return out,
        };
        if seq != next {
            self.request(now, &mut out);
            return out;
        }
        let (result, reason) = if MavFrame::from_u8(frame).is_none() {
            (
                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
                format!("mission item {seq}: frame {frame} not supported"),
            )
        } else if MavCmd::from_u16(command).is_none() {
            (
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
                format!("mission item {seq}: command {command} not supported"),
            )
        } else {
            (
                MavMissionResult::MAV_MISSION_ERROR,
                format!("mission item {seq}: unreadable"),
            )
        };
        self.fail_upload(from, result, reason, &mut out);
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

    /// Decide the upload that emitted [`MissionEvent::UploadComplete`]:
    /// `Ok` holds the new mission and sends MAV_MISSION_ACCEPTED; `Err`
    /// sends that result code and the text (STATUSTEXT) and keeps the
    /// mission held before.
    pub fn finish_upload(
        &mut self,
        result: Result<(), (MavMissionResult, String)>,
    ) -> Result<Out, MissionProtocolError> {
        let Some(Upload {
            from,
            count,
            items,
            phase: Phase::Validating,
        }) = self.upload.take()
        else {
            return Err(MissionProtocolError::NoUploadPending);
        };
        let mut out = Out::new();
        let code = match result {
            Ok(()) => {
                let n = items.len();
                self.items = items;
                self.current = 0;
                self.bump_id();
                out.events
                    .push(MissionEvent::MissionReplaced { from, items: n });
                MavMissionResult::MAV_MISSION_ACCEPTED
            }
            Err((code, text)) => {
                self.text(&mut out, from, MavSeverity::MAV_SEVERITY_ERROR, &text);
                code
            }
        };
        out.push(
            from,
            ack(
                from,
                code,
                MavMissionType::MAV_MISSION_TYPE_MISSION,
                self.mission_id,
            ),
        );
        self.last_ack = Some(LastAck {
            from,
            last_seq: count.saturating_sub(1),
            result: code,
        });
        Ok(out)
    }

    /// Send the request for the wanted item and re-arm its timer.
    fn request(&mut self, now: Duration, out: &mut Out) {
        let cfg = self.cfg;
        let Some(up) = &mut self.upload else { return };
        let Phase::Receiving {
            next,
            deadline,
            legacy,
            ..
        } = &mut up.phase
        else {
            return;
        };
        *deadline = now
            + if *next == 0 {
                cfg.default_timeout
            } else {
                cfg.item_timeout
            };
        let (ts, tc, seq) = (up.from.system_id, up.from.component_id, *next);
        let mission_type = MavMissionType::MAV_MISSION_TYPE_MISSION;
        let msg = if *legacy {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq,
                target_system: ts,
                target_component: tc,
                mission_type,
            })
        } else {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: ts,
                target_component: tc,
                mission_type,
            })
        };
        out.push(up.from, msg);
    }

    fn fail_upload(
        &mut self,
        from: Remote,
        result: MavMissionResult,
        reason: String,
        out: &mut Out,
    ) {
        self.upload = None;
        out.push(
            from,
            ack(from, result, MavMissionType::MAV_MISSION_TYPE_MISSION, 0),
        );
        self.text(out, from, MavSeverity::MAV_SEVERITY_ERROR, &reason);
        out.events.push(MissionEvent::UploadFailed {
            from,
            result,
            reason,
        });
    }

    fn clear(&mut self, from: Remote, out: &mut Out) {
        self.items.clear();
        self.current = 0;
        self.bump_id();
        out.events.push(MissionEvent::MissionCleared { from });
    }

    fn on_count(
        &mut self,
        now: Duration,
        from: Remote,
        count: u16,
        mission_type: MavMissionType,
        out: &mut Out,
    ) {
        if !is_mission(mission_type) {
            out.push(from, unsupported(from, mission_type));
            return;
        }
        if let Some(up) = &self.upload {
            if up.from != from {
                out.push(
                    from,
                    ack(from, MavMissionResult::MAV_MISSION_DENIED, mission_type, 0),
                );
                self.text(
                    out,
                    from,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "mission upload refused: another ground station is uploading",
                );
                return;
            }
            if matches!(up.phase, Phase::Validating) {
                // The decision on this very upload is pending; it ends
                // with an ACK either way.
                return;
            }
            // The same sender starts over (it missed our first request).
        }
        self.last_ack = None;
        if count == 0 {
            self.upload = None;
            self.clear(from, out);
            out.push(
                from,
                ack(
                    from,
                    MavMissionResult::MAV_MISSION_ACCEPTED,
                    mission_type,
                    self.mission_id,
                ),
            );
            return;
        }
        if count > self.cfg.max_items {
            self.upload = None;
            out.push(
                from,
                ack(
                    from,
                    MavMissionResult::MAV_MISSION_NO_SPACE,
                    mission_type,
                    0,
                ),
            );
            let t = format!(
                "mission upload refused: {count} items, at most {} fit",
                self.cfg.max_items
            );
            self.text(out, from, MavSeverity::MAV_SEVERITY_ERROR, &t);
            return;
        }
        self.upload = Some(Upload {
            from,
            count,
            items: Vec::with_capacity(count as usize),
            phase: Phase::Receiving {
                next: 0,
                retries: 0,
                deadline: now,
                legacy: false,
            },
        });
        self.request(now, out);
    }

    fn on_item(
        &mut self,
        now: Duration,
        from: Remote,
        item: MissionItem,
        legacy_msg: bool,
        out: &mut Out,
    ) {
        let Some(up) = &mut self.upload else {
            // Our final ACK may have been lost: answer the repeated last
            // item with it again.
            if let Some(a) = self.last_ack {
                if a.from == from && a.last_seq == item.seq {
                    out.push(
                        from,
                        ack(
                            from,
                            a.result,
                            MavMissionType::MAV_MISSION_TYPE_MISSION,
                            self.mission_id,
                        ),
                    );
                }
            }
            return;
        };
        if up.from != from {
            return;
        }
        let Phase::Receiving {
            next,
            retries,
            legacy,
            ..
        } = &mut up.phase
        else {
            return;
        };
        if legacy_msg {
            *legacy = true;
        }
        if item.seq != *next {
            // Out of sequence: drop it and ask for the wanted one again.
            self.request(now, out);
            return;
        }
        up.items.push(item);
        *next += 1;
        *retries = 0;
        if *next == up.count {
            up.phase = Phase::Validating;
            out.events.push(MissionEvent::UploadComplete {
                from,
                items: up.items.clone(),
            });
        } else {
            self.request(now, out);
        }
    }

    fn on_request_list(
        &mut self,
        now: Duration,
        from: Remote,
        mission_type: MavMissionType,
        out: &mut Out,
    ) {
        if !is_mission(mission_type) {
            out.push(from, unsupported(from, mission_type));
            return;
        }
        if self.items.is_empty() {
            self.downloads.remove(&from);
        } else {
            // Serve a snapshot: an upload accepted meanwhile must not mix
            // two missions in one download.
            self.downloads.insert(
                from,
                Download {
                    items: self.items.clone(),
                    deadline: now + self.download_idle(),
                },
            );
        }
        out.push(
            from,
            MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: self.items.len() as u16,
                target_system: from.system_id,
                target_component: from.component_id,
                mission_type,
                opaque_id: self.mission_id,
            }),
        );
    }

    fn download_idle(&self) -> Duration {
        self.cfg.default_timeout * (self.cfg.max_retries as u32 + 1)
    }

    fn on_request(
        &mut self,
        now: Duration,
        from: Remote,
        seq: u16,
        mission_type: MavMissionType,
        out: &mut Out,
    ) {
        if !is_mission(mission_type) {
            out.push(from, unsupported(from, mission_type));
            return;
        }
        let idle = self.download_idle();
        let items = match self.downloads.get_mut(&from) {
            Some(d) => {
                d.deadline = now + idle;
                &d.items
            }
            // A request without a list first: answer from the mission held.
            None => &self.items,
        };
        match items.get(seq as usize) {
            Some(it) => match item_to_int(it, from.system_id, from.component_id) {
                Ok(mut d) => {
                    d.seq = seq;
                    out.push(from, MavMessage::MISSION_ITEM_INT(d));
                }
                Err(_) => out.push(
                    from,
                    ack(from, MavMissionResult::MAV_MISSION_ERROR, mission_type, 0),
                ),
            },
            None => out.push(
                from,
                ack(
                    from,
                    MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                    mission_type,
                    0,
                ),
            ),
        }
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

    fn on_clear(&mut self, from: Remote, mission_type: MavMissionType, out: &mut Out) {
        let all = mission_type == MavMissionType::MAV_MISSION_TYPE_ALL;
        if !is_mission(mission_type) && !all {
            out.push(from, unsupported(from, mission_type));
            return;
        }
        if let Some(up) = &self.upload {
            if up.from != from {
                out.push(
                    from,
                    ack(from, MavMissionResult::MAV_MISSION_DENIED, mission_type, 0),
                );
                return;
            }
            self.upload = None;
        }
        self.last_ack = None;
        self.clear(from, out);
        out.push(
            from,
            ack(
                from,
                MavMissionResult::MAV_MISSION_ACCEPTED,
                mission_type,
                self.mission_id,
            ),
        );
    }

    fn on_set_current(&mut self, from: Remote, seq: u16, out: &mut Out) {
        if self.set_current(seq) {
            out.events.push(MissionEvent::CurrentChanged { seq });
        } else {
            let t = format!(
                "set current refused: no item {seq} (mission has {})",
                self.items.len()
            );
            self.text(out, from, MavSeverity::MAV_SEVERITY_WARNING, &t);
        }
        // Either way the sender learns which item is current.
        out.push(from, self.mission_current());
    }
}

/// A MISSION_ITEM_INT as a [`MissionItem`], through the mission module's
/// one copy of the wire scalings (degrees·1e7 in every global frame — QGC's
/// frame 3 included —, metres·1e4 in local frames).
pub fn item_from_int(d: &MISSION_ITEM_INT_DATA) -> MissionItem {
    MissionItem::from_item_int(&MissionItemInt {
        seq: d.seq,
        frame: d.frame as u8,
        command: d.command as u16,
        current: d.current,
        autocontinue: d.autocontinue,
        param1: d.param1,
        param2: d.param2,
        param3: d.param3,
        param4: d.param4,
        x: d.x,
        y: d.y,
        z: d.z,
    })
}

/// A legacy MISSION_ITEM (float x/y: degrees or metres) as a [`MissionItem`].
pub fn item_from_legacy(d: &MISSION_ITEM_DATA) -> MissionItem {
    MissionItem::from_item_float(&MissionItemFloat {
        seq: d.seq,
        frame: d.frame as u8,
        command: d.command as u16,
        current: d.current,
        autocontinue: d.autocontinue,
        param1: d.param1,
        param2: d.param2,
        param3: d.param3,
        param4: d.param4,
        x: d.x,
        y: d.y,
        z: d.z,
    })
}

/// A [`MissionItem`] as MISSION_ITEM_INT addressed to a ground station.
pub fn item_to_int(
    it: &MissionItem,
    target_system: u8,
    target_component: u8,
) -> Result<MISSION_ITEM_INT_DATA, MissionProtocolError> {
    let command = MavCmd::from_u16(it.command).ok_or(MissionProtocolError::Unrepresentable {
        seq: it.seq,
        what: format!("command {}", it.command),
    })?;
    let frame = MavFrame::from_u8(it.frame).ok_or(MissionProtocolError::Unrepresentable {
        seq: it.seq,
        what: format!("frame {}", it.frame),
    })?;
    let w = it
        .to_item_int()
        .map_err(|e| MissionProtocolError::Unrepresentable {
            seq: it.seq,
            what: e.reason(),
        })?;
    Ok(MISSION_ITEM_INT_DATA {
        param1: w.param1,
        param2: w.param2,
        param3: w.param3,
        param4: w.param4,
        x: w.x,
        y: w.y,
        z: w.z,
        seq: w.seq,
        command,
        target_system,
        target_component,
        frame,
        current: w.current,
        autocontinue: w.autocontinue,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gcs::Outgoing;
    use crate::link::{LinkId, PeerId};
    use mavlink::dialects::common::{
        MISSION_CLEAR_ALL_DATA, MISSION_REQUEST_LIST_DATA, MISSION_SET_CURRENT_DATA,
    };
    use mavlink::{MavHeader, MavlinkVersion};

    const MS: Duration = Duration::from_millis(1);

    fn gcs(n: u32) -> Remote {
        Remote {
            peer: PeerId {
                link: LinkId(0),
                index: n,
            },
            system_id: 255,
            component_id: 190 + n as u8,
        }
    }

    fn proto() -> MissionProtocol {
        MissionProtocol::new(MissionConfig::default())
    }

    fn count(n: u16, mission_type: MavMissionType) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            target_system: 1,
            target_component: 1,
            mission_type,
            opaque_id: 0,
        })
    }

    fn mission_count(n: u16) -> MavMessage {
        count(n, MavMissionType::MAV_MISSION_TYPE_MISSION)
    }

    /// A local-NED waypoint (or a global home at seq 0).
    fn item(seq: u16) -> MissionItem {
        if seq == 0 {
            MissionItem {
                seq,
                frame: 0,
                command: 16,
                current: true,
                autocontinue: true,
                params: [0.0; 4],
                x: 47.397742,
                y: 8.545594,
                z: 488.0,
            }
        } else {
            MissionItem {
                seq,
                frame: 1,
                command: 16,
                current: false,
                autocontinue: true,
                params: [0.5, 0.0, 0.0, f64::NAN],
                x: seq as f64 * 1.25,
                y: -2.5,
                z: -1.5,
            }
        }
    }

    fn item_msg(seq: u16) -> MavMessage {
        let mut d = item_to_int(&item(seq), 1, 0).unwrap();
        d.seq = seq;
        MavMessage::MISSION_ITEM_INT(d)
    }

    fn requested(out: &Out) -> Vec<u16> {
        out.send
            .iter()
            .filter_map(|o| match &o.msg {
                MavMessage::MISSION_REQUEST_INT(r) => Some(r.seq),
                MavMessage::MISSION_REQUEST(r) => Some(r.seq),
                _ => None,
            })
            .collect()
    }

    fn acks(out: &Out) -> Vec<(MavMissionResult, MavMissionType)> {
        out.send
            .iter()
            .filter_map(|o| match &o.msg {
                MavMessage::MISSION_ACK(a) => Some((a.mavtype, a.mission_type)),
                _ => None,
            })
            .collect()
    }

    fn same_item(a: &MissionItem, b: &MissionItem) -> bool {
        let eq = |x: f64, y: f64| (x.is_nan() && y.is_nan()) || (x - y).abs() < 1e-6;
        a.seq == b.seq
            && a.frame == b.frame
            && a.command == b.command
            && a.current == b.current
            && a.autocontinue == b.autocontinue
            && (0..4).all(|i| eq(a.params[i], b.params[i]))
            && eq(a.x, b.x)
            && eq(a.y, b.y)
            && eq(a.z, b.z)
    }

    /// Upload `n` items from `from` and accept them.
    fn upload(p: &mut MissionProtocol, from: Remote, n: u16) -> Vec<MissionItem> {
        let out = p.handle(Duration::ZERO, from, &mission_count(n));
        assert_eq!(requested(&out), vec![0]);
        let mut items = None;
        for s in 0..n {
            let out = p.handle(Duration::ZERO, from, &item_msg(s));
            if s + 1 < n {
                assert_eq!(requested(&out), vec![s + 1]);
            } else {
                assert!(out.send.is_empty(), "no ACK before the decision");
                match &out.events[..] {
                    [MissionEvent::UploadComplete { from: f, items: it }] => {
                        assert_eq!(*f, from);
                        items = Some(it.clone());
                    }
                    e => panic!("{e:?}"),
                }
            }
        }
        let out = p.finish_upload(Ok(())).unwrap();
        assert_eq!(
            acks(&out),
            vec![(
                MavMissionResult::MAV_MISSION_ACCEPTED,
                MavMissionType::MAV_MISSION_TYPE_MISSION
            )]
        );
        items.unwrap()
    }

    #[test]
    fn upload_then_download_returns_the_items_unchanged() {
        let mut p = proto();
        let g = gcs(1);
        let got = upload(&mut p, g, 4);
        for (s, it) in got.iter().enumerate() {
            assert!(same_item(it, &item(s as u16)), "{it:?}");
        }
        assert_eq!(p.mission().len(), 4);
        // Replies go to the sender's own ids.
        let out = p.handle(
            Duration::ZERO,
            g,
            &MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 0, // "any component" (pymavlink's default)
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }),
        );
        match &out.send[..] {
            [Outgoing {
                to,
                msg: MavMessage::MISSION_COUNT(c),
            }] => {
                assert_eq!(*to, g);
                assert_eq!(c.count, 4);
                assert_eq!((c.target_system, c.target_component), (255, 191));
                assert_eq!(c.opaque_id, p.mission_id());
            }
            o => panic!("{o:?}"),
        }
        for s in 0..4u16 {
            let out = p.handle(
                Duration::ZERO,
                g,
                &MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq: s,
                    target_system: 1,
                    target_component: 1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                }),
            );
            let MavMessage::MISSION_ITEM_INT(d) = &out.send[0].msg else {
                panic!("{out:?}")
            };
            assert!(same_item(&item_from_int(d), &item(s)));
            assert_eq!((d.target_system, d.target_component), (255, 191));
        }
        // The wire carries degE7 for home and metres·1e4 locally.
        let home = item_to_int(&item(0), 255, 190).unwrap();
        assert_eq!((home.x, home.y), (473_977_420, 85_455_940));
        let wp = item_to_int(&item(2), 255, 190).unwrap();
        assert_eq!((wp.x, wp.y), (25_000, -25_000));
        // Past the end: INVALID_SEQUENCE.
        let out = p.handle(
            Duration::ZERO,
            g,
            &MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: 4,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }),
        );
        assert_eq!(
            acks(&out)[0].0,
            MavMissionResult::MAV_MISSION_INVALID_SEQUENCE
        );
    }

    #[test]
    fn messages_for_another_vehicle_are_ignored() {
        let mut p = proto();
        let mut m = mission_count(3);
        if let MavMessage::MISSION_COUNT(c) = &mut m {
            c.target_system = 2;
        }
        assert!(p.handle(Duration::ZERO, gcs(1), &m).is_empty());
        assert!(!p.upload_in_progress());
    }

    #[test]
    fn out_of_sequence_item_is_dropped_and_the_wanted_one_asked_again() {
        let mut p = proto();
        let g = gcs(1);
        p.handle(Duration::ZERO, g, &mission_count(3));
        p.handle(Duration::ZERO, g, &item_msg(0));
        let out = p.handle(Duration::ZERO, g, &item_msg(2));
        assert_eq!(requested(&out), vec![1]);
        assert!(out.events.is_empty());
        // A duplicate of an earlier item too.
        let out = p.handle(Duration::ZERO, g, &item_msg(0));
        assert_eq!(requested(&out), vec![1]);
        p.handle(Duration::ZERO, g, &item_msg(1));
        let out = p.handle(Duration::ZERO, g, &item_msg(2));
        let [MissionEvent::UploadComplete { items, .. }] = &out.events[..] else {
            panic!("{out:?}")
        };
        assert_eq!(items.iter().map(|i| i.seq).collect::<Vec<_>>(), [0, 1, 2]);
    }

    #[test]
    fn repeats_of_the_last_item_wait_for_the_plan_then_get_the_same_ack() {
        // On a lossy link the ground station re-sends its last item while
        // it hears no ACK: silence while the plan is made, then the ACK,
        // and the same ACK again for a repeat after it (it was lost).
        let mut p = proto();
        let g = gcs(1);
        p.handle(Duration::ZERO, g, &mission_count(2));
        p.handle(Duration::ZERO, g, &item_msg(0));
        let out = p.handle(Duration::ZERO, g, &item_msg(1));
        assert_eq!(out.events.len(), 1, "{out:?}");
        for k in 1..4 {
            let out = p.handle(k * 1500 * MS, g, &item_msg(1));
            assert!(out.send.is_empty() && out.events.is_empty(), "{out:?}");
            assert!(
                p.poll(k * 1500 * MS).send.is_empty(),
                "no timeout while deciding"
            );
        }
        let out = p.finish_upload(Ok(())).unwrap();
        let id = p.mission_id();
        let ack_of = |out: &Out| -> Vec<(MavMissionResult, u32)> {
            out.send
                .iter()
                .filter_map(|o| match &o.msg {
                    MavMessage::MISSION_ACK(a) => Some((a.mavtype, a.opaque_id)),
                    _ => None,
                })
                .collect()
        };
        let accepted = vec![(MavMissionResult::MAV_MISSION_ACCEPTED, id)];
        assert_eq!(ack_of(&out), accepted);
        for _ in 0..2 {
            let out = p.handle(7000 * MS, g, &item_msg(1));
            assert_eq!(ack_of(&out), accepted);
            assert!(out.events.is_empty(), "a repeat is not a new upload");
        }
        // An older item, or another sender's, gets nothing.
        assert!(p.handle(7000 * MS, g, &item_msg(0)).send.is_empty());
        assert!(p.handle(7000 * MS, gcs(2), &item_msg(1)).send.is_empty());
        assert_eq!(p.mission().len(), 2);
        // A refusal is repeated the same way, and the old mission stays.
        p.handle(8000 * MS, g, &mission_count(3));
        for s in 0..3 {
            p.handle(8000 * MS, g, &item_msg(s));
        }
        let refused = |out: &Out| {
            out.send.iter().any(|o| {
                matches!(&o.msg, MavMessage::MISSION_ACK(a)
                    if a.mavtype == MavMissionResult::MAV_MISSION_INVALID_PARAM1)
            })
        };
        let out = p
            .finish_upload(Err((
                MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                "corridor too narrow".into(),
            )))
            .unwrap();
        assert!(refused(&out));
        assert!(refused(&p.handle(9000 * MS, g, &item_msg(2))));
        assert_eq!(p.mission().len(), 2);
    }

    #[test]
    fn timeouts_re_request_then_cancel_after_five_retries() {
        let mut p = proto();
        let g = gcs(1);
        p.handle(Duration::ZERO, g, &mission_count(3));
        // First item: the default timeout (1500 ms).
        assert!(p.poll(1499 * MS).is_empty());
        assert_eq!(p.next_deadline(), Some(1500 * MS));
        assert_eq!(requested(&p.poll(1500 * MS)), vec![0]);
        let t = 1500 * MS;
        p.handle(t, g, &item_msg(0));
        // Further items: 250 ms each, five retries, then cancelled.
        let mut now = t;
        for _ in 0..5 {
            now += 250 * MS;
            let out = p.poll(now);
            assert_eq!(requested(&out), vec![1], "at {now:?}");
        }
        now += 250 * MS;
        let out = p.poll(now);
        assert_eq!(
            acks(&out),
            vec![(
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                MavMissionType::MAV_MISSION_TYPE_MISSION
            )]
        );
        assert!(matches!(
            &out.events[..],
            [MissionEvent::UploadFailed { result: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED, reason, .. }]
                if reason.contains("item 1")
        ));
        assert!(!p.upload_in_progress());
        assert!(p.mission().is_empty());
        // A retry answered in time resets the count.
        p.handle(now, g, &mission_count(2));
        now += 1500 * MS;
        assert_eq!(requested(&p.poll(now)), vec![0]);
        p.handle(now, g, &item_msg(0));
        assert_eq!(p.next_deadline(), Some(now + 250 * MS));
    }

    #[test]
    fn second_peer_is_denied_while_an_upload_runs() {
        let mut p = proto();
        let (a, b) = (gcs(1), gcs(2));
        p.handle(Duration::ZERO, a, &mission_count(2));
        let out = p.handle(Duration::ZERO, b, &mission_count(5));
        assert_eq!(out.send[0].to, b);
        assert_eq!(
            acks(&out),
            vec![(
                MavMissionResult::MAV_MISSION_DENIED,
                MavMissionType::MAV_MISSION_TYPE_MISSION
            )]
        );
        // b's items do not disturb a's upload.
        assert!(p.handle(Duration::ZERO, b, &item_msg(0)).send.is_empty());
        // b cannot clear meanwhile either.
        let clear = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        assert_eq!(
            acks(&p.handle(Duration::ZERO, b, &clear))[0].0,
            MavMissionResult::MAV_MISSION_DENIED
        );
        p.handle(Duration::ZERO, a, &item_msg(0));
        let out = p.handle(Duration::ZERO, a, &item_msg(1));
        assert_eq!(out.events.len(), 1);
        // While validating, b is still refused.
        assert_eq!(
            acks(&p.handle(Duration::ZERO, b, &mission_count(1)))[0].0,
            MavMissionResult::MAV_MISSION_DENIED
        );
        p.finish_upload(Ok(())).unwrap();
        // Afterwards b may upload.
        upload(&mut p, b, 3);
        assert_eq!(p.mission().len(), 3);
    }

    #[test]
    fn error_ack_keeps_the_old_mission() {
        let mut p = proto();
        let g = gcs(1);
        upload(&mut p, g, 3);
        let before = p.mission().to_vec();
        let id = p.mission_id();
        p.handle(Duration::ZERO, g, &mission_count(2));
        p.handle(Duration::ZERO, g, &item_msg(0));
        p.handle(Duration::ZERO, g, &item_msg(1));
        let out = p
            .finish_upload(Err((
                MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                "item 1: corridor half-width 0.05 m is narrower than the arm (0.11 m)".into(),
            )))
            .unwrap();
        assert_eq!(
            acks(&out),
            vec![(
                MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                MavMissionType::MAV_MISSION_TYPE_MISSION
            )]
        );
        let text: String = out
            .send
            .iter()
            .filter_map(|o| match &o.msg {
                MavMessage::STATUSTEXT(s) => Some(super::super::char_array_text(&s.text[..])),
                _ => None,
            })
            .collect();
        assert!(text.contains("item 1: corridor"), "{text}");
        assert_eq!(p.mission().len(), before.len());
        assert!(p
            .mission()
            .iter()
            .zip(&before)
            .all(|(a, b)| same_item(a, b)));
        assert_eq!(p.mission_id(), id);
        assert_eq!(
            p.finish_upload(Ok(())).unwrap_err(),
            MissionProtocolError::NoUploadPending
        );
        // The sender repeats its last item (ACK lost): the same ACK again.
        let out = p.handle(Duration::ZERO, g, &item_msg(1));
        assert_eq!(
            acks(&out)[0].0,
            MavMissionResult::MAV_MISSION_INVALID_PARAM1
        );
    }

    #[test]
    fn a_final_item_resent_during_a_long_plan_neither_restarts_it_nor_times_out() {
        // A 100-leg upload planned for longer than any ground station's
        // final-ACK timeout (MAVSDK 2.5 s, QGC 1.5 s: docs/benchmarks.md,
        // Planner): the GCS re-sends its final item, and even its
        // MISSION_COUNT, while the plan runs. Planning starts once (one
        // UploadComplete), nothing is answered or timed out meanwhile, and
        // the ACK goes out the moment the plan is done.
        let mut p = proto();
        let g = gcs(1);
        let n = 100;
        p.handle(Duration::ZERO, g, &mission_count(n));
        let mut completes = 0;
        for s in 0..n {
            completes += p.handle(Duration::ZERO, g, &item_msg(s)).events.len();
        }
        assert_eq!(completes, 1);
        for k in 1..=20u32 {
            let now = k * 500 * MS;
            let resend = if k % 5 == 0 {
                mission_count(n)
            } else {
                item_msg(n - 1)
            };
            let out = p.handle(now, g, &resend);
            assert!(out.send.is_empty() && out.events.is_empty(), "{out:?}");
            let out = p.poll(now);
            assert!(out.send.is_empty() && out.events.is_empty(), "{out:?}");
        }
        let out = p.finish_upload(Ok(())).unwrap();
        let accepted: Vec<_> = out
            .send
            .iter()
            .filter(|o| {
                matches!(&o.msg, MavMessage::MISSION_ACK(a)
                    if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)
            })
            .collect();
        assert_eq!(accepted.len(), 1, "{out:?}");
        assert_eq!(accepted[0].to, g);
        assert_eq!(p.mission().len(), usize::from(n));
        // Its repeat after the ACK (the ACK was lost) gets the same ACK.
        let again = p.handle(11_000 * MS, g, &item_msg(n - 1));
        assert_eq!(acks(&again), acks(&out));
    }

    #[test]
    fn legacy_mission_item_and_request() {
        let mut p = proto();
        let g = gcs(1);
        p.handle(Duration::ZERO, g, &mission_count(2));
        let legacy = |seq: u16, x: f32, y: f32, frame: MavFrame| {
            MavMessage::MISSION_ITEM(MISSION_ITEM_DATA {
                param1: 1.0,
                x,
                y,
                z: 10.0,
                seq,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                target_system: 1,
                target_component: 1,
                frame,
                current: 0,
                autocontinue: 1,
                ..Default::default()
            })
        };
        let out = p.handle(
            Duration::ZERO,
            g,
            &legacy(0, 47.5, 8.5, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT),
        );
        // Asked back in the sender's own dialect.
        assert!(matches!(out.send[0].msg, MavMessage::MISSION_REQUEST(ref r) if r.seq == 1));
        let out = p.handle(
            Duration::ZERO,
            g,
            &legacy(1, 3.0, -4.0, MavFrame::MAV_FRAME_LOCAL_NED),
        );
        let [MissionEvent::UploadComplete { items, .. }] = &out.events[..] else {
            panic!("{out:?}")
        };
        assert_eq!((items[0].x, items[0].y, items[0].frame), (47.5, 8.5, 3));
        assert_eq!((items[1].x, items[1].y, items[1].frame), (3.0, -4.0, 1));
        p.finish_upload(Ok(())).unwrap();
        // A legacy MISSION_REQUEST is answered with MISSION_ITEM_INT.
        let out = p.handle(
            Duration::ZERO,
            g,
            &MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq: 0,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }),
        );
        let MavMessage::MISSION_ITEM_INT(d) = &out.send[0].msg else {
            panic!("{out:?}")
        };
        assert_eq!((d.x, d.y), (475_000_000, 85_000_000));
    }

    #[test]
    fn qgc_frame_3_with_deg_e7_is_read_as_degrees() {
        let d = MISSION_ITEM_INT_DATA {
            x: 473_977_420,
            y: 85_455_940,
            z: 10.0,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            ..Default::default()
        };
        let it = item_from_int(&d);
        assert_eq!(it.frame, 3);
        assert_eq!(it.command, 22);
        assert!((it.x - 47.397742).abs() < 1e-9 && (it.y - 8.545594).abs() < 1e-9);
        assert_eq!(item_to_int(&it, 0, 0).unwrap().x, 473_977_420);
    }

    #[test]
    fn clear_all_and_count_zero_clear() {
        let mut p = proto();
        let g = gcs(1);
        upload(&mut p, g, 3);
        let out = p.handle(Duration::ZERO, g, &mission_count(0));
        assert_eq!(acks(&out)[0].0, MavMissionResult::MAV_MISSION_ACCEPTED);
        assert!(matches!(
            out.events[..],
            [MissionEvent::MissionCleared { .. }]
        ));
        assert!(p.mission().is_empty());
        upload(&mut p, g, 2);
        let out = p.handle(
            Duration::ZERO,
            g,
            &MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_ALL,
            }),
        );
        assert_eq!(
            acks(&out),
            vec![(
                MavMissionResult::MAV_MISSION_ACCEPTED,
                MavMissionType::MAV_MISSION_TYPE_ALL
            )]
        );
        assert!(p.mission().is_empty());
        // An empty mission downloads as count 0.
        let out = p.handle(
            Duration::ZERO,
            g,
            &MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }),
        );
        assert!(matches!(out.send[0].msg, MavMessage::MISSION_COUNT(ref c) if c.count == 0));
    }

    #[test]
    fn set_current() {
        let mut p = proto();
        let g = gcs(1);
        upload(&mut p, g, 3);
        let set = |seq| {
            MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
            })
        };
        let out = p.handle(Duration::ZERO, g, &set(2));
        assert_eq!(out.events, vec![MissionEvent::CurrentChanged { seq: 2 }]);
        assert!(
            matches!(out.send[0].msg, MavMessage::MISSION_CURRENT(ref c) if c.seq == 2 && c.total == 3)
        );
        assert_eq!(p.current(), 2);
        let out = p.handle(Duration::ZERO, g, &set(7));
        assert!(out.events.is_empty());
        assert_eq!(p.current(), 2);
        assert!(out
            .send
            .iter()
            .any(|o| matches!(o.msg, MavMessage::MISSION_CURRENT(ref c) if c.seq == 2)));
        assert!(out
            .send
            .iter()
            .any(|o| matches!(o.msg, MavMessage::STATUSTEXT(_))));
    }

    #[test]
    fn fence_and_rally_are_unsupported_with_matching_mission_type() {
        let mut p = proto();
        let g = gcs(1);
        for t in [
            MavMissionType::MAV_MISSION_TYPE_FENCE,
            MavMissionType::MAV_MISSION_TYPE_RALLY,
        ] {
            let out = p.handle(Duration::ZERO, g, &count(3, t));
            assert_eq!(
                acks(&out),
                vec![(MavMissionResult::MAV_MISSION_UNSUPPORTED, t)]
            );
            let out = p.handle(
                Duration::ZERO,
                g,
                &MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                    target_system: 1,
                    target_component: 1,
                    mission_type: t,
                }),
            );
            assert_eq!(
                acks(&out),
                vec![(MavMissionResult::MAV_MISSION_UNSUPPORTED, t)]
            );
        }
        assert!(!p.upload_in_progress());
        let out = p.handle(
            Duration::ZERO,
            g,
            &MavMessage::MISSION_WRITE_PARTIAL_LIST(
                mavlink::dialects::common::MISSION_WRITE_PARTIAL_LIST_DATA {
                    start_index: 1,
                    end_index: 2,
                    target_system: 1,
                    target_component: 1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                },
            ),
        );
        assert_eq!(acks(&out)[0].0, MavMissionResult::MAV_MISSION_UNSUPPORTED);
    }

    #[test]
    fn unknown_command_is_refused_not_timed_out() {
        let mut p = proto();
        let g = gcs(1);
        p.handle(Duration::ZERO, g, &mission_count(2));
        p.handle(Duration::ZERO, g, &item_msg(0));
        // Item 1 with MAV_CMD 55555, which the dialect cannot parse.
        let mut payload = [0u8; 64];
        let n = mavlink::Message::ser(&item_msg(1), MavlinkVersion::V2, &mut payload);
        let mut full = payload[..n].to_vec();
        full.resize(38, 0);
        full[30..32].copy_from_slice(&55555u16.to_le_bytes());
        let raw = RawFrame {
            version: MavlinkVersion::V2,
            header: MavHeader {
                system_id: 255,
                component_id: 191,
                sequence: 0,
            },
            msg_id: 73,
            payload: full,
            reason: Unparsed::InvalidEnum {
                enum_type: "MavCmd",
                value: 55555,
            },
        };
        let out = p.handle_unparsed(Duration::ZERO, g, &raw);
        assert_eq!(acks(&out)[0].0, MavMissionResult::MAV_MISSION_UNSUPPORTED);
        assert!(matches!(
            &out.events[..],
            [MissionEvent::UploadFailed { reason, .. }] if reason.contains("55555")
        ));
        assert!(!p.upload_in_progress());
    }

    #[test]
    fn gcs_cancel_ends_the_upload() {
        let mut p = proto();
        let g = gcs(1);
        p.handle(Duration::ZERO, g, &mission_count(2));
        let out = p.handle(
            Duration::ZERO,
            g,
            &MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: 1,
                target_component: 1,
                mavtype: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                opaque_id: 0,
            }),
        );
        assert!(matches!(
            out.events[..],
            [MissionEvent::UploadFailed { .. }]
        ));
        assert!(!p.upload_in_progress());
        assert_eq!(p.poll(Duration::from_secs(10)), Out::new());
    }

    #[test]
    fn same_sender_may_restart_and_downloads_keep_their_snapshot() {
        let mut p = proto();
        let (a, b) = (gcs(1), gcs(2));
        upload(&mut p, a, 3);
        // b starts a download of the 3-item mission...
        let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        p.handle(Duration::ZERO, b, &list);
        // ...a restarts an upload midway (its COUNT is repeated) and
        // replaces the mission with 2 items.
        p.handle(Duration::ZERO, a, &mission_count(2));
        p.handle(Duration::ZERO, a, &item_msg(0));
        let out = p.handle(Duration::ZERO, a, &mission_count(2));
        assert_eq!(requested(&out), vec![0], "a repeated COUNT starts over");
        upload(&mut p, a, 2);
        assert_eq!(p.mission().len(), 2);
        // b still gets item 2 of the mission it started downloading.
        let out = p.handle(
            Duration::ZERO,
            b,
            &MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: 2,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }),
        );
        assert!(matches!(out.send[0].msg, MavMessage::MISSION_ITEM_INT(ref d) if d.seq == 2));
        // Once b's download is forgotten (idle), requests see the new mission.
        p.poll(Duration::from_secs(60));
        let out = p.handle(
            Duration::from_secs(60),
            b,
            &MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: 2,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }),
        );
        assert_eq!(
            acks(&out)[0].0,
            MavMissionResult::MAV_MISSION_INVALID_SEQUENCE
        );
    }

    #[test]
    fn set_mission_refuses_unrepresentable_items() {
        let mut p = proto();
        let mut bad = item(1);
        bad.command = 55555;
        assert!(matches!(
            p.set_mission(vec![item(0), bad]),
            Err(MissionProtocolError::Unrepresentable { seq: 1, .. })
        ));
        p.set_mission(vec![item(0), item(1)]).unwrap();
        assert_eq!(p.mission().len(), 2);
    }
}
