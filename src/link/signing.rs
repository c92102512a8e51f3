//! MAVLink 2 message signing (`--signing-key FILE`): verify inbound frames,
//! sign outbound ones. The crate does the cryptography; this module holds
//! the configuration and reads key files.

use std::path::Path;

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};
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

    pub(crate) fn data(&self) -> SigningData {
        SigningData::from_config(SigningConfig::new(
            self.key,
            self.link_id,
            self.sign_outgoing,
            self.allow_unsigned,
        ))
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

/// Whether a received frame passes: a signed MAVLink 2 frame with a valid,
/// fresh signature, or (if allowed) an unsigned one.
pub(crate) fn verify(data: &SigningData, frame: &[u8]) -> bool {
    if frame.first() != Some(&0xFD) {
        // MAVLink 1 cannot be signed.
        return data.verify_signature(&MAVLinkV2MessageRaw::new());
    }
    let mut raw = MAVLinkV2MessageRaw::new();
    let n = frame.len().min(raw.as_slice().len());
    raw.as_mut_slice()[..n].copy_from_slice(&frame[..n]);
    data.verify_signature(&raw)
}

/// A MAVLink 2 frame of `msg`, signed.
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
}
