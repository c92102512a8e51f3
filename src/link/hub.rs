//! The link tasks: one tokio task per endpoint, all feeding one inbound
//! channel, and a [`LinkHub`] handle to send through them.
//!
//! UDP links keep their own peer table on a plain `UdpSocket` (the crate's
//! `udpin` answers only the latest sender): every peer heard from gets a
//! [`PeerId`] and is answered on the link it came from.

use std::collections::HashMap;
use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, SigningData};
use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use super::endpoint::Endpoint;
use super::frame::{encode_v2, parse_datagram, FrameParser, Parsed, RawFrame, Unparsed};
use super::signing::{encode_signed, verify, Signing};
use super::tlog::{now_us, TlogWriter};

// Serial links live in their own file; as a child of the hub they use its
// link internals (peer table, stream reader) like the UDP and TCP tasks.
#[path = "serial.rs"]
mod serial;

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

/// Per-link counters, readable while the link runs.
#[derive(Debug, Default)]
struct Counters {
    frames_in: AtomicU64,
    frames_out: AtomicU64,
    bytes_in: AtomicU64,
    bytes_out: AtomicU64,
    parse_errors: AtomicU64,
    crc_errors: AtomicU64,
    unknown_ids: AtomicU64,
    invalid_enums: AtomicU64,
    dropped_out: AtomicU64,
    io_errors: AtomicU64,
    signature_rejects: AtomicU64,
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
}

type SharedTlog = Arc<Mutex<Option<TlogWriter<Box<dyn Write + Send>>>>>;
type SharedSigning = Arc<RwLock<Option<(Signing, Arc<SigningData>)>>>;

/// What a link task shares with the hub.
struct LinkShared {
    id: LinkId,
    counters: Counters,
    peers: Mutex<HashMap<u32, SocketAddr>>,
    next_peer: AtomicU32,
    events: mpsc::Sender<LinkEvent>,
    tlog: SharedTlog,
    signing: SharedSigning,
}

impl LinkShared {
    fn add_peer(&self, addr: SocketAddr) -> u32 {
        let idx = self.next_peer.fetch_add(1, Ordering::Relaxed);
        self.peers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(idx, addr);
        tracing::debug!(link = self.id.0, peer = idx, %addr, "new peer");
        idx
    }

    fn remove_peer(&self, idx: u32) {
        self.peers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&idx);
    }

    fn log(&self, frame: &[u8]) {
        log_frame(&self.tlog, frame);
    }

    /// Count and forward one parser result. Returns false when nobody
    /// listens any more.
    async fn deliver(&self, peer: u32, parsed: Parsed) -> bool {
        let c = &self.counters;
        match parsed {
            Parsed::Garbage { crc_failure, .. } => {
                c.parse_errors.fetch_add(1, Ordering::Relaxed);
                if crc_failure {
                    c.crc_errors.fetch_add(1, Ordering::Relaxed);
                }
                true
            }
            Parsed::Frame(f) => {
                let sd = self
                    .signing
                    .read()
                    .unwrap_or_else(|e| e.into_inner())
                    .as_ref()
                    .map(|(_, d)| d.clone());
                if let Some(sd) = sd {
                    if !verify(&sd, &f.raw) {
                        c.signature_rejects.fetch_add(1, Ordering::Relaxed);
                        return true;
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
                self.log(&f.raw);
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
        }
    }

    fn sent(&self, bytes: usize) {
        self.counters.frames_out.fetch_add(1, Ordering::Relaxed);
        self.counters
            .bytes_out
            .fetch_add(bytes as u64, Ordering::Relaxed);
    }

    fn dropped(&self) {
        self.counters.dropped_out.fetch_add(1, Ordering::Relaxed);
    }

    fn io_error(&self, what: &str, e: &std::io::Error) {
        self.counters.io_errors.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(link = self.id.0, "{what}: {e}");
    }
}

fn set_shared(slot: &SharedSigning, signing: Option<Signing>) {
    *slot.write().unwrap_or_else(|e| e.into_inner()) = signing.map(|s| (s, Arc::new(s.data())));
}

fn log_frame(tlog: &SharedTlog, frame: &[u8]) {
    let mut guard = tlog.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(w) = guard.as_mut() {
        if let Err(e) = w.write_frame(now_us(), frame) {
            // A full disk must not stop the vehicle talking; stop logging.
            tracing::error!("tlog disabled: {e}");
            *guard = None;
        }
    }
}

/// Where a queued frame goes within one link.
#[derive(Debug, Clone, Copy)]
enum Dest {
    Peer(u32),
    All,
    AllExcept(u32),
}

impl Dest {
    fn includes(self, idx: u32) -> bool {
        match self {
            Dest::Peer(p) => p == idx,
            Dest::All => true,
            Dest::AllExcept(p) => p != idx,
        }
    }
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

/// Queue depth per link (and per TCP client) before frames are dropped.
const QUEUE: usize = 1024;

/// All links of the service. Cheap to clone; every clone sends through the
/// same links. Dropping the last clone (or [`LinkHub::close`]) stops them.
#[derive(Clone)]
pub struct LinkHub {
    links: Arc<RwLock<Vec<Arc<LinkHandle>>>>,
    events: mpsc::Sender<LinkEvent>,
    tlog: SharedTlog,
    signing: SharedSigning,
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
        *self.signing.write().unwrap_or_else(|e| e.into_inner()) =
            signing.map(|s| (s, Arc::new(s.data())));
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
            peers: Mutex::new(HashMap::new()),
            next_peer: AtomicU32::new(0),
            events,
            tlog: self.tlog.clone(),
            // The hub's default, with this link's own signing state.
            signing: Arc::new(RwLock::new(
                self.signing
                    .read()
                    .unwrap_or_else(|e| e.into_inner())
                    .as_ref()
                    .map(|(s, _)| (*s, Arc::new(s.data()))),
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
                shared.add_peer(target);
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
                let known = l
                    .shared
                    .peers
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .contains_key(&p.index);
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
            let signer = link
                .shared
                .signing
                .read()
                .unwrap_or_else(|e| e.into_inner())
                .as_ref()
                .filter(|(s, _)| s.sign_outgoing)
                .map(|(_, d)| d.clone());
            let seq = link.seq.fetch_add(1, Ordering::Relaxed);
            let h = MavHeader {
                sequence: seq,
                ..header
            };
            let bytes = match &signer {
                Some(d) => encode_signed(d, h, msg),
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
            let signer = link
                .shared
                .signing
                .read()
                .unwrap_or_else(|e| e.into_inner())
                .as_ref()
                .filter(|(s, _)| s.sign_outgoing)
                .map(|(_, d)| d.clone());
            let resigned = signer.and_then(|d| match parse_datagram(frame).first() {
                Some(Parsed::Frame(f)) if !f.signed => {
                    f.msg.as_ref().ok().map(|m| encode_signed(&d, f.header, m))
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
        let peers = l
            .shared
            .peers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .len() as u64;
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
        })
    }

    /// The peers a link knows now, with their addresses.
    pub fn peers(&self, link: LinkId) -> Result<Vec<(PeerId, SocketAddr)>, LinkError> {
        let l = self.link(link)?;
        let mut v: Vec<_> = l
            .shared
            .peers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .map(|(i, a)| (PeerId { link, index: *i }, *a))
            .collect();
        v.sort();
        Ok(v)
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

    /// Stop every link task now.
    pub fn close(&self) {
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

async fn run_udp(sock: UdpSocket, shared: Arc<LinkShared>, mut cmds: mpsc::Receiver<Outgoing>) {
    let mut by_addr: HashMap<SocketAddr, u32> = shared
        .peers
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .map(|(i, a)| (*a, *i))
        .collect();
    let mut buf = vec![0u8; 65536];
    loop {
        tokio::select! {
            r = sock.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    let peer = match by_addr.get(&from) {
                        Some(p) => *p,
                        None => {
                            let p = shared.add_peer(from);
                            by_addr.insert(from, p);
                            p
                        }
                    };
                    for parsed in parse_datagram(&buf[..n]) {
                        if !shared.deliver(peer, parsed).await {
                            return;
                        }
                    }
                }
                // ICMP errors surface here on some systems; keep serving.
                Err(e) => shared.io_error("udp receive", &e),
            },
            c = cmds.recv() => {
                let Some(out) = c else { return };
                for (addr, idx) in &by_addr {
                    if out.dest.includes(*idx) {
                        match sock.send_to(&out.bytes, addr).await {
                            Ok(_) => shared.sent(out.bytes.len()),
                            Err(e) => shared.io_error("udp send", &e),
                        }
                    }
                }
            }
        }
    }
}

/// Read frames from a stream until it closes.
async fn read_stream<R: AsyncReadExt + Unpin>(
    mut rd: R,
    shared: &LinkShared,
    peer: u32,
) -> Result<(), std::io::Error> {
    let mut parser = FrameParser::new();
    let mut buf = vec![0u8; 4096];
    loop {
        let n = rd.read(&mut buf).await?;
        if n == 0 {
            return Ok(());
        }
        parser.push(&buf[..n]);
        while let Some(p) = parser.next_frame() {
            if !shared.deliver(peer, p).await {
                return Ok(());
            }
        }
    }
}

/// A TCP client's outgoing queue and its reader task.
type TcpClient = (mpsc::Sender<Arc<Vec<u8>>>, JoinHandle<()>);

async fn run_tcp_in(
    listener: TcpListener,
    shared: Arc<LinkShared>,
    mut cmds: mpsc::Receiver<Outgoing>,
) {
    let mut clients: HashMap<u32, TcpClient> = HashMap::new();
    let (gone_tx, mut gone_rx) = mpsc::unbounded_channel::<u32>();
    loop {
        tokio::select! {
            a = listener.accept() => match a {
                Ok((stream, addr)) => {
                    let _ = stream.set_nodelay(true);
                    let idx = shared.add_peer(addr);
                    let (rd, mut wr) = stream.into_split();
                    let (tx, mut rx) = mpsc::channel::<Arc<Vec<u8>>>(QUEUE);
                    let sh = shared.clone();
                    let gone = gone_tx.clone();
                    let reader = tokio::spawn(async move {
                        if let Err(e) = read_stream(rd, &sh, idx).await {
                            sh.io_error("tcp read", &e);
                        }
                        let _ = gone.send(idx);
                    });
                    let sh = shared.clone();
                    tokio::spawn(async move {
                        while let Some(bytes) = rx.recv().await {
                            if let Err(e) = wr.write_all(&bytes).await {
                                sh.io_error("tcp write", &e);
                                break;
                            }
                            sh.sent(bytes.len());
                        }
                    });
                    clients.insert(idx, (tx, reader));
                }
                Err(e) => {
                    shared.io_error("tcp accept", &e);
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            g = gone_rx.recv() => {
                if let Some(idx) = g {
                    clients.remove(&idx);
                    shared.remove_peer(idx);
                }
            }
            c = cmds.recv() => {
                let Some(out) = c else { break };
                for (idx, (tx, _)) in &clients {
                    if out.dest.includes(*idx) && tx.try_send(out.bytes.clone()).is_err() {
                        shared.dropped();
                    }
                }
            }
        }
    }
    for (_, (_, reader)) in clients {
        reader.abort();
    }
}

async fn run_tcp_out(
    addr: SocketAddr,
    shared: Arc<LinkShared>,
    mut cmds: mpsc::Receiver<Outgoing>,
) {
    loop {
        let stream = loop {
            tokio::select! {
                s = TcpStream::connect(addr) => match s {
                    Ok(s) => break s,
                    Err(e) => {
                        shared.io_error("tcp connect", &e);
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                },
                c = cmds.recv() => match c {
                    // Not connected: nobody to send to.
                    Some(_) => shared.dropped(),
                    None => return,
                },
            }
        };
        let _ = stream.set_nodelay(true);
        let idx = shared.add_peer(addr);
        let (rd, wr) = stream.into_split();
        let hub_closed = pump(rd, wr, &shared, &mut cmds, idx, "tcp").await;
        shared.remove_peer(idx);
        if hub_closed {
            return;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

/// Carry frames both ways on one byte stream with peer `idx` until it fails
/// (`false`: the caller may reconnect) or the hub closes the link (`true`).
async fn pump<R, W>(
    rd: R,
    mut wr: W,
    shared: &Arc<LinkShared>,
    cmds: &mut mpsc::Receiver<Outgoing>,
    idx: u32,
    what: &str,
) -> bool
where
    R: AsyncReadExt + Unpin + Send + 'static,
    W: AsyncWriteExt + Unpin,
{
    let sh = shared.clone();
    let mut reader = tokio::spawn(async move { read_stream(rd, &sh, idx).await });
    loop {
        tokio::select! {
            r = &mut reader => {
                if let Ok(Err(e)) = r {
                    shared.io_error(&format!("{what} read"), &e);
                }
                return false;
            }
            c = cmds.recv() => {
                let Some(out) = c else {
                    reader.abort();
                    return true;
                };
                if out.dest.includes(idx) {
                    match wr.write_all(&out.bytes).await {
                        Ok(()) => shared.sent(out.bytes.len()),
                        Err(e) => {
                            shared.io_error(&format!("{what} write"), &e);
                            reader.abort();
                            return false;
                        }
                    }
                }
            }
        }
    }
}
