//! Mission download, vehicle side: MISSION_REQUEST_LIST → MISSION_COUNT,
//! then one MISSION_ITEM_INT per request, served from a snapshot per
//! ground station.

use std::time::Duration;

use mavlink::dialects::common::{MavMessage, MavMissionResult, MavMissionType};

use super::{ack, is_mission, item_to_int, unsupported, Download, MissionProtocol, Out, Remote};

impl MissionProtocol {
    pub(super) fn on_request_list(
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
            super::mission_count(
                self.items.len() as u16,
                (from.system_id, from.component_id),
                mission_type,
                self.mission_id,
            ),
        );
    }

    fn download_idle(&self) -> Duration {
        self.cfg.default_timeout * (self.cfg.max_retries as u32 + 1)
    }

    pub(super) fn on_request(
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
}
