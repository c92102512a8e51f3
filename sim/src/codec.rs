//! MAVLink framing on datagrams, with every defect counted.
//!
//! rust-mavlink's connections drop frames they cannot parse silently; the
//! SITL must count them instead (and answer an unknown command with
//! UNSUPPORTED), so it splits datagrams into frames itself and uses the
//! crate only for the CRC and the payloads. Accepts MAVLink 1 and 2 (signed
//! frames too; the signature is skipped, not checked), several frames per
//! datagram; writes MAVLink 2.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const SIGNATURE_LEN: usize = 13;
/// MAVLink 2 header after the STX byte: len, incompat, compat, seq, sys, comp, id×3.
const V2_HEADER: usize = 9;
/// MAVLink 1 header after the STX byte: len, seq, sys, comp, id.
const V1_HEADER: usize = 5;

/// A frame that could not be used, by reason.
#[derive(Debug, Clone, PartialEq)]
pub enum BadFrame {
    /// Bytes that do not start a frame (skipped up to the next STX).
    Garbage { bytes: usize },
    /// A frame cut short by the end of the datagram.
    Truncated,
    /// A well-formed frame whose checksum is wrong.
    BadCrc { msg_id: u32 },
    /// A valid frame of a message the common dialect does not have (its CRC
    /// cannot be checked).
    UnknownId { msg_id: u32 },
    /// The CRC holds but the payload does not parse (e.g. an unknown enum
    /// value such as an unknown MAV_CMD). The payload is kept so the caller
    /// can still answer it.
    Unparsable {
        header: MavHeader,
        msg_id: u32,
        payload: Vec<u8>,
    },
}

/// One decoded frame (a message is the common case, so it stays unboxed).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    Message(MavHeader, MavMessage),
    Bad(BadFrame),
}

/// Split a datagram into frames.
pub fn decode(datagram: &[u8]) -> Vec<Frame> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < datagram.len() {
        let start = match datagram[i..]
            .iter()
            .position(|b| *b == STX_V1 || *b == STX_V2)
        {
            Some(p) => i + p,
            None => {
                out.push(Frame::Bad(BadFrame::Garbage {
                    bytes: datagram.len() - i,
                }));
                break;
            }
        };
        if start > i {
            out.push(Frame::Bad(BadFrame::Garbage { bytes: start - i }));
        }
        let (frame, used) = decode_one(&datagram[start..]);
        out.push(frame);
        i = start + used;
    }
    out
}

/// Decode one frame at the start of `buf`; returns it and the bytes used.
fn decode_one(buf: &[u8]) -> (Frame, usize) {
    let v2 = buf[0] == STX_V2;
    let header_len = if v2 { V2_HEADER } else { V1_HEADER };
    if buf.len() < 1 + header_len {
        return (Frame::Bad(BadFrame::Truncated), buf.len());
    }
    let payload_len = buf[1] as usize;
    let (signed, seq, sys, comp, msg_id) = if v2 {
        let id = u32::from(buf[7]) | u32::from(buf[8]) << 8 | u32::from(buf[9]) << 16;
        (buf[2] & 0x01 != 0, buf[4], buf[5], buf[6], id)
    } else {
        (false, buf[2], buf[3], buf[4], u32::from(buf[5]))
    };
    let crc_at = 1 + header_len + payload_len;
    let total = crc_at + 2 + if signed { SIGNATURE_LEN } else { 0 };
    if buf.len() < total {
        return (Frame::Bad(BadFrame::Truncated), buf.len());
    }
    let payload = &buf[1 + header_len..crc_at];
    let got_crc = u16::from_le_bytes([buf[crc_at], buf[crc_at + 1]]);
    let version = if v2 {
        MavlinkVersion::V2
    } else {
        MavlinkVersion::V1
    };
    // The dialect knows the CRC_EXTRA of its messages only; an unknown id's
    // frame cannot be checked, so its length is trusted.
    if MavMessage::default_message_from_id(msg_id).is_none() {
        return (Frame::Bad(BadFrame::UnknownId { msg_id }), total);
    }
    let want_crc = mavlink::calculate_crc(&buf[1..crc_at], MavMessage::extra_crc(msg_id));
    if want_crc != got_crc {
        // Resynchronise one byte further: a corrupt length would otherwise
        // swallow the frames after it.
        return (Frame::Bad(BadFrame::BadCrc { msg_id }), 1);
    }
    let header = MavHeader {
        system_id: u32::from(sys),
        component_id: comp,
        sequence: seq,
    };
    match MavMessage::parse(version, msg_id, payload) {
        Ok(msg) => (Frame::Message(header, msg), total),
        Err(_) => (
            Frame::Bad(BadFrame::Unparsable {
                header,
                msg_id,
                payload: payload.to_vec(),
            }),
            total,
        ),
    }
}

/// A MAVLink 2 frame of `msg`.
pub fn encode(header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut payload = [0u8; 255];
    let n = msg.ser(MavlinkVersion::V2, &mut payload);
    let id = msg.message_id();
    encode_raw(header, id, MavMessage::extra_crc(id), &payload[..n])
}

/// A MAVLink 2 frame of a raw payload (trailing zeros are cut, as the
/// protocol asks).
pub fn encode_raw(header: MavHeader, msg_id: u32, extra_crc: u8, payload: &[u8]) -> Vec<u8> {
    let mut len = payload.len();
    while len > 1 && payload[len - 1] == 0 {
        len -= 1;
    }
    let mut f = Vec::with_capacity(12 + len);
    f.extend_from_slice(&[
        STX_V2,
        len as u8,
        0,
        0,
        header.sequence,
        header.system_id as u8,
        header.component_id,
        (msg_id & 0xFF) as u8,
        (msg_id >> 8 & 0xFF) as u8,
        (msg_id >> 16 & 0xFF) as u8,
    ]);
    f.extend_from_slice(&payload[..len]);
    let crc = mavlink::calculate_crc(&f[1..], extra_crc);
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{ATTITUDE_DATA, HEARTBEAT_DATA};

    fn hdr() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 7,
        }
    }

    fn attitude() -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1234,
            roll: 0.1,
            ..Default::default()
        })
    }

    #[test]
    fn round_trip_and_agreement_with_the_crate() {
        let f = encode(hdr(), &attitude());
        assert_eq!(decode(&f), vec![Frame::Message(hdr(), attitude())]);
        // The crate's own writer and our reader agree, and the other way round.
        let mut theirs = Vec::new();
        mavlink::write_versioned_msg(&mut theirs, MavlinkVersion::V2, hdr(), &attitude()).unwrap();
        assert_eq!(theirs, f);
        let mut v1 = Vec::new();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        mavlink::write_versioned_msg(&mut v1, MavlinkVersion::V1, hdr(), &hb).unwrap();
        assert_eq!(decode(&v1), vec![Frame::Message(hdr(), hb)]);
    }

    #[test]
    fn defects_are_reported_and_do_not_hide_the_good_frames() {
        let good = encode(hdr(), &attitude());
        let mut bad_crc = good.clone();
        let last = bad_crc.len() - 1;
        bad_crc[last] ^= 0xFF;
        let mut d = b"junk".to_vec();
        d.extend_from_slice(&bad_crc);
        d.extend_from_slice(&good);
        let frames = decode(&d);
        assert_eq!(frames[0], Frame::Bad(BadFrame::Garbage { bytes: 4 }));
        assert_eq!(frames[1], Frame::Bad(BadFrame::BadCrc { msg_id: 30 }));
        assert_eq!(frames.last().unwrap(), &Frame::Message(hdr(), attitude()));
        let unknown = encode_raw(hdr(), 0xABCD, 0, &[1, 2, 3]);
        assert_eq!(
            decode(&unknown),
            vec![Frame::Bad(BadFrame::UnknownId { msg_id: 0xABCD })]
        );
        assert_eq!(decode(&good[..8]), vec![Frame::Bad(BadFrame::Truncated)]);
    }
}
