//! STATUSTEXT as every ground station shows it: plain ASCII.
//!
//! MAVProxy prints a STATUSTEXT byte by byte ("°" comes out as "��") and
//! other stations differ in how they decode, so each text the service
//! sends is made ASCII here, at the one place the service (and its mission
//! and parameter protocols) encodes STATUSTEXT. Texts come from every
//! layer (planner limits in degrees and m/s², corridor δ, ≥ in settings
//! errors, the FC's own texts), so the translation is here rather than at
//! each of them.

use std::borrow::Cow;

use mavlink::dialects::common::{MavMessage, MavSeverity};

/// The ASCII spelling of one non-ASCII character; `after_digit` when it
/// follows a digit (a unit: "30.0°" is "30.0 deg").
fn spell(c: char, after_digit: bool) -> &'static str {
    match c {
        '°' if after_digit => " deg",
        '°' => "deg",
        '²' => "^2",
        '³' => "^3",
        '±' => "+/-",
        '×' => "x",
        '·' | '⋅' => "*",
        '÷' => "/",
        '≥' => ">=",
        '≤' => "<=",
        '≠' => "!=",
        '≈' => "~",
        '→' => "->",
        '←' => "<-",
        '−' | '–' | '—' => "-",
        '…' => "...",
        '‘' | '’' => "'",
        '“' | '”' => "\"",
        'µ' | 'μ' => "u",
        'δ' => "delta",
        'Δ' => "d",
        'τ' => "tau",
        'ζ' => "zeta",
        'λ' => "lambda",
        'ψ' => "psi",
        'φ' => "phi",
        'θ' => "theta",
        'ω' => "omega",
        'σ' => "sigma",
        'π' => "pi",
        '\u{a0}' => " ",
        '✓' => "ok",
        _ => "?",
    }
}

/// `text` in plain ASCII (borrowed when it is already).
pub fn ascii(text: &str) -> Cow<'_, str> {
    if text.is_ascii() {
        return Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 8);
    let mut prev = ' ';
    for c in text.chars() {
        if c.is_ascii() {
            out.push(c);
        } else {
            out.push_str(spell(c, prev.is_ascii_digit()));
        }
        prev = c;
    }
    Cow::Owned(out)
}

/// STATUSTEXT messages carrying `text` in ASCII (chunked as
/// [`morphlink_wire::text::status_text`] does).
pub fn status_text(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    morphlink_wire::text::status_text(severity, &ascii(text), id)
}

/// The parts of the service that send STATUSTEXT, each counting its own ids:
/// the core (commander, missions, access notices), the mission protocol
/// and the parameter protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextSender {
    Core,
    Mission,
    Params,
}

/// One sender's STATUSTEXT ids: each text it sends gets the next one
/// ([`next_text_id`]), so its chunks are joined and never merged with
/// another sender's.
#[derive(Debug, Clone)]
pub struct TextIds {
    sender: TextSender,
    last: u16,
}

impl TextIds {
    pub fn new(sender: TextSender) -> Self {
        TextIds { sender, last: 0 }
    }

    /// The STATUSTEXT messages carrying `text`, under the next id.
    pub fn text(&mut self, severity: MavSeverity, text: &str) -> Vec<MavMessage> {
        self.last = next_text_id(self.last, self.sender);
        status_text(severity, text, self.last)
    }

    /// The id of the last text (0: none yet): a change means a text was sent.
    pub fn last(&self) -> u16 {
        self.last
    }
}

/// The id after `last` (0: none yet) for a chunked text of `sender`.
///
/// All senders speak as one component, and MAVSDK appends the chunks of a
/// text to the last one it joined when the two share an id (it resets only
/// on a new id), so two senders counting from 1 each could merge two
/// texts. Each sender's ids keep to their own residue mod 4 (never 0): no
/// two senders ever share one, and one sender repeats an id only after
/// 16384 texts.
fn next_text_id(last: u16, sender: TextSender) -> u16 {
    let first = match sender {
        TextSender::Core => 1,
        TextSender::Mission => 2,
        TextSender::Params => 3,
    };
    match last {
        0 => first,
        l => match l.wrapping_add(4) {
            0 => first,
            id => id,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gcs::char_array_text;
    use crate::planner::{Limit, PlanError, Violation};

    fn sent(text: &str) -> String {
        status_text(MavSeverity::MAV_SEVERITY_WARNING, text, 1)
            .iter()
            .map(|m| match m {
                MavMessage::STATUSTEXT(s) => {
                    assert!(s.text.iter().all(u8::is_ascii), "{:?}", &s.text[..]);
                    char_array_text(&s.text[..])
                }
                m => panic!("{m:?}"),
            })
            .collect()
    }

    #[test]
    fn planner_refusals_go_out_in_ascii() {
        let v = |limit, value, bound| Violation {
            leg: 2,
            item: 3,
            limit,
            value,
            bound,
            t: 1.5,
        };
        let tilt = PlanError::LimitsExceeded {
            violations: vec![v(Limit::Tilt, 0.6, 0.5)],
            weight: 10.0,
        };
        let text = sent(&format!("Mission refused: {tilt}"));
        assert!(text.contains("34.4 deg > 28.6 deg limit"), "{text}");
        let acc = v(Limit::Acceleration, 9.0, 8.0).to_string();
        assert!(
            sent(&acc).contains("9.00 m/s^2 > 8.00 m/s^2 limit"),
            "{acc}"
        );
        let corridor = v(Limit::Corridor, 0.3, 0.2).to_string();
        assert!(sent(&corridor).contains("0.3000 m > delta = 0.2000 m"));
        let narrow = PlanError::CorridorTooNarrow {
            leg: 0,
            item: 2,
            half_width: 0.1,
            arm_min: 0.2,
        };
        assert!(sent(&narrow.to_string()).contains("half-width delta = 0.100 m"));
    }

    #[test]
    fn senders_never_share_a_text_id() {
        use TextSender::*;
        let mut seen = std::collections::HashMap::new();
        // A text in chunks (one that fits a message is sent with id 0).
        let long = "x".repeat(60);
        for s in [Core, Mission, Params] {
            let mut ids = TextIds::new(s);
            for n in 0..20_000 {
                let sent = ids.text(MavSeverity::MAV_SEVERITY_INFO, &long);
                assert_eq!(sent.len(), 2);
                let MavMessage::STATUSTEXT(t) = &sent[0] else {
                    panic!("{sent:?}")
                };
                assert_eq!(t.id, ids.last());
                assert_ne!(t.id, 0, "{s:?} {n}");
                let owner = *seen.entry(t.id).or_insert(s);
                assert_eq!(owner, s, "id {}", t.id);
            }
        }
        assert_eq!(next_text_id(0, Params), 3);
        assert_eq!(next_text_id(65535, Params), 3);
        assert_eq!(next_text_id(65533, Core), 1);
    }

    #[test]
    fn every_character_becomes_ascii_and_ascii_is_kept() {
        assert!(matches!(ascii("Mission complete"), Cow::Borrowed(_)));
        assert_eq!(
            ascii("hold ≥ 0 s, ±2 m, 5 µs → ok"),
            "hold >= 0 s, +/-2 m, 5 us -> ok"
        );
        assert_eq!(ascii("heading °"), "heading deg");
        assert_eq!(ascii("日本 😀"), "?? ?");
        // Long texts are chunked after the translation: whole, and ASCII.
        let long = format!("{}90° east", "x".repeat(45));
        assert_eq!(sent(&long), format!("{}90 deg east", "x".repeat(45)));
    }
}
