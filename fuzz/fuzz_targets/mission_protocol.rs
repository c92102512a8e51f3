//! The mission protocol state machine fed random message sequences from two
//! ground stations, with time passing and uploads accepted or refused:
//! it never panics, never holds more than max_items, and the mission held
//! changes only when an upload is accepted or the mission is cleared.
#![no_main]

#[path = "common.rs"]
mod common;

use std::time::Duration;

use common::{remote, Bytes};
use libfuzzer_sys::fuzz_target;
use mavlink::dialects::common::{MavMessage, MavMissionResult};
use mavlink::{MavlinkVersion, Message};
use morphlink::gcs::mission_protocol::{MissionConfig, MissionEvent, MissionProtocol};

/// The messages the protocol reads.
const IDS: [u32; 12] = [37, 38, 39, 40, 41, 43, 44, 45, 47, 51, 73, 0];

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let mut mp = MissionProtocol::new(MissionConfig {
        max_items: 16,
        ..MissionConfig::default()
    });
    let mut now = Duration::ZERO;
    while !b.is_empty() {
        let sel = b.u8();
        now += Duration::from_millis(b.u8() as u64 * 4);
        let from = remote(b.u8());
        let id = IDS[sel as usize % IDS.len()];
        let len = b.u8() as usize % 64;
        let payload = b.take(len).to_vec();
        let before = mp.mission().to_vec();
        let mut out = match MavMessage::parse(MavlinkVersion::V2, id, &payload) {
            Ok(m) => mp.handle(now, from, &m),
            Err(_) => mp.poll(now),
        };
        out.events.extend(mp.poll(now).events);
        let mut changed_ok = false;
        for e in &out.events {
            match e {
                MissionEvent::UploadComplete { items, .. } => {
                    assert!(items.len() <= 16);
                    let res = if sel & 0x80 == 0 {
                        Ok(())
                    } else {
                        Err((MavMissionResult::MAV_MISSION_INVALID, "no".to_string()))
                    };
                    changed_ok |= res.is_ok();
                    let _ = mp.finish_upload(res);
                }
                MissionEvent::MissionCleared { .. } => changed_ok = true,
                _ => {}
            }
        }
        assert!(mp.mission().len() <= 16);
        if !changed_ok && mp.mission() != before.as_slice() {
            // Only an accepted upload or a clear may change the mission.
            let same = mp.mission().len() == before.len()
                && mp
                    .mission()
                    .iter()
                    .zip(&before)
                    .all(|(a, c)| format!("{a:?}") == format!("{c:?}"));
            assert!(same, "mission changed without an accepted upload");
        }
    }
});
