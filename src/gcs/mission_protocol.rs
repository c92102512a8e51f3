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
use crate::link::{RawFrame, Unparsed};
use crate::mission::MissionItem;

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
            MavMessage::MISSION_ITEM_INT(d) if self.for_us(d.target_system, d.target_component) => {
                if is_mission(d.mission_type) {
                    self.on_item(now, from, item_from_int(d), false, &mut out)
                }
            }
            MavMessage::MISSION_ITEM(d) if self.for_us(d.target_system, d.target_component) => {
                if is_mission(d.mission_type) {
                    self.on_item(now, from, item_from_legacy(d), true, &mut out)
                }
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
        const ITEM: u32 = 39;
        const ITEM_INT: u32 = 73;
        if !(raw.msg_id == ITEM || raw.msg_id == ITEM_INT)
            || !matches!(raw.reason, Unparsed::InvalidEnum { .. })
        {
            return out;
        }
        // Both messages share this layout; MAVLink 2 trims trailing zeros.
        let p = raw.padded_payload(38);
        let seq = u16::from_le_bytes([p[28], p[29]]);
        let command = u16::from_le_bytes([p[30], p[31]]);
        let (ts, tc, frame, mission_type) = (p[32], p[33], p[34], p[37]);
        if !self.for_us(ts, tc) || mission_type != 0 {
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
            out.push(
                from,
                ack(
                    from,
                    MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    mission_type,
                    0,
                ),
            );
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
            out.push(
                from,
                ack(
                    from,
                    MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    mission_type,
                    0,
                ),
            );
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
            out.push(
                from,
                ack(
                    from,
                    MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    mission_type,
                    0,
                ),
            );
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
            out.push(
                from,
                ack(
                    from,
                    MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    mission_type,
                    0,
                ),
            );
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

/// Frames whose x/y are latitude/longitude (degE7 in MISSION_ITEM_INT).
fn is_global(frame: u8) -> bool {
    matches!(frame, 0 | 3 | 5 | 6 | 10 | 11)
}

/// Scale of x/y in MISSION_ITEM_INT for a frame: degrees·1e7 for global
/// frames, plain integers for MAV_FRAME_MISSION, metres·1e4 otherwise
/// (local and body frames, as the message definition says).
fn xy_scale(frame: u8) -> f64 {
    if is_global(frame) {
        1e7
    } else if frame == 2 {
        1.0
    } else {
        1e4
    }
}

/// A MISSION_ITEM_INT as a [`MissionItem`]. QGC sends frame 3
/// (GLOBAL_RELATIVE_ALT) with degE7 x/y, like frame 6: both are read as
/// degrees·1e7, which is what the message defines for every global frame.
pub fn item_from_int(d: &MISSION_ITEM_INT_DATA) -> MissionItem {
    let frame = d.frame as u8;
    let s = xy_scale(frame);
    MissionItem {
        seq: d.seq,
        frame,
        command: d.command as u16,
        current: d.current != 0,
        autocontinue: d.autocontinue != 0,
        params: [
            d.param1 as f64,
            d.param2 as f64,
            d.param3 as f64,
            d.param4 as f64,
        ],
        x: d.x as f64 / s,
        y: d.y as f64 / s,
        z: d.z as f64,
    }
}

/// A legacy MISSION_ITEM (float x/y: degrees or metres) as a [`MissionItem`].
pub fn item_from_legacy(d: &MISSION_ITEM_DATA) -> MissionItem {
    MissionItem {
        seq: d.seq,
        frame: d.frame as u8,
        command: d.command as u16,
        current: d.current != 0,
        autocontinue: d.autocontinue != 0,
        params: [
            d.param1 as f64,
            d.param2 as f64,
            d.param3 as f64,
            d.param4 as f64,
        ],
        x: d.x as f64,
        y: d.y as f64,
        z: d.z as f64,
    }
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
    let s = xy_scale(it.frame);
    let to_i32 = |v: f64, axis: &str| {
        let scaled = (v * s).round();
        if scaled.is_finite() && scaled >= i32::MIN as f64 && scaled <= i32::MAX as f64 {
            Ok(scaled as i32)
        } else {
            Err(MissionProtocolError::Unrepresentable {
                seq: it.seq,
                what: format!("{axis} = {v}"),
            })
        }
    };
    Ok(MISSION_ITEM_INT_DATA {
        param1: it.params[0] as f32,
        param2: it.params[1] as f32,
        param3: it.params[2] as f32,
        param4: it.params[3] as f32,
        x: to_i32(it.x, "x")?,
        y: to_i32(it.y, "y")?,
        z: it.z as f32,
        seq: it.seq,
        command,
        target_system,
        target_component,
        frame,
        current: it.current as u8,
        autocontinue: it.autocontinue as u8,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}
