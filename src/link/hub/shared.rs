//! What a link task shares with its hub: the counters, the peer table,
//! the signing state and the `.tlog`, and the accounting of each frame
//! received (CRC, signature, counters, log) before it is passed on.

use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use mavlink::dialects::common::MavMessage;
use tokio::sync::mpsc;

use super::{LinkEvent, LinkId, PeerId};
use crate::link::frame::{Frame, Parsed, Unparsed};
use crate::link::peers::{PeerPolicy, PeerTable};
use crate::link::signing::{SignState, Signing};
use crate::link::tlog::{now_us, TlogWriter};

/// Per-link counters, readable while the link runs.
#[derive(Debug, Default)]
pub(super) struct Counters {
    pub(super) frames_in: AtomicU64,
    pub(super) frames_out: AtomicU64,
    pub(super) bytes_in: AtomicU64,
    pub(super) bytes_out: AtomicU64,
    pub(super) parse_errors: AtomicU64,
    pub(super) crc_errors: AtomicU64,
    pub(super) unknown_ids: AtomicU64,
    pub(super) invalid_enums: AtomicU64,
    pub(super) dropped_out: AtomicU64,
    pub(super) io_errors: AtomicU64,
    pub(super) signature_rejects: AtomicU64,
}

pub(super) type SharedTlog = Arc<Mutex<Option<TlogWriter<Box<dyn Write + Send>>>>>;
pub(super) type SharedSigning = Arc<RwLock<Option<Arc<SignState>>>>;
pub(super) type SharedPolicy = Arc<RwLock<PeerPolicy>>;

/// What a link task shares with the hub.
pub(super) struct LinkShared {
    pub(super) id: LinkId,
    pub(super) counters: Counters,
    pub(super) peers: Mutex<PeerTable>,
    pub(super) policy: SharedPolicy,
    pub(super) events: mpsc::Sender<LinkEvent>,
    pub(super) tlog: SharedTlog,
    pub(super) signing: SharedSigning,
}

impl LinkShared {
    pub(super) fn peers(&self) -> std::sync::MutexGuard<'_, PeerTable> {
        self.peers.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub(super) fn policy(&self) -> PeerPolicy {
        *self.policy.read().unwrap_or_else(|e| e.into_inner())
    }

    pub(super) fn signer(&self) -> Option<Arc<SignState>> {
        self.signing
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Signatures are required: nobody unauthenticated gets telemetry.
    pub(super) fn strict(&self) -> bool {
        self.signer().is_some_and(|s| !s.cfg.allow_unsigned)
    }

    pub(super) fn add_fixed(&self, addr: SocketAddr, telemetry: bool) -> u32 {
        let idx = self.peers().add_fixed(addr, Instant::now(), telemetry);
        tracing::debug!(link = self.id.0, peer = idx, %addr, "new peer");
        idx
    }

    pub(super) fn remove_peer(&self, idx: u32) {
        self.peers().remove(idx);
    }

    /// Count one parser result; a frame comes back if it passed signing
    /// (it is then counted and logged).
    pub(super) fn accept(&self, parsed: Parsed) -> Option<Frame> {
        let c = &self.counters;
        match parsed {
            Parsed::Garbage { crc_failure, .. } => {
                c.parse_errors.fetch_add(1, Ordering::Relaxed);
                if crc_failure {
                    c.crc_errors.fetch_add(1, Ordering::Relaxed);
                }
                None
            }
            Parsed::Frame(f) => {
                if let Some(s) = self.signer() {
                    if let Err(why) = s.verify(&f.raw) {
                        tracing::trace!(link = self.id.0, ?why, "signature reject");
                        c.signature_rejects.fetch_add(1, Ordering::Relaxed);
                        return None;
                    }
                }
                c.frames_in.fetch_add(1, Ordering::Relaxed);
                c.bytes_in.fetch_add(f.raw.len() as u64, Ordering::Relaxed);
                if let Err(raw) = &f.msg {
                    match raw.reason {
                        Unparsed::UnknownId => c.unknown_ids.fetch_add(1, Ordering::Relaxed),
                        _ => c.invalid_enums.fetch_add(1, Ordering::Relaxed),
                    };
                }
                log_frame(&self.tlog, &f.raw);
                Some(f)
            }
        }
    }

    /// Pass an accepted frame on. Returns false when nobody listens any more.
    pub(super) async fn forward(&self, peer: u32, f: Frame) -> bool {
        let ev = LinkEvent {
            link: self.id,
            peer: PeerId {
                link: self.id,
                index: peer,
            },
            header: f.header,
            version: f.version,
            msg: f.msg,
            raw: f.raw,
        };
        self.events.send(ev).await.is_ok()
    }

    pub(super) fn sent(&self, bytes: usize) {
        self.counters.frames_out.fetch_add(1, Ordering::Relaxed);
        self.counters
            .bytes_out
            .fetch_add(bytes as u64, Ordering::Relaxed);
    }

    pub(super) fn dropped(&self) {
        self.counters.dropped_out.fetch_add(1, Ordering::Relaxed);
    }

    pub(super) fn io_error(&self, what: &str, e: &std::io::Error) {
        self.counters.io_errors.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(link = self.id.0, "{what}: {e}");
    }
}

pub(super) fn set_shared(slot: &SharedSigning, signing: Option<Signing>) {
    *slot.write().unwrap_or_else(|e| e.into_inner()) = signing.map(|s| Arc::new(SignState::new(s)));
}

pub(super) fn is_heartbeat(f: &Frame) -> bool {
    matches!(f.msg, Ok(MavMessage::HEARTBEAT(_)))
}

/// MAVLink id of a frame's bytes (v1 or v2 header).
fn frame_msg_id(frame: &[u8]) -> Option<u32> {
    match frame.first()? {
        0xFE => frame.get(5).map(|b| *b as u32),
        0xFD => Some(u32::from_le_bytes([
            *frame.get(7)?,
            *frame.get(8)?,
            *frame.get(9)?,
            0,
        ])),
        _ => None,
    }
}

/// SETUP_SIGNING carries the secret key: never written to a log.
const SETUP_SIGNING: u32 = 256;

pub(super) fn log_frame(tlog: &SharedTlog, frame: &[u8]) {
    if frame_msg_id(frame) == Some(SETUP_SIGNING) {
        return;
    }
    let mut guard = tlog.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(w) = guard.as_mut() {
        if let Err(e) = w.write_frame(now_us(), frame) {
            // A full disk must not stop the vehicle talking; stop logging.
            tracing::error!("tlog disabled: {e}");
            *guard = None;
        }
    }
}
