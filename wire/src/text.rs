//! MAVLink's fixed-size strings: NAMED_VALUE names (10 bytes) and
//! STATUSTEXT (50 bytes a chunk, MAVLink 2 chunking for longer texts).

use mavlink::dialects::common::{MavMessage, MavSeverity, STATUSTEXT_DATA};
use mavlink::types::CharArray;

/// Bytes of text one STATUSTEXT carries.
pub const STATUSTEXT_LEN: usize = 50;

/// A NAMED_VALUE_* name: `s` cut to 10 bytes, NUL-padded.
pub fn name10(s: &str) -> CharArray<10> {
    let mut b = [0u8; 10];
    let n = s.len().min(10);
    b[..n].copy_from_slice(&s.as_bytes()[..n]);
    b.into()
}

/// The text of a NUL-padded char array (up to its first NUL).
pub fn char_array_text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// One STATUSTEXT of `chunk` (at most 50 bytes; cut if longer).
pub fn status_chunk(severity: MavSeverity, chunk: &[u8], id: u16, chunk_seq: u8) -> MavMessage {
    let mut data = [0u8; STATUSTEXT_LEN];
    let n = chunk.len().min(STATUSTEXT_LEN);
    data[..n].copy_from_slice(&chunk[..n]);
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: data.into(),
        id,
        chunk_seq,
    })
}

/// STATUSTEXT messages carrying `text`: one if it fits 50 bytes, else
/// MAVLink 2 chunks sharing `id` (non-zero) with rising `chunk_seq`.
///
/// Receivers (QGC, pymavlink) decode each chunk as UTF-8 on its own and take
/// a chunk shorter than 50 bytes as the last, so a chunk never ends inside a
/// multi-byte character: it is cut before it (after a space within the
/// last few bytes, if any) and padded with spaces to the full 50 bytes.
pub fn status_text(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    const N: usize = STATUSTEXT_LEN;
    // Look this far back for a space to cut at instead of mid-word.
    const WORD: usize = 8;
    if text.len() <= N {
        return vec![status_chunk(severity, text.as_bytes(), 0, 0)];
    }
    let id = id.max(1);
    let mut out = Vec::new();
    let mut rest = text;
    // The last chunk is the one with a NUL (the spec's end mark; MAVSDK
    // waits for it, MAVProxy for a chunk shorter than 50): a text ending
    // exactly on a chunk boundary gets an empty chunk after it.
    while out.len() < 256 {
        let seq = out.len() as u8;
        if rest.len() < N {
            out.push(status_chunk(severity, rest.as_bytes(), id, seq));
            break;
        }
        let mut cut = N;
        while !rest.is_char_boundary(cut) {
            cut -= 1;
        }
        if cut < N {
            if let Some(sp) = rest[..cut].rfind(' ').filter(|sp| cut - sp <= WORD) {
                cut = sp + 1;
            }
        }
        let mut chunk = rest.as_bytes()[..cut].to_vec();
        chunk.resize(N, b' ');
        out.push(status_chunk(severity, &chunk, id, seq));
        rest = &rest[cut..];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_status_text_is_chunked() {
        let short = status_text(MavSeverity::MAV_SEVERITY_ERROR, "item 3: bad", 7);
        assert_eq!(short.len(), 1);
        match &short[0] {
            MavMessage::STATUSTEXT(s) => {
                assert_eq!(s.id, 0);
                assert_eq!(char_array_text(&s.text[..]), "item 3: bad");
            }
            m => panic!("{m:?}"),
        }
        let text: String = "x".repeat(120);
        let long = status_text(MavSeverity::MAV_SEVERITY_ERROR, &text, 9);
        assert_eq!(long.len(), 3);
        let mut joined = String::new();
        for (i, m) in long.iter().enumerate() {
            let MavMessage::STATUSTEXT(s) = m else {
                panic!()
            };
            assert_eq!(s.id, 9);
            assert_eq!(s.chunk_seq as usize, i);
            joined.push_str(&char_array_text(&s.text[..]));
        }
        assert_eq!(joined, text);
        // A multiple of 50 bytes: full chunks, then an empty one (all NUL)
        // marking the end.
        let text: String = "y".repeat(100);
        let exact = status_text(MavSeverity::MAV_SEVERITY_ERROR, &text, 4);
        assert_eq!(exact.len(), 3);
        let MavMessage::STATUSTEXT(last) = &exact[2] else {
            panic!()
        };
        assert_eq!((last.id, last.chunk_seq), (4, 2));
        assert!(last.text.iter().all(|b| *b == 0));
    }

    fn chunks(text: &str) -> Vec<Vec<u8>> {
        status_text(MavSeverity::MAV_SEVERITY_INFO, text, 3)
            .iter()
            .map(|m| match m {
                MavMessage::STATUSTEXT(s) => {
                    let b = &s.text[..];
                    b[..b.iter().position(|c| *c == 0).unwrap_or(b.len())].to_vec()
                }
                m => panic!("{m:?}"),
            })
            .collect()
    }

    #[test]
    fn chunks_never_split_a_multi_byte_character() {
        // 49 ASCII bytes, then 'é' (2 bytes) straddling byte 50.
        let text = format!(
            "{}é and more: ±0.02 m, 5 µs, ✓{}",
            "a".repeat(49),
            "z".repeat(40)
        );
        let c = chunks(&text);
        assert!(c.len() >= 2);
        for (i, b) in c.iter().enumerate() {
            let s = std::str::from_utf8(b).unwrap_or_else(|e| panic!("chunk {i}: {e}"));
            if i + 1 < c.len() {
                assert_eq!(b.len(), 50, "only the last chunk is short: {s:?}");
            }
        }
        assert_eq!(c[0], format!("{} ", "a".repeat(49)).into_bytes());
        assert!(c[1].starts_with("é and more".as_bytes()));
        // Rejoined, the text is whole; padding only adds spaces.
        let joined: String = c.iter().map(|b| std::str::from_utf8(b).unwrap()).collect();
        assert_eq!(joined.replace(' ', ""), text.replace(' ', ""));
        // A 3-byte character at the boundary with a space just before it:
        // cut at the space.
        let text = format!("{} ✓✓✓ done{}", "b".repeat(47), ".".repeat(60));
        let c = chunks(&text);
        assert_eq!(c[0], format!("{}   ", "b".repeat(47)).into_bytes());
        assert!(c[1].starts_with("✓✓✓ done".as_bytes()));
        // Every byte position of a 4-byte character across the boundary.
        for pad in 46..=50 {
            let text = format!("{}😀{}", "c".repeat(pad), "d".repeat(60));
            for b in chunks(&text) {
                assert!(std::str::from_utf8(&b).is_ok(), "pad {pad}");
            }
        }
    }
}
