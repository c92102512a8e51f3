//! MAVLink 2 message signing (`--signing-key FILE`): verify inbound frames,
//! sign outbound ones, to the spec
//! (<https://mavlink.io/en/guide/message_signing.html>):
//!
//! - one timestamp stream per (link id, system id, component id) of the
//!   signer: a frame whose timestamp is not newer than its stream's last is
//!   a replay and is dropped;
//! - a stream not seen before is accepted only if its timestamp is at most
//!   one minute older than our own clock (the newest of the wall clock and
//!   every timestamp seen or sent);
//! - the timestamps are persisted ([`SigningStore`]) and restored at start,
//!   so a frame captured before a restart is still a replay after it.
//!
//! The crate provides the SHA-256 signature itself; the state is ours
//! because the crate keeps its own private and cannot save it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::SystemTime;

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, SigningData};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use thiserror::Error;

/// How a hub signs and checks frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Signing {
    pub key: [u8; 32],
    /// Link id written into our signatures.
    pub link_id: u8,
    /// Sign every frame we send.
    pub sign_outgoing: bool,
    /// Accept unsigned frames (and MAVLink 1) as well as correctly signed ones.
    pub allow_unsigned: bool,
}

impl Signing {
    /// Sign everything, accept only correctly signed frames.
    pub fn strict(key: [u8; 32]) -> Self {
        Self {
            key,
            link_id: 0,
            sign_outgoing: true,
            allow_unsigned: false,
        }
    }
}

/// Signature timestamps count 10 µs from 2015-01-01 00:00 UTC.
const EPOCH_2015_S: u64 = 1_420_070_400;
/// The spec's window for a new stream: one minute, in timestamp units.
pub const NEW_STREAM_WINDOW: u64 = 60 * 100_000;

/// Now as a signing timestamp (0 before 2015).
pub fn timestamp_now() -> u64 {
    let us = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros());
    (us.saturating_sub(EPOCH_2015_S as u128 * 1_000_000) / 10) as u64
}

/// A stream: the signer's (link id, system id, component id).
pub type StreamKey = (u8, u8, u8);

/// The timestamps a link has seen and sent: what must survive a restart.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamState {
    /// Our clock: the newest timestamp seen or sent.
    pub timestamp: u64,
    /// Last accepted timestamp of each stream.
    #[serde(with = "stream_list")]
    pub streams: BTreeMap<StreamKey, u64>,
}

/// Streams as `[[link, sys, comp, timestamp], …]` (TOML keys must be strings).
mod stream_list {
    use super::*;
    use serde::{Deserializer, Serializer};

    pub fn serialize<S: Serializer>(m: &BTreeMap<StreamKey, u64>, s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<[u64; 4]> = m
            .iter()
            .map(|((l, sy, c), t)| [*l as u64, *sy as u64, *c as u64, *t])
            .collect();
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<BTreeMap<StreamKey, u64>, D::Error> {
        let v: Vec<[u64; 4]> = Vec::deserialize(d)?;
        v.into_iter()
            .map(|[l, sy, c, t]| {
                let b = |x: u64| u8::try_from(x).map_err(serde::de::Error::custom);
                Ok(((b(l)?, b(sy)?, b(c)?), t))
            })
            .collect()
    }
}

/// Why a frame was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// Unsigned (or MAVLink 1) on a link that requires signatures.
    Unsigned,
    /// The signature does not match the key.
    BadSignature,
    /// Not newer than its stream's last timestamp.
    Replay,
    /// A new stream more than a minute behind our clock.
    StaleNewStream,
}

/// One link's signing: its configuration and timestamp state.
#[derive(Debug)]
pub struct SignState {
    pub cfg: Signing,
    state: Mutex<StreamState>,
    /// Changed since the last [`SignState::take_dirty`].
    dirty: std::sync::atomic::AtomicBool,
}

impl SignState {
    pub fn new(cfg: Signing) -> Self {
        Self {
            cfg,
            state: Mutex::new(StreamState::default()),
            dirty: std::sync::atomic::AtomicBool::new(false),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, StreamState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Check a received frame (bytes as received) at time `now`
    /// (a signing timestamp, [`timestamp_now`]).
    pub fn verify_at(&self, frame: &[u8], now: u64) -> Result<(), Reject> {
        let signed = frame.first() == Some(&0xFD) && frame.get(2).is_some_and(|f| f & 1 != 0);
        if !signed {
            return if self.cfg.allow_unsigned {
                Ok(())
            } else {
                Err(Reject::Unsigned)
            };
        }
        let mut raw = MAVLinkV2MessageRaw::new();
        let n = frame.len().min(raw.as_slice().len());
        raw.as_mut_slice()[..n].copy_from_slice(&frame[..n]);
        let mut sig = [0u8; 6];
        raw.calculate_signature(&self.cfg.key, &mut sig);
        if sig != raw.signature_value() {
            return Err(Reject::BadSignature);
        }
        let ts = raw.signature_timestamp();
        let key = (
            raw.signature_link_id(),
            raw.system_id() as u8,
            raw.component_id(),
        );
        let mut st = self.lock();
        st.timestamp = st.timestamp.max(now);
        match st.streams.get(&key) {
            Some(last) if ts <= *last => return Err(Reject::Replay),
            Some(_) => {}
            None if ts + NEW_STREAM_WINDOW < st.timestamp => return Err(Reject::StaleNewStream),
            None => {}
        }
        st.streams.insert(key, ts);
        st.timestamp = st.timestamp.max(ts);
        self.dirty.store(true, std::sync::atomic::Ordering::Relaxed);
        Ok(())
    }

    pub fn verify(&self, frame: &[u8]) -> Result<(), Reject> {
        self.verify_at(frame, timestamp_now())
    }

    /// `msg` as a signed MAVLink 2 frame, with our next timestamp.
    pub fn sign(&self, header: MavHeader, msg: &MavMessage) -> Vec<u8> {
        let ts = {
            let mut st = self.lock();
            st.timestamp = st.timestamp.max(timestamp_now());
            let ts = st.timestamp;
            st.timestamp += 1;
            ts
        };
        self.dirty.store(true, std::sync::atomic::Ordering::Relaxed);
        sign_at(&self.cfg, header, msg, ts)
    }

    /// The state now (to save).
    pub fn snapshot(&self) -> StreamState {
        self.lock().clone()
    }

    /// Take over a saved state: every stream's last timestamp, and our
    /// clock at least one past the saved one (so nothing we sign repeats).
    pub fn restore(&self, saved: &StreamState) {
        let mut st = self.lock();
        st.timestamp = st.timestamp.max(saved.timestamp.saturating_add(1));
        for (k, t) in &saved.streams {
            let e = st.streams.entry(*k).or_insert(*t);
            *e = (*e).max(*t);
        }
    }

    /// Whether anything changed since the last call.
    pub fn take_dirty(&self) -> bool {
        self.dirty.swap(false, std::sync::atomic::Ordering::Relaxed)
    }
}

#[derive(Debug, Error)]
pub enum SigningStoreError {
    #[error("signing state {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("signing state {path}: {reason} (delete the file to start afresh: replays of frames signed before are then possible for one minute)")]
    Corrupt { path: String, reason: String },
}

/// The signing state file: one [`StreamState`] per link, keyed by the
/// link's endpoint string (`udpin:0.0.0.0:14550`). Written whole to a
/// temporary file and renamed, so a crash never leaves half a file.
#[derive(Debug, Clone)]
pub struct SigningStore {
    pub path: PathBuf,
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct StoreFile {
    links: BTreeMap<String, StreamState>,
}

impl SigningStore {
    pub fn new(path: &Path) -> Self {
        Self {
            path: path.to_path_buf(),
        }
    }

    /// The default file next to a parameter file: `params.toml` →
    /// `params.signing.toml`.
    pub fn beside(params: &Path) -> Self {
        Self::new(&params.with_extension("signing.toml"))
    }

    fn name(&self) -> String {
        self.path.display().to_string()
    }

    /// Every link's saved state (none if the file does not exist yet).
    pub fn load(&self) -> Result<BTreeMap<String, StreamState>, SigningStoreError> {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
            Err(source) => {
                return Err(SigningStoreError::Io {
                    path: self.name(),
                    source,
                })
            }
        };
        toml::from_str::<StoreFile>(&text)
            .map(|f| f.links)
            .map_err(|e| SigningStoreError::Corrupt {
                path: self.name(),
                reason: e.message().to_string(),
            })
    }

    pub fn save(&self, links: &BTreeMap<String, StreamState>) -> Result<(), SigningStoreError> {
        let io = |source| SigningStoreError::Io {
            path: self.name(),
            source,
        };
        let body = toml::to_string(&StoreFile {
            links: links.clone(),
        })
        .map_err(|e| SigningStoreError::Corrupt {
            path: self.name(),
            reason: e.to_string(),
        })?;
        let text = format!(
            "# morphlink MAVLink signing state: timestamps in 10 us since 2015-01-01,\n\
             # streams as [link id, system id, component id, last timestamp].\n{body}"
        );
        let tmp = self.path.with_extension("tmp");
        std::fs::write(&tmp, text).map_err(io)?;
        std::fs::rename(&tmp, &self.path).map_err(io)
    }
}

#[derive(Debug, Error)]
pub enum SigningKeyError {
    #[error("signing key {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("signing key {path}: empty file")]
    Empty { path: String },
}

/// The 32-byte key a key file holds: 64 hex digits, or exactly 32 raw
/// bytes, or otherwise a passphrase hashed with SHA-256 (MAVProxy's
/// `signing setup PASSPHRASE`). Surrounding whitespace is ignored for the
/// text forms.
pub fn key_from_bytes(bytes: &[u8]) -> Option<[u8; 32]> {
    if bytes.len() == 32 && std::str::from_utf8(bytes).is_err() {
        let mut k = [0u8; 32];
        k.copy_from_slice(bytes);
        return Some(k);
    }
    let text = String::from_utf8_lossy(bytes);
    let t = text.trim();
    if t.is_empty() {
        return None;
    }
    if t.len() == 64 && t.bytes().all(|b| b.is_ascii_hexdigit()) {
        let mut k = [0u8; 32];
        for (i, k) in k.iter_mut().enumerate() {
            *k = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).ok()?;
        }
        return Some(k);
    }
    let mut k = [0u8; 32];
    k.copy_from_slice(&Sha256::digest(t.as_bytes()));
    Some(k)
}

/// Read a signing key file (see [`key_from_bytes`]).
pub fn load_key(path: &Path) -> Result<[u8; 32], SigningKeyError> {
    let bytes = std::fs::read(path).map_err(|source| SigningKeyError::Io {
        path: path.display().to_string(),
        source,
    })?;
    key_from_bytes(&bytes).ok_or(SigningKeyError::Empty {
        path: path.display().to_string(),
    })
}

/// `msg` signed with `cfg`'s key and link id at timestamp `ts`.
fn sign_at(cfg: &Signing, header: MavHeader, msg: &MavMessage, ts: u64) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(header, msg);
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&ts.to_le_bytes()[..6]);
    *raw.signature_link_id_mut() = cfg.link_id;
    let mut sig = [0u8; 6];
    raw.calculate_signature(&cfg.key, &mut sig);
    raw.signature_value_mut().copy_from_slice(&sig);
    raw.raw_bytes().to_vec()
}

/// A MAVLink 2 frame of `msg`, signed with the crate's own signer (a
/// ground station's side, in tests).
pub fn encode_signed(data: &SigningData, header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(header, msg);
    data.sign_message(&mut raw);
    raw.raw_bytes().to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_file_forms() {
        let hex = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n";
        let k = key_from_bytes(hex.as_bytes()).unwrap();
        assert_eq!(k[1], 0x11);
        assert_eq!(k[31], 0xff);
        let mut raw = [0u8; 32];
        raw[0] = 0xff; // not UTF-8
        raw[5] = 7;
        assert_eq!(key_from_bytes(&raw).unwrap(), raw);
        // Passphrase: SHA-256("morphlink"), as MAVProxy derives it.
        let p = key_from_bytes(b"morphlink\n").unwrap();
        assert_eq!(p.to_vec(), Sha256::digest(b"morphlink").to_vec());
        assert!(key_from_bytes(b"  \n").is_none());
    }

    use mavlink::dialects::common::{
        MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA, PARAM_SET_DATA,
    };

    const KEY: [u8; 32] = [42; 32];

    fn gcs(comp: u8) -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: comp,
            sequence: 0,
        }
    }

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    /// A frame signed by a sender on signature link `link` at timestamp `ts`.
    fn signed_at(link: u8, header: MavHeader, msg: &MavMessage, ts: u64) -> Vec<u8> {
        let cfg = Signing {
            link_id: link,
            ..Signing::strict(KEY)
        };
        sign_at(&cfg, header, msg, ts)
    }

    #[test]
    fn replays_and_stale_new_streams_are_refused() {
        let rx = SignState::new(Signing::strict(KEY));
        let now = 1_000_000_000;
        let f = signed_at(1, gcs(190), &hb(), now);
        assert_eq!(rx.verify_at(&f, now), Ok(()));
        assert_eq!(rx.verify_at(&f, now), Err(Reject::Replay));
        // Newer on the same stream: fine; older: a replay.
        assert_eq!(
            rx.verify_at(&signed_at(1, gcs(190), &hb(), now + 5), now),
            Ok(())
        );
        assert_eq!(
            rx.verify_at(&signed_at(1, gcs(190), &hb(), now + 2), now),
            Err(Reject::Replay)
        );
        // Streams are per (link id, system, component): the same timestamp
        // on another link id or component is a stream of its own.
        assert_eq!(
            rx.verify_at(&signed_at(2, gcs(190), &hb(), now), now),
            Ok(())
        );
        assert_eq!(
            rx.verify_at(&signed_at(1, gcs(191), &hb(), now), now),
            Ok(())
        );
        // A new stream within a minute of our clock is accepted; older not.
        let minute = NEW_STREAM_WINDOW;
        assert_eq!(
            rx.verify_at(&signed_at(3, gcs(190), &hb(), now + 5 - minute), now),
            Ok(())
        );
        assert_eq!(
            rx.verify_at(&signed_at(4, gcs(190), &hb(), now + 4 - minute), now),
            Err(Reject::StaleNewStream)
        );
        // Wrong key, unsigned.
        let mut bad = signed_at(5, gcs(190), &hb(), now + 10);
        let n = bad.len();
        bad[n - 1] ^= 1;
        assert_eq!(rx.verify_at(&bad, now), Err(Reject::BadSignature));
        let plain = crate::link::frame::encode_v2(gcs(190), &hb());
        assert_eq!(rx.verify_at(&plain, now), Err(Reject::Unsigned));
        let lax = SignState::new(Signing {
            allow_unsigned: true,
            ..Signing::strict(KEY)
        });
        assert_eq!(lax.verify_at(&plain, now), Ok(()));
    }

    #[test]
    fn a_replay_after_a_restart_fails_when_the_state_was_saved() {
        let dir = std::env::temp_dir().join(format!("morphlink-signing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let store = SigningStore::beside(&dir.join("params.toml"));
        assert_eq!(store.path, dir.join("params.signing.toml"));
        let _ = std::fs::remove_file(&store.path);
        let now = timestamp_now();
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 2.0,
            target_system: 1,
            param_id: "FS_GCS_ACT".into(),
            ..Default::default()
        });
        let captured = signed_at(0, gcs(190), &set, now);
        // Before the restart: accepted once, and the state saved.
        let before = SignState::new(Signing::strict(KEY));
        assert_eq!(before.verify(&captured), Ok(()));
        let sent = before.sign(gcs(1), &hb());
        let mut links = BTreeMap::new();
        links.insert("udpin:0.0.0.0:14550".to_string(), before.snapshot());
        store.save(&links).unwrap();
        // Without the saved state a fresh process takes the replay (a new
        // stream within the minute): the hole the spec's rule closes.
        assert_eq!(
            SignState::new(Signing::strict(KEY)).verify(&captured),
            Ok(())
        );
        // Restored: refused.
        let after = SignState::new(Signing::strict(KEY));
        after.restore(&store.load().unwrap()["udpin:0.0.0.0:14550"]);
        assert_eq!(after.verify(&captured), Err(Reject::Replay));
        // What we sign after the restart is newer than what we signed before.
        let ts = |f: &[u8]| {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.as_mut_slice()[..f.len()].copy_from_slice(f);
            raw.signature_timestamp()
        };
        assert!(ts(&after.sign(gcs(1), &hb())) > ts(&sent));
        // A corrupt file is an error, not a silent fresh start.
        std::fs::write(&store.path, "links = 3").unwrap();
        assert!(matches!(
            store.load(),
            Err(SigningStoreError::Corrupt { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
