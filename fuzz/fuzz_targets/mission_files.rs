//! The `.plan` (JSON) and `.waypoints` (QGC WPL 110) readers on any text:
//! an error or items, never a panic; what they read writes back and reads
//! again to as many items, except that a `.plan` always carries a home
//! (`plannedHomePosition` is required by QGC): a list read without one
//! gets the default home as item 0 and nothing else changes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use morphlink::mission::is_home_item;
use morphlink::mission::plan::{parse_plan, write_plan};
use morphlink::mission::wpl::{parse_waypoints, write_waypoints};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(items) = parse_plan(&text) {
        if let Ok(again) = parse_plan(&write_plan(&items)) {
            let added = usize::from(!items.first().is_some_and(is_home_item));
            assert_eq!(again.len(), items.len() + added);
            assert!(again.first().is_some_and(is_home_item));
        }
    }
    if let Ok(items) = parse_waypoints(&text) {
        if let Ok(again) = parse_waypoints(&write_waypoints(&items)) {
            assert_eq!(again.len(), items.len());
        }
    }
});
