//! MAV_CMD_DO_JUMP unrolled: a planned flight is one trajectory, so a
//! mission with jumps is flown as the item sequence an autopilot would
//! execute (PX4 and ArduPilot count each DO_JUMP's jumps the same way:
//! param1 the target item, param2 how many times to jump; the items in
//! between are flown 1 + param2 times).
//!
//! The unrolled sequence is bounded: a jump that repeats forever
//! (param2 = −1) or that unrolls to more items than the vehicle stores is
//! refused, naming the DO_JUMP.

use super::error::{MissionError, MissionErrorKind as K};
use super::{cmd, MissionItem};

/// The items from index `first` on in the order they are flown, DO_JUMPs
/// taken and removed. At most `max` items come out.
pub(crate) fn unroll(
    items: &[MissionItem],
    first: usize,
    max: usize,
) -> Result<Vec<MissionItem>, MissionError> {
    if !items.iter().any(|it| it.command == cmd::DO_JUMP) {
        return Ok(items.get(first..).unwrap_or_default().to_vec());
    }
    let mut out = Vec::new();
    let mut jumps_made = vec![0u32; items.len()];
    // Each DO_JUMP jumps at most its repeat count (≤ `max`) times and its
    // count is never reset, so the walk ends.
    let mut pc = first;
    let mut last_jump = None;
    while let Some(it) = items.get(pc) {
        if it.command != cmd::DO_JUMP {
            if out.len() == max {
                return Err(too_long(last_jump.unwrap_or(it.seq), max));
            }
            out.push(*it);
            pc += 1;
            continue;
        }
        let (target, repeat) = jump(it, first, items.len(), max)?;
        if jumps_made[pc] < repeat {
            jumps_made[pc] += 1;
            last_jump = Some(it.seq);
            pc = target;
        } else {
            pc += 1;
        }
    }
    Ok(out)
}

/// A DO_JUMP's target index and repeat count, checked.
fn jump(
    it: &MissionItem,
    first: usize,
    len: usize,
    max: usize,
) -> Result<(usize, u32), MissionError> {
    let target = it.params[0];
    if !(target.is_finite()
        && target.fract() == 0.0
        && target >= first as f64
        && target < len as f64)
    {
        return Err(MissionError::at(
            it.seq,
            K::BadJumpTarget {
                target,
                first: first as u16,
                last: len.saturating_sub(1) as u16,
            },
        ));
    }
    let repeat = it.params[1];
    if repeat == -1.0 {
        return Err(MissionError::at(it.seq, K::JumpForever));
    }
    if !(repeat.is_finite() && repeat.fract() == 0.0 && repeat >= 0.0) {
        return Err(MissionError::at(it.seq, K::BadJumpRepeat { value: repeat }));
    }
    if repeat > max as f64 {
        return Err(too_long(it.seq, max));
    }
    Ok((target as usize, repeat as u32))
}

fn too_long(seq: u16, max: usize) -> MissionError {
    MissionError::at(seq, K::JumpTooLong { max })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::frame;

    fn item(seq: u16, command: u16, p1: f64, p2: f64) -> MissionItem {
        MissionItem {
            seq,
            frame: frame::MISSION,
            command,
            current: false,
            autocontinue: true,
            params: [p1, p2, 0.0, 0.0],
            x: 0.0,
            y: 0.0,
            z: 0.0,
        }
    }

    fn seqs(v: &[MissionItem]) -> Vec<u16> {
        v.iter().map(|i| i.seq).collect()
    }

    #[test]
    fn a_jump_repeats_its_span_param2_more_times() {
        // 0 home, 1..3 waypoints, 4 jump to 2 twice, 5 waypoint.
        let items: Vec<_> = (0..6)
            .map(|s| {
                if s == 4 {
                    item(4, cmd::DO_JUMP, 2.0, 2.0)
                } else {
                    item(s, cmd::NAV_WAYPOINT, 0.0, 0.0)
                }
            })
            .collect();
        let out = unroll(&items, 1, 1000).unwrap();
        assert_eq!(seqs(&out), vec![1, 2, 3, 2, 3, 2, 3, 5]);
        // Repeat 0: no jump.
        let mut none = items.clone();
        none[4].params[1] = 0.0;
        assert_eq!(seqs(&unroll(&none, 1, 1000).unwrap()), vec![1, 2, 3, 5]);
    }

    #[test]
    fn nested_jumps_multiply_and_forward_jumps_skip() {
        // 1 wp, 2 wp, 3 jump→2 ×1, 4 jump→1 ×1, 5 jump→7 ×1, 6 wp (skipped), 7 wp
        let mut items = vec![item(0, cmd::NAV_WAYPOINT, 0.0, 0.0)];
        items.push(item(1, cmd::NAV_WAYPOINT, 0.0, 0.0));
        items.push(item(2, cmd::NAV_WAYPOINT, 0.0, 0.0));
        items.push(item(3, cmd::DO_JUMP, 2.0, 1.0));
        items.push(item(4, cmd::DO_JUMP, 1.0, 1.0));
        items.push(item(5, cmd::DO_JUMP, 7.0, 1.0));
        items.push(item(6, cmd::NAV_WAYPOINT, 0.0, 0.0));
        items.push(item(7, cmd::NAV_WAYPOINT, 0.0, 0.0));
        let out = unroll(&items, 1, 1000).unwrap();
        // The inner jump's count is not reset (as PX4/ArduPilot count): 1 2 2 | 1 2 | 7
        assert_eq!(seqs(&out), vec![1, 2, 2, 1, 2, 7]);
    }

    #[test]
    fn unbounded_or_oversized_or_misdirected_jumps_are_refused() {
        let base: Vec<_> = (0..3)
            .map(|s| item(s, cmd::NAV_WAYPOINT, 0.0, 0.0))
            .collect();
        let with = |p1: f64, p2: f64| {
            let mut v = base.clone();
            v.push(item(3, cmd::DO_JUMP, p1, p2));
            v
        };
        let e = unroll(&with(1.0, -1.0), 1, 1000).unwrap_err();
        assert_eq!((e.item, e.mav_result()), (Some(3), 5));
        assert_eq!(e.to_string(), "item 3: DO_JUMP forever: a plan must end");
        let e = unroll(&with(1.0, 600.0), 1, 1000).unwrap_err();
        assert_eq!((e.item, e.mav_result()), (Some(3), 4));
        assert_eq!(e.to_string(), "item 3: DO_JUMP unrolls past 1000 items");
        let e = unroll(&with(0.0, 1.0), 1, 1000).unwrap_err();
        assert_eq!(e.to_string(), "item 3: DO_JUMP target 0 not in items 1..3");
        assert_eq!(e.mav_result(), 6);
        let e = unroll(&with(1.0, 0.5), 1, 1000).unwrap_err();
        assert_eq!(e.mav_result(), 7);
        // A jump to itself flies nothing more; bounded by its count.
        assert_eq!(
            seqs(&unroll(&with(3.0, 1000.0), 1, 1000).unwrap()),
            vec![1, 2]
        );
        let e = unroll(&with(3.0, 1001.0), 1, 1000).unwrap_err();
        assert_eq!(e.mav_result(), 4);
    }
}
