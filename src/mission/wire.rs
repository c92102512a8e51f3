//! [`MissionItem`] ↔ the fields of MAVLink's MISSION_ITEM_INT and legacy
//! MISSION_ITEM, as plain numbers (the MAVLink service copies them into the
//! `mavlink` crate's messages; targets and `mission_type` are its business).
//!
//! MISSION_ITEM_INT scales x/y (MAVLink common.xml): global frames
//! latitude/longitude in degrees·1e7, local frames metres·1e4; other frames
//! (e.g. MAV_FRAME_MISSION for DO commands) carry x/y unscaled. QGC sends
//! frames 0 and 3 (not only 5/6) with the 1e7 scaling; so does this module.
//! Params and z are f32 on the wire, so a round trip through either message
//! rounds them to f32; x/y through MISSION_ITEM_INT round to 1e-7° (~1 cm)
//! or 0.1 mm.

use super::error::{MissionError, MissionErrorKind};
use super::MissionItem;

/// MISSION_ITEM_INT's mission fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionItemInt {
    pub seq: u16,
    pub frame: u8,
    pub command: u16,
    pub current: u8,
    pub autocontinue: u8,
    pub param1: f32,
    pub param2: f32,
    pub param3: f32,
    pub param4: f32,
    pub x: i32,
    pub y: i32,
    pub z: f32,
}

/// Legacy MISSION_ITEM's mission fields (all floats).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionItemFloat {
    pub seq: u16,
    pub frame: u8,
    pub command: u16,
    pub current: u8,
    pub autocontinue: u8,
    pub param1: f32,
    pub param2: f32,
    pub param3: f32,
    pub param4: f32,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// MAVLink frames whose x/y are latitude/longitude.
pub fn is_global_frame(frame: u8) -> bool {
    // GLOBAL, GLOBAL_RELATIVE_ALT, GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT,
    // GLOBAL_TERRAIN_ALT, GLOBAL_TERRAIN_ALT_INT
    matches!(frame, 0 | 3 | 5 | 6 | 10 | 11)
}

/// MAVLink frames whose x/y are metres.
pub fn is_local_frame(frame: u8) -> bool {
    // LOCAL_NED, LOCAL_ENU, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED,
    // BODY_FRD, LOCAL_FRD, LOCAL_FLU
    matches!(frame, 1 | 4 | 7 | 8 | 9 | 12 | 20 | 21)
}

/// The factor MISSION_ITEM_INT multiplies x and y by in `frame`.
pub fn int_scale(frame: u8) -> f64 {
    if is_global_frame(frame) {
        1e7
    } else if is_local_frame(frame) {
        1e4
    } else {
        1.0
    }
}

/// Positional frames carry real coordinates in x/y; elsewhere (e.g.
/// MAV_FRAME_MISSION) a NaN there means "unused" and goes out as 0.
fn scaled(value: f64, scale: f64, param: u8, frame: u8, seq: u16) -> Result<i32, MissionError> {
    if !value.is_finite() {
        if is_global_frame(frame) || is_local_frame(frame) {
            return Err(MissionError::at(
                seq,
                MissionErrorKind::NotFinite { param, value },
            ));
        }
        return Ok(0);
    }
    let v = (value * scale).round();
    if v < i32::MIN as f64 || v > i32::MAX as f64 {
        return Err(MissionError::at(
            seq,
            MissionErrorKind::CoordinateOverflow { param, value },
        ));
    }
    Ok(v as i32)
}

impl MissionItem {
    /// This item as MISSION_ITEM_INT fields. Fails only when x/y cannot be
    /// represented: NaN/inf in a positional frame, or out of i32 range.
    pub fn to_item_int(&self) -> Result<MissionItemInt, MissionError> {
        let s = int_scale(self.frame);
        Ok(MissionItemInt {
            seq: self.seq,
            frame: self.frame,
            command: self.command,
            current: self.current as u8,
            autocontinue: self.autocontinue as u8,
            param1: self.params[0] as f32,
            param2: self.params[1] as f32,
            param3: self.params[2] as f32,
            param4: self.params[3] as f32,
            x: scaled(self.x, s, 5, self.frame, self.seq)?,
            y: scaled(self.y, s, 6, self.frame, self.seq)?,
            z: self.z as f32,
        })
    }

    /// An item received as MISSION_ITEM_INT.
    pub fn from_item_int(w: &MissionItemInt) -> MissionItem {
        let s = int_scale(w.frame);
        MissionItem {
            seq: w.seq,
            frame: w.frame,
            command: w.command,
            current: w.current != 0,
            autocontinue: w.autocontinue != 0,
            params: [
                w.param1 as f64,
                w.param2 as f64,
                w.param3 as f64,
                w.param4 as f64,
            ],
            x: w.x as f64 / s,
            y: w.y as f64 / s,
            z: w.z as f64,
        }
    }

    /// This item as legacy MISSION_ITEM fields (f32; ~1 m resolution for
    /// latitude/longitude, which is why MISSION_ITEM_INT exists).
    pub fn to_item_float(&self) -> MissionItemFloat {
        MissionItemFloat {
            seq: self.seq,
            frame: self.frame,
            command: self.command,
            current: self.current as u8,
            autocontinue: self.autocontinue as u8,
            param1: self.params[0] as f32,
            param2: self.params[1] as f32,
            param3: self.params[2] as f32,
            param4: self.params[3] as f32,
            x: self.x as f32,
            y: self.y as f32,
            z: self.z as f32,
        }
    }

    /// An item received as legacy MISSION_ITEM.
    pub fn from_item_float(w: &MissionItemFloat) -> MissionItem {
        MissionItem {
            seq: w.seq,
            frame: w.frame,
            command: w.command,
            current: w.current != 0,
            autocontinue: w.autocontinue != 0,
            params: [
                w.param1 as f64,
                w.param2 as f64,
                w.param3 as f64,
                w.param4 as f64,
            ],
            x: w.x as f64,
            y: w.y as f64,
            z: w.z as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::{cmd, frame};

    fn item(frame: u8, command: u16, x: f64, y: f64, z: f64) -> MissionItem {
        MissionItem {
            seq: 3,
            frame,
            command,
            current: false,
            autocontinue: true,
            params: [1.5, 0.0, 0.0, f64::NAN],
            x,
            y,
            z,
        }
    }

    #[test]
    fn global_frames_scale_degrees_by_1e7() {
        for f in [
            frame::GLOBAL,
            frame::GLOBAL_RELATIVE_ALT,
            frame::GLOBAL_INT,
            frame::GLOBAL_RELATIVE_ALT_INT,
        ] {
            let w = item(f, cmd::NAV_WAYPOINT, 47.397742, 8.545594, 10.0)
                .to_item_int()
                .unwrap();
            assert_eq!((w.x, w.y), (473_977_420, 85_455_940));
            assert_eq!(w.z, 10.0);
            let back = MissionItem::from_item_int(&w);
            assert!((back.x - 47.397742).abs() < 1e-9 && (back.y - 8.545594).abs() < 1e-9);
        }
    }

    #[test]
    fn local_ned_scales_metres_by_1e4() {
        let w = item(frame::LOCAL_NED, cmd::NAV_WAYPOINT, 7.5, -14.0, -3.3)
            .to_item_int()
            .unwrap();
        assert_eq!((w.x, w.y), (75_000, -140_000));
        assert_eq!(w.z, -3.3f32);
        let back = MissionItem::from_item_int(&w);
        assert_eq!((back.x, back.y), (7.5, -14.0));
        assert!(back.params[3].is_nan());
        assert_eq!(back.params[0], 1.5);
        assert_eq!(back.seq, 3);
        assert!(back.autocontinue && !back.current);
    }

    #[test]
    fn mission_frame_is_unscaled_and_nan_means_unused() {
        let w = item(frame::MISSION, cmd::CORRIDOR, f64::NAN, 2.0, 0.0)
            .to_item_int()
            .unwrap();
        assert_eq!((w.x, w.y), (0, 2));
    }

    #[test]
    fn unrepresentable_positions_are_refused_naming_the_param() {
        let e = item(frame::LOCAL_NED, cmd::NAV_WAYPOINT, 1.0, f64::NAN, 0.0)
            .to_item_int()
            .unwrap_err();
        assert_eq!(e.item, Some(3));
        assert_eq!(e.mav_result(), 11); // INVALID_PARAM6
        let e = item(frame::LOCAL_NED, cmd::NAV_WAYPOINT, 300_000.0, 0.0, 0.0)
            .to_item_int()
            .unwrap_err();
        assert!(matches!(
            e.kind,
            MissionErrorKind::CoordinateOverflow { param: 5, .. }
        ));
        assert_eq!(e.mav_result(), 10);
    }

    #[test]
    fn int_round_trip_is_exact_after_one_quantisation() {
        let w = item(
            frame::GLOBAL_RELATIVE_ALT,
            cmd::NAV_WAYPOINT,
            -33.8567844,
            151.2152967,
            12.25,
        )
        .to_item_int()
        .unwrap();
        let again = MissionItem::from_item_int(&w).to_item_int().unwrap();
        assert_eq!(w.x, again.x);
        assert_eq!(w.y, again.y);
        assert_eq!(w.z, again.z);
    }

    #[test]
    fn legacy_float_item_round_trip() {
        let it = item(frame::LOCAL_NED, cmd::NAV_WAYPOINT, 4.5, 14.0, -3.5);
        let w = it.to_item_float();
        assert_eq!((w.x, w.y, w.z), (4.5, 14.0, -3.5));
        let back = MissionItem::from_item_float(&w);
        assert_eq!((back.x, back.y, back.z), (4.5, 14.0, -3.5));
        assert_eq!(back.command, cmd::NAV_WAYPOINT);
        assert!(back.params[3].is_nan());
    }
}
