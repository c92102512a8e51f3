//! A link's peer table (pure: the caller passes the time).
//!
//! Anyone can send a datagram from any source port, so a UDP sender is
//! only remembered once it sent a valid frame (CRC checked and, on a
//! signing link, correctly signed), and only becomes a *telemetry* peer —
//! one that broadcasts go to — after a valid HEARTBEAT. Peers silent for
//! the timeout are forgotten, and a link holds at most `max` of them: a
//! new one replaces the one silent longest. A fixed peer (a `udpout:`
//! target, a TCP connection) is a telemetry peer from the start and never
//! expires.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// How long peers live and how many a link keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeerPolicy {
    pub timeout: Duration,
    pub max: usize,
}

impl Default for PeerPolicy {
    fn default() -> Self {
        Self {
            timeout: Duration::from_secs(10),
            max: 16,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Peer {
    addr: SocketAddr,
    last_heard: Instant,
    telemetry: bool,
    fixed: bool,
}

/// Which peers an outgoing frame goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dest {
    /// One peer (a reply): any peer the table knows.
    Peer(u32),
    /// Every telemetry peer.
    All,
    /// Every telemetry peer but one.
    AllExcept(u32),
}

#[derive(Debug, Default)]
pub struct PeerTable {
    peers: HashMap<u32, Peer>,
    by_addr: HashMap<SocketAddr, u32>,
    next: u32,
    /// Peers dropped to make room, and by silence (for the counters).
    pub evicted: u64,
    pub expired: u64,
}

impl PeerTable {
    fn insert(&mut self, p: Peer) -> u32 {
        let idx = self.next;
        self.next = self.next.wrapping_add(1);
        self.peers.insert(idx, p);
        self.by_addr.insert(p.addr, idx);
        idx
    }

    /// A peer that is always there (`udpout:` target, a TCP connection).
    /// `telemetry`: whether broadcasts go to it before it sent a HEARTBEAT.
    pub fn add_fixed(&mut self, addr: SocketAddr, now: Instant, telemetry: bool) -> u32 {
        if let Some(i) = self.by_addr.get(&addr) {
            return *i;
        }
        self.insert(Peer {
            addr,
            last_heard: now,
            telemetry,
            fixed: true,
        })
    }

    /// A valid frame came from `addr` (a HEARTBEAT if `heartbeat`): its
    /// peer, added if new — making room by dropping the peer silent
    /// longest when the table is full.
    pub fn heard(
        &mut self,
        addr: SocketAddr,
        now: Instant,
        heartbeat: bool,
        policy: PeerPolicy,
    ) -> u32 {
        if let Some(&i) = self.by_addr.get(&addr) {
            let p = self.peers.get_mut(&i).expect("indexes agree");
            p.last_heard = now;
            p.telemetry |= heartbeat;
            return i;
        }
        self.expire(now, policy);
        while self.peers.len() >= policy.max.max(1) {
            let Some((&oldest, _)) = self
                .peers
                .iter()
                .filter(|(_, p)| !p.fixed)
                .min_by_key(|(_, p)| p.last_heard)
            else {
                break;
            };
            self.remove(oldest);
            self.evicted += 1;
        }
        self.insert(Peer {
            addr,
            last_heard: now,
            telemetry: heartbeat,
            fixed: false,
        })
    }

    /// Mark a known peer as heard (a TCP connection's frames).
    pub fn touch(&mut self, idx: u32, now: Instant, heartbeat: bool) {
        if let Some(p) = self.peers.get_mut(&idx) {
            p.last_heard = now;
            p.telemetry |= heartbeat;
        }
    }

    /// Forget peers silent longer than the timeout; returns how many.
    pub fn expire(&mut self, now: Instant, policy: PeerPolicy) -> usize {
        let gone: Vec<u32> = self
            .peers
            .iter()
            .filter(|(_, p)| {
                !p.fixed && now.saturating_duration_since(p.last_heard) > policy.timeout
            })
            .map(|(i, _)| *i)
            .collect();
        for i in &gone {
            self.remove(*i);
        }
        self.expired += gone.len() as u64;
        gone.len()
    }

    pub fn remove(&mut self, idx: u32) {
        if let Some(p) = self.peers.remove(&idx) {
            self.by_addr.remove(&p.addr);
        }
    }

    pub fn contains(&self, idx: u32) -> bool {
        self.peers.contains_key(&idx)
    }

    pub fn index_of(&self, addr: SocketAddr) -> Option<u32> {
        self.by_addr.get(&addr).copied()
    }

    /// The peers `dest` covers, with their addresses.
    pub fn destinations(&self, dest: Dest) -> Vec<(u32, SocketAddr)> {
        match dest {
            Dest::Peer(i) => self
                .peers
                .get(&i)
                .map(|p| (i, p.addr))
                .into_iter()
                .collect(),
            Dest::All | Dest::AllExcept(_) => self
                .peers
                .iter()
                .filter(|(i, p)| p.telemetry && dest != Dest::AllExcept(**i))
                .map(|(i, p)| (*i, p.addr))
                .collect(),
        }
    }

    /// Every peer with its address, by index.
    pub fn list(&self) -> Vec<(u32, SocketAddr)> {
        let mut v: Vec<_> = self.peers.iter().map(|(i, p)| (*i, p.addr)).collect();
        v.sort();
        v
    }

    pub fn len(&self) -> usize {
        self.peers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.peers.is_empty()
    }

    /// Peers that broadcasts go to.
    pub fn telemetry_len(&self) -> usize {
        self.peers.values().filter(|p| p.telemetry).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(port: u16) -> SocketAddr {
        ([127, 0, 0, 1], port).into()
    }

    #[test]
    fn a_peer_gets_telemetry_only_after_a_heartbeat() {
        let (mut t, now, pol) = (PeerTable::default(), Instant::now(), PeerPolicy::default());
        let a = t.heard(addr(1), now, false, pol);
        assert!(t.destinations(Dest::All).is_empty());
        // Replies still reach it.
        assert_eq!(t.destinations(Dest::Peer(a)), vec![(a, addr(1))]);
        assert_eq!(t.heard(addr(1), now, true, pol), a);
        assert_eq!(t.destinations(Dest::All), vec![(a, addr(1))]);
        assert!(t.destinations(Dest::AllExcept(a)).is_empty());
        assert_eq!(t.telemetry_len(), 1);
    }

    #[test]
    fn silent_peers_expire_fixed_ones_do_not() {
        let (mut t, t0, pol) = (PeerTable::default(), Instant::now(), PeerPolicy::default());
        let fixed = t.add_fixed(addr(9), t0, true);
        let a = t.heard(addr(1), t0, true, pol);
        let b = t.heard(addr(2), t0, true, pol);
        t.heard(addr(2), t0 + Duration::from_secs(6), false, pol);
        assert_eq!(t.expire(t0 + Duration::from_secs(11), pol), 1);
        assert!(!t.contains(a) && t.contains(b) && t.contains(fixed));
        // Heard again: a new peer, starting without telemetry.
        let a2 = t.heard(addr(1), t0 + Duration::from_secs(12), false, pol);
        assert_ne!(a2, a);
        assert_eq!(t.destinations(Dest::All).len(), 2);
        assert_eq!(t.expired, 1);
    }

    #[test]
    fn a_full_table_drops_the_peer_silent_longest() {
        let pol = PeerPolicy {
            timeout: Duration::from_secs(10),
            max: 16,
        };
        let (mut t, t0) = (PeerTable::default(), Instant::now());
        let fixed = t.add_fixed(addr(9999), t0, true);
        let ms = Duration::from_millis;
        let gcs = t.heard(addr(1), t0, true, pol);
        // 1,500 source ports, one frame each: the table stays at 16.
        for p in 0..1500u16 {
            t.heard(addr(2000 + p), t0 + ms(p as u64 + 1), false, pol);
            // The ground station keeps talking and keeps its place.
            t.heard(addr(1), t0 + ms(p as u64 + 1), true, pol);
        }
        assert_eq!(t.len(), 16);
        assert!(t.contains(gcs) && t.contains(fixed));
        // Only the two that sent heartbeats get telemetry.
        assert_eq!(t.telemetry_len(), 2);
        assert_eq!(t.evicted, 1500 - 14);
    }
}
