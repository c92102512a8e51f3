//! The link tasks: one tokio task per endpoint, all feeding one inbound
//! channel, and a [`LinkHub`] handle to send through them.
//!
//! UDP links keep their own peer table on a plain `UdpSocket` (the crate's
//! `udpin` answers only the latest sender): every peer that sent a valid
//! frame gets a [`PeerId`] and is answered on the link it came from;
//! broadcasts go only to peers that sent a valid HEARTBEAT, and silent
//! peers expire ([`super::peers`]).
//!
//! Here: the link ids, events, errors and counters snapshot, and the hub
//! that opens links, routes and sends. The tasks are in their own files:
//! `udp`, `tcp`, `serial`, with `stream` (reading and pumping a byte
//! stream) and `shared` (what a task shares with the hub).

use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion};
use thiserror::Error;
use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use super::endpoint::Endpoint;
use super::frame::{encode_v2, parse_datagram, Parsed, RawFrame};
use super::peers::{Dest, PeerPolicy, PeerTable};
use super::signing::{SignState, Signing, SigningStore, SigningStoreError, StreamState};
use super::tlog::TlogWriter;
use shared::{log_frame, set_shared, Counters, LinkShared, SharedPolicy, SharedTlog};
use tcp::{run_tcp_in, run_tcp_out};
use udp::run_udp;

// Serial links are a child of the hub like the UDP and TCP tasks: they use
// its link internals (shared state, stream pump).
mod serial;
mod shared;
mod stream;
mod tcp;
mod udp;

/// Index of a link in its hub, in the order the links were opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LinkId(pub u16);

/// One remote party on one link (a UDP address, a TCP connection).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PeerId {
    pub link: LinkId,
    pub index: u32,
}

/// Where an outgoing frame goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// One peer.
    Peer(PeerId),
    /// Every peer of one link.
    Link(LinkId),
    /// Every peer of every link.
    All,
    /// Every peer of every link but one (routing a frame onwards from
    /// where it came).
    AllExcept(PeerId),
}

/// One frame received on a link.
#[derive(Debug, Clone)]
pub struct LinkEvent {
    pub link: LinkId,
    pub peer: PeerId,
    pub header: MavHeader,
    pub version: MavlinkVersion,
    /// The message, or the raw frame when the dialect could not parse it
    /// (unknown id, unknown enum value): its header still says who sent it.
    pub msg: Result<MavMessage, RawFrame>,
    /// The frame's bytes as received.
    pub raw: Vec<u8>,
}

impl LinkEvent {
    /// `msg` as if received in MAVLink 2 from system/component `from` on
    /// the first peer of `link` (no bytes): how a sans-IO core is fed by
    /// hand (benches, tests).
    pub fn message(link: LinkId, from: (u8, u8), msg: MavMessage) -> Self {
        let header = MavHeader {
            system_id: from.0.into(),
            component_id: from.1,
            sequence: 0,
        };
        let peer = PeerId { link, index: 0 };
        let (version, raw) = (MavlinkVersion::V2, Vec::new());
        LinkEvent {
            link,
            peer,
            header,
            version,
            msg: Ok(msg),
            raw,
        }
    }
}

#[derive(Debug, Error)]
pub enum LinkError {
    #[error("{endpoint}: cannot resolve address: {source}")]
    Resolve {
        endpoint: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{endpoint}: no address found")]
    NoAddress { endpoint: String },
    #[error("{endpoint}: cannot bind: {source}")]
    Bind {
        endpoint: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{endpoint}: cannot open the serial port: {message}")]
    SerialOpen { endpoint: String, message: String },
    #[error("no link {0:?}")]
    UnknownLink(LinkId),
    #[error("no peer {0:?}")]
    UnknownPeer(PeerId),
}

/// A snapshot of a link's counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames with a valid CRC (parsed or not) received.
    pub frames_in: u64,
    /// Frames written to the transport (once per peer they went to).
    pub frames_out: u64,
    pub bytes_in: u64,
    pub bytes_out: u64,
    /// Runs of bytes skipped as not-a-frame (garbage, bad CRC, truncated).
    pub parse_errors: u64,
    /// Of `parse_errors`, those where a frame failed its CRC.
    pub crc_errors: u64,
    /// Frames whose message id the dialect does not know.
    pub unknown_ids: u64,
    /// Frames with a field outside its enum (or otherwise unparseable).
    pub invalid_enums: u64,
    /// Outgoing frames dropped because a peer's queue was full or the
    /// peer was not connected.
    pub dropped_out: u64,
    /// Socket errors seen (the task keeps running).
    pub io_errors: u64,
    /// Frames dropped by signing: unsigned (when not allowed), bad or
    /// replayed signature.
    pub signature_rejects: u64,
    /// Peers known now.
    pub peers: u64,
    /// Of those, the ones broadcasts (telemetry) go to.
    pub telemetry_peers: u64,
    /// Peers dropped to make room for a new one, and for silence.
    pub peers_evicted: u64,
    pub peers_expired: u64,
}

struct Outgoing {
    dest: Dest,
    bytes: Arc<Vec<u8>>,
}

/// The hub's handle on one running link.
struct LinkHandle {
    endpoint: Endpoint,
    local_addr: Option<SocketAddr>,
    shared: Arc<LinkShared>,
    cmds: mpsc::Sender<Outgoing>,
    seq: AtomicU8,
    task: JoinHandle<()>,
}

impl LinkHandle {
    /// The link's signer, if it signs what it sends.
    fn outgoing_signer(&self) -> Option<Arc<SignState>> {
        self.shared.signer().filter(|s| s.cfg.sign_outgoing)
    }
}

/// Queue depth per link (and per TCP client) before frames are dropped.
const QUEUE: usize = 1024;

/// All links of the service. Cheap to clone; every clone sends through the
/// same links. Dropping the last clone (or [`LinkHub::close`]) stops them.
#[derive(Clone)]
pub struct LinkHub {
    links: Arc<RwLock<Vec<Arc<LinkHandle>>>>,
    events: mpsc::Sender<LinkEvent>,
    tlog: SharedTlog,
    signing: Arc<RwLock<Option<Signing>>>,
    policy: SharedPolicy,
    store: Arc<Mutex<Option<SigningStore>>>,
    saver: Arc<Mutex<Option<JoinHandle<()>>>>,
}

impl LinkHub {
    /// A hub with no links yet, and the receiver of every inbound frame.
    /// `capacity` bounds the inbound queue (readers wait when it is full).
    pub fn new(capacity: usize) -> (LinkHub, mpsc::Receiver<LinkEvent>) {
        let (tx, rx) = mpsc::channel(capacity.max(1));
        (
            LinkHub {
                links: Arc::new(RwLock::new(Vec::new())),
                events: tx,
                tlog: Arc::new(Mutex::new(None)),
                signing: Arc::new(RwLock::new(None)),
                policy: Arc::new(RwLock::new(PeerPolicy::default())),
                store: Arc::new(Mutex::new(None)),
                saver: Arc::new(Mutex::new(None)),
            },
            rx,
        )
    }

    /// Log every frame in and out (of every link) to `writer` from now on.
    pub fn set_tlog(&self, writer: TlogWriter<Box<dyn Write + Send>>) {
        *self.tlog.lock().unwrap_or_else(|e| e.into_inner()) = Some(writer);
    }

    /// Sign outgoing frames and check incoming ones on every link, open
    /// now or later (or stop, with `None`). Each link keeps its own signing
    /// state (timestamps); [`LinkHub::set_link_signing`] sets one link.
    pub fn set_signing(&self, signing: Option<Signing>) {
        *self.signing.write().unwrap_or_else(|e| e.into_inner()) = signing;
        for l in self.all_links() {
            set_shared(&l.shared.signing, signing);
        }
    }

    /// Sign and check frames on one link only (or stop there, with `None`):
    /// e.g. the ground-station links signed, the flight controller not.
    pub fn set_link_signing(&self, id: LinkId, signing: Option<Signing>) -> Result<(), LinkError> {
        set_shared(&self.link(id)?.shared.signing, signing);
        Ok(())
    }

    /// Peer timeout and cap for every link, from now on.
    pub fn set_peer_policy(&self, policy: PeerPolicy) {
        *self.policy.write().unwrap_or_else(|e| e.into_inner()) = policy;
    }

    /// Persist the signing timestamps of every signing link in `store`:
    /// restore what it holds now, save every 10 s while anything changed
    /// (the spec asks for at least once a minute) and at [`LinkHub::close`].
    /// Call after the links' signing is set.
    pub fn persist_signing(&self, store: SigningStore) -> Result<(), SigningStoreError> {
        let saved = store.load()?;
        for l in self.all_links() {
            if let (Some(s), Some(st)) = (l.shared.signer(), saved.get(&l.endpoint.to_string())) {
                s.restore(st);
            }
        }
        *self.store.lock().unwrap_or_else(|e| e.into_inner()) = Some(store);
        self.save_signing()?;
        let hub = self.clone();
        let task = tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_secs(10));
            every.tick().await;
            loop {
                every.tick().await;
                if let Err(e) = hub.save_signing_if_changed() {
                    tracing::error!("{e}");
                }
            }
        });
        // The saver holds a clone of the hub: stopped by close().
        *self.saver.lock().unwrap_or_else(|e| e.into_inner()) = Some(task);
        Ok(())
    }

    fn save_signing_if_changed(&self) -> Result<(), SigningStoreError> {
        let changed = self
            .all_links()
            .iter()
            .filter_map(|l| l.shared.signer())
            .fold(false, |acc, s| s.take_dirty() | acc);
        if changed {
            self.save_signing()?;
        }
        Ok(())
    }

    /// Write every signing link's timestamps to the store now (if set).
    pub fn save_signing(&self) -> Result<(), SigningStoreError> {
        let Some(store) = self.store.lock().unwrap_or_else(|e| e.into_inner()).clone() else {
            return Ok(());
        };
        // Keep what the file holds for links not open now.
        let mut all = store.load().unwrap_or_default();
        for l in self.all_links() {
            if let Some(s) = l.shared.signer() {
                all.insert(l.endpoint.to_string(), s.snapshot());
            }
        }
        store.save(&all)
    }

    /// A signing link's timestamp state now (tests, diagnostics).
    pub fn signing_state(&self, link: LinkId) -> Result<Option<StreamState>, LinkError> {
        Ok(self.link(link)?.shared.signer().map(|s| s.snapshot()))
    }

    /// Stop logging; returns the writer (to read its record count).
    pub fn take_tlog(&self) -> Option<TlogWriter<Box<dyn Write + Send>>> {
        self.tlog.lock().unwrap_or_else(|e| e.into_inner()).take()
    }

    /// Open an endpoint and start its task. Binding happens here, so a port
    /// in use is reported now; a `tcpout` server that is not up yet is
    /// retried in the background every second.
    pub async fn open(&self, endpoint: &Endpoint) -> Result<LinkId, LinkError> {
        self.open_to(endpoint, self.events.clone()).await
    }

    /// As [`LinkHub::open`], but this link's inbound frames go to a queue
    /// of its own (`capacity` deep) instead of the shared one: the service
    /// reads its flight controller this way, first, so a ground-station
    /// flood queued in the shared channel never sits ahead of an FC state.
    pub async fn open_separate(
        &self,
        endpoint: &Endpoint,
        capacity: usize,
    ) -> Result<(LinkId, mpsc::Receiver<LinkEvent>), LinkError> {
        let (tx, rx) = mpsc::channel(capacity.max(1));
        Ok((self.open_to(endpoint, tx).await?, rx))
    }

    async fn open_to(
        &self,
        endpoint: &Endpoint,
        events: mpsc::Sender<LinkEvent>,
    ) -> Result<LinkId, LinkError> {
        let id = LinkId(self.links.read().unwrap_or_else(|e| e.into_inner()).len() as u16);
        let shared = Arc::new(LinkShared {
            id,
            counters: Counters::default(),
            peers: Mutex::new(PeerTable::default()),
            policy: self.policy.clone(),
            events,
            tlog: self.tlog.clone(),
            // The hub's default, with this link's own signing state.
            signing: Arc::new(RwLock::new(
                self.signing
                    .read()
                    .unwrap_or_else(|e| e.into_inner())
                    .map(|s| Arc::new(SignState::new(s))),
            )),
        });
        let (tx, rx) = mpsc::channel(QUEUE);
        let name = endpoint.to_string();
        let (task, local_addr) = match endpoint {
            Endpoint::Serial { device, baud } => {
                let port = serial::open(device, *baud, &name)?;
                (tokio::spawn(serial::run(port, shared.clone(), rx)), None)
            }
            Endpoint::UdpIn { .. } => {
                let addr = resolve(endpoint).await?;
                let sock = UdpSocket::bind(addr)
                    .await
                    .map_err(|source| LinkError::Bind {
                        endpoint: name.clone(),
                        source,
                    })?;
                let local = sock.local_addr().ok();
                (tokio::spawn(run_udp(sock, shared.clone(), rx)), local)
            }
            Endpoint::UdpOut { .. } => {
                let target = resolve(endpoint).await?;
                let any: SocketAddr = if target.is_ipv4() {
                    ([0, 0, 0, 0], 0).into()
                } else {
                    (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
                };
                let sock = UdpSocket::bind(any)
                    .await
                    .map_err(|source| LinkError::Bind {
                        endpoint: name.clone(),
                        source,
                    })?;
                let local = sock.local_addr().ok();
                // The target is a peer from the start: udpout talks first.
                shared.add_fixed(target, true);
                (tokio::spawn(run_udp(sock, shared.clone(), rx)), local)
            }
            Endpoint::TcpIn { .. } => {
                let addr = resolve(endpoint).await?;
                let listener = TcpListener::bind(addr)
                    .await
                    .map_err(|source| LinkError::Bind {
                        endpoint: name.clone(),
                        source,
                    })?;
                let local = listener.local_addr().ok();
                (
                    tokio::spawn(run_tcp_in(listener, shared.clone(), rx)),
                    local,
                )
            }
            Endpoint::TcpOut { .. } => {
                let addr = resolve(endpoint).await?;
                (tokio::spawn(run_tcp_out(addr, shared.clone(), rx)), None)
            }
        };
        let handle = Arc::new(LinkHandle {
            endpoint: endpoint.clone(),
            local_addr,
            shared,
            cmds: tx,
            seq: AtomicU8::new(0),
            task,
        });
        self.links
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .push(handle);
        Ok(id)
    }

    fn link(&self, id: LinkId) -> Result<Arc<LinkHandle>, LinkError> {
        self.links
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(id.0 as usize)
            .cloned()
            .ok_or(LinkError::UnknownLink(id))
    }

    fn all_links(&self) -> Vec<Arc<LinkHandle>> {
        self.links.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// The links (with what to send on each) a target covers.
    fn route(&self, to: Target) -> Result<Vec<(Arc<LinkHandle>, Dest)>, LinkError> {
        Ok(match to {
            Target::Peer(p) => {
                let l = self.link(p.link)?;
                let known = l.shared.peers().contains(p.index);
                if !known {
                    return Err(LinkError::UnknownPeer(p));
                }
                vec![(l, Dest::Peer(p.index))]
            }
            Target::Link(id) => vec![(self.link(id)?, Dest::All)],
            Target::All => self
                .all_links()
                .into_iter()
                .map(|l| (l, Dest::All))
                .collect(),
            Target::AllExcept(p) => self
                .all_links()
                .into_iter()
                .enumerate()
                .map(|(i, l)| {
                    let d = if i == p.link.0 as usize {
                        Dest::AllExcept(p.index)
                    } else {
                        Dest::All
                    };
                    (l, d)
                })
                .collect(),
        })
    }

    /// Send `msg` as MAVLink 2 from `header`'s system/component; the
    /// sequence number is the link's own (one counter per link).
    pub fn send(&self, to: Target, header: MavHeader, msg: &MavMessage) -> Result<(), LinkError> {
        for (link, dest) in self.route(to)? {
            let seq = link.seq.fetch_add(1, Ordering::Relaxed);
            let h = MavHeader {
                sequence: seq,
                ..header
            };
            let bytes = match link.outgoing_signer() {
                Some(s) => s.sign(h, msg),
                None => encode_v2(h, msg),
            };
            log_frame(&self.tlog, &bytes);
            enqueue(&link, dest, Arc::new(bytes));
        }
        Ok(())
    }

    /// Send a frame's bytes unchanged (routing a frame the service does not
    /// consume, or one it built with [`super::frame::encode_v2_raw`]).
    /// On a link that signs, a frame the dialect knows is re-encoded with
    /// its original header and signed (a strict receiver would drop it
    /// unsigned); one it does not know goes out as it came.
    pub fn send_raw(&self, to: Target, frame: &[u8]) -> Result<(), LinkError> {
        let bytes = Arc::new(frame.to_vec());
        for (link, dest) in self.route(to)? {
            let resigned =
                link.outgoing_signer()
                    .and_then(|s| match parse_datagram(frame).first() {
                        Some(Parsed::Frame(f)) if !f.signed => {
                            f.msg.as_ref().ok().map(|m| s.sign(f.header, m))
                        }
                        _ => None,
                    });
            let out = resigned.map_or_else(|| bytes.clone(), Arc::new);
            log_frame(&self.tlog, &out);
            enqueue(&link, dest, out);
        }
        Ok(())
    }

    /// The next sequence number `send` would use on a link (to build raw
    /// frames in the same sequence).
    pub fn next_sequence(&self, link: LinkId) -> Result<u8, LinkError> {
        Ok(self.link(link)?.seq.fetch_add(1, Ordering::Relaxed))
    }

    /// A link's counters now.
    pub fn stats(&self, link: LinkId) -> Result<LinkStats, LinkError> {
        let l = self.link(link)?;
        let c = &l.shared.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let (peers, telemetry_peers, peers_evicted, peers_expired) = {
            let t = l.shared.peers();
            (
                t.len() as u64,
                t.telemetry_len() as u64,
                t.evicted,
                t.expired,
            )
        };
        Ok(LinkStats {
            frames_in: get(&c.frames_in),
            frames_out: get(&c.frames_out),
            bytes_in: get(&c.bytes_in),
            bytes_out: get(&c.bytes_out),
            parse_errors: get(&c.parse_errors),
            crc_errors: get(&c.crc_errors),
            unknown_ids: get(&c.unknown_ids),
            invalid_enums: get(&c.invalid_enums),
            dropped_out: get(&c.dropped_out),
            io_errors: get(&c.io_errors),
            signature_rejects: get(&c.signature_rejects),
            peers,
            telemetry_peers,
            peers_evicted,
            peers_expired,
        })
    }

    /// The peers a link knows now, with their addresses.
    pub fn peers(&self, link: LinkId) -> Result<Vec<(PeerId, SocketAddr)>, LinkError> {
        let l = self.link(link)?;
        let list = l.shared.peers().list();
        Ok(list
            .into_iter()
            .map(|(i, a)| (PeerId { link, index: i }, a))
            .collect())
    }

    /// The address a link is bound to (`udpin`/`udpout`/`tcpin`), e.g. to
    /// learn the port after binding port 0.
    pub fn local_addr(&self, link: LinkId) -> Result<Option<SocketAddr>, LinkError> {
        Ok(self.link(link)?.local_addr)
    }

    /// The endpoint a link was opened from.
    pub fn endpoint(&self, link: LinkId) -> Result<Endpoint, LinkError> {
        Ok(self.link(link)?.endpoint.clone())
    }

    /// Number of links opened.
    pub fn len(&self) -> usize {
        self.links.read().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Stop every link task now (saving the signing state first, if it
    /// is persisted).
    pub fn close(&self) {
        if let Some(t) = self.saver.lock().unwrap_or_else(|e| e.into_inner()).take() {
            t.abort();
        }
        if let Err(e) = self.save_signing() {
            tracing::error!("{e}");
        }
        for l in self.all_links() {
            l.task.abort();
        }
    }
}

fn enqueue(link: &LinkHandle, dest: Dest, bytes: Arc<Vec<u8>>) {
    if link.cmds.try_send(Outgoing { dest, bytes }).is_err() {
        link.shared.dropped();
    }
}

async fn resolve(endpoint: &Endpoint) -> Result<SocketAddr, LinkError> {
    let name = endpoint.to_string();
    let s = endpoint
        .socket_addr_string()
        .ok_or_else(|| LinkError::NoAddress {
            endpoint: name.clone(),
        })?;
    let mut addrs = tokio::net::lookup_host(s)
        .await
        .map_err(|source| LinkError::Resolve {
            endpoint: name.clone(),
            source,
        })?;
    addrs.next().ok_or(LinkError::NoAddress { endpoint: name })
}
