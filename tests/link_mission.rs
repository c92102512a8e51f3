//! The mission protocol state machine driven over a real loopback `udpin`
//! link, the way the service will run it: two ground stations, one
//! uploading while the other is refused, then downloading what was stored.

use std::time::Duration;

use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MISSION_ACK_DATA,
    MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA,
};
use mavlink::{MavHeader, Message};
use morphlink::gcs::mission_protocol::{MissionConfig, MissionEvent, MissionProtocol};
use morphlink::gcs::{Output, Remote};
use morphlink::link::frame::{crc_extra, encode_v2, encode_v2_raw, parse_datagram};
use morphlink::link::{LinkEvent, LinkHub, Parsed, Target};
use tokio::net::UdpSocket;
use tokio::sync::mpsc::Receiver;
use tokio::time::Instant;

const WAIT: Duration = Duration::from_secs(5);
const VEHICLE: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};

fn deliver(hub: &LinkHub, mp: &mut MissionProtocol, out: Output<MissionEvent>) {
    for o in out.send {
        hub.send(Target::Peer(o.to.peer), VEHICLE, &o.msg).unwrap();
    }
    for e in out.events {
        if let MissionEvent::UploadComplete { .. } = e {
            // The service would validate and plan here.
            let decided = mp.finish_upload(Ok(())).unwrap();
            deliver(hub, mp, decided);
        }
    }
}

/// A minimal service loop: events in, outputs out, timers from the
/// state machine's own deadline.
async fn serve(hub: LinkHub, mut rx: Receiver<LinkEvent>) {
    let mut mp = MissionProtocol::new(MissionConfig::default());
    let start = Instant::now();
    loop {
        let deadline = mp.next_deadline();
        let timer = async move {
            match deadline {
                Some(d) => tokio::time::sleep_until(start + d).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            ev = rx.recv() => {
                let Some(ev) = ev else { return };
                let from = Remote::of(&ev);
                let now = start.elapsed();
                let out = match &ev.msg {
                    Ok(m) => mp.handle(now, from, m),
                    Err(raw) => mp.handle_unparsed(now, from, raw),
                };
                deliver(&hub, &mut mp, out);
            }
            _ = timer => {
                let out = mp.poll(start.elapsed());
                deliver(&hub, &mut mp, out);
            }
        }
    }
}

struct Gcs {
    sock: UdpSocket,
    component_id: u8,
    seq: u8,
}

impl Gcs {
    async fn new(service: std::net::SocketAddr, component_id: u8) -> Gcs {
        let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        sock.connect(service).await.unwrap();
        Gcs {
            sock,
            component_id,
            seq: 0,
        }
    }

    fn header(&mut self) -> MavHeader {
        self.seq = self.seq.wrapping_add(1);
        MavHeader {
            system_id: 255,
            component_id: self.component_id,
            sequence: self.seq,
        }
    }

    async fn send(&mut self, msg: &MavMessage) {
        let h = self.header();
        self.sock.send(&encode_v2(h, msg)).await.unwrap();
    }

    /// The next message for which `pick` returns Some (others, like a
    /// repeated request after a slow turn, are skipped).
    async fn wait_for<T>(&self, mut pick: impl FnMut(&MavMessage) -> Option<T>) -> T {
        let mut buf = [0u8; 2048];
        let deadline = Instant::now() + WAIT;
        loop {
            let n = tokio::time::timeout_at(deadline, self.sock.recv(&mut buf))
                .await
                .expect("expected reply in time")
                .unwrap();
            for p in parse_datagram(&buf[..n]) {
                if let Parsed::Frame(f) = p {
                    assert_eq!((f.header.system_id, f.header.component_id), (1, 1));
                    if let Ok(m) = &f.msg {
                        if let Some(t) = pick(m) {
                            return t;
                        }
                    }
                }
            }
        }
    }

    async fn wait_request(&self) -> u16 {
        let me = self.component_id;
        self.wait_for(|m| match m {
            MavMessage::MISSION_REQUEST_INT(r) => {
                assert_eq!((r.target_system, r.target_component), (255, me));
                Some(r.seq)
            }
            _ => None,
        })
        .await
    }

    async fn wait_ack(&self) -> MavMissionResult {
        self.wait_for(|m| match m {
            MavMessage::MISSION_ACK(a) => Some(a.mavtype),
            _ => None,
        })
        .await
    }
}

fn count(n: u16) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: n,
        target_system: 1,
        target_component: 0,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    })
}

fn waypoint(seq: u16) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: 0.5,
        x: 473_977_420 + seq as i32 * 1000,
        y: 85_455_940,
        z: 10.0 + seq as f32,
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 1,
        target_component: 0,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT, // as QGC sends it, x/y in degE7
        current: (seq == 0) as u8,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        ..Default::default()
    }
}

async fn start() -> (LinkHub, std::net::SocketAddr) {
    let (hub, rx) = LinkHub::new(64);
    let link = hub
        .open(&"udpin:127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = hub.local_addr(link).unwrap().unwrap();
    tokio::spawn(serve(hub.clone(), rx));
    (hub, addr)
}

#[tokio::test]
async fn upload_over_udp_with_a_second_station_denied_then_download() {
    let (hub, addr) = start().await;
    let mut a = Gcs::new(addr, 190).await;
    let mut b = Gcs::new(addr, 191).await;

    a.send(&count(3)).await;
    assert_eq!(a.wait_request().await, 0);
    // B tries to upload meanwhile: refused, addressed to B.
    b.send(&count(1)).await;
    assert_eq!(b.wait_ack().await, MavMissionResult::MAV_MISSION_DENIED);
    for s in 0..3u16 {
        a.send(&MavMessage::MISSION_ITEM_INT(waypoint(s))).await;
        if s < 2 {
            assert_eq!(a.wait_request().await, s + 1);
        }
    }
    assert_eq!(a.wait_ack().await, MavMissionResult::MAV_MISSION_ACCEPTED);

    // B downloads exactly what A uploaded.
    b.send(&MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 0,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        },
    ))
    .await;
    let n = b
        .wait_for(|m| match m {
            MavMessage::MISSION_COUNT(c) => Some(c.count),
            _ => None,
        })
        .await;
    assert_eq!(n, 3);
    for s in 0..n {
        b.send(&MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: s,
            target_system: 1,
            target_component: 0,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }))
        .await;
        let got = b
            .wait_for(|m| match m {
                MavMessage::MISSION_ITEM_INT(d) if d.seq == s => Some(d.clone()),
                _ => None,
            })
            .await;
        let want = waypoint(s);
        assert_eq!(
            (got.x, got.y, got.z, got.frame),
            (want.x, want.y, want.z, want.frame)
        );
        assert_eq!((got.target_system, got.target_component), (255, 191));
    }
    b.send(&MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 0,
        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    }))
    .await;
    hub.close();
}

#[tokio::test]
async fn item_with_unknown_command_is_refused_over_udp() {
    let (hub, addr) = start().await;
    let mut a = Gcs::new(addr, 190).await;
    a.send(&count(2)).await;
    assert_eq!(a.wait_request().await, 0);
    a.send(&MavMessage::MISSION_ITEM_INT(waypoint(0))).await;
    assert_eq!(a.wait_request().await, 1);
    // Item 1 carries MAV_CMD 55555: the dialect cannot parse it, the link
    // still delivers it raw, and the protocol answers instead of timing out.
    let mut payload = [0u8; 64];
    let len =
        MavMessage::MISSION_ITEM_INT(waypoint(1)).ser(mavlink::MavlinkVersion::V2, &mut payload);
    let mut full = payload[..len].to_vec();
    full.resize(38, 0);
    full[30..32].copy_from_slice(&55555u16.to_le_bytes());
    let h = a.header();
    a.sock
        .send(&encode_v2_raw(h, 73, crc_extra(73), &full))
        .await
        .unwrap();
    assert_eq!(
        a.wait_ack().await,
        MavMissionResult::MAV_MISSION_UNSUPPORTED
    );
    let text = a
        .wait_for(|m| match m {
            MavMessage::STATUSTEXT(s) => Some(String::from_utf8_lossy(&s.text[..]).into_owned()),
            _ => None,
        })
        .await;
    assert!(text.contains("55555"), "{text}");
    hub.close();
}
