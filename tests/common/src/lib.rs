//! The ground station the process-level tests (`tests/serve_e2e.rs`,
//! `tests/hostile.rs`, `tests/serve_serial.rs`) and the service benches
//! (the rig below) share: one UDP socket connected to the service's
//! GCS port, MAVLink 2 from a settable system / component id (signed if
//! asked), our 1 Hz HEARTBEAT while waiting, and one receive loop. A crate
//! of its own so each user takes what it needs without dead code.
//!
//! [`rig`]: the service benchmarks' processes, relays, floods and missions.

pub mod rig;

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavAutopilot, MavMessage, MavType, HEARTBEAT_DATA};
use mavlink::MavHeader;
use morphlink_wire::frame::{encode_v2, parse_datagram, Frame, Parsed};
use morphlink_wire::text::char_array_text;

/// Writes a signed frame (the service's `link::signing::encode_signed`
/// with a key), for a station on a signed link.
pub type Signer = Box<dyn FnMut(MavHeader, &MavMessage) -> Vec<u8>>;

/// A ground station on one UDP socket.
pub struct Station {
    sock: UdpSocket,
    seq: u8,
    pub system_id: u8,
    pub component_id: u8,
    /// Send our HEARTBEAT while waiting (a ground station does; a peer
    /// that only asks does not).
    pub beats: bool,
    last_beat: Option<Instant>,
    pub signer: Option<Signer>,
    /// Every STATUSTEXT seen, chunks joined, in order.
    pub texts: Vec<String>,
    /// A chunked STATUSTEXT still arriving: its id and text so far.
    partial: Option<(u16, String)>,
}

impl Station {
    /// A station (system 255, component 190) talking to `to`; each read
    /// waits at most `read_timeout`.
    pub fn connect(to: SocketAddr, read_timeout: Duration) -> io::Result<Station> {
        let sock = UdpSocket::bind("127.0.0.1:0")?;
        sock.connect(to)?;
        sock.set_read_timeout(Some(read_timeout))?;
        Ok(Station {
            sock,
            seq: 0,
            system_id: 255,
            component_id: 190,
            beats: true,
            last_beat: None,
            signer: None,
            texts: Vec::new(),
            partial: None,
        })
    }

    /// The header of our next frame.
    pub fn header(&mut self) -> MavHeader {
        self.seq = self.seq.wrapping_add(1);
        MavHeader {
            system_id: self.system_id.into(),
            component_id: self.component_id,
            sequence: self.seq,
        }
    }

    /// `msg` as our next frame (signed if we have a signer).
    pub fn frame(&mut self, msg: &MavMessage) -> Vec<u8> {
        let h = self.header();
        match &mut self.signer {
            Some(sign) => sign(h, msg),
            None => encode_v2(h, msg),
        }
    }

    pub fn send(&mut self, msg: &MavMessage) {
        let f = self.frame(msg);
        self.send_raw(&f);
    }

    /// Bytes as they are (hand-made or replayed frames). A refused send
    /// (nobody listening yet) is what a datagram on a real link may meet.
    pub fn send_raw(&self, bytes: &[u8]) {
        let _ = self.sock.send(bytes);
    }

    pub fn heartbeat(&mut self) {
        self.last_beat = Some(Instant::now());
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        }));
    }

    /// The receive loop's one step: our HEARTBEAT if one is due, then the
    /// frames of the next datagram (none if the read timed out).
    /// STATUSTEXTs are joined into [`Station::texts`] on the way.
    pub fn recv(&mut self) -> Vec<Frame> {
        if self.beats
            && self
                .last_beat
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            self.heartbeat();
        }
        let mut buf = [0u8; 4096];
        let Ok(n) = self.sock.recv(&mut buf) else {
            return Vec::new();
        };
        let mut frames = Vec::new();
        for p in parse_datagram(&buf[..n]) {
            let Parsed::Frame(f) = p else { continue };
            if let Ok(MavMessage::STATUSTEXT(s)) = &f.msg {
                self.status_text(s.id, &s.text[..]);
            }
            frames.push(f);
        }
        frames
    }

    /// The first message within `secs` for which `pick` says `Some`.
    pub fn wait_opt<T>(
        &mut self,
        secs: f64,
        mut pick: impl FnMut(&MavMessage) -> Option<T>,
    ) -> Option<T> {
        let deadline = Instant::now() + Duration::from_secs_f64(secs);
        while Instant::now() < deadline {
            for f in self.recv() {
                if let Some(t) = f.msg.as_ref().ok().and_then(&mut pick) {
                    return Some(t);
                }
            }
        }
        None
    }

    /// As [`Station::wait_opt`], failing the test when nothing matches.
    pub fn wait<T>(&mut self, secs: f64, pick: impl FnMut(&MavMessage) -> Option<T>) -> T {
        match self.wait_opt(secs, pick) {
            Some(t) => t,
            None => panic!("no matching message within {secs} s"),
        }
    }

    /// Join STATUSTEXT chunks (MAVLink 2: same non-zero id, the last one
    /// shorter than 50 bytes).
    fn status_text(&mut self, id: u16, raw: &[u8]) {
        let t = char_array_text(raw);
        let last_chunk = t.len() < raw.len();
        if id == 0 {
            self.texts.push(t);
            return;
        }
        let mut joined = match self.partial.take() {
            Some((pid, so_far)) if pid == id => so_far,
            Some((_, other)) => {
                self.texts.push(other);
                String::new()
            }
            None => String::new(),
        };
        joined.push_str(&t);
        if last_chunk {
            self.texts.push(joined);
        } else {
            self.partial = Some((id, joined));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::MavSeverity;
    use morphlink_wire::text::status_text;

    #[test]
    fn chunks_are_joined_and_heartbeats_go_out_while_waiting() {
        let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut g =
            Station::connect(vehicle.local_addr().unwrap(), Duration::from_millis(20)).unwrap();
        let text = format!("{} and the rest", "x".repeat(60));
        assert!(g.wait_opt(0.05, |_| Some(())).is_none());
        // Our heartbeat went out on the first read.
        let mut buf = [0u8; 512];
        let (n, from) = vehicle.recv_from(&mut buf).unwrap();
        let Parsed::Frame(f) = parse_datagram(&buf[..n]).remove(0) else {
            panic!()
        };
        assert!(matches!(f.msg, Ok(MavMessage::HEARTBEAT(_))));
        assert_eq!((f.header.system_id, f.header.component_id), (255, 190));
        let h = MavHeader::default();
        for m in status_text(MavSeverity::MAV_SEVERITY_INFO, &text, 4) {
            vehicle.send_to(&encode_v2(h, &m), from).unwrap();
        }
        g.wait(5.0, |m| {
            matches!(m, MavMessage::STATUSTEXT(s) if s.chunk_seq == 1).then_some(())
        });
        assert_eq!(g.texts, vec![text]);
    }
}
