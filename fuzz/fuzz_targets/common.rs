//! Shared by the fuzz targets: a byte reader and the service's senders.
#![allow(dead_code)]

use morphlink::gcs::Remote;
use morphlink::link::{LinkId, PeerId};

/// Reads fuzzer bytes front to back; zeros when they run out.
pub struct Bytes<'a>(pub &'a [u8]);

impl Bytes<'_> {
    pub fn u8(&mut self) -> u8 {
        match self.0.split_first() {
            Some((b, rest)) => {
                self.0 = rest;
                *b
            }
            None => 0,
        }
    }

    pub fn take(&mut self, n: usize) -> &[u8] {
        let n = n.min(self.0.len());
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        a
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// One of a few ground stations (two peers, two system ids).
pub fn remote(b: u8) -> Remote {
    Remote {
        peer: PeerId {
            link: LinkId(0),
            index: (b & 1) as u32,
        },
        system_id: if b & 2 == 0 { 255 } else { 254 },
        component_id: 190,
    }
}
