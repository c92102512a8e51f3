//! The mission files shipped in `mission/`: they parse, mean what they say,
//! and `.plan` / `.waypoints` of one scenario are the same items.

use morphlink::mission::{
    self, cmd, frame, load_mission_file, Ending, GeoPoint, LocalProjection, Mission, MissionItem,
    MissionLimits,
};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

fn file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("mission")
        .join(name)
}

fn limits() -> MissionLimits {
    MissionLimits::for_vehicle(&morphlink::vehicle::Vehicle::paper())
}

fn load(name: &str) -> Mission {
    Mission::load(&file(name), &limits()).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Paper §4.1.1 (x, y, z up) → NED: north = y, east = x, down = −(z + 1).
fn paper(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(y, x, -(z + 1.0))
}

fn same_items(a: &[MissionItem], b: &[MissionItem]) -> bool {
    let f = |x: f64, y: f64| x == y || (x.is_nan() && y.is_nan());
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| {
            (p.seq, p.frame, p.command, p.current, p.autocontinue)
                == (q.seq, q.frame, q.command, q.current, q.autocontinue)
                && p.params.iter().zip(&q.params).all(|(x, y)| f(*x, *y))
                && f(p.x, q.x)
                && f(p.y, q.y)
                && f(p.z, q.z)
        })
}

fn check_paper_geometry(m: &Mission) {
    let p = [
        paper(0.0, 0.0, 0.0),
        paper(5.0, 7.5, 0.8),
        paper(14.0, 4.5, 2.3),
        paper(10.0, 5.0, 4.0),
        paper(4.5, 6.0, 4.5),
    ];
    assert_eq!(m.home, GeoPoint::DEFAULT_HOME);
    assert_eq!(m.takeoff.map(|t| t.1), Some(1.0));
    assert_eq!(m.start, p[0], "take-off to 1 m puts the vehicle at P0");
    assert_eq!(m.legs.len(), 5);
    let ends: Vec<_> = m.legs.iter().map(|l| l.to).collect();
    assert_eq!(ends, vec![p[1], p[2], p[3], p[4], p[0]]);
    for (i, leg) in m.legs.iter().enumerate() {
        if i == 2 {
            let c = leg.corridor.expect("corridor on leg P2→P3");
            assert_eq!(
                (c.half_width, c.physical_half_width, c.samples),
                (0.15, 0.20, 5)
            );
        } else {
            assert_eq!(leg.corridor, None, "leg {i}");
        }
        assert_eq!(
            (leg.yaw, leg.hold, leg.arm_at_end, leg.speed),
            (Some(0.0), 0.0, None, None)
        );
    }
    assert!(matches!(m.ending, Ending::Land { .. }));
}

#[test]
fn paper_corridor_2s_is_the_papers_scenario_with_2_s_legs() {
    for name in ["paper_corridor_2s.plan", "paper_corridor_2s.waypoints"] {
        let m = load(name);
        check_paper_geometry(&m);
        assert!(m.legs.iter().all(|l| l.duration == Some(2.0)), "{name}");
        let total: f64 = m.legs.iter().filter_map(|l| l.duration).sum();
        assert_eq!(total, 10.0, "the paper returns to P0 at t = 10 s");
    }
}

#[test]
fn paper_corridor_is_the_same_geometry_with_automatic_timing() {
    for name in ["paper_corridor.plan", "paper_corridor.waypoints"] {
        let m = load(name);
        check_paper_geometry(&m);
        assert!(m.legs.iter().all(|l| l.duration.is_none()), "{name}");
    }
    let a = load("paper_corridor.plan");
    let b = load("paper_corridor_2s.plan");
    let ends = |m: &Mission| m.legs.iter().map(|l| l.to).collect::<Vec<_>>();
    assert_eq!(ends(&a), ends(&b));
}

#[test]
fn plan_and_waypoints_of_a_scenario_are_identical_items() {
    for name in ["paper_corridor", "paper_corridor_2s", "long_corridors"] {
        let plan = load_mission_file(&file(&format!("{name}.plan"))).unwrap();
        let wpl = load_mission_file(&file(&format!("{name}.waypoints"))).unwrap();
        assert!(same_items(&plan, &wpl), "{name}:\n{plan:#?}\n{wpl:#?}");
        assert!(mission::is_home_item(&plan[0]));
    }
}

#[test]
fn long_corridors_exercises_every_item_kind() {
    let m = load("long_corridors.plan");
    assert!(m.legs.len() >= 10, "{} legs", m.legs.len());
    let widths: Vec<f64> = m
        .legs
        .iter()
        .filter_map(|l| l.corridor)
        .map(|c| c.half_width)
        .collect();
    assert_eq!(widths, vec![0.25, 0.15, 0.13, 0.2, 0.12]);
    // The one waypoint in MAV_FRAME_GLOBAL_RELATIVE_ALT lands where it was placed.
    let global: Vec<_> = m
        .legs
        .iter()
        .filter(|l| m.items[usize::from(l.item)].frame == frame::GLOBAL_RELATIVE_ALT)
        .collect();
    assert_eq!(global.len(), 1);
    assert!(
        (global[0].to - Vector3::new(-12.0, 4.0, -2.5)).norm() < 1e-3,
        "{}",
        global[0].to
    );
    assert_eq!(global[0].yaw, None);
    // DO_CHANGE_SPEED holds from its leg on; arm length and duration apply once.
    let first_speed = m.legs.iter().position(|l| l.speed == Some(2.0)).unwrap();
    assert!(m.legs[first_speed..].iter().all(|l| l.speed == Some(2.0)));
    assert!(m.legs[..first_speed].iter().all(|l| l.speed.is_none()));
    assert_eq!(
        m.legs
            .iter()
            .filter_map(|l| l.arm_at_end)
            .collect::<Vec<_>>(),
        vec![0.18]
    );
    assert_eq!(
        m.legs.iter().filter_map(|l| l.duration).collect::<Vec<_>>(),
        vec![8.0]
    );
    assert_eq!(m.legs.last().unwrap().to, m.start, "it closes the loop");
    assert!(matches!(m.ending, Ending::Land { .. }));
}

#[test]
fn too_narrow_is_refused_naming_its_corridor() {
    let e = Mission::load(&file("too_narrow.plan"), &limits()).unwrap_err();
    assert_eq!(e.item, Some(3));
    assert_eq!(e.mav_result(), 6); // MAV_MISSION_INVALID_PARAM1
    assert_eq!(e.to_string(), "item 3: corridor 0.08 m <= min arm 0.11 m");
    let items = load_mission_file(&file("too_narrow.plan")).unwrap();
    assert_eq!(items[3].command, cmd::CORRIDOR);
}

#[test]
fn every_plan_file_is_a_qgc_plan() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("mission");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("plan") {
            continue;
        }
        n += 1;
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let name = path.display();
        assert_eq!(v["fileType"], "Plan", "{name}");
        assert_eq!(v["version"], 1, "{name}");
        assert!(v["groundStation"].is_string(), "{name}");
        assert_eq!(v["geoFence"]["polygons"], serde_json::json!([]), "{name}");
        assert_eq!(v["geoFence"]["circles"], serde_json::json!([]), "{name}");
        assert_eq!(v["rallyPoints"]["points"], serde_json::json!([]), "{name}");
        assert_eq!(v["mission"]["version"], 2, "{name}");
        assert_eq!(
            v["mission"]["plannedHomePosition"].as_array().map(Vec::len),
            Some(3),
            "{name}"
        );
        for (i, it) in v["mission"]["items"].as_array().unwrap().iter().enumerate() {
            assert_eq!(it["type"], "SimpleItem", "{name} item {i}");
            assert_eq!(it["doJumpId"], i + 1, "{name} item {i}");
            assert_eq!(
                it["params"].as_array().map(Vec::len),
                Some(7),
                "{name} item {i}"
            );
            assert!(
                it["autoContinue"].is_boolean() && it["command"].is_u64() && it["frame"].is_u64()
            );
        }
    }
    assert!(n >= 4, "{n} plan files");
}

#[test]
fn files_survive_our_writers() {
    let tmp = std::env::temp_dir().join(format!("morphlink-mission-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    for name in [
        "paper_corridor.plan",
        "paper_corridor_2s.waypoints",
        "long_corridors.plan",
    ] {
        let items = load_mission_file(&file(name)).unwrap();
        for out in ["copy.plan", "copy.waypoints"] {
            let p = tmp.join(out);
            mission::save_mission_file(&p, &items).unwrap();
            assert!(
                same_items(&items, &load_mission_file(&p).unwrap()),
                "{name} → {out}"
            );
        }
        // No extension: the content decides.
        let p = tmp.join("noext");
        std::fs::copy(file(name), &p).unwrap();
        assert!(
            same_items(&items, &load_mission_file(&p).unwrap()),
            "{name} sniffed"
        );
    }
    std::fs::remove_dir_all(&tmp).ok();
}

#[test]
fn paper_files_survive_the_mavlink_int_encoding() {
    // What an upload over MISSION_ITEM_INT delivers plans the same legs.
    let items = load_mission_file(&file("paper_corridor.plan")).unwrap();
    let wire: Vec<MissionItem> = items
        .iter()
        .map(|it| MissionItem::from_item_int(&it.to_item_int().unwrap()))
        .collect();
    let a = Mission::from_items(&items, &limits()).unwrap();
    let b = Mission::from_items(&wire, &limits()).unwrap();
    assert_eq!(a.legs.len(), b.legs.len());
    for (x, y) in a.legs.iter().zip(&b.legs) {
        assert!((x.to - y.to).norm() < 1e-6);
    }
    let c = b.legs[2].corridor.unwrap();
    assert!((c.half_width - 0.15).abs() < 1e-7 && (c.physical_half_width - 0.2).abs() < 1e-7);
    // Home went through as degE7.
    let h = b.home;
    let p = LocalProjection::new(GeoPoint::DEFAULT_HOME);
    assert!(p.to_ned(&h).norm() < 0.02);
}
