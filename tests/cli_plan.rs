//! `morphlink plan` as a user runs it: files written, numbers in them, and
//! refusals with their reasons.

use std::path::{Path, PathBuf};
use std::process::Command;

fn morphlink() -> Command {
    Command::new(env!("CARGO_BIN_EXE_morphlink"))
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("morphlink-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn mission(name: &str) -> String {
    format!("{}/mission/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn paper_2s_with_ignore_dynamics_writes_every_result() {
    let out = out_dir("2s");
    let qp = out.join("qp.json");
    let o = morphlink()
        .args([
            "plan",
            &mission("paper_corridor_2s.plan"),
            "--ignore-dynamics",
            "--out",
        ])
        .arg(&out)
        .arg("--export-qp")
        .arg(&qp)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("planned 5 legs, 10.00 s"), "{stdout}");
    assert!(
        stdout.contains("VIOLATION"),
        "the 2 s timing breaks the tilt bound: {stdout}"
    );
    for f in [
        "trajectory.csv",
        "summary.json",
        "path.png",
        "path_3d.png",
        "arm.png",
        "corridor.png",
    ] {
        let p = out.join(f);
        assert!(
            std::fs::metadata(&p)
                .map(|m| m.len() > 500)
                .unwrap_or(false),
            "{f} missing"
        );
    }

    // trajectory.csv: INTERFACES.md §2 names, rows at least every 10 ms.
    let text = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for c in [
        "t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "arm", "w1", "w2", "w3", "w4",
    ] {
        assert!(header.contains(&c), "column {c} missing from {header:?}");
    }
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let dt_max = rows
        .windows(2)
        .map(|w| w[1][0] - w[0][0])
        .fold(0.0, f64::max);
    assert!(dt_max <= 0.010 + 1e-12, "rows {dt_max} s apart");
    let at = |t: f64| {
        rows.iter()
            .min_by(|a, b| (a[0] - t).abs().total_cmp(&(b[0] - t).abs()))
            .unwrap()
    };
    // Seed Fig. 5: 0.18 → about 0.157 at 2 s → 0.11 by 4 s.
    assert!((at(0.0)[col("arm")] - 0.18).abs() < 1e-9);
    assert!(
        (at(2.0)[col("arm")] - 0.157).abs() < 0.01,
        "arm at 2 s {}",
        at(2.0)[col("arm")]
    );
    assert!(
        (at(4.0)[col("arm")] - 0.111).abs() < 0.005,
        "arm at 4 s {}",
        at(4.0)[col("arm")]
    );
    // The plan starts in hover at the take-off point P0 lifted 1 m.
    assert!((at(0.0)[col("z")] + 1.0).abs() < 1e-9);

    // summary.json: the contract's fields, in the CSV's time base.
    let s = read_json(&out.join("summary.json"));
    let legs = s["legs"].as_array().unwrap();
    assert_eq!(legs.len(), 5);
    assert_eq!(legs[0]["t_start"].as_f64().unwrap(), 0.0);
    assert!((legs[4]["t_end"].as_f64().unwrap() - 10.0).abs() < 1e-9);
    assert!(legs[2]["corridor"]["half_width"].as_f64().unwrap() == 0.15);
    assert!(legs[2]["corridor"]["physical_half_width"].as_f64().unwrap() == 0.20);
    assert!(legs[0]["corridor"].is_null());
    assert!(s["plan_time_ms"].as_f64().unwrap() > 0.0);
    let clearance = s["min_clearance_m"].as_f64().unwrap();
    assert!(
        (0.05 - 1e-9..0.2).contains(&clearance),
        "clearance {clearance}"
    );

    // The exported QP is the one solved: its x satisfies its constraints.
    let q: morphlink::qp_json::QpJson =
        serde_json::from_str(&std::fs::read_to_string(&qp).unwrap()).unwrap();
    assert_eq!(q.x.len(), q.n);
    assert_eq!(q.cones.zero + q.cones.nonneg, q.m);
    assert_eq!(q.b.len(), q.m);
    assert!(
        q.max_violation(&q.x) < 1e-6,
        "violation {}",
        q.max_violation(&q.x)
    );
}

#[test]
fn paper_2s_is_refused_with_the_tilt_reason() {
    let out = out_dir("2s-refused");
    let o = morphlink()
        .args(["plan", &mission("paper_corridor_2s.plan"), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("tilt") && err.contains("36.0° limit") && err.contains("leg"),
        "{err}"
    );
}

#[test]
fn too_narrow_corridor_is_refused_naming_its_item() {
    let o = morphlink()
        .args(["plan", &mission("too_narrow.plan"), "--out"])
        .arg(out_dir("narrow"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("item 3") && err.contains("corridor"), "{err}");
}

#[test]
fn paper_corridor_with_automatic_timing_keeps_every_limit() {
    let out = out_dir("auto");
    let o = morphlink()
        .args(["plan", &mission("paper_corridor.plan"), "--json", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        s["violations"].as_array().unwrap().is_empty(),
        "{}",
        s["violations"]
    );
    let total = s["total_time_s"].as_f64().unwrap();
    // Uniformly stretched legs first fit near 3.1 s each: the allocation must beat 15.5 s.
    assert!(total < 15.5, "total {total}");
    let tilt = &s["limits"]["max_tilt_rad"];
    assert!(tilt["value"].as_f64().unwrap() <= tilt["bound"].as_f64().unwrap());
    assert!(s["corridors"][0]["violations"].as_u64().unwrap() == 0);
    assert!(s["min_clearance_m"].as_f64().unwrap() >= 0.0);
}

#[test]
fn bad_paths_and_files_give_errors_not_panics() {
    let o = morphlink()
        .args(["plan", "/nonexistent/m.plan"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("morphlink:"));
    let dir = out_dir("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.plan");
    std::fs::write(&bad, "{ not json").unwrap();
    let o = morphlink().arg("plan").arg(&bad).output().unwrap();
    assert!(!o.status.success());
    assert!(!String::from_utf8_lossy(&o.stderr).contains("panicked"));
    let o = morphlink()
        .args([
            "plan",
            &mission("paper_corridor.plan"),
            "--vehicle",
            "/nonexistent.toml",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("vehicle"));
}

#[test]
fn timing_option_selects_the_search_or_the_first_timing_and_refuses_unknown_methods() {
    let run = |timing: &str| {
        let out = out_dir(&format!("timing-{timing}"));
        let o = morphlink()
            .args([
                "plan",
                &mission("paper_corridor.plan"),
                "--json",
                "--timing",
            ])
            .arg(timing)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        (
            s["total_time_s"].as_f64().unwrap(),
            s["qp_solves"].as_u64().unwrap(),
        )
    };
    let (fast, fast_solves) = run("fast");
    let (search, search_solves) = run("search");
    assert!(fast <= search * 1.02, "fast {fast} s, search {search} s");
    assert!(
        fast_solves < search_solves,
        "{fast_solves} vs {search_solves}"
    );
    // The first clean timing: fewer solves, never shorter to fly.
    let (first, first_solves) = run("first");
    assert!(first >= fast, "first {first} s, fast {fast} s");
    assert!(
        first_solves < fast_solves,
        "{first_solves} vs {fast_solves}"
    );
    let o = morphlink()
        .args(["plan", &mission("paper_corridor.plan"), "--timing", "guess"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("expected fast, search or first"), "{err}");
}
