//! MAVLink 1 / 2 framing: find frames in a byte stream or datagram, check
//! their CRC, and parse them with the `common` dialect; encode outgoing
//! MAVLink 2 frames.
//!
//! The crate's connection types drop frames they cannot parse; a service
//! must still see who sent an unknown message or an item with an unknown
//! command so it can route or refuse it, so this module keeps the raw
//! header of every frame whose CRC checks out.

use mavlink::dialects::common::MavMessage;
use mavlink::error::ParserError;
use mavlink::{calculate_crc, MavHeader, MavlinkVersion, Message};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const V1_HEADER: usize = 6; // STX, len, seq, sys, comp, msgid
const V2_HEADER: usize = 10; // STX, len, incompat, compat, seq, sys, comp, msgid[3]
const CRC_LEN: usize = 2;
const SIGNATURE_LEN: usize = 13;
const IFLAG_SIGNED: u8 = 0x01;
/// Largest frame: MAVLink 2 header, 255 payload bytes, CRC, signature.
pub const MAX_FRAME_LEN: usize = V2_HEADER + 255 + CRC_LEN + SIGNATURE_LEN;

/// Why a frame with a valid CRC (or an unknown id, whose CRC cannot be
/// checked) could not be turned into a [`MavMessage`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Unparsed {
    /// The message id is not in the `common` dialect.
    UnknownId,
    /// A field holds a value its enum does not define (an unknown MAV_CMD,
    /// a bad frame, …).
    InvalidEnum { enum_type: &'static str, value: u64 },
    /// Any other parser complaint (payload longer than the message).
    Other(String),
}

/// A frame that did not parse into a message, with everything needed to
/// route it or answer it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawFrame {
    pub version: MavlinkVersion,
    pub header: MavHeader,
    pub msg_id: u32,
    /// The payload as received (MAVLink 2 trims trailing zeros).
    pub payload: Vec<u8>,
    pub reason: Unparsed,
}

impl RawFrame {
    /// The payload padded with zeros to `len` bytes (undoing MAVLink 2's
    /// trailing-zero truncation) so fields can be read at fixed offsets.
    pub fn padded_payload(&self, len: usize) -> Vec<u8> {
        let mut p = self.payload.clone();
        if p.len() < len {
            p.resize(len, 0);
        }
        p
    }
}

/// One complete frame found in the input.
#[derive(Debug, Clone)]
pub struct Frame {
    pub version: MavlinkVersion,
    pub header: MavHeader,
    pub msg_id: u32,
    /// Parsed message, or the raw frame when the dialect refused it.
    pub msg: Result<MavMessage, RawFrame>,
    /// The frame's bytes exactly as received (for forwarding and logs).
    pub raw: Vec<u8>,
    /// The frame carried a MAVLink 2 signature (not verified here).
    pub signed: bool,
}

/// What the parser found next.
// Values are consumed one at a time as they are found; boxing the frame
// would only add an allocation per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Parsed {
    Frame(Frame),
    /// Bytes that were not a valid frame (garbage, bad CRC, truncated
    /// datagram) and were skipped.
    Garbage {
        skipped: usize,
        crc_failure: bool,
        /// The run ended a datagram with a frame cut short.
        truncated: bool,
    },
}

/// Incremental frame finder. For streams feed bytes with [`push`] and drain
/// with [`next_frame`]; for datagrams use [`parse_datagram`].
///
/// [`push`]: FrameParser::push
/// [`next_frame`]: FrameParser::next_frame
#[derive(Debug, Default)]
pub struct FrameParser {
    buf: Vec<u8>,
}

/// Outcome of looking at the frame that starts at `buf[0]`.
#[allow(clippy::large_enum_variant)]
enum Probe {
    NeedMore,
    /// Not a frame here: skip one byte and resync.
    Bad {
        crc_failure: bool,
    },
    Complete(Frame, usize),
}

fn is_known(msg_id: u32) -> bool {
    MavMessage::default_message_from_id(msg_id).is_some()
}

fn probe(buf: &[u8]) -> Probe {
    let Some(&stx) = buf.first() else {
        return Probe::NeedMore;
    };
    let (version, header_len) = match stx {
        STX_V1 => (MavlinkVersion::V1, V1_HEADER),
        STX_V2 => (MavlinkVersion::V2, V2_HEADER),
        _ => return Probe::Bad { crc_failure: false },
    };
    if buf.len() < header_len {
        return Probe::NeedMore;
    }
    let payload_len = buf[1] as usize;
    let (seq, sys, comp, msg_id, incompat) = match version {
        MavlinkVersion::V1 => (buf[2], buf[3], buf[4], buf[5] as u32, 0u8),
        MavlinkVersion::V2 => (
            buf[4],
            buf[5],
            buf[6],
            u32::from_le_bytes([buf[7], buf[8], buf[9], 0]),
            buf[2],
        ),
    };
    // Only the signing flag is defined for MAVLink 2 frames; anything else
    // means this is not a frame start.
    if incompat & !IFLAG_SIGNED != 0 {
        return Probe::Bad { crc_failure: false };
    }
    let signed = incompat & IFLAG_SIGNED != 0;
    let total = header_len + payload_len + CRC_LEN + if signed { SIGNATURE_LEN } else { 0 };
    if buf.len() < total {
        return Probe::NeedMore;
    }
    let crc_end = header_len + payload_len;
    let crc = u16::from_le_bytes([buf[crc_end], buf[crc_end + 1]]);
    let payload = &buf[header_len..crc_end];
    let known = is_known(msg_id);
    // An unknown id has no CRC_EXTRA to check against: accept the frame
    // on its length alone (as routers do) so it can still be forwarded.
    if known && calculate_crc(&buf[1..crc_end], MavMessage::extra_crc(msg_id)) != crc {
        return Probe::Bad { crc_failure: true };
    }
    let header = MavHeader {
        system_id: sys as u32,
        component_id: comp,
        sequence: seq,
    };
    let msg = if known {
        MavMessage::parse(version, msg_id, payload).map_err(|e| RawFrame {
            version,
            header,
            msg_id,
            payload: payload.to_vec(),
            reason: match e {
                ParserError::InvalidEnum { enum_type, value } => {
                    Unparsed::InvalidEnum { enum_type, value }
                }
                ParserError::UnknownMessage { .. } => Unparsed::UnknownId,
                other => Unparsed::Other(other.to_string()),
            },
        })
    } else {
        Err(RawFrame {
            version,
            header,
            msg_id,
            payload: payload.to_vec(),
            reason: Unparsed::UnknownId,
        })
    };
    Probe::Complete(
        Frame {
            version,
            header,
            msg_id,
            msg,
            raw: buf[..total].to_vec(),
            signed,
        },
        total,
    )
}

impl FrameParser {
    pub fn new() -> Self {
        Self::default()
    }

    /// Append received stream bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes held waiting for the rest of a frame.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    /// The next frame or skipped garbage, `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Parsed> {
        let mut skipped = 0;
        let mut crc_failure = false;
        loop {
            if skipped > 0
                && self
                    .buf
                    .first()
                    .is_some_and(|b| *b == STX_V1 || *b == STX_V2)
            {
                // Report the junk run before the next candidate.
                return Some(Parsed::Garbage {
                    skipped,
                    crc_failure,
                    truncated: false,
                });
            }
            match probe(&self.buf) {
                Probe::NeedMore => {
                    if skipped > 0 {
                        return Some(Parsed::Garbage {
                            skipped,
                            crc_failure,
                            truncated: false,
                        });
                    }
                    return None;
                }
                Probe::Bad { crc_failure: c } => {
                    crc_failure |= c;
                    // Resync: drop up to the next possible frame start.
                    let next = self.buf[1..]
                        .iter()
                        .position(|b| *b == STX_V1 || *b == STX_V2)
                        .map_or(self.buf.len(), |p| p + 1);
                    self.buf.drain(..next);
                    skipped += next;
                }
                Probe::Complete(frame, len) => {
                    // `skipped` is 0 here: after a resync the buffer starts
                    // with an STX and the junk run was returned above.
                    self.buf.drain(..len);
                    return Some(Parsed::Frame(frame));
                }
            }
        }
    }

    /// Give up on the candidate frame at the front (it can never complete,
    /// e.g. at the end of a datagram) and drop bytes up to the next
    /// possible frame start. Returns how many bytes were dropped.
    pub fn skip_candidate(&mut self) -> usize {
        if self.buf.is_empty() {
            return 0;
        }
        let next = self.buf[1..]
            .iter()
            .position(|b| *b == STX_V1 || *b == STX_V2)
            .map_or(self.buf.len(), |p| p + 1);
        self.buf.drain(..next);
        next
    }
}

/// Every frame and garbage run in one datagram (a datagram may hold several
/// frames; a partial frame at its end is garbage).
pub fn parse_datagram(datagram: &[u8]) -> Vec<Parsed> {
    let mut p = FrameParser::new();
    p.push(datagram);
    let mut out = Vec::new();
    loop {
        while let Some(item) = p.next_frame() {
            out.push(item);
        }
        // A candidate still waiting for bytes never completes in a
        // datagram; a real frame may follow its false start.
        let skipped = p.skip_candidate();
        if skipped == 0 {
            break;
        }
        out.push(Parsed::Garbage {
            skipped,
            crc_failure: false,
            truncated: true,
        });
    }
    out
}

/// Encode `msg` as a MAVLink 2 frame from `header` (its `sequence` is used
/// as given).
pub fn encode_v2(header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, msg);
    raw.raw_bytes().to_vec()
}

/// Encode `msg` as a MAVLink 1 frame (tests and old peers).
pub fn encode_v1(header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut raw = mavlink::MAVLinkV1MessageRaw::new();
    raw.serialize_message(header, msg);
    raw.raw_bytes().to_vec()
}

/// Encode a MAVLink 2 frame from a raw payload of a message the dialect
/// cannot represent (e.g. a COMMAND_ACK for an unknown MAV_CMD). Trailing
/// zeros are trimmed as MAVLink 2 requires.
pub fn encode_v2_raw(header: MavHeader, msg_id: u32, crc_extra: u8, payload: &[u8]) -> Vec<u8> {
    let mut len = payload.len().min(255);
    while len > 1 && payload[len - 1] == 0 {
        len -= 1;
    }
    let id = msg_id.to_le_bytes();
    let mut out = Vec::with_capacity(V2_HEADER + len + CRC_LEN);
    out.extend_from_slice(&[
        STX_V2,
        len as u8,
        0,
        0,
        header.sequence,
        header.system_id as u8,
        header.component_id,
        id[0],
        id[1],
        id[2],
    ]);
    out.extend_from_slice(&payload[..len]);
    let crc = calculate_crc(&out[1..], crc_extra);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// CRC_EXTRA of a message id in the `common` dialect.
pub fn crc_extra(msg_id: u32) -> u8 {
    MavMessage::extra_crc(msg_id)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{
        MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA, MISSION_ITEM_INT_DATA,
    };

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 7,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn hdr(seq: u8) -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: seq,
        }
    }

    fn frames(parsed: &[Parsed]) -> Vec<&Frame> {
        parsed
            .iter()
            .filter_map(|p| match p {
                Parsed::Frame(f) => Some(f),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn v1_and_v2_frames_round_trip() {
        for (bytes, version) in [
            (encode_v1(hdr(3), &hb()), MavlinkVersion::V1),
            (encode_v2(hdr(4), &hb()), MavlinkVersion::V2),
        ] {
            let parsed = parse_datagram(&bytes);
            assert_eq!(parsed.len(), 1);
            let f = frames(&parsed)[0];
            assert_eq!(f.version, version);
            assert_eq!(f.header.system_id, 255);
            assert_eq!(f.header.component_id, 190);
            assert_eq!(f.msg_id, 0);
            assert_eq!(f.raw, bytes);
            match &f.msg {
                Ok(MavMessage::HEARTBEAT(h)) => assert_eq!(h.custom_mode, 7),
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn bad_crc_is_skipped_and_stream_resyncs() {
        let good = encode_v2(hdr(1), &hb());
        let mut bad = good.clone();
        let n = bad.len();
        bad[n - 1] ^= 0xFF;
        let mut stream = b"junk".to_vec();
        stream.extend_from_slice(&bad);
        stream.extend_from_slice(&good);
        // Feed byte by byte: the parser must cope with any split.
        let mut p = FrameParser::new();
        let mut got = Vec::new();
        for b in &stream {
            p.push(std::slice::from_ref(b));
            while let Some(x) = p.next_frame() {
                got.push(x);
            }
        }
        let good_frames = frames(&got);
        assert_eq!(good_frames.len(), 1);
        assert_eq!(good_frames[0].raw, good);
        assert!(got.iter().any(|g| matches!(
            g,
            Parsed::Garbage {
                crc_failure: true,
                ..
            }
        )));
        let skipped: usize = got
            .iter()
            .map(|g| match g {
                Parsed::Garbage { skipped, .. } => *skipped,
                _ => 0,
            })
            .sum();
        assert_eq!(skipped, 4 + bad.len());
    }

    #[test]
    fn unknown_id_keeps_header() {
        let payload = [1u8, 2, 3];
        let bytes = encode_v2_raw(hdr(9), 60_000, 0, &payload);
        let parsed = parse_datagram(&bytes);
        let f = frames(&parsed)[0];
        assert_eq!(f.msg_id, 60_000);
        let raw = f.msg.as_ref().unwrap_err();
        assert_eq!(raw.reason, Unparsed::UnknownId);
        assert_eq!(raw.header.system_id, 255);
        assert_eq!(raw.payload, payload);
    }

    #[test]
    fn invalid_enum_keeps_header_and_payload() {
        // A MISSION_ITEM_INT with command 55555, which MAV_CMD lacks.
        let item = MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            seq: 4,
            ..Default::default()
        });
        let mut payload = [0u8; 64];
        let n = item.ser(MavlinkVersion::V2, &mut payload);
        let mut full = payload[..n].to_vec();
        full.resize(38, 0);
        full[30..32].copy_from_slice(&55555u16.to_le_bytes());
        let bytes = encode_v2_raw(hdr(2), 73, crc_extra(73), &full);
        let parsed = parse_datagram(&bytes);
        let f = frames(&parsed)[0];
        let raw = f.msg.as_ref().unwrap_err();
        assert!(
            matches!(raw.reason, Unparsed::InvalidEnum { .. }),
            "{raw:?}"
        );
        assert_eq!(raw.msg_id, 73);
        let p = raw.padded_payload(38);
        assert_eq!(u16::from_le_bytes([p[28], p[29]]), 4);
    }

    #[test]
    fn truncated_datagram_is_garbage() {
        let good = encode_v2(hdr(1), &hb());
        let parsed = parse_datagram(&good[..good.len() - 3]);
        assert!(frames(&parsed).is_empty());
        assert!(matches!(parsed[..], [Parsed::Garbage { .. }]));
    }

    #[test]
    fn false_start_does_not_hide_a_frame() {
        // 0xFE with a long length, then a real frame within the datagram.
        let mut d = vec![0xFE, 200, 1, 2];
        let good = encode_v2(hdr(5), &hb());
        d.extend_from_slice(&good);
        let parsed = parse_datagram(&d);
        let f = frames(&parsed);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].raw, good);
    }

    #[test]
    fn several_frames_in_one_datagram() {
        let mut d = encode_v1(hdr(1), &hb());
        d.extend(encode_v2(hdr(2), &hb()));
        let parsed = parse_datagram(&d);
        let f = frames(&parsed);
        assert_eq!(f.len(), 2);
        assert_eq!(f[0].header.sequence, 1);
        assert_eq!(f[1].header.sequence, 2);
    }
}
