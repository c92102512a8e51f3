//! The task of a UDP link (`udpin`, `udpout`): one socket, many peers,
//! each datagram's frames answered on the address they came from.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::net::UdpSocket;
use tokio::sync::mpsc;

use super::shared::{is_heartbeat, LinkShared};
use super::Outgoing;
use crate::link::frame::parse_datagram;

pub(super) async fn run_udp(
    sock: UdpSocket,
    shared: Arc<LinkShared>,
    mut cmds: mpsc::Receiver<Outgoing>,
) {
    let mut buf = vec![0u8; 65536];
    let mut sweep = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            r = sock.recv_from(&mut buf) => match r {
                Ok((n, from)) => {
                    for parsed in parse_datagram(&buf[..n]) {
                        // Only a frame that passed CRC and signing makes
                        // (or keeps) a peer; junk makes none.
                        let Some(f) = shared.accept(parsed) else { continue };
                        let policy = shared.policy();
                        let peer = shared.peers().heard(from, Instant::now(), is_heartbeat(&f), policy);
                        if !shared.forward(peer, f).await {
                            return;
                        }
                    }
                }
                // ICMP errors surface here on some systems; keep serving.
                Err(e) => shared.io_error("udp receive", &e),
            },
            _ = sweep.tick() => {
                let policy = shared.policy();
                shared.peers().expire(Instant::now(), policy);
            }
            c = cmds.recv() => {
                let Some(out) = c else { return };
                let to = shared.peers().destinations(out.dest);
                for (_, addr) in to {
                    match sock.send_to(&out.bytes, addr).await {
                        Ok(_) => shared.sent(out.bytes.len()),
                        Err(e) => shared.io_error("udp send", &e),
                    }
                }
            }
        }
    }
}
