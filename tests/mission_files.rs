//! The mission files shipped in `mission/`: they parse, mean what they say,
//! and `.plan` / `.waypoints` of one scenario are the same items.

use morphlink::mission::{
    self, cmd, frame, load_mission_file, Ending, GeoPoint, LocalProjection, Mission, MissionItem,
    MissionLimits,
};
use morphlink::planner::{self, PlannerConfig, StartState};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// How far a shipped global file may put a point from the geometry it
/// stands for, m: lat/lon are written to MISSION_ITEM_INT's 1e-7°, which
/// is 1.1 cm of latitude (and 0.75 cm of longitude here), so half of it.
const ROUNDING: f64 = 0.0068;

fn near(a: Vector3<f64>, b: Vector3<f64>) -> bool {
    (a - b).norm() <= ROUNDING
}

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
    assert!(
        near(m.start, p[0]),
        "take-off to 1 m puts the vehicle at P0"
    );
    assert_eq!(m.legs.len(), 5);
    for (leg, want) in m.legs.iter().zip([p[1], p[2], p[3], p[4], p[0]]) {
        assert!(near(leg.to, want), "{} vs {want}", leg.to);
    }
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
    // Item 15 (the one with yaw NaN) lands where it was placed.
    let global: Vec<_> = m.legs.iter().filter(|l| l.item == 15).collect();
    assert_eq!(global.len(), 1);
    assert!(
        near(global[0].to, Vector3::new(-12.0, 4.0, -2.5)),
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
    assert!(
        near(m.legs.last().unwrap().to, m.start),
        "it closes the loop"
    );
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

/// Every shipped mission is in the frame ground stations edit, draw and
/// upload: MAV_FRAME_GLOBAL_RELATIVE_ALT about the SITL's default home,
/// with a home item, lat/lon at MISSION_ITEM_INT's resolution.
#[test]
fn every_shipped_mission_is_global_about_the_default_home() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("mission");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if mission::FileFormat::from_path(&path).is_none() {
            continue;
        }
        n += 1;
        let name = path.display();
        let items = load_mission_file(&path).unwrap();
        assert_eq!(
            mission::home_of(&items),
            Some(GeoPoint::DEFAULT_HOME),
            "{name}"
        );
        for it in &items[1..] {
            let positional = matches!(
                it.command,
                cmd::NAV_WAYPOINT | cmd::NAV_TAKEOFF | cmd::NAV_LAND
            );
            assert!(
                !positional || it.frame == frame::GLOBAL_RELATIVE_ALT,
                "{name} item {}: frame {}",
                it.seq,
                it.frame
            );
            assert_ne!(it.frame, frame::LOCAL_NED, "{name} item {}", it.seq);
        }
        // Written as the wire carries them: an upload is the file.
        let wire: Vec<MissionItem> = items
            .iter()
            .map(|it| MissionItem::from_item_int(&it.to_item_int().unwrap()))
            .collect();
        let (a, b) = (
            Mission::from_items(&items, &limits()),
            Mission::from_items(&wire, &limits()),
        );
        match (a, b) {
            (Ok(a), Ok(b)) => {
                for (x, y) in a.legs.iter().zip(&b.legs) {
                    assert!((x.to - y.to).norm() < 1e-6, "{name} item {}", x.item);
                }
            }
            (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string(), "{name}"),
            (a, b) => panic!("{name}: file {a:?}, wire {b:?}"),
        }
    }
    assert!(n >= 8, "{n} mission files");
}

/// The paper scenario as it was shipped before, in MAV_FRAME_LOCAL_NED
/// (x/y metres; ×1e4 on MISSION_ITEM_INT): local missions keep working.
fn local_paper() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/paper_corridor_local_ned.plan")
}

#[test]
fn the_global_paper_file_plans_as_the_local_one_did() {
    let local_items = load_mission_file(&local_paper()).unwrap();
    assert!(local_items[1..]
        .iter()
        .all(|i| i.frame != frame::GLOBAL_RELATIVE_ALT));
    // Local frame on the wire: x/y are metres·1e4 (MAVLink common.xml).
    let w = local_items[2].to_item_int().unwrap();
    assert_eq!((w.frame, w.x, w.y), (frame::LOCAL_NED, 75_000, 50_000));
    let local = Mission::from_items(&local_items, &limits()).unwrap();
    let global = load("paper_corridor.plan");
    check_paper_geometry(&local);
    assert_eq!(local.legs.len(), global.legs.len());
    let v = morphlink::vehicle::Vehicle::paper();
    // The reference search: its optimum is flat, so the files' rounding
    // moves it little. The fast line search takes discrete steps and
    // can stop one step apart on a leg for a millimetre's move (0.16 s
    // on leg 3 here), which is not what this test is about.
    let cfg = PlannerConfig {
        timing: morphlink::planner::TimingMethod::Search,
        ..PlannerConfig::default()
    };
    let plan = |m: &Mission| {
        planner::plan(
            &v,
            &StartState::hover(m.start, v.arm.nominal),
            &m.legs,
            &cfg,
        )
        .unwrap()
    };
    let (a, b) = (plan(&local), plan(&global));
    // The automatic timing's optimum is flat: the rounding moves a leg
    // boundary by up to 0.08 s and the whole plan by 0.03 s (of 14.8 s).
    for (x, y) in a.legs.iter().zip(&b.legs) {
        assert!(
            (x.t_end - y.t_end).abs() < 0.1,
            "leg {}: ends at {} vs {}",
            x.item,
            x.t_end,
            y.t_end
        );
    }
    assert!(
        (a.duration() - b.duration()).abs() < 0.05,
        "{} vs {}",
        a.duration(),
        b.duration()
    );
    let corridor = |p: &planner::Plan| {
        let l = p.legs.iter().find(|l| l.corridor.is_some()).unwrap();
        let mid = 0.5 * (l.t_start + l.t_end);
        (p.trajectory.arm(mid), p.min_clearance().unwrap())
    };
    let ((arm_a, clear_a), (arm_b, clear_b)) = (corridor(&a), corridor(&b));
    assert!((arm_a - arm_b).abs() < 0.002, "arm {arm_a} vs {arm_b}");
    assert!(
        (clear_a - clear_b).abs() < 0.003,
        "clearance {clear_a} vs {clear_b}"
    );
    assert!(clear_b >= 0.0);
}

#[test]
fn the_built_in_paper_mission_is_the_shipped_file() {
    let file = load_mission_file(&file("paper_corridor.plan")).unwrap();
    assert!(same_items(&mission::paper_corridor(), &file));
}
