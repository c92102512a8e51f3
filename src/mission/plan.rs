//! QGroundControl `.plan` files (JSON, `"fileType": "Plan"`).
//!
//! Only `SimpleItem`s are read (complex items such as surveys are refused:
//! this vehicle flies the items themselves). QGC writes `null` for NaN
//! params; so does [`write_plan`]. The file's `plannedHomePosition` becomes
//! item 0 (NAV_WAYPOINT, MAV_FRAME_GLOBAL), so the items read are numbered
//! exactly as in QGC (`doJumpId` 1 is the first mission item) and as the
//! same mission exported to `QGC WPL 110`.

use super::error::MissionError;
use super::{home_item, is_home_item, with_home_item, GeoPoint, MissionItem};
use serde::Deserialize;
use serde_json::{json, Value};

#[derive(Deserialize)]
struct PlanFile {
    #[serde(rename = "fileType")]
    file_type: String,
    mission: PlanMission,
}

#[derive(Deserialize)]
struct PlanMission {
    items: Vec<Value>,
    #[serde(rename = "plannedHomePosition")]
    planned_home: Option<Vec<Option<f64>>>,
}

#[derive(Deserialize)]
struct SimpleItem {
    command: u16,
    frame: u8,
    params: Vec<Option<f64>>,
    #[serde(rename = "autoContinue", default = "yes")]
    auto_continue: bool,
}

fn yes() -> bool {
    true
}

/// Parse a `.plan` file's text into mission items (home as item 0 when the
/// file has a `plannedHomePosition`).
pub fn parse_plan(text: &str) -> Result<Vec<MissionItem>, MissionError> {
    let plan: PlanFile = serde_json::from_str(text)
        .map_err(|e| MissionError::format(Some(e.line()), format!("plan JSON: {e}")))?;
    if plan.file_type != "Plan" {
        return Err(MissionError::format(
            None,
            format!("fileType is {:?}, not \"Plan\"", plan.file_type),
        ));
    }
    let mut items = Vec::with_capacity(plan.mission.items.len() + 1);
    if let Some(h) = &plan.mission.planned_home {
        // null (QGC's NaN) is read as NaN; `Mission::from_items` then
        // refuses the home item naming the coordinate.
        let nan = |v: &Option<f64>| v.unwrap_or(f64::NAN);
        let home = match h.as_slice() {
            [lat, lon, alt] => GeoPoint {
                lat: nan(lat),
                lon: nan(lon),
                alt: nan(alt),
            },
            _ => {
                return Err(MissionError::format(
                    None,
                    "plannedHomePosition must be [lat, lon, alt]",
                ))
            }
        };
        items.push(home_item(home));
    }
    for (i, value) in plan.mission.items.iter().enumerate() {
        let kind = value.get("type").and_then(Value::as_str).unwrap_or("");
        if kind != "SimpleItem" {
            // A survey, corridor scan or structure scan: QGC expands them
            // itself only when it uploads; the file holds the pattern.
            let what = match value.get("complexItemType").and_then(Value::as_str) {
                Some(c) => format!("QGC {kind} {c:?}"),
                None => format!("item type {kind:?}"),
            };
            return Err(MissionError::format(
                None,
                format!(
                    "mission.items[{i}] (item {}): {what} unsupported; \
                     this vehicle flies SimpleItems only",
                    items.len()
                ),
            ));
        }
        let s: SimpleItem = serde_json::from_value(value.clone())
            .map_err(|e| MissionError::format(None, format!("mission.items[{i}]: {e}")))?;
        if s.params.len() != 7 {
            return Err(MissionError::format(
                None,
                format!("mission.items[{i}]: {} params, expected 7", s.params.len()),
            ));
        }
        let p: Vec<f64> = s.params.iter().map(|v| v.unwrap_or(f64::NAN)).collect();
        let seq = u16::try_from(items.len())
            .map_err(|_| MissionError::format(None, "more than 65535 items"))?;
        items.push(MissionItem {
            seq,
            frame: s.frame,
            command: s.command,
            current: seq == 0,
            autocontinue: s.auto_continue,
            params: [p[0], p[1], p[2], p[3]],
            x: p[4],
            y: p[5],
            z: p[6],
        });
    }
    Ok(items)
}

/// QGC's altitude mode for a frame: 1 relative to home, 2 AMSL.
fn altitude_mode(frame: u8) -> Option<u8> {
    match frame {
        3 | 6 => Some(1),
        0 | 5 => Some(2),
        _ => None,
    }
}

/// Write items as a `.plan` file. Item 0, when it is a home item, becomes
/// `plannedHomePosition`; a list without one gets [`GeoPoint::DEFAULT_HOME`]
/// (use [`with_home_item`] first to give another). Not part of the format:
/// `current` flags (the reader marks item 0) and the home item's params.
pub fn write_plan(items: &[MissionItem]) -> String {
    let items = if items.first().is_some_and(is_home_item) {
        items.to_vec()
    } else {
        with_home_item(items, GeoPoint::DEFAULT_HOME)
    };
    let home = &items[0];
    let body: Vec<Value> = items[1..]
        .iter()
        .map(|it| {
            let mut v = json!({
                "type": "SimpleItem",
                "command": it.command,
                "frame": it.frame,
                "autoContinue": it.autocontinue,
                "doJumpId": it.seq,
                // serde_json writes NaN as null, as QGC does.
                "params": [it.params[0], it.params[1], it.params[2], it.params[3], it.x, it.y, it.z],
            });
            if let Some(mode) = altitude_mode(it.frame) {
                v["Altitude"] = json!(it.z);
                v["AltitudeMode"] = json!(mode);
                v["AMSLAltAboveTerrain"] = Value::Null;
            }
            v
        })
        .collect();
    let plan = json!({
        "fileType": "Plan",
        "version": 1,
        "groundStation": "morphlink",
        "geoFence": { "circles": [], "polygons": [], "version": 2 },
        "rallyPoints": { "points": [], "version": 2 },
        "mission": {
            "version": 2,
            "firmwareType": 12,
            "vehicleType": 2,
            "cruiseSpeed": 15,
            "hoverSpeed": 5,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [home.x, home.y, home.z],
            "items": body,
        },
    });
    let mut out = Vec::new();
    let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut ser = serde_json::Serializer::with_formatter(&mut out, fmt);
    serde::Serialize::serialize(&plan, &mut ser).expect("a JSON value always serialises");
    let mut text = String::from_utf8(out).expect("serde_json writes UTF-8");
    text.push('\n');
    text
}
