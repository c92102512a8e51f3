//! Unit tests of readers, writers, home conventions, frames and validation.

use super::*;
use proptest::prelude::*;

const NAN: f64 = f64::NAN;

/// (frame, command, [p1..p4, x, y, z]) → items numbered from 0.
fn items(spec: &[(u8, u16, [f64; 7])]) -> Vec<MissionItem> {
    spec.iter()
        .enumerate()
        .map(|(i, &(frame, command, p))| MissionItem {
            seq: i as u16,
            frame,
            command,
            current: i == 0,
            autocontinue: true,
            params: [p[0], p[1], p[2], p[3]],
            x: p[4],
            y: p[5],
            z: p[6],
        })
        .collect()
}

fn home() -> (u8, u16, [f64; 7]) {
    let h = GeoPoint::DEFAULT_HOME;
    (
        frame::GLOBAL,
        cmd::NAV_WAYPOINT,
        [0.0, 0.0, 0.0, 0.0, h.lat, h.lon, h.alt],
    )
}
fn takeoff(alt: f64) -> (u8, u16, [f64; 7]) {
    (
        frame::LOCAL_NED,
        cmd::NAV_TAKEOFF,
        [0.0, 0.0, 0.0, NAN, 0.0, 0.0, -alt],
    )
}
fn wp(n: f64, e: f64, d: f64) -> (u8, u16, [f64; 7]) {
    (
        frame::LOCAL_NED,
        cmd::NAV_WAYPOINT,
        [0.0, 0.0, 0.0, NAN, n, e, d],
    )
}
fn gwp(frame: u8, lat: f64, lon: f64, alt: f64) -> (u8, u16, [f64; 7]) {
    (
        frame,
        cmd::NAV_WAYPOINT,
        [0.0, 0.0, 0.0, NAN, lat, lon, alt],
    )
}
fn user(command: u16, p1: f64, p2: f64, p3: f64) -> (u8, u16, [f64; 7]) {
    (frame::MISSION, command, [p1, p2, p3, 0.0, 0.0, 0.0, 0.0])
}
fn corridor(d: f64, big_d: f64, h: f64) -> (u8, u16, [f64; 7]) {
    user(cmd::CORRIDOR, d, big_d, h)
}
fn land() -> (u8, u16, [f64; 7]) {
    (
        frame::LOCAL_NED,
        cmd::NAV_LAND,
        [0.0, 0.0, 0.0, NAN, NAN, NAN, 0.0],
    )
}

/// Items equal, NaN equal to NaN (the formats carry NaN as "unused").
fn same(a: &[MissionItem], b: &[MissionItem]) -> bool {
    let f = |x: f64, y: f64| x == y || (x.is_nan() && y.is_nan());
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| {
            p.seq == q.seq
                && p.frame == q.frame
                && p.command == q.command
                && p.current == q.current
                && p.autocontinue == q.autocontinue
                && p.params.iter().zip(&q.params).all(|(x, y)| f(*x, *y))
                && f(p.x, q.x)
                && f(p.y, q.y)
                && f(p.z, q.z)
        })
}

fn limits() -> MissionLimits {
    MissionLimits::default()
}

fn build(spec: &[(u8, u16, [f64; 7])]) -> Result<Mission, MissionError> {
    Mission::from_items(&items(spec), &limits())
}

/// The refusal of `spec`: its item, MAV_MISSION_RESULT and text, which
/// must fit a STATUSTEXT.
fn refusal(spec: &[(u8, u16, [f64; 7])]) -> (Option<u16>, u8, String) {
    let e = build(spec).expect_err("mission must be refused");
    let text = e.to_string();
    assert!(text.len() <= 50, "too long for STATUSTEXT: {text:?}");
    assert_eq!(e.short(), text);
    (e.item, e.mav_result(), text)
}

fn sample() -> Vec<MissionItem> {
    let mut v = items(&[
        home(),
        takeoff(1.5),
        user(cmd::LEG_DURATION, 2.5, 0.0, 0.0),
        wp(1.0, 2.0, -3.0),
        corridor(0.15, 0.2, 5.0),
        gwp(frame::GLOBAL_RELATIVE_ALT, 47.3978, 8.5457, 4.25),
        user(cmd::ARM_LENGTH, NAN, 0.0, 0.0),
        gwp(frame::GLOBAL_INT, 47.39781, 8.54561, 492.125),
        land(),
    ]);
    v[3].params = [1.25, 0.5, 0.0, std::f64::consts::FRAC_PI_4];
    v[6].autocontinue = false;
    v
}

// ---------------------------------------------------------------- formats

#[test]
fn plan_round_trip_is_exact() {
    let v = sample();
    let text = write_plan(&v);
    assert!(text.contains("null"), "NaN must be written as null");
    let back = parse_plan(&text).unwrap();
    assert!(same(&v, &back), "{v:#?}\n{back:#?}");
}

#[test]
fn waypoints_round_trip_is_exact() {
    let v = sample();
    let text = write_waypoints(&v);
    assert!(text.starts_with("QGC WPL 110\n0\t1\t0\t16\t"));
    assert!(text.contains("\tnan\t"));
    let back = parse_waypoints(&text).unwrap();
    assert!(same(&v, &back));
}

#[test]
fn plan_and_waypoints_carry_the_same_items() {
    let v = sample();
    let via_wpl = parse_waypoints(&write_waypoints(&parse_plan(&write_plan(&v)).unwrap())).unwrap();
    assert!(same(&v, &via_wpl));
}

#[test]
fn writers_give_a_homeless_list_the_default_home() {
    let v = items(&[takeoff(1.0), wp(5.0, 0.0, -1.0)]);
    for back in [
        parse_plan(&write_plan(&v)).unwrap(),
        parse_waypoints(&write_waypoints(&v)).unwrap(),
    ] {
        assert_eq!(back.len(), 3);
        assert_eq!(home_of(&back), Some(GeoPoint::DEFAULT_HOME));
        assert_eq!(back[1].command, cmd::NAV_TAKEOFF);
        assert_eq!((back[1].seq, back[2].seq), (1, 2));
    }
    let other = GeoPoint {
        lat: 1.0,
        lon: 2.0,
        alt: 3.0,
    };
    let with = with_home_item(&v, other);
    assert_eq!(home_of(&with), Some(other));
    assert!(with[0].current && !with[1].current);
    // A list that has a home keeps it.
    assert!(same(&with_home_item(&with, GeoPoint::DEFAULT_HOME), &with));
}

#[test]
fn plan_reader_refuses_what_is_not_a_plan() {
    let good = write_plan(&sample());
    let e = parse_plan(&good.replace("\"Plan\"", "\"Fence\"")).unwrap_err();
    assert!(e.to_string().contains("fileType"), "{e}");
    assert_eq!(e.mav_result(), 1);

    let e = parse_plan(&good.replacen("\"SimpleItem\"", "\"ComplexItem\"", 1)).unwrap_err();
    assert!(
        e.to_string().contains("mission.items[0]") && e.to_string().contains("ComplexItem"),
        "{e}"
    );

    let e = parse_plan("{\n \"fileType\": \"Plan\",\n \"mission\": {\"items\": [}\n}").unwrap_err();
    assert!(
        matches!(e.kind, MissionErrorKind::Format { line: Some(3), .. }),
        "{e:?}"
    );

    let six = r#"{"fileType":"Plan","mission":{"items":[{"type":"SimpleItem","command":16,"frame":1,"autoContinue":true,"params":[0,0,0,0,1,2]}]}}"#;
    let e = parse_plan(six).unwrap_err();
    assert!(e.to_string().contains("6 params, expected 7"), "{e}");

    let no_cmd = r#"{"fileType":"Plan","mission":{"items":[{"type":"SimpleItem","frame":1,"params":[0,0,0,0,1,2,3]}]}}"#;
    assert!(parse_plan(no_cmd)
        .unwrap_err()
        .to_string()
        .contains("command"));

    let bad_home = r#"{"fileType":"Plan","mission":{"items":[],"plannedHomePosition":[47.0,8.0]}}"#;
    assert!(parse_plan(bad_home)
        .unwrap_err()
        .to_string()
        .contains("plannedHomePosition"));
    // A null coordinate is NaN, refused by the interpretation naming item 0.
    let null_home =
        r#"{"fileType":"Plan","mission":{"items":[],"plannedHomePosition":[47.0,null,3]}}"#;
    let v = parse_plan(null_home).unwrap();
    assert!(is_home_item(&v[0]) && v[0].y.is_nan());
    let e = Mission::from_items(&v, &limits()).unwrap_err();
    assert_eq!((e.item, e.mav_result()), (Some(0), 11));
}

/// The fuzzer's finding (fuzz/findings/): a `.plan` read without a home
/// writes back with the default one (QGC requires `plannedHomePosition`),
/// so it reads again one item longer, the home first and the rest as read.
#[test]
fn a_plan_without_home_writes_back_with_the_default_home_and_the_same_items() {
    let text = include_str!("../../fuzz/findings/mission_files-plan-roundtrip-5-to-6-items.plan");
    let items = parse_plan(text).unwrap();
    assert_eq!(items.len(), 5);
    assert!(!is_home_item(&items[0]));
    let again = parse_plan(&write_plan(&items)).unwrap();
    assert_eq!(again.len(), 6);
    assert!(is_home_item(&again[0]));
    let home = &again[0];
    let d = GeoPoint::DEFAULT_HOME;
    assert_eq!((home.x, home.y, home.z), (d.lat, d.lon, d.alt));
    for (a, b) in items.iter().zip(&again[1..]) {
        assert_eq!(
            (a.command, a.frame, a.x, a.y, a.z),
            (b.command, b.frame, b.x, b.y, b.z)
        );
    }
}

#[test]
fn plan_without_planned_home_has_no_home_item() {
    let t = r#"{"fileType":"Plan","mission":{"items":[{"type":"SimpleItem","command":22,"frame":3,"autoContinue":true,"params":[0,0,0,null,0,0,5]}]}}"#;
    let v = parse_plan(t).unwrap();
    assert_eq!(v.len(), 1);
    assert_eq!((v[0].seq, v[0].command, v[0].z), (0, 22, 5.0));
    assert!(v[0].params[3].is_nan() && v[0].current);
}

#[test]
fn waypoints_reader_is_strict_about_structure_lenient_about_spacing() {
    let ok = "QGC WPL 110\r\n0 1 0 16 0 0 0 0 47.1 8.2 400 1\r\n\r\n1  0  1  16  0 0 0 NaN 1 2 -3 1\n2\t0\t1\t16\t0\t0\t0\t-nan\t1\t3\t-inf\t1\n";
    let v = parse_waypoints(ok).unwrap();
    assert_eq!(v.len(), 3);
    assert!(v[1].params[3].is_nan() && v[2].params[3].is_nan());
    assert_eq!(v[2].z, f64::NEG_INFINITY);
    assert_eq!((v[1].x, v[1].y, v[1].z), (1.0, 2.0, -3.0));

    let cases = [
        ("QGC WPL 120\n", "line 1: header"),
        ("", "line 1: empty file"),
        (
            "QGC WPL 110\n0 1 0 16 0 0 0 0 1 2 3\n",
            "line 2: 11 fields, expected 12",
        ),
        (
            "QGC WPL 110\n1 1 0 16 0 0 0 0 1 2 3 1\n",
            "line 2: seq 1, expected 0",
        ),
        (
            "QGC WPL 110\n0 1 0 16 0 0 zero 0 1 2 3 1\n",
            "line 2: param3 \"zero\" is not a number",
        ),
        (
            "QGC WPL 110\n0 2 0 16 0 0 0 0 1 2 3 1\n",
            "line 2: current \"2\" must be 0 or 1",
        ),
        (
            "QGC WPL 110\n0 1 0 70000 0 0 0 0 1 2 3 1\n",
            "line 2: command \"70000\" is not valid",
        ),
    ];
    for (text, want) in cases {
        let e = parse_waypoints(text).unwrap_err();
        assert!(e.to_string().starts_with(want), "{text:?}: {e}");
        assert_eq!(e.item, None);
    }
}

#[test]
fn format_is_chosen_by_extension_then_content() {
    use std::path::Path;
    assert_eq!(
        FileFormat::from_path(Path::new("a/b.PLAN")),
        Some(FileFormat::Plan)
    );
    assert_eq!(
        FileFormat::from_path(Path::new("x.waypoints")),
        Some(FileFormat::Waypoints)
    );
    assert_eq!(
        FileFormat::from_path(Path::new("x.txt")),
        Some(FileFormat::Waypoints)
    );
    assert_eq!(FileFormat::from_path(Path::new("x")), None);
    assert_eq!(FileFormat::sniff("  {\"fileType\""), Some(FileFormat::Plan));
    assert_eq!(
        FileFormat::sniff("\u{feff}QGC WPL 110\n"),
        Some(FileFormat::Waypoints)
    );
    assert_eq!(FileFormat::sniff("hello"), None);
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let e = load_mission_file(std::path::Path::new("/nonexistent/m.plan")).unwrap_err();
    assert!(matches!(e.kind, MissionErrorKind::Io { .. }));
    assert!(e.to_string().starts_with("/nonexistent/m.plan: "), "{e}");
}

// ------------------------------------------------------------ home, frames

#[test]
fn item_0_global_waypoint_is_home_and_not_flown() {
    let h = GeoPoint {
        lat: 10.0,
        lon: 20.0,
        alt: 30.0,
    };
    let mut spec = vec![
        (
            frame::GLOBAL,
            cmd::NAV_WAYPOINT,
            [0.0, 0.0, 0.0, 0.0, h.lat, h.lon, h.alt],
        ),
        takeoff(2.0),
        wp(3.0, 0.0, -2.0),
    ];
    let m = build(&spec).unwrap();
    assert_eq!(m.home, h);
    assert_eq!(m.legs.len(), 1);
    assert_eq!(m.legs[0].item, 2);
    assert_eq!(m.items.len(), 3, "the home item is kept as it came");

    // No home item: the given home, else the default.
    spec.remove(0);
    let m = build(&spec).unwrap();
    assert_eq!(m.home, GeoPoint::DEFAULT_HOME);
    let m = Mission::from_items_with_home(&items(&spec), h, &limits()).unwrap();
    assert_eq!(m.home, h);

    // Item 0 waypoint in another frame is flown, not home.
    let m = build(&[
        gwp(frame::GLOBAL_RELATIVE_ALT, 47.3978, 8.5456, 5.0),
        wp(0.0, 5.0, -5.0),
    ])
    .unwrap();
    assert_eq!(m.home, GeoPoint::DEFAULT_HOME);
    assert_eq!(m.legs.len(), 2);
}

#[test]
fn home_item_with_bad_coordinates_is_refused() {
    let mut h = home();
    h.2[4] = 91.0;
    assert_eq!(
        refusal(&[h, wp(1.0, 0.0, -1.0)]),
        (Some(0), 10, "item 0: lat 91 outside +-90".into())
    );
    h.2[4] = NAN;
    assert_eq!(refusal(&[h, wp(1.0, 0.0, -1.0)]).1, 10);
}

#[test]
fn global_frames_convert_about_home() {
    let h = GeoPoint::DEFAULT_HOME;
    let dlat = (100.0 / geo::EARTH_RADIUS).to_degrees();
    let dlon = (100.0 / (geo::EARTH_RADIUS * h.lat.to_radians().cos())).to_degrees();
    let m = build(&[
        home(),
        takeoff(5.0),
        gwp(frame::GLOBAL_RELATIVE_ALT, h.lat + dlat, h.lon, 5.0),
        gwp(
            frame::GLOBAL_RELATIVE_ALT_INT,
            h.lat + dlat,
            h.lon + dlon,
            6.0,
        ),
        gwp(frame::GLOBAL, h.lat, h.lon + dlon, h.alt + 7.0),
        gwp(frame::GLOBAL_INT, h.lat, h.lon, h.alt + 8.0),
    ])
    .unwrap();
    let to: Vec<_> = m.legs.iter().map(|l| l.to).collect();
    assert!(
        (to[0] - Vector3::new(100.0, 0.0, -5.0)).norm() < 1e-6,
        "{}",
        to[0]
    );
    assert!(
        (to[1] - Vector3::new(100.0, 100.0, -6.0)).norm() < 0.01,
        "{}",
        to[1]
    );
    assert!(
        (to[2] - Vector3::new(0.0, 100.0, -7.0)).norm() < 0.01,
        "{}",
        to[2]
    );
    assert!(
        (to[3] - Vector3::new(0.0, 0.0, -8.0)).norm() < 1e-9,
        "{}",
        to[3]
    );
}

#[test]
fn local_global_local_round_trip_through_a_mission_is_below_a_millimetre() {
    let p = LocalProjection::new(GeoPoint::DEFAULT_HOME);
    let points = [
        Vector3::new(-12.0, 4.0, -2.5),
        Vector3::new(700.0, -650.0, -30.0),
    ];
    let spec: Vec<_> = std::iter::once(home())
        .chain(points.iter().map(|n| {
            let g = p.to_geo(n);
            gwp(frame::GLOBAL, g.lat, g.lon, g.alt)
        }))
        .collect();
    let m = build(&spec).unwrap();
    for (leg, want) in m.legs.iter().zip(&points) {
        assert!((leg.to - want).norm() < 1e-3, "{} vs {want}", leg.to);
    }
}

#[test]
fn first_waypoint_beyond_a_km_is_refused() {
    let (item, code, text) = refusal(&[home(), takeoff(2.0), wp(900.0, 600.0, -2.0)]);
    assert_eq!((item, code), (Some(2), 5));
    assert_eq!(text, "item 2: 1st wp 1081.665 m from home > 1000 m");
    // Later waypoints may be farther (as PX4's MIS_DIST_1WP).
    assert!(build(&[
        home(),
        takeoff(2.0),
        wp(900.0, 0.0, -2.0),
        wp(900.0, 600.0, -2.0)
    ])
    .is_ok());
    // ... within MAX_RANGE of home.
    assert_eq!(
        refusal(&[
            home(),
            takeoff(2.0),
            wp(900.0, 0.0, -2.0),
            wp(900.0, 1e6, -2.0)
        ]),
        (
            Some(3),
            5,
            "item 3: 1000000.405 m from home > 10000 m".into()
        )
    );
    assert_eq!(refusal(&[takeoff(2e4), wp(1.0, 0.0, -2.0)]).0, Some(0));
}

// -------------------------------------------------------- interpretation

#[test]
fn morphing_items_apply_to_the_next_leg_only() {
    let m = build(&[
        home(),
        takeoff(1.0),
        user(cmd::LEG_DURATION, 3.0, 0.0, 0.0),
        wp(5.0, 0.0, -1.0),
        user(cmd::DO_CHANGE_SPEED, 1.0, 2.5, -1.0),
        corridor(0.15, 0.0, 0.0),
        user(cmd::ARM_LENGTH, 0.12, 0.0, 0.0),
        wp(10.0, 0.0, -1.0),
        user(cmd::DO_CHANGE_SPEED, 1.0, -1.0, -1.0),
        user(cmd::LEG_DURATION, 0.0, 0.0, 0.0),
        user(cmd::ARM_LENGTH, 0.0, 0.0, 0.0),
        wp(10.0, 5.0, -1.0),
        (frame::LOCAL_NED, cmd::NAV_RETURN_TO_LAUNCH, [0.0; 7]),
    ])
    .unwrap();
    assert_eq!(m.takeoff, Some((1, 1.0)));
    assert_eq!(m.start, Vector3::new(0.0, 0.0, -1.0));
    assert_eq!(m.legs.len(), 3);
    assert_eq!(
        m.points(),
        vec![
            Vector3::new(0.0, 0.0, -1.0),
            Vector3::new(5.0, 0.0, -1.0),
            Vector3::new(10.0, 0.0, -1.0),
            Vector3::new(10.0, 5.0, -1.0)
        ]
    );
    let [a, b, c] = [m.legs[0], m.legs[1], m.legs[2]];
    assert_eq!(
        (a.item, a.duration, a.corridor, a.speed, a.arm_at_end),
        (3, Some(3.0), None, None, None)
    );
    assert_eq!(b.item, 7);
    assert_eq!(
        b.corridor,
        Some(Corridor {
            half_width: 0.15,
            physical_half_width: 0.15,
            samples: 0
        })
    );
    assert_eq!(
        (b.duration, b.speed, b.arm_at_end),
        (None, Some(2.5), Some(0.12))
    );
    // Speed stays in force; -1 is "no change"; zero duration and arm are automatic/free.
    assert_eq!(
        (c.corridor, c.duration, c.speed, c.arm_at_end),
        (None, None, Some(2.5), None)
    );
    assert_eq!(m.ending, Ending::ReturnToLaunch { item: 12 });
}

#[test]
fn waypoint_hold_and_yaw() {
    let mut w = wp(5.0, 0.0, -1.0);
    w.2[0] = 2.0;
    w.2[3] = 1.5;
    let m = build(&[takeoff(1.0), w, wp(6.0, 0.0, -1.0)]).unwrap();
    assert_eq!((m.legs[0].hold, m.legs[0].yaw), (2.0, Some(1.5)));
    assert_eq!((m.legs[1].hold, m.legs[1].yaw), (0.0, None));
    assert_eq!(m.ending, Ending::Hover);
}

#[test]
fn land_ends_below_the_last_waypoint_or_flies_to_its_own_point() {
    let m = build(&[takeoff(1.0), wp(5.0, 0.0, -2.0), land()]).unwrap();
    assert_eq!(m.legs.len(), 1);
    assert_eq!(m.ending, Ending::Land { item: 2 });
    let mut l = land();
    l.2[4] = 5.0;
    l.2[5] = 3.0;
    let m = build(&[takeoff(1.0), wp(5.0, 0.0, -2.0), l]).unwrap();
    assert_eq!(m.legs.len(), 2);
    assert_eq!(
        (m.legs[1].item, m.legs[1].to),
        (2, Vector3::new(5.0, 3.0, -2.0))
    );
}

#[test]
fn mission_without_takeoff_starts_at_home_until_told_otherwise() {
    let m = build(&[wp(5.0, 0.0, -2.0), wp(5.0, 5.0, -2.0)]).unwrap();
    assert_eq!((m.takeoff, m.start), (None, Vector3::zeros()));
    let m2 = m.clone().starting_at(Vector3::new(0.0, 0.0, -2.0)).unwrap();
    assert_eq!(m2.start, Vector3::new(0.0, 0.0, -2.0));
    let e = m.starting_at(Vector3::new(5.0, 0.0, -2.0)).unwrap_err();
    assert_eq!((e.item, e.mav_result()), (Some(0), 5));
}

#[test]
fn limits_come_from_the_vehicle() {
    let v = morphlink_vehicle::Vehicle::paper();
    let l = MissionLimits::for_vehicle(&v);
    assert_eq!((l.arm_min, l.arm_max), (0.11, 0.18));
    assert_eq!(l.max_items, 1000);
    assert_eq!(l.max_first_waypoint_distance, 1000.0);
    assert_eq!(MissionLimits::from(&v), l);
}

// -------------------------------------------------------------- refusals

#[test]
fn corridor_refusals() {
    let base = |c| {
        vec![
            home(),
            takeoff(1.0),
            wp(5.0, 0.0, -1.0),
            c,
            wp(10.0, 0.0, -1.0),
        ]
    };
    assert_eq!(
        refusal(&base(corridor(0.08, 0.12, 0.0))),
        (
            Some(3),
            6,
            "item 3: corridor 0.08 m <= min arm 0.11 m".into()
        )
    );
    assert_eq!(refusal(&base(corridor(0.11, 0.0, 0.0))).1, 6);
    assert_eq!(
        refusal(&base(corridor(0.15, 0.1, 0.0))),
        (Some(3), 7, "item 3: D 0.1 m < corridor 0.15 m".into())
    );
    assert_eq!(
        refusal(&base(corridor(0.15, 0.2, 2.5))),
        (Some(3), 8, "item 3: corridor samples 2.5 invalid".into())
    );
    assert_eq!(refusal(&base(corridor(0.15, 0.2, -1.0))).1, 8);
    assert_eq!(refusal(&base(corridor(0.15, 0.2, 1001.0))).1, 8);
    assert_eq!(
        refusal(&base(corridor(NAN, 0.2, 0.0))),
        (Some(3), 6, "item 3: param1 is NaN".into())
    );
    assert_eq!(
        refusal(&base(corridor(0.15, f64::INFINITY, 0.0))),
        (Some(3), 7, "item 3: param2 is inf".into())
    );
}

#[test]
fn arm_refusals() {
    let base = |a| vec![takeoff(1.0), a, wp(5.0, 0.0, -1.0)];
    assert_eq!(
        refusal(&base(user(cmd::ARM_LENGTH, 0.2, 0.0, 0.0))),
        (Some(1), 6, "item 1: arm 0.2 m outside [0.11, 0.18]".into())
    );
    assert_eq!(refusal(&base(user(cmd::ARM_LENGTH, 0.1, 0.0, 0.0))).1, 6);
    assert_eq!(
        refusal(&base(user(cmd::ARM_LENGTH, f64::NEG_INFINITY, 0.0, 0.0))).2,
        "item 1: param1 is -inf"
    );
    // An arm wider than the corridor at either end of the corridor leg.
    assert_eq!(
        refusal(&[
            takeoff(1.0),
            corridor(0.15, 0.2, 0.0),
            user(cmd::ARM_LENGTH, 0.16, 0.0, 0.0),
            wp(5.0, 0.0, -1.0),
        ]),
        (Some(2), 6, "item 2: arm 0.16 m > corridor 0.15 m".into())
    );
    assert_eq!(
        refusal(&[
            takeoff(1.0),
            user(cmd::ARM_LENGTH, 0.17, 0.0, 0.0),
            wp(5.0, 0.0, -1.0),
            corridor(0.15, 0.2, 0.0),
            wp(10.0, 0.0, -1.0),
        ]),
        (Some(3), 6, "item 3: arm 0.17 m > corridor 0.15 m".into())
    );
}

#[test]
fn number_refusals_name_the_parameter() {
    let mut w = wp(5.0, 0.0, -1.0);
    w.2[4] = NAN;
    assert_eq!(
        refusal(&[takeoff(1.0), w]),
        (Some(1), 10, "item 1: x is NaN".into())
    );
    let mut w = wp(5.0, 0.0, -1.0);
    w.2[6] = f64::INFINITY;
    assert_eq!(
        refusal(&[takeoff(1.0), w]),
        (Some(1), 12, "item 1: z is inf".into())
    );
    let mut w = wp(5.0, 0.0, -1.0);
    w.2[3] = f64::INFINITY;
    assert_eq!(
        refusal(&[takeoff(1.0), w]),
        (Some(1), 9, "item 1: param4 is inf".into())
    );
    let mut w = wp(5.0, 0.0, -1.0);
    w.2[0] = -1.0;
    assert_eq!(
        refusal(&[takeoff(1.0), w]),
        (Some(1), 6, "item 1: hold -1 s < 0".into())
    );
    assert_eq!(
        refusal(&[
            takeoff(1.0),
            gwp(frame::GLOBAL_RELATIVE_ALT, 47.0, 181.0, 5.0)
        ]),
        (Some(1), 11, "item 1: lon 181 outside +-180".into())
    );
    assert_eq!(
        refusal(&[
            takeoff(1.0),
            user(cmd::LEG_DURATION, -2.0, 0.0, 0.0),
            wp(5.0, 0.0, -1.0)
        ]),
        (Some(1), 6, "item 1: leg duration -2 s < 0".into())
    );
    assert_eq!(
        refusal(&[
            takeoff(1.0),
            user(cmd::DO_CHANGE_SPEED, 1.0, 0.0, -1.0),
            wp(5.0, 0.0, -1.0)
        ]),
        (Some(1), 7, "item 1: speed 0 m/s <= 0".into())
    );
    assert_eq!(
        refusal(&[takeoff(0.0), wp(5.0, 0.0, -1.0)]),
        (Some(0), 12, "item 0: takeoff alt 0 m <= 0".into())
    );
}

#[test]
fn command_frame_and_geometry_refusals() {
    assert_eq!(
        refusal(&[
            takeoff(1.0),
            (frame::LOCAL_NED, 999, [0.0; 7]),
            wp(5.0, 0.0, -1.0)
        ]),
        (Some(1), 3, "item 1: command 999 unsupported".into())
    );
    let mut w = wp(5.0, 0.0, -1.0);
    w.0 = 4; // LOCAL_ENU
    assert_eq!(
        refusal(&[takeoff(1.0), w]),
        (Some(1), 2, "item 1: frame 4 unsupported for cmd 16".into())
    );
    // Non-positional commands may come in any frame (QGC: MAV_FRAME_MISSION).
    let mut c = corridor(0.15, 0.2, 0.0);
    c.0 = frame::GLOBAL_RELATIVE_ALT;
    assert!(build(&[takeoff(1.0), c, wp(5.0, 0.0, -1.0)]).is_ok());
    assert_eq!(
        refusal(&[takeoff(1.0), wp(5.0, 0.0, -1.0), wp(5.0, 0.0, -1.0)]),
        (Some(2), 5, "item 2: zero-length leg".into())
    );
    assert_eq!(
        refusal(&[takeoff(1.0), wp(0.0, 0.0, -1.0)]).2,
        "item 1: zero-length leg"
    );
}

#[test]
fn sequence_refusals() {
    assert_eq!(
        refusal(&[takeoff(1.0), corridor(0.15, 0.2, 0.0)]),
        (
            Some(1),
            13,
            "item 1: corridor not followed by waypoint".into()
        )
    );
    assert_eq!(
        refusal(&[
            takeoff(1.0),
            wp(5.0, 0.0, -1.0),
            user(cmd::LEG_DURATION, 2.0, 0.0, 0.0),
            land()
        ]),
        (
            Some(2),
            13,
            "item 2: leg duration not followed by waypoint".into()
        )
    );
    assert_eq!(
        refusal(&[
            takeoff(1.0),
            corridor(0.15, 0.2, 0.0),
            corridor(0.2, 0.2, 0.0),
            wp(5.0, 0.0, -1.0)
        ]),
        (Some(2), 13, "item 2: 2nd corridor for the same leg".into())
    );
    assert_eq!(
        refusal(&[takeoff(1.0), wp(5.0, 0.0, -1.0), land(), wp(6.0, 0.0, -1.0)]),
        (Some(3), 13, "item 3: item after LAND".into())
    );
    assert_eq!(
        refusal(&[wp(5.0, 0.0, -1.0), takeoff(1.0), wp(6.0, 0.0, -1.0)]),
        (Some(1), 13, "item 1: takeoff must come first, once".into())
    );
    let mut v = items(&[takeoff(1.0), wp(5.0, 0.0, -1.0)]);
    v[1].seq = 7;
    let e = Mission::from_items(&v, &limits()).unwrap_err();
    assert_eq!(
        (e.item, e.mav_result(), e.to_string()),
        (Some(7), 13, "item 7: seq 7, expected 1".into())
    );
}

#[test]
fn mission_level_refusals_name_no_item() {
    assert_eq!(refusal(&[]), (None, 5, "mission has no waypoints".into()));
    assert_eq!(
        refusal(&[home(), land()]).2,
        "mission has no waypoints",
        "neither a take-off nor a leg: nothing to fly"
    );
    let spec: Vec<_> = (0..1001).map(|i| wp(i as f64 + 1.0, 0.0, -1.0)).collect();
    assert_eq!(refusal(&spec), (None, 4, "1001 items > max 1000".into()));
    let small = MissionLimits {
        max_items: 2,
        ..limits()
    };
    let e = Mission::from_items(&items(&[takeoff(1.0), wp(1.0, 0.0, -1.0), land()]), &small)
        .unwrap_err();
    assert_eq!(e.mav_result(), 4);
}

#[test]
fn short_cuts_long_texts_to_50_bytes() {
    let e = MissionError::format(Some(12), "x".repeat(80));
    assert!(e.to_string().len() > 50);
    assert_eq!(e.short().len(), 50);
    assert!(e.short().starts_with("line 12: xxx"));
}

// -------------------------------------------------------------- proptest

fn any_item() -> impl Strategy<Value = (u8, u16, [f64; 7])> {
    item_with(prop_oneof![
        4 => -50.0..50.0f64,
        1 => Just(0.0),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => 0.05..0.3f64,
        1 => any::<f64>(),
    ])
}

/// Numbers both formats carry: JSON has no infinity (QGC writes null, read
/// back as NaN), so round trips use finite values and NaN.
fn representable_item() -> impl Strategy<Value = (u8, u16, [f64; 7])> {
    item_with(prop_oneof![
        4 => -50.0..50.0f64,
        1 => Just(f64::NAN),
        1 => -1e300..1e300f64,
        1 => -1e-300..1e-300f64,
    ])
}

fn item_with(
    num: impl Strategy<Value = f64> + Clone,
) -> impl Strategy<Value = (u8, u16, [f64; 7])> {
    let command = prop_oneof![
        Just(cmd::NAV_WAYPOINT),
        Just(cmd::NAV_TAKEOFF),
        Just(cmd::NAV_LAND),
        Just(cmd::NAV_RETURN_TO_LAUNCH),
        Just(cmd::DO_CHANGE_SPEED),
        Just(cmd::CORRIDOR),
        Just(cmd::LEG_DURATION),
        Just(cmd::ARM_LENGTH),
        any::<u16>(),
    ];
    let frame = prop_oneof![
        Just(0u8),
        Just(1u8),
        Just(2u8),
        Just(3u8),
        Just(5u8),
        Just(6u8),
        any::<u8>()
    ];
    (frame, command, proptest::array::uniform7(num))
}

proptest! {
    #[test]
    fn random_item_lists_never_panic(spec in proptest::collection::vec(any_item(), 0..25), shuffle_seq in any::<bool>()) {
        let mut v = items(&spec);
        if shuffle_seq && v.len() > 1 {
            v.swap(0, 1);
        }
        match Mission::from_items(&v, &limits()) {
            Ok(m) => {
                // Something to fly: a leg, or a take-off (a take-off-only
                // mission is a hover at its start).
                prop_assert!(!m.legs.is_empty() || m.takeoff.is_some());
                prop_assert!(m.start.iter().all(|c| c.is_finite()));
                for l in &m.legs {
                    prop_assert!(l.to.iter().all(|c| c.is_finite()));
                }
            }
            Err(e) => {
                let _ = (e.mav_result(), e.short());
                prop_assert!(e.short().len() <= 50);
            }
        }
        for it in &v {
            let _ = it.to_item_int();
            let _ = it.to_item_float();
        }
    }

    #[test]
    fn any_items_round_trip_through_both_formats(spec in proptest::collection::vec(representable_item(), 0..12)) {
        let v = with_home_item(&items(&spec), GeoPoint::DEFAULT_HOME);
        let wpl = parse_waypoints(&write_waypoints(&v)).unwrap();
        prop_assert!(same(&v, &wpl));
        // `.plan` has no `current`; the reader marks item 0.
        let plan = parse_plan(&write_plan(&v)).unwrap();
        // `.plan` has no `current` (the reader marks item 0) and keeps only
        // lat/lon/alt of home.
        let v0: Vec<_> = v.iter().map(|it| MissionItem {
            current: it.seq == 0,
            params: if it.seq == 0 { [0.0; 4] } else { it.params },
            ..*it
        }).collect();
        prop_assert!(same(&v0, &plan));
    }

    #[test]
    fn random_text_never_panics_the_readers(text in "\\PC{0,200}") {
        let _ = parse_waypoints(&format!("QGC WPL 110\n{text}"));
        let _ = parse_plan(&text);
        let _ = parse_plan(&format!("{{\"fileType\":\"Plan\",\"mission\":{{\"items\":[{text}]}}}}"));
    }
}

#[test]
fn takeoff_in_global_frames_is_an_altitude() {
    let h = GeoPoint::DEFAULT_HOME;
    let dlat = (30.0 / geo::EARTH_RADIUS).to_degrees();
    // Relative altitude, lat/lon 0/0 = "here" (PX4): straight up from home.
    let rel = (
        frame::GLOBAL_RELATIVE_ALT,
        cmd::NAV_TAKEOFF,
        [0.0, 0.0, 0.0, NAN, 0.0, 0.0, 5.0],
    );
    let m = build(&[home(), rel, wp(10.0, 0.0, -5.0)]).unwrap();
    assert_eq!(
        (m.takeoff, m.start),
        (Some((1, 5.0)), Vector3::new(0.0, 0.0, -5.0))
    );
    // AMSL altitude with a take-off point of its own, 30 m north.
    let amsl = (
        frame::GLOBAL,
        cmd::NAV_TAKEOFF,
        [0.0, 0.0, 0.0, NAN, h.lat + dlat, h.lon, h.alt + 3.0],
    );
    let m = build(&[home(), amsl, wp(10.0, 0.0, -5.0)]).unwrap();
    assert_eq!(m.takeoff, Some((1, 3.0)));
    assert!(
        (m.start - Vector3::new(30.0, 0.0, -3.0)).norm() < 1e-6,
        "{}",
        m.start
    );
    // AMSL below home is refused naming z.
    let low = (
        frame::GLOBAL_INT,
        cmd::NAV_TAKEOFF,
        [0.0, 0.0, 0.0, NAN, 0.0, 0.0, h.alt - 1.0],
    );
    assert_eq!(refusal(&[home(), low, wp(10.0, 0.0, -5.0)]).1, 12);
}

#[test]
fn local_takeoff_altitude_reads_either_sign() {
    // INTERFACES.md: param7 = altitude. In LOCAL_NED, +1 (altitude) and −1
    // (NED down) both mean one metre up; zero is refused.
    for z in [1.0, -1.0] {
        let v = items(&[
            (
                frame::LOCAL_NED,
                cmd::NAV_TAKEOFF,
                [0.0, 0.0, 0.0, NAN, 0.0, 0.0, z],
            ),
            wp(5.0, 0.0, -1.0),
        ]);
        let m = Mission::from_items(&v, &MissionLimits::default()).unwrap();
        assert_eq!(m.takeoff.map(|t| t.1), Some(1.0));
        assert_eq!(m.start, Vector3::new(0.0, 0.0, -1.0));
    }
    let v = items(&[
        (
            frame::LOCAL_NED,
            cmd::NAV_TAKEOFF,
            [0.0, 0.0, 0.0, NAN, 0.0, 0.0, 0.0],
        ),
        wp(5.0, 0.0, -1.0),
    ]);
    let e = Mission::from_items(&v, &MissionLimits::default()).unwrap_err();
    assert_eq!(e.mav_result(), 12);
}

// ------------------------------------------------ the commands real missions carry

fn cmd_item(command: u16, p: [f64; 4]) -> (u8, u16, [f64; 7]) {
    (
        frame::MISSION,
        command,
        [p[0], p[1], p[2], p[3], 0.0, 0.0, 0.0],
    )
}

#[test]
fn takeoff_only_missions_are_a_takeoff_and_a_hover() {
    let m = build(&[home(), takeoff(2.0)]).unwrap();
    assert_eq!(
        (m.legs.len(), m.start, m.ending),
        (0, Vector3::new(0.0, 0.0, -2.0), Ending::Hover)
    );
    assert_eq!(m.start_hold, 0.0);
    // Take off, hover 30 s (a loiter where it is), land.
    let loiter = (
        frame::GLOBAL_RELATIVE_ALT,
        cmd::NAV_LOITER_TIME,
        [30.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let m = build(&[home(), takeoff(2.0), loiter, land()]).unwrap();
    assert!(m.legs.is_empty());
    assert_eq!(m.start_hold, 30.0);
    assert_eq!(m.ending, Ending::Land { item: 3 });
    let m = build(&[
        home(),
        takeoff(2.0),
        (
            frame::GLOBAL_RELATIVE_ALT,
            cmd::NAV_RETURN_TO_LAUNCH,
            [0.0; 7],
        ),
    ])
    .unwrap();
    assert_eq!(m.ending, Ending::ReturnToLaunch { item: 2 });
}

#[test]
fn loiter_time_is_a_rest_point_at_its_position_or_where_the_vehicle_is() {
    let here = (
        frame::LOCAL_NED,
        cmd::NAV_LOITER_TIME,
        [4.0, 0.0, 0.0, 0.0, NAN, NAN, NAN],
    );
    let there = (
        frame::LOCAL_NED,
        cmd::NAV_LOITER_TIME,
        [2.5, 0.0, 0.0, 0.0, 3.0, 1.0, -2.0],
    );
    let m = build(&[
        home(),
        takeoff(1.0),
        wp(5.0, 0.0, -1.0),
        here,
        there,
        land(),
    ])
    .unwrap();
    assert_eq!(m.legs.len(), 2);
    assert_eq!(
        (m.legs[0].item, m.legs[0].hold),
        (2, 4.0),
        "a rest at the waypoint"
    );
    assert_eq!(
        (m.legs[1].item, m.legs[1].to, m.legs[1].hold),
        (4, Vector3::new(3.0, 1.0, -2.0), 2.5)
    );
    // Morphing items wait for a leg: a rest is not one.
    assert_eq!(
        refusal(&[
            home(),
            takeoff(1.0),
            wp(5.0, 0.0, -1.0),
            corridor(0.15, 0.2, 0.0),
            here,
            wp(9.0, 0.0, -1.0)
        ])
        .2,
        "item 3: corridor not followed by waypoint"
    );
    let mut bad = here;
    bad.2[0] = -1.0;
    assert_eq!(
        refusal(&[home(), takeoff(1.0), bad]),
        (Some(2), 6, "item 2: hold -1 s < 0".into())
    );
}

#[test]
fn change_speed_limits_the_following_legs_up_to_the_vehicles_speed() {
    let l = limits();
    assert!(
        (l.speed_max - 4.5).abs() < 1e-12,
        "paper vehicle: |(3, 3, 1.5)| m/s"
    );
    let m = build(&[
        home(),
        takeoff(1.0),
        wp(5.0, 0.0, -1.0),
        cmd_item(cmd::DO_CHANGE_SPEED, [1.0, 1.5, -1.0, 0.0]),
        wp(9.0, 0.0, -1.0),
        cmd_item(cmd::DO_CHANGE_SPEED, [2.0, 0.5, -1.0, 0.0]),
        wp(9.0, 4.0, -1.0),
    ])
    .unwrap();
    let speeds: Vec<_> = m.legs.iter().map(|l| l.speed).collect();
    assert_eq!(
        speeds,
        vec![None, Some(1.5), Some(1.5)],
        "climb speed (type 2) is not a leg limit"
    );
    assert_eq!(m.warnings.len(), 1);
    assert_eq!(
        m.warnings[0].to_string(),
        "item 5: climb/descent speed ignored"
    );
    assert_eq!(
        refusal(&[
            home(),
            takeoff(1.0),
            cmd_item(cmd::DO_CHANGE_SPEED, [1.0, 6.0, -1.0, 0.0]),
            wp(5.0, 0.0, -1.0)
        ]),
        (Some(2), 7, "item 2: speed 6 m/s > vehicle's 4.5 m/s".into())
    );
}

#[test]
fn servo_actuator_and_yaw_items_are_accepted_with_a_warning() {
    let m = build(&[
        home(),
        takeoff(1.0),
        cmd_item(cmd::DO_SET_SERVO, [9.0, 1900.0, 0.0, 0.0]),
        wp(5.0, 0.0, -1.0),
        cmd_item(cmd::CONDITION_YAW, [90.0, 20.0, 1.0, 0.0]),
        cmd_item(cmd::DO_SET_ACTUATOR, [0.5, NAN, NAN, NAN]),
        wp(9.0, 0.0, -1.0),
    ])
    .unwrap();
    assert_eq!(m.legs.len(), 2);
    let texts: Vec<String> = m.warnings.iter().map(|w| w.to_string()).collect();
    assert_eq!(
        texts,
        vec![
            "item 2: servo/actuator ignored: MPC owns outputs",
            "item 4: yaw cmd ignored: plan keeps heading 0",
            "item 5: servo/actuator ignored: MPC owns outputs",
        ]
    );
    assert!(texts.iter().all(|t| t.len() <= 50));
}

#[test]
fn do_jump_is_unrolled_into_repeated_legs() {
    let m = build(&[
        home(),
        takeoff(1.0),
        wp(5.0, 0.0, -1.0),
        wp(5.0, 5.0, -1.0),
        wp(0.0, 5.0, -1.0),
        cmd_item(cmd::DO_JUMP, [2.0, 2.0, 0.0, 0.0]),
        land(),
    ])
    .unwrap();
    let items: Vec<u16> = m.legs.iter().map(|l| l.item).collect();
    assert_eq!(
        items,
        vec![2, 3, 4, 2, 3, 4, 2, 3, 4],
        "the square flown 1 + 2 times"
    );
    assert_eq!(m.items.len(), 7, "the items as they came");
    let square_jump = |repeat: f64| {
        refusal(&[
            home(),
            takeoff(1.0),
            wp(5.0, 0.0, -1.0),
            wp(5.0, 5.0, -1.0),
            cmd_item(cmd::DO_JUMP, [2.0, repeat, 0.0, 0.0]),
        ])
    };
    assert_eq!(
        square_jump(-1.0),
        (
            Some(4),
            5,
            "item 4: DO_JUMP forever: a plan must end".into()
        )
    );
    assert_eq!(
        square_jump(999.0),
        (Some(4), 4, "item 4: DO_JUMP unrolls past 1000 items".into())
    );
    // Back over the take-off: it would be flown twice.
    assert_eq!(
        refusal(&[
            home(),
            takeoff(1.0),
            wp(5.0, 0.0, -1.0),
            cmd_item(cmd::DO_JUMP, [1.0, 1.0, 0.0, 0.0])
        ])
        .2,
        "item 1: takeoff must come first, once"
    );
}

/// ArduPilot's autotest `copter_mission.txt` in shape (our own numbers,
/// about our home): take-off in the relative frame at home, waypoints with
/// altitude 0 ("keep the altitude"), CONDITION_YAW, LOITER_TIME at the last
/// point (lat/lon 0), a waypoint with a hold, DO_JUMP back, a waypoint at
/// 0/0/0 ("where it is"), RTL.
fn copter_mission_shape() -> Vec<MissionItem> {
    parse_waypoints(include_str!(
        "../../tests/data/copter_mission_shape.waypoints"
    ))
    .unwrap()
}

#[test]
fn a_copter_mission_shaped_like_ardupilots_autotest_is_accepted() {
    let m = Mission::from_items(&copter_mission_shape(), &limits()).unwrap();
    assert_eq!(m.takeoff, Some((1, 5.0)));
    let flown: Vec<u16> = m.legs.iter().map(|l| l.item).collect();
    assert_eq!(
        flown,
        vec![2, 5, 6, 7, 8, 9, 8, 9],
        "items 8, 9 flown twice; 11 is a rest"
    );
    // The file's lat/lon are at the wire's 1e-7°: ≤ 6.7 mm off.
    let close = |a: Vector3<f64>, b: [f64; 3]| (a - Vector3::from(b)).norm() < 0.0068;
    assert!(
        close(m.legs[0].to, [-8.0, -6.0, -5.0]),
        "alt 0 keeps the take-off altitude"
    );
    assert_eq!(m.legs[0].hold, 2.0, "the loiter rests at item 2's point");
    assert!(close(m.legs[1].to, [-12.0, -6.0, -5.0]));
    assert!(close(m.legs[2].to, [-12.0, -3.0, -7.0]));
    assert_eq!(m.legs[2].hold, 1.0);
    assert_eq!(m.ending, Ending::ReturnToLaunch { item: 12 });
    assert_eq!(m.warnings.len(), 1);
    assert_eq!(m.warnings[0].item, 3);
}

#[test]
fn a_qgc_complex_item_is_refused_naming_its_type() {
    let plan = r#"{"fileType": "Plan", "version": 1, "mission": {"version": 2,
        "plannedHomePosition": [47.397742, 8.545594, 488],
        "items": [
            {"type": "SimpleItem", "command": 22, "frame": 3, "doJumpId": 1,
             "params": [0, 0, 0, null, 47.397742, 8.545594, 5]},
            {"type": "ComplexItem", "complexItemType": "survey", "version": 5,
             "polygon": [[47.3978, 8.5456], [47.3979, 8.5456], [47.3979, 8.5457]]}
        ]}}"#;
    let e = parse_plan(plan).unwrap_err();
    assert_eq!(
        e.to_string(),
        "mission.items[1] (item 2): QGC ComplexItem \"survey\" unsupported; \
         this vehicle flies SimpleItems only"
    );
    assert_eq!(e.mav_result(), 1);
}
