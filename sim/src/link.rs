//! The SITL's side of the MAVLink link: a UDP socket (`udpout:`, `udpin:`)
//! or a serial port (`serial:DEVICE:BAUD`, as a flight controller's UART
//! is wired to a companion computer), with seeded loss in both directions.
//! Endpoint strings and framing are the wire layer's, the same the
//! service uses.

use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use morphlink_wire::frame::{encode_v2, parse_datagram, FrameParser, Parsed};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::time::Duration;

pub use morphlink_wire::endpoint::{Endpoint, EndpointError};

/// How long a write to a serial port may wait for room before the frame
/// counts as a send error (a UART slower than the telemetry, or nobody
/// reading a pty): the control loop must not wait on it.
const SERIAL_WRITE_TIMEOUT: Duration = Duration::from_millis(10);

/// Counters of a link. On UDP a unit is a datagram; on a serial line,
/// which has no datagrams, a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct LinkCounters {
    pub sent: u64,
    pub received: u64,
    /// Dropped on purpose by `--loss`.
    pub dropped_out: u64,
    pub dropped_in: u64,
    /// Send errors (e.g. nobody listening yet); the link carries on.
    pub send_errors: u64,
}

/// What carries the bytes.
enum Transport {
    Udp {
        sock: UdpSocket,
        peer: Option<SocketAddr>,
        fixed_peer: bool,
        buf: Vec<u8>,
    },
    Serial {
        port: Box<dyn serialport::SerialPort>,
        /// Frames are found in the byte stream as they complete.
        parser: FrameParser,
        buf: Vec<u8>,
    },
}

/// One link speaking MAVLink 2 as `header`.
pub struct Link {
    transport: Transport,
    loss: f64,
    rng: ChaCha8Rng,
    header: MavHeader,
    counters: LinkCounters,
}

fn resolve(ep: &Endpoint) -> io::Result<SocketAddr> {
    let addr = ep.socket_addr_string().unwrap_or_default();
    addr.to_socket_addrs()?
        .find(|a| a.is_ipv4())
        .ok_or_else(|| io::Error::new(io::ErrorKind::NotFound, format!("{ep}: no IPv4 address")))
}

impl Link {
    /// Open `ep`. `loss` ∈ [0, 1) is the fraction of datagrams (frames, on
    /// a serial line) dropped each way, drawn from `seed`.
    pub fn open(
        ep: &Endpoint,
        system_id: u8,
        component_id: u8,
        loss: f64,
        seed: u64,
    ) -> io::Result<Self> {
        let transport = match ep {
            Endpoint::UdpOut { .. } => {
                let to = resolve(ep)?;
                let bind: SocketAddr = if to.ip().is_loopback() {
                    "127.0.0.1:0".parse().expect("literal address")
                } else {
                    "0.0.0.0:0".parse().expect("literal address")
                };
                Transport::Udp {
                    sock: UdpSocket::bind(bind)?,
                    peer: Some(to),
                    fixed_peer: true,
                    buf: vec![0; 65536],
                }
            }
            Endpoint::UdpIn { .. } => Transport::Udp {
                sock: UdpSocket::bind(resolve(ep)?)?,
                peer: None,
                fixed_peer: false,
                buf: vec![0; 65536],
            },
            Endpoint::Serial { device, baud } => {
                // Raw 8N1 without flow control, as the service opens its end.
                let port = serialport::new(device, *baud)
                    .data_bits(serialport::DataBits::Eight)
                    .parity(serialport::Parity::None)
                    .stop_bits(serialport::StopBits::One)
                    .flow_control(serialport::FlowControl::None)
                    .timeout(SERIAL_WRITE_TIMEOUT)
                    .open()
                    .map_err(|e| io::Error::other(format!("{ep}: {e}")))?;
                Transport::Serial {
                    port,
                    parser: FrameParser::new(),
                    buf: vec![0; 4096],
                }
            }
            Endpoint::TcpIn { .. } | Endpoint::TcpOut { .. } => {
                return Err(io::Error::new(
                    io::ErrorKind::Unsupported,
                    format!("{ep}: the SITL speaks udpin, udpout or serial"),
                ))
            }
        };
        Ok(Self {
            transport,
            loss,
            // A stream of its own so loss never shifts the physics' draws.
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6c6f_7373_6c69_6e6b),
            header: MavHeader {
                system_id: u32::from(system_id),
                component_id,
                sequence: 0,
            },
            counters: LinkCounters::default(),
        })
    }

    /// The UDP socket's own address (a serial line has none).
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        match &self.transport {
            Transport::Udp { sock, .. } => sock.local_addr(),
            Transport::Serial { .. } => Err(io::Error::new(
                io::ErrorKind::Unsupported,
                "a serial link has no socket address",
            )),
        }
    }

    pub fn counters(&self) -> LinkCounters {
        self.counters
    }

    fn lose(&mut self) -> bool {
        self.loss > 0.0 && self.rng.random::<f64>() < self.loss
    }

    /// Send one message in its own datagram (if there is a peer yet).
    pub fn send(&mut self, msg: &MavMessage) {
        if let Transport::Udp { peer: None, .. } = self.transport {
            return;
        }
        let frame = encode_v2(self.header, msg);
        self.header.sequence = self.header.sequence.wrapping_add(1);
        self.send_frame(&frame);
    }

    /// Send a ready-made frame.
    pub fn send_frame(&mut self, frame: &[u8]) {
        if let Transport::Udp { peer: None, .. } = self.transport {
            return;
        }
        if self.lose() {
            self.counters.dropped_out += 1;
            return;
        }
        let sent = match &mut self.transport {
            Transport::Udp { sock, peer, .. } => {
                sock.send_to(frame, peer.expect("checked above")).is_ok()
            }
            Transport::Serial { port, .. } => port
                .set_timeout(SERIAL_WRITE_TIMEOUT)
                .and_then(|()| Ok(port.write_all(frame)?))
                .is_ok(),
        };
        match sent {
            true => self.counters.sent += 1,
            false => self.counters.send_errors += 1,
        }
    }

    /// The header the next message goes out with (and advance the sequence).
    pub fn next_header(&mut self) -> MavHeader {
        let h = self.header;
        self.header.sequence = self.header.sequence.wrapping_add(1);
        h
    }

    /// Wait up to `timeout` for input and return the frames (and skipped
    /// garbage) it completed: one datagram's on UDP (nothing if `--loss`
    /// dropped it), the frames the bytes read finished on a serial line. A
    /// zero timeout polls.
    pub fn recv(&mut self, timeout: Duration) -> io::Result<Option<Vec<Parsed>>> {
        let got = match &mut self.transport {
            Transport::Udp {
                sock,
                peer,
                fixed_peer,
                buf,
            } => match udp_recv(sock, buf, timeout)? {
                None => return Ok(None),
                Some((n, from)) => {
                    if self.loss > 0.0 && self.rng.random::<f64>() < self.loss {
                        self.counters.dropped_in += 1;
                        return Ok(None);
                    }
                    self.counters.received += 1;
                    if !*fixed_peer {
                        *peer = Some(from);
                    }
                    parse_datagram(&buf[..n])
                }
            },
            Transport::Serial { port, parser, buf } => {
                port.set_timeout(timeout)?;
                match port.read(buf) {
                    Ok(0) => return Err(io::ErrorKind::UnexpectedEof.into()),
                    Ok(n) => parser.push(&buf[..n]),
                    Err(e) if e.kind() == io::ErrorKind::TimedOut => return Ok(None),
                    Err(e) => return Err(e),
                }
                std::iter::from_fn(|| parser.next_frame()).collect()
            }
        };
        if matches!(self.transport, Transport::Udp { .. }) {
            return Ok(Some(got));
        }
        // Serial: loss per frame (a stream has no datagrams).
        let mut kept = Vec::with_capacity(got.len());
        for p in got {
            if matches!(p, Parsed::Frame(_)) {
                if self.lose() {
                    self.counters.dropped_in += 1;
                    continue;
                }
                self.counters.received += 1;
            }
            kept.push(p);
        }
        Ok(Some(kept))
    }
}

/// One datagram within `timeout` (zero: poll), `None` if none came.
fn udp_recv(
    sock: &UdpSocket,
    buf: &mut [u8],
    timeout: Duration,
) -> io::Result<Option<(usize, SocketAddr)>> {
    let res = if timeout.is_zero() {
        sock.set_nonblocking(true)?;
        let r = sock.recv_from(buf);
        sock.set_nonblocking(false)?;
        r
    } else {
        sock.set_read_timeout(Some(timeout))?;
        sock.recv_from(buf)
    };
    match res {
        Ok(got) => Ok(Some(got)),
        Err(e) if e.kind() == io::ErrorKind::WouldBlock || e.kind() == io::ErrorKind::TimedOut => {
            Ok(None)
        }
        // Linux reports an earlier send's ICMP "port unreachable" here.
        Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(None),
        Err(e) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_the_sitl_cannot_serve_say_why() {
        let tcp: Endpoint = "tcpout:127.0.0.1:5760".parse().unwrap();
        let e = Link::open(&tcp, 1, 1, 0.0, 0).err().unwrap();
        assert!(e.to_string().contains("udpin, udpout or serial"), "{e}");
        let nowhere: Endpoint = "udpout:no.such.host.invalid:1".parse().unwrap();
        assert!(Link::open(&nowhere, 1, 1, 0.0, 0).is_err());
        let missing: Endpoint = "serial:/dev/no-such-tty:57600".parse().unwrap();
        let e = Link::open(&missing, 1, 1, 0.0, 0).err().unwrap();
        assert!(e.to_string().contains("/dev/no-such-tty"), "{e}");
    }
}
