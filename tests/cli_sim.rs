//! `morphlink sim` on the paper scenario (automatic timing, paper noise,
//! fixed seed): the closed loop's results as a user reads them.

use std::path::{Path, PathBuf};
use std::process::Command;

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("morphlink-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Run `morphlink sim` on the paper mission: (exited 0, stdout + stderr,
/// summary.json), the summary written whatever the outcome.
fn sim_outcome(out: &Path, extra: &[&str]) -> (bool, String, serde_json::Value) {
    let mission = format!("{}/mission/paper_corridor.plan", env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(env!("CARGO_BIN_EXE_morphlink"))
        .args(["sim", &mission, "--seed", "7", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        text.contains("xy error") && text.contains("QP fallbacks"),
        "{text}"
    );
    let summary =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    (o.status.success(), text, summary)
}

/// A flight that must go well: exit 0, no failure reported.
fn sim(out: &Path, extra: &[&str]) -> serde_json::Value {
    let (ok, text, s) = sim_outcome(out, extra);
    assert!(ok, "{text}");
    assert!(text.contains("outcome         ok"), "{text}");
    assert_eq!(s["flight"]["failures"].as_array().map(|a| a.len()), Some(0));
    s
}

#[test]
fn direct_mode_tracks_the_paper_plan_within_the_papers_figures() {
    let out = out_dir("direct");
    let qp = out.join("mpc-qp.json");
    let s = sim(&out, &["--export-mpc-qp", qp.to_str().unwrap()]);
    let f = &s["flight"];
    assert!(f["max_xy_error_m"].as_f64().unwrap() <= 0.02, "{f}");
    assert_eq!(f["u_violations"]["count"].as_u64(), Some(0), "{f}");
    assert_eq!(f["du_violations"]["count"].as_u64(), Some(0), "{f}");
    assert!(f["min_clearance_m"].as_f64().unwrap() >= 0.0, "{f}");
    assert_eq!(f["fallbacks"].as_u64(), Some(0));
    for png in [
        "position.png",
        "inputs.png",
        "input_rates.png",
        "attitude.png",
        "torques.png",
    ] {
        assert!(
            std::fs::metadata(out.join(png))
                .map(|m| m.len() > 1000)
                .unwrap_or(false),
            "{png}"
        );
    }
    // flight.csv: INTERFACES.md names, references with _ref, rows ≤ 10 ms apart.
    let text = std::fs::read_to_string(out.join("flight.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    for c in [
        "t", "x", "y", "z", "vx", "roll", "pitch", "yaw", "arm", "w1", "w4", "x_ref", "arm_ref",
    ] {
        assert!(header.contains(&c), "column {c}");
    }
    let t: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(t.windows(2).all(|w| w[1] - w[0] <= 0.010 + 1e-9));
    // The exported MPC step is a well-formed problem whose x is feasible.
    let q: morphlink::qp_json::QpJson =
        serde_json::from_str(&std::fs::read_to_string(&qp).unwrap()).unwrap();
    assert_eq!(q.x.len(), q.n);
    assert!(q.max_violation(&q.x) < 1e-8);
}

#[test]
fn a_paper_burst_at_3s_is_recovered_within_half_a_second() {
    let s = sim(&out_dir("burst"), &["--disturbance", "0.1@3"]);
    let f = &s["flight"];
    let rec = f["disturbance_recovery_s"]
        .as_f64()
        .expect("recovery measured");
    assert!(rec <= 0.5, "recovered in {rec} s");
    assert_eq!(f["u_violations"]["count"].as_u64(), Some(0), "{f}");
    assert_eq!(f["du_violations"]["count"].as_u64(), Some(0), "{f}");
    assert!(f["min_clearance_m"].as_f64().unwrap() >= 0.0);
}

#[test]
fn a_malformed_disturbance_is_refused() {
    let mission = format!("{}/mission/paper_corridor.plan", env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(env!("CARGO_BIN_EXE_morphlink"))
        .args(["sim", &mission, "--disturbance", "lots", "--out"])
        .arg(out_dir("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("AMP@T"));
}

/// A burst of 3× the paper's 0.1 m, up, just before the
/// corridor (the CLI's bursts are vertical): the reference governor holds
/// the plan's clock, the corridor is kept and the mission completes later;
/// `--no-governor` flies on time; `--noise-model state` is accepted.
#[test]
fn the_governor_holds_the_plan_before_the_corridor_after_a_burst() {
    let plan = sim(&out_dir("gov-probe"), &["--noise", "0"]);
    let corridor = plan["legs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|l| !l["corridor"].is_null())
        .expect("a corridor leg")
        .clone();
    let t_start = corridor["t_start"].as_f64().unwrap();
    let burst = format!("0.3@{:.3}", t_start - 0.2);
    let f = &sim(&out_dir("gov"), &["--disturbance", &burst])["flight"];
    assert_eq!(f["completed"].as_bool(), Some(true), "{f}");
    assert!(f["plan_delay_s"].as_f64().unwrap() > 0.5, "{f}");
    assert!(f["min_clearance_m"].as_f64().unwrap() >= 0.0, "{f}");
    assert_eq!(f["u_violations"]["count"].as_u64(), Some(0), "{f}");
    assert_eq!(f["du_violations"]["count"].as_u64(), Some(0), "{f}");
    // Without the governor the burst carries the vehicle through the wall:
    // reported as a wall strike, exit non-zero.
    let (ok, text, s) = sim_outcome(
        &out_dir("nogov"),
        &["--disturbance", &burst, "--no-governor"],
    );
    let f = &s["flight"];
    assert_eq!(f["plan_delay_s"].as_f64(), Some(0.0), "{f}");
    assert!(!ok && text.contains("WALL STRIKE"), "{text}");
    assert_eq!(f["failures"][0]["kind"], "wall_strike", "{f}");
    let f = &sim(
        &out_dir("state"),
        &["--noise-model", "state", "--noise", "0.001"],
    )["flight"];
    assert_eq!(
        f["max_attitude_error_rad"].as_f64(),
        f["max_attitude_error_reported_rad"].as_f64(),
        "{f}"
    );
}

/// Issue 10 item 7: a crash into the ground is a failure, said on the
/// terminal, in summary.json, and in the exit status; the plant keeps the
/// crashed vehicle down (the flight ends at the impact, not "completed").
/// The case: twelve times the seed's noise as process noise (the true
/// state displaced by up to ±6 cm and ±0.06 rad every 4 ms), which no
/// controller flies through: it strikes the ground at 2.9 m/s in 0.9 s.
/// Ten times was the case until the plan of issue 13's timing (14.03 s)
/// and the observer about the plan (issue 10): then it tumbled at 19.8 s
/// instead, a failure still, but no ground contact. The cases before it, a 1.0 m and then a 2.0 m sideways
/// burst at 3 s without the governor, now complete (the tilt bounded by
/// the thrust attitude priority leaves; then, branch settle, the jumps kept
/// out of the position increments and the error clamp); if this one ever
/// survives, the test must move to a case that still fails.
#[test]
fn a_crash_into_the_ground_is_reported_as_a_failure() {
    let (ok, text, s) = sim_outcome(
        &out_dir("crash"),
        &["--noise", "0.12", "--noise-model", "state"],
    );
    let f = &s["flight"];
    assert!(!ok, "{text}");
    assert!(
        text.contains("GROUND CONTACT") && text.contains("the flight FAILED"),
        "{text}"
    );
    let contact = f["failures"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["kind"] == "ground_contact")
        .unwrap_or_else(|| panic!("{f}"));
    assert!(contact["speed_m_s"].as_f64().unwrap() > 1.0, "{contact}");
    assert_eq!(contact["crashed"].as_bool(), Some(true));
    assert_eq!(f["completed"].as_bool(), Some(false));
}

/// Issue 10 item 2, the case that tumbled 24 of 24 times on the seed's
/// controller (0.4–1.0 m bursts up at 6.3 s, short arm, Direct mode): with
/// attitude priority it completes, no tumble, no failure, settled.
#[test]
fn bursts_at_the_short_arm_no_longer_tumble() {
    for burst in ["0.4@6.3", "1.0@6.3"] {
        let f = &sim(
            &out_dir(&format!("short-{burst}")),
            &["--disturbance", burst],
        )["flight"];
        assert!(f["max_tilt_rad"].as_f64().unwrap() < 0.8, "{burst}: {f}");
        assert!(
            f["disturbance_recovery_s"].as_f64().unwrap() < 3.0,
            "{burst}: {f}"
        );
        assert_eq!(f["u_violations"]["count"].as_u64(), Some(0), "{f}");
        assert_eq!(f["du_violations"]["count"].as_u64(), Some(0), "{f}");
    }
}

/// INTERFACES.md §1's off-nominal options: a sideways burst (across the
/// leg, horizontal) shows in xy and not in z, and is recovered; a plant
/// vehicle other than the controller's (k_F −10 %) is flown and absorbed.
#[test]
fn sideways_bursts_and_a_perturbed_plant_vehicle_fly() {
    let f = &sim(&out_dir("side"), &["--disturbance", "0.1@3:side"])["flight"];
    assert!(f["max_xy_error_m"].as_f64().unwrap() >= 0.095, "{f}");
    assert!(f["max_z_error_m"].as_f64().unwrap() < 0.03, "{f}");
    assert!(f["disturbance_recovery_s"].as_f64().unwrap() <= 1.0, "{f}");
    let kf = format!(
        "{}/mission/perturbed/kf_minus10.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let f = &sim(&out_dir("kf"), &["--plant-vehicle", &kf])["flight"];
    assert!(f["max_xy_error_m"].as_f64().unwrap() <= 0.02, "{f}");
    assert_eq!(f["u_violations"]["count"].as_u64(), Some(0), "{f}");
    assert!(f["min_clearance_m"].as_f64().unwrap() >= 0.0, "{f}");
    let mission = format!("{}/mission/paper_corridor.plan", env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(env!("CARGO_BIN_EXE_morphlink"))
        .args(["sim", &mission, "--plant-vehicle", "/nonexistent/v.toml"])
        .arg("--out")
        .arg(out_dir("nofile"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("/nonexistent/v.toml"),
        "{err}"
    );
}
