//! Mission upload, vehicle side: MISSION_COUNT, then one
//! MISSION_REQUEST(_INT) per item with retries and timeouts, then the
//! service's decision ([`MissionProtocol::finish_upload`]) as MISSION_ACK.

use std::time::Duration;

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MavSeverity,
    MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA,
};
use morphlink_wire::payload::MissionItemView;
use morphlink_wire::{RawFrame, Unparsed};
use num_traits::FromPrimitive;

use super::{
    ack, is_mission, unsupported, LastAck, MissionEvent, MissionProtocol, MissionProtocolError,
    Out, Phase, Remote, Upload,
};
use crate::mission::MissionItem;

impl MissionProtocol {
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
    pub(super) fn request(&mut self, now: Duration, out: &mut Out) {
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

    pub(super) fn fail_upload(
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

    pub(super) fn on_count(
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
            self.clear(from, mission_type, out);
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

    pub(super) fn on_item(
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
}
