//! The link layer over real loopback sockets: a `udpin` link serving two
//! ground stations at once, each answered on its own address; garbage
//! counted and skipped; MAVLink 1 accepted; TCP clients; the tlog.

use std::net::SocketAddr;
use std::time::Duration;

use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
    MISSION_REQUEST_LIST_DATA,
};
use mavlink::{MavHeader, MavlinkVersion};
use morphlink::link::frame::{encode_v1, encode_v2, encode_v2_raw, parse_datagram};
use morphlink::link::tlog::read_tlog;
use morphlink::link::{Endpoint, LinkEvent, LinkHub, Parsed, Target, TlogWriter, Unparsed};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tokio::sync::mpsc::Receiver;

/// Generous bound for loopback delivery; only reached when something is broken.
const WAIT: Duration = Duration::from_secs(5);

fn heartbeat(mavtype: MavType) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn gcs_header(component_id: u8, sequence: u8) -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id,
        sequence,
    }
}

const VEHICLE: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};

async fn next_event(rx: &mut Receiver<LinkEvent>) -> LinkEvent {
    tokio::time::timeout(WAIT, rx.recv())
        .await
        .expect("an inbound frame in time")
        .expect("hub alive")
}

/// Receive one datagram and parse it as exactly one frame.
async fn recv_frame(sock: &UdpSocket) -> morphlink::link::Frame {
    let mut buf = [0u8; 2048];
    let n = tokio::time::timeout(WAIT, sock.recv(&mut buf))
        .await
        .expect("a reply in time")
        .unwrap();
    let mut parsed = parse_datagram(&buf[..n]);
    assert_eq!(parsed.len(), 1, "one frame per datagram");
    match parsed.remove(0) {
        Parsed::Frame(f) => f,
        g => panic!("{g:?}"),
    }
}

async fn udpin_hub() -> (LinkHub, Receiver<LinkEvent>, SocketAddr) {
    let (hub, rx) = LinkHub::new(64);
    let ep: Endpoint = "udpin:127.0.0.1:0".parse().unwrap();
    let link = hub.open(&ep).await.unwrap();
    let addr = hub.local_addr(link).unwrap().unwrap();
    (hub, rx, addr)
}

#[tokio::test]
async fn two_ground_stations_are_each_answered_on_their_own_address() {
    let (hub, mut rx, addr) = udpin_hub().await;
    let link = morphlink::link::LinkId(0);
    let a = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    a.connect(addr).await.unwrap();
    b.connect(addr).await.unwrap();

    a.send(&encode_v2(
        gcs_header(190, 0),
        &heartbeat(MavType::MAV_TYPE_GCS),
    ))
    .await
    .unwrap();
    let ev_a = next_event(&mut rx).await;
    // Station B still speaks MAVLink 1 (pymavlink before it sees v2).
    let req = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 0,
        ..Default::default()
    });
    b.send(&encode_v1(gcs_header(191, 7), &req)).await.unwrap();
    let ev_b = next_event(&mut rx).await;

    assert_eq!(ev_a.link, link);
    assert_ne!(ev_a.peer, ev_b.peer);
    assert_eq!(ev_a.header.component_id, 190);
    assert_eq!(ev_b.version, MavlinkVersion::V1);
    assert_eq!(ev_b.header.sequence, 7);
    assert!(matches!(ev_b.msg, Ok(MavMessage::MISSION_REQUEST_LIST(_))));
    let peers = hub.peers(link).unwrap();
    assert_eq!(peers.len(), 2);
    assert!(peers.contains(&(ev_a.peer, a.local_addr().unwrap())));
    assert!(peers.contains(&(ev_b.peer, b.local_addr().unwrap())));

    // A reply to one peer reaches that peer only.
    hub.send(
        Target::Peer(ev_b.peer),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    )
    .unwrap();
    let f = recv_frame(&b).await;
    assert_eq!(f.version, MavlinkVersion::V2, "we always send MAVLink 2");
    assert_eq!((f.header.system_id, f.header.component_id), (1, 1));
    assert_eq!(f.header.sequence, 0);
    let mut buf = [0u8; 512];
    assert!(
        tokio::time::timeout(Duration::from_millis(200), a.recv(&mut buf))
            .await
            .is_err(),
        "station A must not get B's reply"
    );

    // A broadcast (telemetry) goes only to peers that sent a HEARTBEAT:
    // A, not yet B.
    hub.send(
        Target::Link(link),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    )
    .unwrap();
    assert_eq!(recv_frame(&a).await.header.sequence, 1);
    assert!(
        tokio::time::timeout(Duration::from_millis(200), b.recv(&mut buf))
            .await
            .is_err(),
        "no telemetry before a HEARTBEAT"
    );
    assert_eq!(hub.stats(link).unwrap().telemetry_peers, 1);
    b.send(&encode_v1(
        gcs_header(191, 8),
        &heartbeat(MavType::MAV_TYPE_GCS),
    ))
    .await
    .unwrap();
    assert_eq!(next_event(&mut rx).await.peer, ev_b.peer);

    // Now a broadcast reaches both, with our own rising sequence.
    hub.send(
        Target::Link(link),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    )
    .unwrap();
    let fa = recv_frame(&a).await;
    let fb = recv_frame(&b).await;
    assert_eq!(fa.header.sequence, 2);
    assert_eq!(fb.header.sequence, 2);

    // Routing onwards: everyone but the sender.
    hub.send_raw(Target::AllExcept(ev_a.peer), &ev_a.raw)
        .unwrap();
    let fwd = recv_frame(&b).await;
    assert_eq!(fwd.raw, ev_a.raw, "forwarded unchanged");

    let s = hub.stats(link).unwrap();
    assert_eq!(s.frames_in, 3);
    assert_eq!(s.frames_out, 5);
    assert_eq!(s.peers, 2);
    assert_eq!(s.telemetry_peers, 2);
    assert_eq!(s.parse_errors, 0);
    hub.close();
}

#[tokio::test]
async fn garbage_is_counted_and_skipped_unknown_ids_still_delivered() {
    let (hub, mut rx, addr) = udpin_hub().await;
    let link = morphlink::link::LinkId(0);
    let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    s.connect(addr).await.unwrap();

    s.send(b"\x00\x01 definitely not mavlink \xfe\x09")
        .await
        .unwrap();
    let mut bad_crc = encode_v2(gcs_header(190, 1), &heartbeat(MavType::MAV_TYPE_GCS));
    let n = bad_crc.len();
    bad_crc[n - 2] ^= 0x55;
    s.send(&bad_crc).await.unwrap();
    // An id outside the dialect: delivered raw, header kept.
    s.send(&encode_v2_raw(gcs_header(190, 2), 42_424, 0, &[9, 9, 9]))
        .await
        .unwrap();
    // The task survived all that: a good frame still arrives.
    s.send(&encode_v2(
        gcs_header(190, 3),
        &heartbeat(MavType::MAV_TYPE_GCS),
    ))
    .await
    .unwrap();

    let unknown = next_event(&mut rx).await;
    let raw = unknown.msg.as_ref().unwrap_err();
    assert_eq!(raw.msg_id, 42_424);
    assert_eq!(raw.reason, Unparsed::UnknownId);
    assert_eq!(unknown.header.system_id, 255);
    let good = next_event(&mut rx).await;
    assert_eq!(good.header.sequence, 3);
    assert!(matches!(good.msg, Ok(MavMessage::HEARTBEAT(_))));

    let st = hub.stats(link).unwrap();
    assert_eq!(st.frames_in, 2);
    assert_eq!(st.unknown_ids, 1);
    assert_eq!(st.crc_errors, 1);
    assert!(st.parse_errors >= 2, "{st:?}");
    hub.close();
}

#[tokio::test]
async fn udpout_talks_first_and_hears_replies() {
    let far = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let far_addr = far.local_addr().unwrap();
    let (hub, mut rx) = LinkHub::new(16);
    let link = hub
        .open(&format!("udpout:{far_addr}").parse().unwrap())
        .await
        .unwrap();
    hub.send(
        Target::All,
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER),
    )
    .unwrap();
    let mut buf = [0u8; 512];
    let (n, from) = tokio::time::timeout(WAIT, far.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert!(matches!(&parse_datagram(&buf[..n])[..], [Parsed::Frame(_)]));
    far.send_to(
        &encode_v2(gcs_header(1, 0), &heartbeat(MavType::MAV_TYPE_QUADROTOR)),
        from,
    )
    .await
    .unwrap();
    let ev = next_event(&mut rx).await;
    assert_eq!(ev.link, link);
    assert_eq!(hub.peers(link).unwrap(), vec![(ev.peer, far_addr)]);
    hub.close();
}

#[tokio::test]
async fn tcpin_serves_several_clients_from_a_split_stream() {
    let (hub, mut rx) = LinkHub::new(16);
    let link = hub
        .open(&"tcpin:127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let addr = hub.local_addr(link).unwrap().unwrap();
    let mut c1 = TcpStream::connect(addr).await.unwrap();
    let mut c2 = TcpStream::connect(addr).await.unwrap();

    // A frame written in two pieces, after some junk.
    let f = encode_v2(gcs_header(190, 5), &heartbeat(MavType::MAV_TYPE_GCS));
    c1.write_all(b"zz").await.unwrap();
    c1.write_all(&f[..4]).await.unwrap();
    c1.flush().await.unwrap();
    tokio::time::sleep(Duration::from_millis(20)).await;
    c1.write_all(&f[4..]).await.unwrap();
    let e1 = next_event(&mut rx).await;
    assert_eq!(e1.header.sequence, 5);
    c2.write_all(&encode_v1(
        gcs_header(191, 6),
        &heartbeat(MavType::MAV_TYPE_GCS),
    ))
    .await
    .unwrap();
    let e2 = next_event(&mut rx).await;
    assert_ne!(e1.peer, e2.peer);

    hub.send(
        Target::Peer(e2.peer),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    )
    .unwrap();
    let mut buf = [0u8; 64];
    let n = tokio::time::timeout(WAIT, c2.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert!(matches!(&parse_datagram(&buf[..n])[..], [Parsed::Frame(_)]));
    assert!(
        tokio::time::timeout(Duration::from_millis(200), c1.read(&mut buf))
            .await
            .is_err()
    );
    assert_eq!(hub.stats(link).unwrap().parse_errors, 1);

    // A client that goes away leaves the peer table.
    drop(c1);
    for _ in 0..500 {
        if hub.peers(link).unwrap().len() == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(
        hub.peers(link).unwrap(),
        vec![(e2.peer, c2.local_addr().unwrap())]
    );
    hub.close();
}

#[tokio::test]
async fn tlog_records_frames_in_and_out() {
    let (hub, mut rx, addr) = udpin_hub().await;
    let path = std::env::temp_dir().join(format!("morphlink-link-{}.tlog", std::process::id()));
    hub.set_tlog(TlogWriter::create(&path).unwrap().boxed());
    let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    s.connect(addr).await.unwrap();
    let inbound = encode_v2(gcs_header(190, 0), &heartbeat(MavType::MAV_TYPE_GCS));
    s.send(&inbound).await.unwrap();
    let ev = next_event(&mut rx).await;
    hub.send(
        Target::Peer(ev.peer),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    )
    .unwrap();
    let out = recv_frame(&s).await;
    let w = hub.take_tlog().unwrap();
    assert_eq!(w.records(), 2);
    drop(w);
    let recs = read_tlog(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(recs.len(), 2);
    assert_eq!(recs[0].frame, inbound);
    assert_eq!(recs[1].frame, out.raw);
    assert!(recs[0].time_us > 1_600_000_000_000_000, "Unix-epoch µs");
    assert!(recs[1].time_us >= recs[0].time_us);
    std::fs::remove_file(&path).unwrap();
    hub.close();
}

#[tokio::test]
async fn serial_and_busy_ports_are_clear_errors() {
    let (hub, _rx) = LinkHub::new(4);
    let err = hub
        .open(&"serial:/dev/ttyACM0:57600".parse().unwrap())
        .await
        .unwrap_err();
    assert!(err.to_string().contains("serial"), "{err}");
    let taken = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let ep: Endpoint = format!("udpin:{}", taken.local_addr().unwrap())
        .parse()
        .unwrap();
    let err = hub.open(&ep).await.unwrap_err();
    assert!(err.to_string().contains("cannot bind"), "{err}");
    assert!(hub.is_empty());
}

#[tokio::test]
async fn tcpout_connects_exchanges_and_reconnects() {
    let server = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = server.local_addr().unwrap();
    let (hub, mut rx) = LinkHub::new(16);
    let link = hub
        .open(&format!("tcpout:{addr}").parse().unwrap())
        .await
        .unwrap();
    let (mut conn, _) = tokio::time::timeout(WAIT, server.accept())
        .await
        .unwrap()
        .unwrap();
    conn.write_all(&encode_v2(
        gcs_header(1, 9),
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    ))
    .await
    .unwrap();
    let ev = next_event(&mut rx).await;
    assert_eq!(ev.link, link);
    hub.send(
        Target::Peer(ev.peer),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER),
    )
    .unwrap();
    let mut buf = [0u8; 64];
    let n = tokio::time::timeout(WAIT, conn.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert!(matches!(&parse_datagram(&buf[..n])[..], [Parsed::Frame(_)]));
    // The server drops the connection: the link connects again by itself.
    drop(conn);
    let (mut again, _) = tokio::time::timeout(WAIT, server.accept())
        .await
        .unwrap()
        .unwrap();
    again
        .write_all(&encode_v2(
            gcs_header(1, 10),
            &heartbeat(MavType::MAV_TYPE_QUADROTOR),
        ))
        .await
        .unwrap();
    let ev2 = next_event(&mut rx).await;
    assert_eq!(ev2.header.sequence, 10);
    assert_ne!(ev2.peer, ev.peer, "a new connection is a new peer");
    hub.close();
}

#[tokio::test]
async fn signing_rejects_unsigned_and_signs_what_it_sends() {
    use mavlink::{SigningConfig, SigningData};
    use morphlink::link::signing::{encode_signed, key_from_bytes};
    use morphlink::link::Signing;

    let key = key_from_bytes(b"correct horse battery staple").unwrap();
    let (hub, mut rx, addr) = udpin_hub().await;
    let link = morphlink::link::LinkId(0);
    hub.set_signing(Some(Signing::strict(key)));
    let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    s.connect(addr).await.unwrap();
    // The ground station's own signing state, same key.
    let gcs = SigningData::from_config(SigningConfig::new(key, 3, true, false));
    let wrong = SigningData::from_config(SigningConfig::new([7u8; 32], 3, true, false));

    let hb = heartbeat(MavType::MAV_TYPE_GCS);
    s.send(&encode_v2(gcs_header(190, 1), &hb)).await.unwrap();
    s.send(&encode_v1(gcs_header(190, 2), &hb)).await.unwrap();
    s.send(&encode_signed(&wrong, gcs_header(190, 3), &hb))
        .await
        .unwrap();
    s.send(&encode_signed(&gcs, gcs_header(190, 4), &hb))
        .await
        .unwrap();
    let ev = next_event(&mut rx).await;
    assert_eq!(
        ev.header.sequence, 4,
        "only the correctly signed frame passes"
    );
    let st = hub.stats(link).unwrap();
    assert_eq!(st.signature_rejects, 3);
    assert_eq!(st.frames_in, 1);

    hub.send(
        Target::Peer(ev.peer),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    )
    .unwrap();
    let f = recv_frame(&s).await;
    assert!(f.signed);
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.as_mut_slice()[..f.raw.len()].copy_from_slice(&f.raw);
    let check = SigningData::from_config(SigningConfig::new(key, 0, false, false));
    assert!(
        check.verify_signature(&raw),
        "our signature verifies with the key"
    );
    hub.close();
}

#[tokio::test]
async fn signing_is_per_link() {
    use mavlink::{SigningConfig, SigningData};
    use morphlink::link::signing::{encode_signed, key_from_bytes};
    use morphlink::link::{LinkId, Signing};

    let key = key_from_bytes(b"ground stations only").unwrap();
    let (hub, mut rx) = LinkHub::new(64);
    let ep: Endpoint = "udpin:127.0.0.1:0".parse().unwrap();
    let (gcs_link, fc_link) = (hub.open(&ep).await.unwrap(), hub.open(&ep).await.unwrap());
    hub.set_link_signing(gcs_link, Some(Signing::strict(key)))
        .unwrap();
    let sock = |l: LinkId| {
        let to = hub.local_addr(l).unwrap().unwrap();
        async move {
            let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
            s.connect(to).await.unwrap();
            s
        }
    };
    let (g, f) = (sock(gcs_link).await, sock(fc_link).await);
    let signer = SigningData::from_config(SigningConfig::new(key, 3, true, false));
    let hb = heartbeat(MavType::MAV_TYPE_GCS);
    // Unsigned: refused on the signed link, taken on the other.
    g.send(&encode_v2(gcs_header(190, 1), &hb)).await.unwrap();
    f.send(&encode_v2(gcs_header(191, 2), &hb)).await.unwrap();
    let ev = next_event(&mut rx).await;
    assert_eq!((ev.link, ev.header.sequence), (fc_link, 2));
    g.send(&encode_signed(&signer, gcs_header(190, 3), &hb))
        .await
        .unwrap();
    let evg = next_event(&mut rx).await;
    assert_eq!((evg.link, evg.header.sequence), (gcs_link, 3));
    assert_eq!(hub.stats(gcs_link).unwrap().signature_rejects, 1);
    assert_eq!(hub.stats(fc_link).unwrap().signature_rejects, 0);
    // What we send is signed on the signed link only.
    let me = heartbeat(MavType::MAV_TYPE_QUADROTOR);
    hub.send(Target::Peer(evg.peer), VEHICLE, &me).unwrap();
    hub.send(Target::Peer(ev.peer), VEHICLE, &me).unwrap();
    assert!(recv_frame(&g).await.signed);
    assert!(!recv_frame(&f).await.signed);
    // A frame passed on from the unsigned link is signed on the signed one.
    let routed = encode_v2(gcs_header(191, 9), &hb);
    hub.send_raw(Target::Peer(evg.peer), &routed).unwrap();
    let got = recv_frame(&g).await;
    assert!(got.signed);
    assert_eq!((got.header.system_id, got.header.sequence), (255, 9));
    hub.send_raw(Target::Peer(ev.peer), &routed).unwrap();
    assert_eq!(recv_frame(&f).await.raw, routed, "unchanged where unsigned");
    // The hub-wide setting reaches every link, open ones included.
    hub.set_signing(Some(Signing::strict(key)));
    f.send(&encode_v2(gcs_header(191, 4), &hb)).await.unwrap();
    f.send(&encode_signed(&signer, gcs_header(191, 5), &hb))
        .await
        .unwrap();
    assert_eq!(next_event(&mut rx).await.header.sequence, 5);
    hub.close();
}

#[tokio::test]
async fn a_separate_link_is_not_queued_behind_a_full_shared_queue() {
    // Shared queue of 4, nobody reading it: a flood on the GCS link fills it.
    let (hub, _shared_rx) = LinkHub::new(4);
    let ep: Endpoint = "udpin:127.0.0.1:0".parse().unwrap();
    let gcs = hub.open(&ep).await.unwrap();
    let (fc, mut fc_rx) = hub.open_separate(&ep, 8).await.unwrap();
    let gcs_addr = hub.local_addr(gcs).unwrap().unwrap();
    let fc_addr = hub.local_addr(fc).unwrap().unwrap();
    let flood = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    flood.connect(gcs_addr).await.unwrap();
    for seq in 0..50u8 {
        flood
            .send(&encode_v2(
                gcs_header(190, seq),
                &heartbeat(MavType::MAV_TYPE_GCS),
            ))
            .await
            .unwrap();
    }
    let fcs = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    fcs.connect(fc_addr).await.unwrap();
    fcs.send(&encode_v2(VEHICLE, &heartbeat(MavType::MAV_TYPE_QUADROTOR)))
        .await
        .unwrap();
    let ev = next_event(&mut fc_rx).await;
    assert_eq!(ev.link, fc);
    assert_eq!(ev.header.system_id, 1);
    assert!(
        matches!(ev.msg, Ok(MavMessage::HEARTBEAT(h)) if h.mavtype == MavType::MAV_TYPE_QUADROTOR)
    );
}

#[tokio::test]
async fn junk_makes_no_peer_and_many_source_ports_stay_within_the_cap() {
    use morphlink::link::PeerPolicy;
    let (hub, mut rx, addr) = udpin_hub().await;
    let link = morphlink::link::LinkId(0);
    hub.set_peer_policy(PeerPolicy {
        timeout: Duration::from_secs(10),
        max: 4,
    });
    // Junk and bad-CRC datagrams from 20 source ports: no peer at all.
    let mut bad = encode_v2(gcs_header(190, 1), &heartbeat(MavType::MAV_TYPE_GCS));
    let n = bad.len();
    bad[n - 1] ^= 0x33;
    for _ in 0..20 {
        let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        s.send_to(b"\xfd\x09 junk junk junk", addr).await.unwrap();
        s.send_to(&bad, addr).await.unwrap();
    }
    // Then 12 ports with one valid frame each (a request, no heartbeat).
    let req = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: 1,
        ..Default::default()
    });
    let mut socks = Vec::new();
    for seq in 0..12u8 {
        let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        s.send_to(&encode_v2(gcs_header(190, seq), &req), addr)
            .await
            .unwrap();
        let ev = next_event(&mut rx).await;
        assert_eq!(ev.header.sequence, seq);
        socks.push(s);
    }
    let st = hub.stats(link).unwrap();
    assert_eq!(st.peers, 4, "{st:?}");
    assert_eq!(st.peers_evicted, 8);
    assert_eq!(st.telemetry_peers, 0);
    assert!(st.crc_errors >= 20 && st.frames_in == 12, "{st:?}");
    // Nobody sent a heartbeat: a broadcast goes nowhere.
    hub.send(
        Target::Link(link),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    )
    .unwrap();
    // The newest peer still gets a reply addressed to it.
    let last = hub.peers(link).unwrap().last().copied().unwrap();
    assert_eq!(last.1, socks[11].local_addr().unwrap());
    hub.send(
        Target::Peer(last.0),
        VEHICLE,
        &heartbeat(MavType::MAV_TYPE_QUADROTOR),
    )
    .unwrap();
    let mut buf = [0u8; 512];
    let n = tokio::time::timeout(WAIT, socks[11].recv(&mut buf))
        .await
        .unwrap()
        .unwrap();
    let f = parse_datagram(&buf[..n]);
    // The broadcast was queued first: had it gone out, it would be here.
    assert_eq!(f.len(), 1);
    assert!(matches!(&f[0], Parsed::Frame(fr) if fr.header.sequence == 1));
    hub.close();
}
