//! The edits of the held mission that are not uploads: MISSION_CLEAR_ALL
//! (and a count of 0) and MISSION_SET_CURRENT.

use mavlink::dialects::common::{MavMissionResult, MavMissionType, MavSeverity};

use super::{ack, is_mission, unsupported, MissionEvent, MissionProtocol, Out, Remote};

impl MissionProtocol {
    /// Drop the held mission and answer the clear (or the empty upload)
    /// with ACCEPTED: every way of clearing ends the same.
    pub(super) fn clear(&mut self, from: Remote, mission_type: MavMissionType, out: &mut Out) {
        self.items.clear();
        self.current = 0;
        self.bump_id();
        out.events.push(MissionEvent::MissionCleared { from });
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

    pub(super) fn on_clear(&mut self, from: Remote, mission_type: MavMissionType, out: &mut Out) {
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
        self.clear(from, mission_type, out);
    }

    pub(super) fn on_set_current(&mut self, from: Remote, seq: u16, out: &mut Out) {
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
