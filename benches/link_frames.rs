//! Framing and mission-protocol costs: how much CPU a busy GCS link takes.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionType, ATTITUDE_DATA, MISSION_ITEM_INT_DATA,
};
use mavlink::MavHeader;
use morphlink::gcs::mission_protocol::{mission_count, MissionConfig, MissionProtocol};
use morphlink::gcs::Remote;
use morphlink::link::frame::{encode_v2, parse_datagram, FrameParser};
use morphlink::link::{LinkId, PeerId};

fn attitude() -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: 123_456,
        roll: 0.01,
        pitch: -0.02,
        yaw: 1.5,
        rollspeed: 0.1,
        pitchspeed: 0.2,
        yawspeed: 0.3,
    })
}

fn bench_frames(c: &mut Criterion) {
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let one = encode_v2(h, &attitude());
    c.bench_function("encode_v2 ATTITUDE", |b| {
        b.iter(|| encode_v2(black_box(h), black_box(&attitude())))
    });
    c.bench_function("parse_datagram ATTITUDE", |b| {
        b.iter(|| parse_datagram(black_box(&one)))
    });
    // A TCP stream of 100 frames fed in 1 kB reads.
    let stream: Vec<u8> = (0..100).flat_map(|_| one.clone()).collect();
    let mut g = c.benchmark_group("stream");
    g.throughput(Throughput::Bytes(stream.len() as u64));
    g.bench_function("FrameParser 100 frames", |b| {
        b.iter(|| {
            let mut p = FrameParser::new();
            let mut n = 0;
            for chunk in stream.chunks(1024) {
                p.push(chunk);
                while p.next_frame().is_some() {
                    n += 1;
                }
            }
            assert_eq!(n, 100);
        })
    });
    g.finish();
}

fn bench_upload(c: &mut Criterion) {
    let from = Remote {
        peer: PeerId {
            link: LinkId(0),
            index: 0,
        },
        system_id: 255,
        component_id: 190,
    };
    let n = 100u16;
    let items: Vec<MavMessage> = (0..n)
        .map(|s| {
            MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
                x: 473_977_420 + s as i32,
                y: 85_455_940,
                z: 10.0,
                seq: s,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                target_system: 1,
                target_component: 1,
                frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                autocontinue: 1,
                ..Default::default()
            })
        })
        .collect();
    let count = mission_count(n, (1, 1), MavMissionType::MAV_MISSION_TYPE_MISSION, 0);
    c.bench_function("mission upload 100 items (state machine only)", |b| {
        b.iter(|| {
            let mut p = MissionProtocol::new(MissionConfig::default());
            p.handle(Duration::ZERO, from, &count);
            for m in &items {
                black_box(p.handle(Duration::ZERO, from, m));
            }
            p.finish_upload(Ok(())).unwrap();
            assert_eq!(p.mission().len(), n as usize);
        })
    });
}

criterion_group!(benches, bench_frames, bench_upload);
criterion_main!(benches);
