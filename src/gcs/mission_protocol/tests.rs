//! Unit tests of upload, download, clear, set current and item conversion.

use super::*;
use crate::gcs::Outgoing;
use crate::link::{LinkId, PeerId};
use mavlink::dialects::common::{
    MavCmd, MavFrame, MISSION_CLEAR_ALL_DATA, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA,
    MISSION_SET_CURRENT_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};
use morphlink_wire::{RawFrame, Unparsed};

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
    super::mission_count(n, (1, 1), mission_type, 0)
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
