//! The SITL's side of the MAVLink link: endpoint strings, one UDP socket,
//! and seeded datagram loss in both directions.

use crate::codec;
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::str::FromStr;
use std::time::Duration;

/// Why an endpoint string was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EndpointError {
    #[error("endpoint `{0}`: expected udpout:HOST:PORT or udpin:HOST:PORT")]
    Syntax(String),
    #[error("endpoint `{0}`: cannot resolve the address")]
    Resolve(String),
}

/// Where the SITL talks to its offboard computer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// Send to this address (and answer from the same socket).
    UdpOut(SocketAddr),
    /// Listen here; send to whoever was heard from last.
    UdpIn(SocketAddr),
}

impl FromStr for Endpoint {
    type Err = EndpointError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (kind, addr) = s
            .split_once(':')
            .ok_or_else(|| EndpointError::Syntax(s.to_string()))?;
        if !addr.contains(':') {
            return Err(EndpointError::Syntax(s.to_string()));
        }
        let resolve = || -> Result<SocketAddr, EndpointError> {
            addr.to_socket_addrs()
                .map_err(|_| EndpointError::Resolve(s.to_string()))?
                .find(|a| a.is_ipv4())
                .ok_or_else(|| EndpointError::Resolve(s.to_string()))
        };
        match kind {
            "udpout" | "udp-out" => Ok(Endpoint::UdpOut(resolve()?)),
            "udpin" | "udp" => Ok(Endpoint::UdpIn(resolve()?)),
            _ => Err(EndpointError::Syntax(s.to_string())),
        }
    }
}

/// Datagram counters of a link.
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

/// One UDP socket speaking MAVLink 2 as `header`.
pub struct Link {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    fixed_peer: bool,
    loss: f64,
    rng: ChaCha8Rng,
    header: MavHeader,
    counters: LinkCounters,
    buf: Vec<u8>,
}

impl Link {
    /// Open `ep`. `loss` ∈ [0, 1) is the fraction of datagrams dropped each
    /// way, drawn from `seed`.
    pub fn open(
        ep: Endpoint,
        system_id: u8,
        component_id: u8,
        loss: f64,
        seed: u64,
    ) -> io::Result<Self> {
        let (sock, peer, fixed_peer) = match ep {
            Endpoint::UdpOut(to) => {
                let bind: SocketAddr = if to.ip().is_loopback() {
                    "127.0.0.1:0".parse().expect("literal address")
                } else {
                    "0.0.0.0:0".parse().expect("literal address")
                };
                (UdpSocket::bind(bind)?, Some(to), true)
            }
            Endpoint::UdpIn(at) => (UdpSocket::bind(at)?, None, false),
        };
        Ok(Self {
            sock,
            peer,
            fixed_peer,
            loss,
            // A stream of its own so loss never shifts the physics' draws.
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6c6f_7373_6c69_6e6b),
            header: MavHeader {
                system_id: u32::from(system_id),
                component_id,
                sequence: 0,
            },
            counters: LinkCounters::default(),
            buf: vec![0; 65536],
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.sock.local_addr()
    }

    pub fn counters(&self) -> LinkCounters {
        self.counters
    }

    fn lose(&mut self) -> bool {
        self.loss > 0.0 && self.rng.random::<f64>() < self.loss
    }

    /// Send one message in its own datagram (if there is a peer yet).
    pub fn send(&mut self, msg: &MavMessage) {
        let Some(peer) = self.peer else { return };
        let frame = codec::encode(self.header, msg);
        self.header.sequence = self.header.sequence.wrapping_add(1);
        if self.lose() {
            self.counters.dropped_out += 1;
            return;
        }
        match self.sock.send_to(&frame, peer) {
            Ok(_) => self.counters.sent += 1,
            Err(_) => self.counters.send_errors += 1,
        }
    }

    /// Send a ready-made frame.
    pub fn send_frame(&mut self, frame: &[u8]) {
        let Some(peer) = self.peer else { return };
        if self.lose() {
            self.counters.dropped_out += 1;
            return;
        }
        match self.sock.send_to(frame, peer) {
            Ok(_) => self.counters.sent += 1,
            Err(_) => self.counters.send_errors += 1,
        }
    }

    /// The header the next message goes out with (and advance the sequence).
    pub fn next_header(&mut self) -> MavHeader {
        let h = self.header;
        self.header.sequence = self.header.sequence.wrapping_add(1);
        h
    }

    /// Wait up to `timeout` for one datagram (`None` if nothing came or it
    /// was dropped by `--loss`). A zero timeout polls.
    pub fn recv(&mut self, timeout: Duration) -> io::Result<Option<Vec<u8>>> {
        let res = if timeout.is_zero() {
            self.sock.set_nonblocking(true)?;
            let r = self.sock.recv_from(&mut self.buf);
            self.sock.set_nonblocking(false)?;
            r
        } else {
            self.sock.set_read_timeout(Some(timeout))?;
            self.sock.recv_from(&mut self.buf)
        };
        match res {
            Ok((n, from)) => {
                if self.lose() {
                    self.counters.dropped_in += 1;
                    return Ok(None);
                }
                self.counters.received += 1;
                if !self.fixed_peer {
                    self.peer = Some(from);
                }
                Ok(Some(self.buf[..n].to_vec()))
            }
            Err(e)
                if e.kind() == io::ErrorKind::WouldBlock || e.kind() == io::ErrorKind::TimedOut =>
            {
                Ok(None)
            }
            // Linux reports an earlier send's ICMP "port unreachable" here.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(None),
            Err(e) => Err(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_and_bad_ones_say_why() {
        assert_eq!(
            "udpout:127.0.0.1:14580".parse::<Endpoint>().unwrap(),
            Endpoint::UdpOut("127.0.0.1:14580".parse().unwrap())
        );
        assert_eq!(
            "udpin:0.0.0.0:14540".parse::<Endpoint>().unwrap(),
            Endpoint::UdpIn("0.0.0.0:14540".parse().unwrap())
        );
        assert!(matches!(
            "tcp:1.2.3.4:5".parse::<Endpoint>(),
            Err(EndpointError::Syntax(_))
        ));
        assert!(matches!(
            "udpout:14580".parse::<Endpoint>(),
            Err(EndpointError::Syntax(_))
        ));
        assert!("udpout:no.such.host.invalid:1".parse::<Endpoint>().is_err());
    }
}
