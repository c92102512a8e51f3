//! Numbers no mission item may carry, whatever its command reads: an
//! infinity in any field. (NaN is the spec's "unset" in param1–4 and is
//! judged by the mission interpreter where it is read; an infinity is
//! never meaningful, and one stored in a field nobody reads would come
//! back on a download and be flown by the next tool that does read it.)

use mavlink::dialects::common::MavMissionResult;

use crate::mission::MissionItem;

/// The first item with an infinite field: its MAV_MISSION_RESULT
/// (INVALID_PARAMn / INVALID_PARAM5_X …) and the reason.
pub fn refuse_infinities(items: &[MissionItem]) -> Result<(), (MavMissionResult, String)> {
    use MavMissionResult::*;
    for it in items {
        let fields = [
            (it.params[0], "param1", MAV_MISSION_INVALID_PARAM1),
            (it.params[1], "param2", MAV_MISSION_INVALID_PARAM2),
            (it.params[2], "param3", MAV_MISSION_INVALID_PARAM3),
            (it.params[3], "param4", MAV_MISSION_INVALID_PARAM4),
            (it.x, "x", MAV_MISSION_INVALID_PARAM5_X),
            (it.y, "y", MAV_MISSION_INVALID_PARAM6_Y),
            (it.z, "z", MAV_MISSION_INVALID_PARAM7),
        ];
        if let Some((v, name, code)) = fields.iter().find(|(v, _, _)| v.is_infinite()) {
            return Err((
                *code,
                format!(
                    "mission refused: item {}: {name} is {v} (not finite)",
                    it.seq
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn any_infinite_field_refuses_the_upload_naming_item_and_field() {
        let ok = MissionItem {
            seq: 0,
            frame: 1,
            command: 16,
            current: true,
            autocontinue: true,
            params: [0.0, f64::NAN, 0.0, f64::NAN],
            x: 0.0,
            y: 0.0,
            z: -1.0,
        };
        assert_eq!(refuse_infinities(std::slice::from_ref(&ok)), Ok(()));
        let mut bad = ok;
        bad.seq = 3;
        bad.params[2] = f64::NEG_INFINITY;
        assert_eq!(
            refuse_infinities(&[ok, bad]),
            Err((
                MavMissionResult::MAV_MISSION_INVALID_PARAM3,
                "mission refused: item 3: param3 is -inf (not finite)".into()
            ))
        );
        let mut bad = ok;
        bad.z = f64::INFINITY;
        assert_eq!(
            refuse_infinities(&[bad]).unwrap_err().0,
            MavMissionResult::MAV_MISSION_INVALID_PARAM7
        );
    }
}
