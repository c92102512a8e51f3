//! Closed-loop flights of the MPC on the SITL plant (the paper scenario, by
//! hand-built trajectory: the planner is another module's job).

use morphlink::control::OutputMode;
use morphlink::flight::{fly, parse_disturbance, CorridorLeg, FlightConfig, FlightLog};
use morphlink::mission::Corridor;
use morphlink::planner::trajectory::{Segment, Trajectory};
use morphlink::vehicle::Vehicle;
use nalgebra::Vector3;

/// Paper (x, y, z up) → NED with the 1 m lift of INTERFACES.md §2.
fn ned(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(y, x, -(z + 1.0))
}

/// The seed's waypoints P0 → P1 → P2 → P3 → P4 → P0, one rest-to-rest
/// degree-7 Bernstein segment per leg (zero velocity, acceleration and jerk
/// at every waypoint), durations chosen so the peak acceleration stays near
/// 2.5 m/s² (at least 3 s per leg). The arm shrinks 0.18 → 0.11 over the
/// first two legs and stays short through the corridor (P2 → P3).
fn paper_scenario() -> (Trajectory, Vec<CorridorLeg>) {
    let wp = [
        ned(0.0, 0.0, 0.0),
        ned(5.0, 7.5, 0.8),
        ned(14.0, 4.5, 2.3),
        ned(10.0, 5.0, 4.0),
        ned(4.5, 6.0, 4.5),
        ned(0.0, 0.0, 0.0),
    ];
    let arm = [0.18, 0.145, 0.11, 0.11, 0.11, 0.11];
    let ramp = |a: f64, b: f64| -> Vec<f64> { (0..8).map(|i| if i < 4 { a } else { b }).collect() };
    let mut segments = Vec::new();
    let mut legs = Vec::new();
    let mut t0 = 0.0;
    for i in 0..5 {
        let (a, b) = (wp[i], wp[i + 1]);
        // Peak acceleration of this profile is ≈ 7.5·d/T².
        let dur = (7.5 * (b - a).norm() / 2.5).sqrt().max(3.0);
        segments.push(Segment {
            t0,
            duration: dur,
            control: [
                ramp(a.x, b.x),
                ramp(a.y, b.y),
                ramp(a.z, b.z),
                ramp(arm[i], arm[i + 1]),
            ],
        });
        if i == 2 {
            legs.push(CorridorLeg {
                from: a,
                to: b,
                corridor: Corridor {
                    half_width: 0.15,
                    physical_half_width: 0.20,
                    samples: 0,
                },
                t_start: t0,
                t_end: t0 + dur,
            });
        }
        t0 += dur;
    }
    (Trajectory { segments, yaw: 0.0 }, legs)
}

fn run(cfg: FlightConfig) -> FlightLog {
    let v = Vehicle::paper();
    let (tr, legs) = paper_scenario();
    let cfg = FlightConfig { legs, ..cfg };
    let log = fly(&v, &tr, &cfg).expect("flight starts");
    eprintln!("{:#?}", log.summary);
    log
}

#[test]
fn direct_mode_tracks_the_paper_scenario_with_the_paper_noise() {
    let log = run(FlightConfig::default());
    let s = &log.summary;
    assert_eq!(s.mode, OutputMode::Direct);
    assert!(
        s.max_xy_error_m <= 0.02,
        "max xy error {}",
        s.max_xy_error_m
    );
    assert!(s.max_z_error_m <= 0.03, "max z error {}", s.max_z_error_m);
    // The seed's noise read as zero-mean (the default): the true attitude
    // meets the paper's 0.006 rad.
    assert!(
        s.max_attitude_error_rad <= 0.006,
        "attitude error {}",
        s.max_attitude_error_rad
    );
    assert_eq!(s.u_violations.count, 0, "{:?}", s.u_violations);
    assert_eq!(s.du_violations.count, 0, "{:?}", s.du_violations);
    assert_eq!(s.fallbacks, 0);
    let c = s.min_clearance_m.expect("the corridor leg is flown");
    assert!(c > 0.0 && c < 0.09 + 1e-9, "clearance {c}");
    // Undisturbed, the reference governor never touches the plan's clock.
    assert!(s.completed);
    assert_eq!(s.plan_delay_s, 0.0);
    assert!(log
        .rows
        .iter()
        .all(|r| r.plan_t == r.t && r.plan_rate == 1.0));
    // The torque bounds moved with the arm (seed Fig. 7b).
    let first = log.rows.first().unwrap().tau_max[0];
    let last = log.rows.last().unwrap().tau_max[0];
    assert!(
        (last / first - 0.11 / 0.18).abs() < 0.05,
        "{first} → {last}"
    );
    let mut csv = Vec::new();
    log.write_csv(&mut csv).unwrap();
    let text = String::from_utf8(csv).unwrap();
    assert!(text.starts_with("t,x,y,z,vx,vy,vz,roll,pitch,yaw,arm,x_ref"));
    assert_eq!(text.lines().count(), log.rows.len() + 1);
}

#[test]
fn a_burst_at_3s_recovers_within_half_a_second() {
    let cfg = FlightConfig {
        disturbance: Some(parse_disturbance("0.1@3").unwrap()),
        ..FlightConfig::default()
    };
    let log = run(cfg);
    let s = &log.summary;
    let rec = s.disturbance_recovery_s.unwrap();
    assert!(rec <= 0.5, "recovery {rec} s");
    // (0.1 m less the few µm the loop has moved back by the first row.)
    assert!(
        s.max_z_error_m >= 0.099,
        "the burst must show: {}",
        s.max_z_error_m
    );
    assert!(
        s.max_xy_error_m <= 0.03,
        "xy during the burst {}",
        s.max_xy_error_m
    );
    assert_eq!(s.u_violations.count + s.du_violations.count, 0);
    let q = log.position_qp.as_ref().unwrap();
    assert_eq!((q.n, q.m), (9, 36));
    assert!(q.max_violation(&q.x) < 1e-9);
}

#[test]
fn bad_flight_configs_are_errors() {
    let v = Vehicle::paper();
    let (tr, _) = paper_scenario();
    let empty = Trajectory {
        segments: vec![],
        yaw: 0.0,
    };
    assert!(fly(&v, &empty, &FlightConfig::default()).is_err());
    let cfg = FlightConfig {
        noise: -1.0,
        ..FlightConfig::default()
    };
    assert!(fly(&v, &tr, &cfg)
        .unwrap_err()
        .to_string()
        .contains("noise"));
    let mut cfg = FlightConfig::default();
    cfg.control.attitude_rate_hz = 300.0;
    cfg.control.position_rate_hz = 50.0;
    assert!(fly(&v, &tr, &cfg)
        .unwrap_err()
        .to_string()
        .contains("plant steps"));
    assert!(parse_disturbance("0.1").is_err());
    assert!(parse_disturbance("x@3").is_err());
    assert_eq!(parse_disturbance("0.1@3").unwrap().offset, [0.0, 0.0, -0.1]);
    let cfg = FlightConfig {
        governor: Some(morphlink::control::GovernorConfig {
            hold_error_m: 0.01,
            resume_error_m: 0.02,
            ..Default::default()
        }),
        ..FlightConfig::default()
    };
    assert!(fly(&v, &tr, &cfg)
        .unwrap_err()
        .to_string()
        .contains("resume_error_m"));
    let cfg = FlightConfig {
        max_delay_s: f64::NAN,
        ..FlightConfig::default()
    };
    assert!(fly(&v, &tr, &cfg)
        .unwrap_err()
        .to_string()
        .contains("max_delay_s"));
}

/// Attitude mode: the position MPC's attitude target and thrust go to the
/// SITL's fixed-arm FC attitude controller. It used to diverge (xy up to
/// 0.76 m): the 0.4 s position horizon was too short for the FC's 0.17 s
/// lag, the plan's attitude reached the FC unled, and the model's lag state
/// drifted from what the FC flew.
#[test]
fn attitude_mode_flies_the_paper_scenario_through_the_fc_attitude_controller() {
    let mut cfg = FlightConfig::default();
    cfg.control.mode = OutputMode::Attitude;
    let att = run(cfg);
    let direct = run(FlightConfig::default());
    let (s, d) = (&att.summary, &direct.summary);
    eprintln!(
        "direct vs attitude: xy {:.4} / {:.4} m, z {:.4} / {:.4} m, att {:.4} / {:.4} rad, clearance {:?} / {:?}",
        d.max_xy_error_m,
        s.max_xy_error_m,
        d.max_z_error_m,
        s.max_z_error_m,
        d.max_attitude_error_rad,
        s.max_attitude_error_rad,
        d.min_clearance_m,
        s.min_clearance_m
    );
    assert_eq!(s.mode, OutputMode::Attitude);
    assert!(s.max_xy_error_m <= 0.05, "xy {}", s.max_xy_error_m);
    assert!(s.max_z_error_m <= 0.03, "z {}", s.max_z_error_m);
    // Target vs flown attitude: the FC lags the (led) target by design.
    assert!(
        s.max_attitude_error_rad <= 0.2,
        "attitude {}",
        s.max_attitude_error_rad
    );
    assert_eq!(s.u_violations.count + s.du_violations.count, 0);
    assert_eq!(s.fallbacks, 0);
    assert!(s.min_clearance_m.expect("corridor flown") > 0.0);
    // Against the PLAN's attitude (what the trajectory needs), both loops.
    let plan_err = |l: &FlightLog| {
        l.rows
            .iter()
            .flat_map(|r| (6..9).map(move |i| (r.truth.unwrap().state[i] - r.reference[i]).abs()))
            .fold(0.0, f64::max)
    };
    let (pd, pa) = (plan_err(&direct), plan_err(&att));
    eprintln!(
        "rms xy {:.4} / {:.4}, rms z {:.4} / {:.4}, attitude vs plan {pd:.4} / {pa:.4}",
        d.rms_xy_error_m, s.rms_xy_error_m, d.rms_z_error_m, s.rms_z_error_m
    );
    assert!(pa <= 0.1, "attitude vs plan {pa}");
    // The morph-aware inner loop tracks the attitude far better.
    assert!(d.max_attitude_error_rad * 5.0 < s.max_attitude_error_rad);
}

#[test]
fn progress_reports_monotone_simulated_time_up_to_the_total() {
    let v = Vehicle::paper();
    let (tr, _) = paper_scenario();
    let cfg = FlightConfig::default();
    let mut calls: Vec<(f64, f64)> = Vec::new();
    let log =
        morphlink::flight::fly_with_progress(&v, &tr, &cfg, &mut |t, total| calls.push((t, total)))
            .unwrap();
    let total = tr.duration() + cfg.extra_time;
    assert_eq!(calls.len(), log.rows.len());
    assert!(calls.windows(2).all(|w| w[1].0 >= w[0].0));
    assert!(calls.iter().all(|c| (c.1 - total).abs() < 1e-12));
    assert_eq!(calls.last().unwrap().0, total);
    assert_eq!(calls[0].0, 0.0);
}

/// The paper scenario as the service flies it: planned from the mission
/// file, with its corridor legs.
fn planned_paper_scenario(v: &Vehicle) -> (Trajectory, Vec<CorridorLeg>) {
    use morphlink::mission::{Mission, MissionLimits};
    use morphlink::planner::{plan, PlannerConfig, StartState};
    let mission = Mission::load(
        std::path::Path::new("mission/paper_corridor.plan"),
        &MissionLimits::for_vehicle(v),
    )
    .expect("mission loads");
    let p = plan(
        v,
        &StartState::hover(mission.start, v.arm.nominal),
        &mission.legs,
        &PlannerConfig::default(),
    )
    .expect("mission plans");
    let legs = CorridorLeg::of_plan(&p);
    (p.trajectory, legs)
}

/// Issue 4 §3: a sideways burst of 3× the paper's 0.1 m at 3 s. Before the
/// tilt-rate bound (`tilt_rate_max`, 3 rad/s) a 0.24 m one tumbled the
/// vehicle; the sweep (examples/control_burst_sweep) finds 0.45 m now.
#[test]
fn a_three_times_paper_sideways_burst_at_3s_keeps_the_corridor() {
    let v = Vehicle::paper();
    let (tr, legs) = planned_paper_scenario(&v);
    assert_eq!(legs.len(), 1);
    let c = legs[0];
    let along = (c.to - c.from).normalize();
    let side = along.cross(&Vector3::z()).normalize() * 0.3;
    let cfg = FlightConfig {
        legs,
        disturbance: Some(morphlink_sim::DisturbanceConfig::at(
            3.0,
            [side.x, side.y, side.z],
        )),
        ..FlightConfig::default()
    };
    let s = fly(&v, &tr, &cfg).unwrap().summary;
    eprintln!("{s:#?}");
    assert!(
        s.max_xy_error_m >= 0.29,
        "the burst must show: {}",
        s.max_xy_error_m
    );
    let clearance = s.min_clearance_m.expect("corridor flown");
    assert!(clearance >= 0.0, "clearance {clearance}");
    assert_eq!(s.u_violations.count, 0, "{:?}", s.u_violations);
    assert_eq!(s.du_violations.count, 0, "{:?}", s.du_violations);
    assert!(s.disturbance_recovery_s.unwrap() < 3.5);
}

/// Just before the corridor the margin is what the corridor leaves
/// (D − l = 0.09 m at the centre line): without the reference governor a
/// 0.3 m sideways burst 0.2 s before the entrance cannot be recovered in
/// time and the corridor is hit. With it (the default) the plan's clock is
/// held short of the entrance until the vehicle is back on its reference:
/// 3× the paper's 0.1 m, up or sideways, keeps the corridor with no u/Δu
/// violation, and the mission still completes, later.
#[test]
fn triple_paper_bursts_just_before_the_corridor_are_held_off_by_the_governor() {
    let v = Vehicle::paper();
    let (tr, legs) = planned_paper_scenario(&v);
    let c = legs[0];
    let t_burst = c.t_start - tr.start_time() - 0.2;
    let side = (c.to - c.from).normalize().cross(&Vector3::z()).normalize();
    let flight = |offset: Vector3<f64>, governed: bool| {
        let mut cfg = FlightConfig {
            legs: legs.clone(),
            disturbance: Some(morphlink_sim::DisturbanceConfig::at(
                t_burst,
                [offset.x, offset.y, offset.z],
            )),
            ..FlightConfig::default()
        };
        if !governed {
            cfg.governor = None;
        }
        fly(&v, &tr, &cfg).unwrap()
    };
    for offset in [side * 0.3, Vector3::new(0.0, 0.0, -0.3)] {
        let log = flight(offset, true);
        let s = &log.summary;
        eprintln!("{offset:?}: {s:#?}");
        assert!(s.completed, "{s:#?}");
        let e = s.max_xy_error_m.max(s.max_z_error_m);
        assert!(e >= 0.29, "the burst must show: {e}");
        let clearance = s.min_clearance_m.expect("corridor flown");
        assert!(clearance >= 0.0, "clearance {clearance}");
        assert_eq!(s.u_violations.count, 0, "{:?}", s.u_violations);
        assert_eq!(s.du_violations.count, 0, "{:?}", s.du_violations);
        assert_eq!(s.fallbacks, 0);
        // The clock was held (not just slowed), before the entrance, and
        // never ran backwards or faster than the plan.
        assert!(s.plan_delay_s > 0.5, "delay {}", s.plan_delay_s);
        assert!(log.rows.iter().any(|r| r.plan_rate == 0.0));
        assert!(log
            .rows
            .iter()
            .all(|r| r.plan_t <= c.t_start || r.plan_rate > 0.0 || r.plan_t >= c.t_end));
        assert!(log.rows.windows(2).all(|w| w[1].plan_t >= w[0].plan_t));
        assert!(log.rows.iter().all(|r| (0.0..=1.0).contains(&r.plan_rate)));
        // Back on the plan's figures once it has caught up: the corridor is
        // flown on a recovered vehicle.
        let in_corridor = log
            .rows
            .iter()
            .filter(|r| r.plan_t >= c.t_start && r.plan_t <= c.t_end);
        for r in in_corridor {
            let e = (0..3)
                .map(|i| (r.truth.unwrap().state[i] - r.reference[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(e < 0.05, "error {e} in the corridor at {}", r.t);
        }
    }
    let ungoverned = flight(side * 0.3, false).summary;
    assert!(ungoverned.min_clearance_m.unwrap() < 0.0, "{ungoverned:#?}");
    assert_eq!(ungoverned.plan_delay_s, 0.0);
}

/// The two readings of the seed's noise: on the sensors the vehicle reports
/// its truth plus the noise; as process noise the truth itself moves and
/// the report is the truth.
#[test]
fn noise_models_put_the_noise_on_the_report_or_on_the_truth() {
    use morphlink::flight::NoiseModel;
    let flight = |model: NoiseModel| {
        let mut cfg = FlightConfig {
            noise_model: model,
            ..FlightConfig::default()
        };
        cfg.plant.state_noise.interval = 0.02;
        run(cfg).summary
    };
    let sensor = flight(NoiseModel::Measurement);
    assert!(sensor.max_attitude_error_reported_rad > sensor.max_attitude_error_rad + 0.002);
    let process = flight(NoiseModel::State);
    assert_eq!(
        process.max_attitude_error_reported_rad,
        process.max_attitude_error_rad
    );
    // Kicks the loop must fly back from cost far more tracking than noise
    // it only sees.
    assert!(process.max_xy_error_m > 5.0 * sensor.max_xy_error_m);
}

/// Issue 4 item 3 / issue 10 item 5: with CENTRED noise of the seed's
/// amplitude (the default; no 0.005 rad mean the loop cannot see) the
/// attitude error meets the 0.006 rad target; the one-sided reading
/// (`--noise-bias`) is that bias, which the true attitude keeps (the loop
/// nulls the attitude it measures) while the reported one does not show it.
/// Also prints the Direct / Attitude comparison without noise and with
/// centred noise.
#[test]
fn centred_noise_attitude_error_meets_the_target() {
    let flight = |mode: OutputMode, noise: f64| {
        let mut cfg = FlightConfig {
            noise,
            ..FlightConfig::default()
        };
        cfg.control.mode = mode;
        run(cfg).summary
    };
    let mut biased = FlightConfig::default();
    biased.plant.set_noise_centered(false);
    let b = run(biased).summary;
    assert!(
        b.max_attitude_error_rad > 0.006 && b.max_attitude_error_rad <= 0.01,
        "one-sided: attitude error {}",
        b.max_attitude_error_rad
    );
    assert!(
        b.max_xy_error_m <= 0.02,
        "one-sided: xy {}",
        b.max_xy_error_m
    );
    for noise in [0.0, 0.01] {
        let (d, a) = (
            flight(OutputMode::Direct, noise),
            flight(OutputMode::Attitude, noise),
        );
        eprintln!(
            "noise {noise} centred, direct vs attitude: xy {:.4} / {:.4} m, z {:.4} / {:.4} m, att {:.4} / {:.4} rad, clearance {:.4} / {:.4} m",
            d.max_xy_error_m,
            a.max_xy_error_m,
            d.max_z_error_m,
            a.max_z_error_m,
            d.max_attitude_error_rad,
            a.max_attitude_error_rad,
            d.min_clearance_m.unwrap(),
            a.min_clearance_m.unwrap()
        );
        if noise > 0.0 {
            assert!(
                d.max_attitude_error_rad <= 0.006,
                "attitude error {}",
                d.max_attitude_error_rad
            );
            assert!(d.max_xy_error_m <= 0.02);
        }
    }
}

/// Issue 10 item 3: the plant flies a perturbed vehicle file while the
/// controller keeps the nominal one; the model error is absorbed (max xy
/// ≤ 0.02 m), not just tolerated, with the corridor kept and no u/Δu
/// violation, in Direct and in Attitude mode. In Attitude mode the FC's
/// attitude loop is built from the plant's vehicle, as `morphlink-sitl`
/// builds it (a real FC is tuned on its own airframe): built from the
/// nominal one, inertia ×1.3 gave 0.0272 m here. Motor lag ×2 (not in
/// item 3's list) is flown in both modes too: see
/// `motor_lag_x2_in_attitude_mode_stays_on_the_paper_mission`.
#[test]
fn every_model_perturbation_is_absorbed_on_the_paper_mission() {
    let v = Vehicle::paper();
    let (tr, legs) = planned_paper_scenario(&v);
    let files = [
        "mass_plus15",
        "mass_minus15",
        "inertia_x0.7",
        "inertia_x1.3",
        "kf_minus10",
        "motor_lag_x2",
        "servo_slow_x2",
        "arm_bias_5mm",
        "wind_3ms",
    ];
    for name in files {
        let path = format!("mission/perturbed/{name}.toml");
        let plant = Vehicle::load(Some(std::path::Path::new(&path))).expect("perturbed file loads");
        assert_ne!(plant, v, "{name} must differ from the nominal vehicle");
        for mode in [OutputMode::Direct, OutputMode::Attitude] {
            let mut cfg = FlightConfig {
                legs: legs.clone(),
                plant_vehicle: Some(plant.clone()),
                ..FlightConfig::default()
            };
            cfg.control.mode = mode;
            let s = fly(&v, &tr, &cfg).unwrap().summary;
            let clearance = s.min_clearance_m.expect("corridor flown");
            eprintln!(
                "{name} {mode:?}: xy {:.4} m, z {:.4} m, clearance {clearance:.3} m",
                s.max_xy_error_m, s.max_z_error_m
            );
            assert!(s.failures.is_empty(), "{name} {mode:?}: {:?}", s.failures);
            assert!(
                s.max_xy_error_m <= 0.02,
                "{name} {mode:?}: xy {}",
                s.max_xy_error_m
            );
            assert!(clearance >= 0.0, "{name} {mode:?}: clearance {clearance}");
            assert_eq!(
                s.u_violations.count + s.du_violations.count,
                0,
                "{name} {mode:?}"
            );
        }
    }
}

/// Issue 10: a vehicle whose motors are twice as slow as modelled, in
/// Attitude mode (the FC's own attitude loop flies). With the FC modelled
/// as a first-order 0.17 s lag, the position loop's feedback of the
/// measured tilt and the slower FC rang at about 2.3 Hz, the target tilt
/// swinging ±0.2 rad for the whole flight: 0.10–0.28 m off. With the FC's
/// attitude-P / rate-P cascade in the position model (`fc_loop`) that loop
/// is damped (`control::tests::the_fc_cascade_in_the_position_model_tolerates_slower_motors`).
#[test]
fn motor_lag_x2_in_attitude_mode_stays_on_the_paper_mission() {
    let v = Vehicle::paper();
    let (tr, legs) = planned_paper_scenario(&v);
    let path = "mission/perturbed/motor_lag_x2.toml";
    let plant = Vehicle::load(Some(std::path::Path::new(path))).expect("perturbed file loads");
    assert!(plant.motor.time_constant > 1.9 * v.motor.time_constant);
    for seed in [0, 1] {
        let mut cfg = FlightConfig {
            legs: legs.clone(),
            plant_vehicle: Some(plant.clone()),
            seed,
            ..FlightConfig::default()
        };
        cfg.control.mode = OutputMode::Attitude;
        let s = fly(&v, &tr, &cfg).unwrap().summary;
        eprintln!(
            "seed {seed}: xy {:.4} m, tilt {:.3} rad, delay {:.2} s",
            s.max_xy_error_m, s.max_tilt_rad, s.plan_delay_s
        );
        assert!(s.failures.is_empty(), "seed {seed}: {:?}", s.failures);
        assert!(
            s.max_xy_error_m <= 0.02,
            "seed {seed}: xy {}",
            s.max_xy_error_m
        );
        assert!(
            s.plan_delay_s < 0.1,
            "seed {seed}: delay {}",
            s.plan_delay_s
        );
        assert!(s.min_clearance_m.unwrap() >= 0.0, "seed {seed}: {s:?}");
    }
}

/// Issue 10 item 2: large sideways bursts low in the flight (1.7 m up)
/// ended on the ground while attitude priority held the thrust mid-range
/// and the position loop kept asking full tilt; the tilt was then bounded by
/// what that thrust carries (`Controller::tilt_limit`; since the error clamp
/// below, by what the thrust bound carries). Direct mode,
/// 0.6 and 1.0 m at 3 s: no tumble, no ground contact, completed.
///
/// They then swung through the plan for about 20 s (±4 m, the tilt from
/// bound to bound) and ran out most of the governor's hold: the velocity
/// form read the estimator pulling toward the jump as a phantom velocity.
/// With the jumps kept out of the position increments and the error clamp
/// (`position_jump_m`, `position_error_max`): back under 0.02 m and quiet
/// (< 0.02 m peak-to-peak over 3 s) within 3 s, no swing after, no delay.
#[test]
fn large_sideways_bursts_at_3s_no_longer_end_on_the_ground() {
    use morphlink::flight::settling::settling;
    let v = Vehicle::paper();
    let (tr, legs) = planned_paper_scenario(&v);
    let c = legs[0];
    let across = (c.to - c.from).normalize().cross(&Vector3::z()).normalize();
    for amp in [0.6, 1.0] {
        let side = across * amp;
        let cfg = FlightConfig {
            legs: legs.clone(),
            disturbance: Some(morphlink_sim::DisturbanceConfig::at(
                3.0,
                [side.x, side.y, side.z],
            )),
            ..FlightConfig::default()
        };
        let log = fly(&v, &tr, &cfg).unwrap();
        let s = &log.summary;
        assert!(s.failures.is_empty(), "{amp} m: {:?}", s.failures);
        assert!(s.max_tilt_rad < 0.8, "{amp} m: tilt {}", s.max_tilt_rad);
        // Settled, not only still flying (branch settle).
        let st = settling(&log.rows, tr.start_time(), 3.0);
        let t = st.settled_after_s.unwrap_or(f64::INFINITY);
        assert!(t <= 3.0, "{amp} m: settled after {t} s");
        assert!(!st.limit_cycle(), "{amp} m: {st:?}");
        assert!(s.plan_delay_s < 0.5, "{amp} m: delay {} s", s.plan_delay_s);
        assert!(s.min_clearance_m.unwrap() >= 0.0, "{amp} m: {s:?}");
    }
}

/// Issue 10: a burst 0.2 s before the corridor entrance in Attitude mode.
/// The governor holds the plan's clock short of the entrance until the
/// vehicle is back (error < 0.02 m, < 0.1 m/s), then resumes it. With τ̈
/// stepped to 2.5 /s² the resume asked a tilt step the FC follows only with
/// its ~0.17 s lag and pulled the vehicle off again: 0.3 m up settled in
/// 3.54 s here. With τ̈ ramped (`resume_clock_jerk`): 1.58 s up, 2.36 s
/// sideways, the corridor kept, no swing.
///
/// 1.0 m sideways settled in 3.28 s: the 0.3 m error clamp, meant for the
/// 0.4 s horizon, closed the gap half as fast on Attitude mode's 0.8 s one.
/// The clamp now scales with the horizon (`position_error_max`).
#[test]
fn attitude_mode_bursts_just_before_the_entrance_settle_within_3s() {
    use morphlink::flight::parse_disturbance_along;
    use morphlink::flight::settling::settling;
    let v = Vehicle::paper();
    let (tr, legs) = planned_paper_scenario(&v);
    let t_burst = legs[0].t_start - tr.start_time() - 0.2;
    for (amp, dir) in [(0.3, "up"), (0.3, "side"), (1.0, "side")] {
        let spec = format!("{amp}@{t_burst}:{dir}");
        let mut cfg = FlightConfig {
            legs: legs.clone(),
            disturbance: Some(parse_disturbance_along(&spec, &tr).unwrap()),
            ..FlightConfig::default()
        };
        cfg.control.mode = OutputMode::Attitude;
        let log = fly(&v, &tr, &cfg).unwrap();
        let s = &log.summary;
        assert!(s.failures.is_empty(), "{spec}: {:?}", s.failures);
        assert!(s.plan_delay_s > 0.5, "{spec}: the clock was held");
        let st = settling(&log.rows, tr.start_time(), t_burst);
        let t = st.settled_after_s.unwrap_or(f64::INFINITY);
        eprintln!(
            "{spec}: settled after {t:.2} s, delay {:.2} s",
            s.plan_delay_s
        );
        assert!(t <= 3.0, "{spec}: settled after {t} s");
        assert!(!st.limit_cycle(), "{spec}: {st:?}");
        assert!(s.min_clearance_m.unwrap() >= 0.0, "{spec}: {s:?}");
    }
}

/// Motor jitter (% of the speed range, about a 0.1 s moving average) and
/// the yaw torque's strongest line in 2–20 Hz (Hz, power / the band's
/// median) over `window` (flight seconds, plan start `t0`) of a flight.
fn chatter(v: &Vehicle, log: &FlightLog, t0: f64, window: (f64, f64)) -> (f64, f64, f64) {
    use morphlink::flight::chatter::{jitter, peak, power_spectrum};
    let rows: Vec<_> = log
        .rows
        .iter()
        .filter(|r| r.t - t0 >= window.0 && r.t - t0 < window.1)
        .collect();
    let dt = rows[1].t - rows[0].t;
    let (lo, hi) = v.speed_range();
    let j2: f64 = (0..4)
        .map(|m| {
            let w: Vec<f64> = rows.iter().map(|r| r.w_cmd[m]).collect();
            jitter(&w, (0.1 / dt).round() as usize).powi(2) / 4.0
        })
        .sum();
    let yaw: Vec<f64> = rows.iter().map(|r| r.tau[2]).collect();
    let (f, ratio) = peak(&power_spectrum(&yaw, dt), 2.0, 20.0);
    (100.0 * j2.sqrt() / (hi - lo), f, ratio)
}

/// Issue 10 item 6: sensor noise rang a lightly damped yaw mode (4.4 Hz at
/// full arm; the linear yaw loop's pole, see
/// control::tests::the_yaw_horizon_damps_the_yaw_mode_that_rang) and the
/// motor jitter reached 1.41 % of range. Paper mission, Direct, centred
/// seed noise, seed 3 (the noisiest before): with yaw on its own horizon
/// the jitter is at most 1 % in hover at full arm and in the corridor, and
/// no line in the yaw torque's 2–20 Hz band stands out of it. Measured
/// here before (`yaw_ny` None): full arm 1.41 %, a 4.4 Hz line at 754× the
/// band's median; corridor 0.87 %, 16×. After: 0.89 %, 14×; 0.78 %, 14×.
#[test]
fn motor_jitter_stays_under_1_percent_and_yaw_carries_no_tone() {
    let v = Vehicle::paper();
    let (tr, legs) = planned_paper_scenario(&v);
    let t0 = tr.start_time();
    let entrance = legs[0].t_start - t0;
    let cfg = FlightConfig {
        seed: 3,
        legs,
        ..FlightConfig::default()
    };
    let log = fly(&v, &tr, &cfg).unwrap();
    assert!(log.summary.max_xy_error_m <= 0.02, "tracking still met");
    for (name, w) in [
        ("full arm", (0.2, 2.0)),
        ("corridor", (entrance, entrance + 1.8)),
    ] {
        let (j, f, ratio) = chatter(&v, &log, t0, w);
        assert!(j <= 1.0, "{name}: jitter {j} %");
        assert!(ratio < 50.0, "{name}: a {f} Hz line at {ratio}× the median");
    }
}

/// Issue 10: sideways bursts between the sweep's 0.1/0.3/0.6/1.0 m in Direct
/// mode, flown as `morphlink sim mission/paper_corridor.plan --mode direct
/// --disturbance AMP@T:side` (`control_settling_sweep -- 20 AMP direct
/// CELL`), seeds 1 and 2; on main both settled 0 of 20 within 3 s.
///
/// 0.7 m at the corridor entrance (the burst puts the vehicle through the
/// wall: a wall strike, expected; what is judged is the recovery).
/// Attitude priority holds the thrust while the tilt swings 0.6 rad off the
/// plan and the vehicle sinks 0.44 m; the vertical recovery's thrust swing
/// (+5 N, then −4 N) on a plan still pitched 0.05–0.07 rad pushed x by
/// ±0.018 m that hover's model of the thrust (straight up) could not
/// foresee: 3.04 / 3.05 s. With the thrust along the plan's thrust axis in
/// the position model (`position_thrust_axis`): 20 of 20, at most 2.95 s.
///
/// 0.4 m at 3 s: the tilt bound was what the band attitude priority leaves
/// carries (≈ 0.4 rad), no more than the plan's own pitch there, so there
/// was no tilt left to brake with: a 0.26 m overshoot, 3.44 / 3.46 s. With
/// the thrust bound's tilt (`Controller::tilt_limit`): at most 2.70 s.
#[test]
fn direct_mode_sideways_bursts_between_the_sweeps_amplitudes_settle_within_3s() {
    use morphlink::cmd::plan::{load_mission, plan_mission};
    use morphlink::cmd::sim::{flight_config, ModeArg, NoiseModelArg, SimArgs};
    use morphlink::flight::outcome::Failure;
    use morphlink::flight::settling::settling;
    use morphlink::planner::PlannerConfig;
    let v = Vehicle::paper();
    let path = std::path::PathBuf::from("mission/paper_corridor.plan");
    let mission = load_mission(&path, &v).expect("mission loads");
    let plan = plan_mission(&v, &mission, &PlannerConfig::default()).expect("mission plans");
    let t0 = plan.trajectory.start_time();
    let entrance = CorridorLeg::of_plan(&plan)[0].t_start - t0;
    for (amp, at) in [(0.7, entrance), (0.4, 3.0)] {
        for seed in [1, 2] {
            let args = SimArgs {
                mission: path.clone(),
                vehicle: None,
                out: std::path::PathBuf::new(),
                seed,
                noise: 0.01,
                noise_bias: false,
                noise_model: NoiseModelArg::Measurement,
                no_governor: false,
                disturbance: Some(format!("{amp}@{at}:side")),
                plant_vehicle: None,
                mode: ModeArg::Direct,
                export_mpc_qp: None,
            };
            let case = format!("{amp} m at {at:.2} s, seed {seed}");
            let cfg = flight_config(&args, &plan).expect("sim's flight config");
            let log = fly(&v, &plan.trajectory, &cfg).expect("flight starts");
            let s = &log.summary;
            assert!(
                s.failures
                    .iter()
                    .all(|f| matches!(f, Failure::WallStrike { .. })),
                "{case}: {:?}",
                s.failures
            );
            let st = settling(&log.rows, t0, at);
            let t = st.settled_after_s.unwrap_or(f64::INFINITY);
            eprintln!("{case}: settled after {t:.3} s");
            assert!(t <= 3.0, "{case}: settled after {t} s");
            assert!(!st.limit_cycle(), "{case}: {st:?}");
        }
    }
}
