//! `QGC WPL 110` text files (`.waypoints`), as MAVProxy `wp load/save` and
//! QGC read and write them: a header line, then one item per line,
//! tab-separated: seq, current, frame, command, p1, p2, p3, p4, x, y, z,
//! autocontinue. Line 0 is home (QGC and MAVProxy treat it so).

use super::error::MissionError;
use super::{is_home_item, with_home_item, GeoPoint, MissionItem};

const HEADER: &str = "QGC WPL 110";

fn number(field: &str, line: usize, what: &str) -> Result<f64, MissionError> {
    // "nan"/"-nan"/"inf" are what C's and Python's printf write.
    let f = field.trim_start_matches('+');
    let lower = f.to_ascii_lowercase();
    let v = match lower.trim_start_matches('-') {
        "nan" => Some(f64::NAN),
        "inf" | "infinity" => Some(if lower.starts_with('-') {
            f64::NEG_INFINITY
        } else {
            f64::INFINITY
        }),
        _ => f.parse::<f64>().ok(),
    };
    v.ok_or_else(|| MissionError::format(Some(line), format!("{what} {field:?} is not a number")))
}

fn integer<T: std::str::FromStr>(field: &str, line: usize, what: &str) -> Result<T, MissionError> {
    field
        .parse::<T>()
        .map_err(|_| MissionError::format(Some(line), format!("{what} {field:?} is not valid")))
}

fn flag(field: &str, line: usize, what: &str) -> Result<bool, MissionError> {
    match field {
        "0" => Ok(false),
        "1" => Ok(true),
        _ => Err(MissionError::format(
            Some(line),
            format!("{what} {field:?} must be 0 or 1"),
        )),
    }
}

/// Parse a `QGC WPL 110` file's text. Line numbers in errors count from 1
/// (the header).
pub fn parse_waypoints(text: &str) -> Result<Vec<MissionItem>, MissionError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, l)) if l.trim() == HEADER => {}
        Some((_, l)) => {
            return Err(MissionError::format(
                Some(1),
                format!("header {:?}, expected {HEADER:?}", l.trim()),
            ))
        }
        None => return Err(MissionError::format(Some(1), "empty file")),
    }
    let mut items = Vec::new();
    for (i, l) in lines {
        let line = i + 1;
        if l.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() != 12 {
            return Err(MissionError::format(
                Some(line),
                format!("{} fields, expected 12", f.len()),
            ));
        }
        let seq: u16 = integer(f[0], line, "seq")?;
        if usize::from(seq) != items.len() {
            return Err(MissionError::format(
                Some(line),
                format!("seq {seq}, expected {}", items.len()),
            ));
        }
        items.push(MissionItem {
            seq,
            current: flag(f[1], line, "current")?,
            frame: integer(f[2], line, "frame")?,
            command: integer(f[3], line, "command")?,
            params: [
                number(f[4], line, "param1")?,
                number(f[5], line, "param2")?,
                number(f[6], line, "param3")?,
                number(f[7], line, "param4")?,
            ],
            x: number(f[8], line, "x")?,
            y: number(f[9], line, "y")?,
            z: number(f[10], line, "z")?,
            autocontinue: flag(f[11], line, "autocontinue")?,
        });
    }
    Ok(items)
}

/// Shortest text that parses back to the same f64; `nan`/`inf` as printf.
fn fmt_num(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v}")
    }
}

/// Write items as `QGC WPL 110`. A list without a home item 0 gets
/// [`GeoPoint::DEFAULT_HOME`] as line 0 (readers take line 0 as home; use
/// [`with_home_item`] first to give another).
pub fn write_waypoints(items: &[MissionItem]) -> String {
    let items = if items.first().is_some_and(is_home_item) {
        items.to_vec()
    } else {
        with_home_item(items, GeoPoint::DEFAULT_HOME)
    };
    let mut out = String::from(HEADER);
    out.push('\n');
    for it in &items {
        let fields = [
            it.seq.to_string(),
            (it.current as u8).to_string(),
            it.frame.to_string(),
            it.command.to_string(),
            fmt_num(it.params[0]),
            fmt_num(it.params[1]),
            fmt_num(it.params[2]),
            fmt_num(it.params[3]),
            fmt_num(it.x),
            fmt_num(it.y),
            fmt_num(it.z),
            (it.autocontinue as u8).to_string(),
        ];
        out.push_str(&fields.join("\t"));
        out.push('\n');
    }
    out
}
