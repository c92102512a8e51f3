//! `morphlink demo`: the README's main command. The paper mission goes
//! through the real mission protocol to the service, is flown against the
//! lockstep SITL, and leaves a report whose numbers come from the truth.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use morphlink::mission::{cmd, load_mission_file};

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("morphlink-demo-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn repo(p: &str) -> String {
    format!("{}/{p}", env!("CARGO_MANIFEST_DIR"))
}

/// `morphlink demo --out OUT …` run from OUT's parent, a temporary
/// directory (the defaults must not need the repository).
fn demo(out: &Path, extra: &[&str]) -> Output {
    let cwd = out.parent().unwrap();
    std::fs::create_dir_all(cwd).unwrap();
    Command::new(env!("CARGO_BIN_EXE_morphlink"))
        .current_dir(cwd)
        .args(["demo", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n") && b.len() > 10_000)
}

#[test]
fn paper_mission_flown_through_the_service_with_a_report() {
    let out = out_dir("paper");
    // No --mission, out of the repository: the built-in paper mission.
    let mission = repo("mission/paper_corridor.plan");
    let o = demo(&out, &["--seed", "3"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("flew mission/paper_corridor.plan (built in)"),
        "{stdout}"
    );
    let report = out.join("report.html");
    assert!(
        stdout.contains(&format!("report: {}", report.display())),
        "{stdout}"
    );

    // Every waypoint reached, in the mission's order, then landed.
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let waypoints: Vec<u64> = load_mission_file(Path::new(&mission))
        .unwrap()
        .iter()
        .filter(|i| i.command == cmd::NAV_WAYPOINT && i.seq > 0)
        .map(|i| i.seq as u64)
        .collect();
    let reached: Vec<u64> = s["reached"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(reached, waypoints, "{s}");
    let texts: Vec<&str> = s["texts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert_eq!(texts.last(), Some(&"Landed: disarmed"), "{texts:?}");
    // The planning STATUSTEXTs arrive in chunks and are reassembled: the
    // first timing's with the ACK, then the improved one's, before the
    // mission starts (it waits at the start point for it).
    let at = |p: &dyn Fn(&str) -> bool| texts.iter().position(|t| p(t));
    let first = at(&|t| t.starts_with("legs 5, ") && t.ends_with("; improving its timing"));
    let improved = at(&|t| t.starts_with("Timing improved: legs 5, ") && t.ends_with(" ms"));
    let started = at(&|t| t == "Mission started");
    assert!(first < improved && improved < started, "{texts:?}");
    assert!(first.is_some(), "{texts:?}");
    // The improved plan is the full timing's: no longer than issue 13's
    // 14.843 s, shorter than the first.
    let secs = |i: Option<usize>| -> f64 {
        let t = texts[i.unwrap()];
        let after = &t[t.find("legs 5, ").unwrap() + "legs 5, ".len()..];
        after[..after.find(" s,").unwrap()].parse().unwrap()
    };
    assert!(secs(improved) <= 14.843, "{texts:?}");
    assert!(secs(improved) < secs(first) - 1.0, "{texts:?}");

    // Judged on the SITL's truth, with the seed's sensor noise.
    let f = &s["figures"];
    assert!(f["max_xy_error_m"].as_f64().unwrap() <= 0.02, "{f}");
    // The service flies the plan as `sim` does (0.6 mm): positions at the
    // control rate from the FC's estimator (7–13 mm on 50 Hz raw readings).
    assert!(f["max_xy_error_m"].as_f64().unwrap() <= 0.002, "{f}");
    assert!(f["min_clearance_m"].as_f64().unwrap() >= 0.0, "{f}");
    assert!(f["min_arm_m"].as_f64().unwrap() < 0.12, "{f}");
    assert_eq!(f["u_violations"]["count"].as_u64(), Some(0), "{f}");
    assert_eq!(f["du_violations"]["count"].as_u64(), Some(0), "{f}");
    assert_eq!(f["fallbacks"].as_u64(), Some(0), "{f}");
    assert!(f["mission_s"].as_f64().unwrap() > 14.0, "{f}");

    // The page: the summary table and every plot it shows, beside the logs.
    let html = std::fs::read_to_string(&report).unwrap();
    assert!(html.contains("<h2>Summary</h2>") && html.contains("max xy error"));
    let imgs: Vec<&str> = html
        .split("<img src=\"")
        .skip(1)
        .map(|s| &s[..s.find('"').unwrap()])
        .collect();
    assert_eq!(imgs.len(), 5, "{imgs:?}");
    for img in imgs {
        assert!(is_png(&out.join(img)), "{img}");
    }
    for f in ["flight.csv", "truth.csv", "summary.json"] {
        assert!(html.contains(&format!("href=\"{f}\"")), "{f}");
    }
    // The tlog: 8-byte big-endian µs timestamp, then a MAVLink 2 frame.
    let tlog = std::fs::read(out.join("flight.tlog")).unwrap();
    assert!(tlog.len() > 100_000);
    let t_us = u64::from_be_bytes(tlog[..8].try_into().unwrap());
    assert!(t_us > 1_600_000_000_000_000, "{t_us}");
    assert_eq!(tlog[8], 0xFD);
}

#[test]
fn a_sideways_burst_before_the_corridor_settles_and_the_mission_completes() {
    // One run of `examples/serve_burst_sweep.rs`: 0.3 m across the
    // corridor as the vehicle comes within 0.5 m of its entrance.
    let out = out_dir("burst");
    let o = demo(&out, &["--seed", "2", "--side-burst", "0.3"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let f = &s["figures"];
    assert_eq!(s["reached"].as_array().unwrap().len(), 5, "{s}");
    assert_eq!(f["failures"].as_array().unwrap().len(), 0, "{f}");
    let b = &f["burst"];
    assert!(b["max_late_pp_m"].as_f64().unwrap() > 0.0, "{b}");
    assert_eq!(b["limit_cycle"], false, "{b}");
    // Back within 0.02 m and quiet for 3 s, within issue 10's 3 s of the
    // burst. With the governor's resume stepped this run settled in
    // 3.18–3.41 s and the bound was 4 s; with it ramped
    // (`resume_clock_jerk`) ten runs settled in 2.279–2.287 s.
    assert!(b["settled_after_s"].as_f64().unwrap() <= 3.0, "{b}");
    assert!(f["min_clearance_m"].as_f64().unwrap() >= 0.0, "{f}");
    assert!(stdout.contains("burst at "), "{stdout}");
}

#[test]
fn attitude_mode_through_the_service_settles_after_a_sideways_burst() {
    // The FC's own attitude loop (MPC_MODE 1, from the service's parameter
    // file): the service's position model carries that loop's cascade
    // (`fc_loop`), which `control_flight` checks in one process; this is the
    // same through serve, the SITL's FC and MAVLink.
    let out = out_dir("attitude_burst");
    std::fs::create_dir_all(&out).unwrap();
    let params = out.join("params.toml");
    std::fs::write(&params, "MPC_MODE = 1\n").unwrap();
    let p = params.to_str().unwrap();
    let o = demo(&out, &["--seed", "2", "--side-burst", "0.3", "--params", p]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let texts: Vec<&str> = s["texts"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|t| t.as_str())
        .collect();
    assert!(
        texts.iter().any(|t| t.contains("Offboard (attitude)")),
        "{texts:?}"
    );
    let f = &s["figures"];
    assert_eq!(s["reached"].as_array().unwrap().len(), 5, "{s}");
    assert_eq!(f["failures"].as_array().unwrap().len(), 0, "{f}");
    let b = &f["burst"];
    assert_eq!(b["limit_cycle"], false, "{b}");
    // Measured 2.15 s (Direct, the same seed: 2.21 s).
    assert!(b["settled_after_s"].as_f64().unwrap() <= 3.0, "{b}");
    assert!(f["min_clearance_m"].as_f64().unwrap() >= 0.0, "{f}");
}

#[test]
fn a_mission_that_cannot_be_flown_is_refused_before_anything_starts() {
    let out = out_dir("narrow");
    let o = demo(&out, &["--mission", &repo("mission/too_narrow.plan")]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("item 3") && err.contains("corridor"), "{err}");
    assert!(!out.join("report.html").exists());

    let o = demo(&out, &["--noise", "NaN"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--noise"));
    let o = demo(&out, &["--side-burst", "0"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--side-burst"));
}
