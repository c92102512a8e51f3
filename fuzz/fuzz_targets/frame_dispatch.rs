//! Bytes from a ground station: framing (as a datagram and as a stream
//! split anywhere), then every frame through the routing decision and the
//! service's sans-IO handlers (mission, parameters, command de-dup).
#![no_main]

use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use mavlink::dialects::common::MavMessage;
use morphlink::gcs::command::{CommandDedup, RawCommand};
use morphlink::gcs::mission_protocol::{MissionConfig, MissionProtocol};
use morphlink::gcs::params::ParamProtocol;
use morphlink::gcs::Remote;
use morphlink::link::frame::{parse_datagram, FrameParser, MAX_FRAME_LEN};
use morphlink::link::{LinkEvent, LinkId, Parsed, PeerId};
use morphlink::service::route::{route, Inbound, RoutePolicy};

fuzz_target!(|data: &[u8]| {
    let frames: Vec<_> = parse_datagram(data)
        .into_iter()
        .filter_map(|p| match p {
            Parsed::Frame(f) => Some(f),
            Parsed::Garbage { .. } => None,
        })
        .collect();
    // As a stream in two pieces: never more pending than one frame's worth.
    let split = data.first().map_or(0, |b| *b as usize % (data.len() + 1));
    let mut p = FrameParser::new();
    for piece in [&data[..split], &data[split..]] {
        p.push(piece);
        while p.next_frame().is_some() {}
        assert!(p.pending() < MAX_FRAME_LEN, "{} bytes held", p.pending());
    }

    let policy = RoutePolicy {
        system_id: 1,
        commanders: vec![255],
        pass_through: vec![84],
    };
    let mut mp = MissionProtocol::new(MissionConfig {
        max_items: 20,
        ..MissionConfig::default()
    });
    let mut params = ParamProtocol::new(morphlink::service::params::table().unwrap(), 1, 1);
    let mut dedup = CommandDedup::default();
    for (i, f) in frames.into_iter().enumerate() {
        let now = Duration::from_millis(i as u64 * 7);
        let peer = PeerId {
            link: LinkId(0),
            index: 0,
        };
        let ev = LinkEvent {
            link: LinkId(0),
            peer,
            header: f.header,
            version: f.version,
            msg: f.msg,
            raw: f.raw,
        };
        let _ = route(&policy, &Inbound::of(&ev));
        let from = Remote::of(&ev);
        match &ev.msg {
            Ok(m) => {
                let _ = mp.handle(now, from, m);
                let _ = params.handle(from, m);
                if let MavMessage::COMMAND_LONG(c) = m {
                    let _ = dedup.check_long(now, from, ev.header.sequence, c);
                }
            }
            Err(raw) => {
                let _ = mp.handle_unparsed(now, from, raw);
                let _ = RawCommand::of(raw);
            }
        }
        let _ = mp.poll(now);
        assert!(mp.mission().len() <= 20);
    }
});
