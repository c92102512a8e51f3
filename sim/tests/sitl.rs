//! The `morphlink-sitl` binary driven over UDP in lockstep by a small
//! client that uses rust-mavlink's own reader and writer (not the SITL's
//! codec), checked against the SITL's truth log.

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};
use morphlink_sim::AttitudeController;
use morphlink_sim::AttitudeGains;
use morphlink_vehicle::{ActuatorScaling, ArmServo, Vehicle};
use std::io::Read;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const ROLL_STEP_AT: f64 = 5.0;
const ROLL_STEP: f64 = 0.2;
const LEVEL_AT: f64 = 6.5;
const ARM_AT: f64 = 7.5;
const ARM_TARGET: f64 = 0.12;
const END_AT: f64 = 9.0;
const HOVER_Z: f64 = -1.0;

#[derive(Default, Clone, Copy)]
struct Junk {
    enabled: bool,
}

/// What the client flies.
#[derive(Clone, Copy, PartialEq)]
enum Policy {
    /// Take-off, hover, roll step, arm change (attitude mode).
    Mission,
    /// Take-off, then only lockstep ticks from `FAILSAFE_TICKS_AT` on.
    Failsafe,
    /// Direct mode: all motors at `DIRECT_FACTOR` × hover speed.
    Direct,
}

const FAILSAFE_TICKS_AT: f64 = 3.0;
const DIRECT_FACTOR: f64 = 1.05;

struct Run {
    truth: String,
    summary: serde_json::Value,
    acks: Vec<(MavCmd, MavResult)>,
    statustexts: Vec<String>,
    bad_msgs_reported: Option<i32>,
    arm_len_seen: Vec<(u32, f32)>,
    /// FC times of the LOCAL_POSITION_NED received.
    position_ms: Vec<u32>,
}

fn header() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    }
}

fn frame(msg: &MavMessage) -> Vec<u8> {
    let mut v = Vec::new();
    mavlink::write_versioned_msg(&mut v, MavlinkVersion::V2, header(), msg).unwrap();
    v
}

fn command(cmd: MavCmd, p1: f32, confirmation: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        command: cmd,
        target_system: 1,
        target_component: 1,
        confirmation,
        ..Default::default()
    })
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("morphlink-sitl-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Kill the SITL if the test fails before it exits (a failure guard only).
struct Guard(Option<Child>);
impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn fly(name: &str, extra: &[&str], junk: Junk, policy: Policy, end_at: f64) -> Run {
    let v = Vehicle::paper();
    let scaling = ActuatorScaling::new(&v);
    let servo = ArmServo::new(&v);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    // Failure guard: nothing in a healthy run waits this long.
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let port = sock.local_addr().unwrap().port();
    let truth_path = tmp(&format!("{name}.csv"));
    let mut args = vec![
        "--fc".to_string(),
        format!("udpout:127.0.0.1:{port}"),
        "--lockstep".into(),
        "--seed".into(),
        "1".into(),
        "--truth-log".into(),
        truth_path.display().to_string(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let child = Command::new(env!("CARGO_BIN_EXE_morphlink-sitl"))
        .args(&args)
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut guard = Guard(Some(child));
    let mut stderr = guard.0.as_mut().unwrap().stderr.take().unwrap();
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        stderr.read_to_string(&mut s).unwrap();
        s
    });

    let mut buf = vec![0u8; 65536];
    let mut sitl: Option<SocketAddr> = None;
    let (mut z, mut vz) = (0.0f64, 0.0f64);
    let mut armed_ack = false;
    let mut shutdown_ack = false;
    let mut confirmation = 0u8;
    let mut acks = Vec::new();
    let mut statustexts = Vec::new();
    let mut bad_msgs_reported = None;
    let mut arm_len_seen = Vec::new();
    let mut position_ms = Vec::new();
    let mut junk_sent = false;
    let started = Instant::now();
    while !shutdown_ack {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "scenario hung"
        );
        let (n, from) = match sock.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e) => panic!("{name}: no datagram from the SITL within the guard: {e}"),
        };
        sitl = Some(from);
        let mut reader = MavlinkReader::new(&buf[..n]);
        while let Ok((_, msg)) = reader.read_any_message::<MavMessage>() {
            match msg {
                MavMessage::LOCAL_POSITION_NED(p) => {
                    position_ms.push(p.time_boot_ms);
                    z = p.z as f64;
                    vz = p.vz as f64;
                }
                MavMessage::COMMAND_ACK(a) => {
                    acks.push((a.command, a.result));
                    if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                        && a.result == MavResult::MAV_RESULT_ACCEPTED
                    {
                        armed_ack = true;
                    }
                    if a.command == MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN {
                        shutdown_ack = true;
                    }
                }
                MavMessage::STATUSTEXT(s) => {
                    statustexts.push(s.text.to_str().unwrap_or("").to_string());
                }
                MavMessage::NAMED_VALUE_INT(nv) if nv.name.to_str() == Ok("BAD_MSGS") => {
                    bad_msgs_reported = Some(nv.value);
                }
                MavMessage::NAMED_VALUE_FLOAT(nv) if nv.name.to_str() == Ok("ARM_LEN") => {
                    arm_len_seen.push((nv.time_boot_ms, nv.value));
                }
                MavMessage::ATTITUDE(a) => {
                    // The lockstep marker: answer the step (again, if it is
                    // a repeat because our answer was lost).
                    let t_ms = a.time_boot_ms;
                    let t = t_ms as f64 / 1000.0;
                    let mut out = Vec::new();
                    if t >= 0.1 && !armed_ack {
                        confirmation = confirmation.wrapping_add(1);
                        out.extend(frame(&command(
                            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                            1.0,
                            confirmation,
                        )));
                        // Positions at the control rate, as the service
                        // asks; the lockstep step's own rate is not ours.
                        for (id, us) in [(32.0, 4000.0), (30.0, 1000.0)] {
                            out.extend(frame(&message_interval(id, us)));
                        }
                    }
                    if t >= end_at {
                        out.extend(frame(&command(
                            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
                            2.0,
                            0,
                        )));
                    }
                    if junk.enabled && !junk_sent && t >= 3.0 {
                        junk_sent = true;
                        send_junk(&sock, from, t_ms);
                    }
                    // Altitude PD on the reported position, as the service's
                    // outer loop would; the FC flies the attitude.
                    let z_ref = if t < 0.3 {
                        0.0
                    } else {
                        HOVER_Z * ((t - 0.3) / 1.5).min(1.0)
                    };
                    let roll = if (ROLL_STEP_AT..LEVEL_AT).contains(&t) {
                        ROLL_STEP
                    } else {
                        0.0
                    };
                    let accel_down = 6.0 * (z_ref - z) - 4.5 * vz;
                    let thrust = v.body.mass * (v.body.gravity - accel_down) / roll.cos();
                    let q = nalgebra::UnitQuaternion::from_euler_angles(roll, 0.0, 0.0);
                    let arm = if t >= ARM_AT { ARM_TARGET } else { 0.18 };
                    let mut controls = [0f32; 8];
                    controls[0] = scaling.servo_to_control(servo.static_angle(arm));
                    if policy == Policy::Direct {
                        let c = scaling.motor_to_control(DIRECT_FACTOR * v.hover_speed());
                        out.extend(frame(&MavMessage::SET_ACTUATOR_CONTROL_TARGET(
                            SET_ACTUATOR_CONTROL_TARGET_DATA {
                                time_usec: t_ms as u64 * 1000,
                                controls: [c, c, c, c, 0.0, 0.0, 0.0, 0.0],
                                group_mlx: 0,
                                target_system: 1,
                                target_component: 1,
                            },
                        )));
                        sock.send_to(&out, from).unwrap();
                        continue;
                    }
                    let tick = policy == Policy::Failsafe && t >= FAILSAFE_TICKS_AT;
                    out.extend(frame(&MavMessage::SET_ACTUATOR_CONTROL_TARGET(
                        SET_ACTUATOR_CONTROL_TARGET_DATA {
                            time_usec: t_ms as u64 * 1000,
                            controls,
                            group_mlx: 2,
                            target_system: 1,
                            target_component: 1,
                        },
                    )));
                    out.extend(frame(&MavMessage::SET_ATTITUDE_TARGET(
                        SET_ATTITUDE_TARGET_DATA {
                            time_boot_ms: t_ms,
                            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                            thrust: scaling.thrust_to_normalized(thrust),
                            target_system: 1,
                            target_component: 1,
                            type_mask: if tick {
                                AttitudeTargetTypemask::from_bits_truncate(1 | 2 | 4 | 64 | 128)
                            } else {
                                AttitudeTargetTypemask::from_bits_truncate(1 | 2 | 4)
                            },
                            ..Default::default()
                        },
                    )));
                    // One datagram: the servo and the step's setpoint are
                    // lost or delivered together.
                    sock.send_to(&out, from).unwrap();
                }
                _ => {}
            }
        }
    }
    let _ = sitl;
    let status = guard.0.as_mut().unwrap().wait().unwrap();
    guard.0 = None;
    let err = err_reader.join().unwrap();
    assert!(status.success(), "SITL failed: {err}");
    let line = err
        .lines()
        .find_map(|l| l.strip_prefix("SUMMARY "))
        .unwrap_or_else(|| panic!("no summary in: {err}"));
    Run {
        truth: std::fs::read_to_string(&truth_path).unwrap(),
        summary: serde_json::from_str(line).unwrap(),
        acks,
        statustexts,
        bad_msgs_reported,
        arm_len_seen,
        position_ms,
    }
}

fn message_interval(id: f32, us: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: id,
        param2: us,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

/// Random bytes, a frame with a wrong CRC, an unknown message id, a NaN
/// setpoint for the current step, a known but unsupported command.
fn send_junk(sock: &UdpSocket, to: SocketAddr, t_ms: u32) -> u64 {
    let mut sent = 0;
    sock.send_to(&[0x13, 0x37, 0x00, 0xAB, 0xCD, 0x42, 0x99], to)
        .unwrap();
    sent += 1;
    let mut bad = frame(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    let last = bad.len() - 1;
    bad[last] ^= 0x5A;
    sock.send_to(&bad, to).unwrap();
    sent += 1;
    // MAVLink 2 frame of message id 0xBEEF (no such message), CRC over it.
    let mut unknown = vec![0xFD, 3, 0, 0, 0, 255, 190, 0xEF, 0xBE, 0x00, 1, 2, 3];
    let crc = mavlink::calculate_crc(&unknown[1..], 0);
    unknown.extend_from_slice(&crc.to_le_bytes());
    sock.send_to(&unknown, to).unwrap();
    sent += 1;
    let nan = frame(&MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: t_ms,
        q: [f32::NAN, 0.0, 0.0, 0.0],
        thrust: 0.5,
        target_system: 1,
        ..Default::default()
    }));
    sock.send_to(&nan, to).unwrap();
    sent += 1;
    sock.send_to(&frame(&command(MavCmd::MAV_CMD_NAV_TAKEOFF, 0.0, 0)), to)
        .unwrap();
    sent
}

struct Truth {
    cols: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Truth {
    fn parse(text: &str) -> Self {
        let mut lines = text.lines();
        let cols = lines
            .next()
            .unwrap()
            .split(',')
            .map(|s| s.to_string())
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
            .collect();
        Self { cols, rows }
    }
    fn col(&self, name: &str) -> usize {
        self.cols.iter().position(|c| c == name).unwrap()
    }
    fn between(&self, t0: f64, t1: f64, name: &str) -> Vec<(f64, f64)> {
        let (it, ic) = (self.col("t"), self.col(name));
        self.rows
            .iter()
            .filter(|r| r[it] >= t0 - 1e-9 && r[it] < t1 - 1e-9)
            .map(|r| (r[it], r[ic]))
            .collect()
    }
}

fn check_flight(run: &Run) {
    let v = Vehicle::paper();
    let truth = Truth::parse(&run.truth);
    assert_eq!(
        truth.cols.join(","),
        "t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,arm,arm_rate,w1,w2,w3,w4,disturbance"
    );
    // A row every physics step to the end.
    let last_t = truth.rows.last().unwrap()[0];
    assert!(last_t >= END_AT, "log ends at {last_t}");
    assert!(truth.rows.len() as f64 >= END_AT / 1e-3);
    assert!(run.acks.contains(&(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_ACCEPTED
    )));

    // Altitude held within 2 cm from the end of the take-off on, through the
    // roll step and the arm change.
    let hover = truth.between(4.0, END_AT, "z");
    let worst = hover
        .iter()
        .map(|(_, z)| (z - HOVER_Z).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.02, "hover altitude error {worst} m");

    // Roll step: within 2 % of the step from the FC's stated settling time on.
    let ts = AttitudeController::new(&v, AttitudeGains::default()).settling_time();
    let roll = truth.between(ROLL_STEP_AT, LEVEL_AT, "roll");
    let late: Vec<_> = roll
        .iter()
        .filter(|(t, _)| *t >= ROLL_STEP_AT + ts + 0.004)
        .collect();
    assert!(!late.is_empty());
    for (t, r) in late {
        assert!((r - ROLL_STEP).abs() <= 0.02 * ROLL_STEP, "t {t}: roll {r}");
    }
    assert!(roll
        .iter()
        .any(|(_, r)| (r - ROLL_STEP).abs() > 0.5 * ROLL_STEP));

    // Arm: the measured arm reaches the commanded length within the servo's
    // slew time plus its settling time.
    let srv = ArmServo::new(&v);
    let slew = (srv.static_angle(0.18) - srv.static_angle(ARM_TARGET)) / srv.angle_rate_max;
    let settle_by = ARM_AT + 0.004 + slew + srv.settling_time();
    let arm = truth.between(ARM_AT, END_AT, "arm");
    assert!(arm.first().unwrap().1 > 0.179);
    for (t, l) in arm.iter().filter(|(t, _)| *t >= settle_by) {
        assert!((l - ARM_TARGET).abs() <= 0.02 * 0.06, "t {t}: arm {l}");
    }
    // And the reported ARM_LEN agrees.
    let reported = run
        .arm_len_seen
        .iter()
        .rev()
        .find(|(t, _)| (*t as f64) / 1000.0 > settle_by)
        .unwrap();
    assert!((reported.1 as f64 - ARM_TARGET).abs() < 0.002);
}

#[test]
fn lockstep_hover_roll_step_and_arm_command_fly_as_stated_and_repeat_exactly() {
    let a = fly("a", &[], Junk::default(), Policy::Mission, END_AT);
    check_flight(&a);
    assert_eq!(a.summary["bad_msgs"], 0);
    assert!(a.statustexts.iter().any(|s| s.contains("Armed")));
    // SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED at 250 Hz from then on
    // (50 Hz before), the lockstep step's ATTITUDE refused.
    let interval = MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL;
    assert!(a.acks.contains(&(interval, MavResult::MAV_RESULT_ACCEPTED)));
    assert!(a.acks.contains(&(interval, MavResult::MAV_RESULT_DENIED)));
    let mut times = a.position_ms.clone();
    times.dedup(); // a state sent again for want of an answer
    let gaps: Vec<u32> = times.windows(2).map(|w| w[1] - w[0]).collect();
    assert_eq!(gaps.first(), Some(&20), "{:?}", &gaps[..5]);
    let after = &gaps[gaps.len() / 2..];
    assert!(after.iter().all(|g| *g == 4), "{after:?}");
    // Lockstep with one seed: the same truth, byte for byte.
    let b = fly("b", &[], Junk::default(), Policy::Mission, END_AT);
    assert_eq!(a.truth, b.truth, "two lockstep runs differ");
}

#[test]
fn lockstep_with_twenty_percent_loss_still_completes() {
    let run = fly(
        "loss",
        &["--loss", "0.2", "--lockstep-resend-ms", "5"],
        Junk::default(),
        Policy::Mission,
        END_AT,
    );
    check_flight(&run);
    let s = &run.summary;
    assert!(s["link"]["dropped_in"].as_u64().unwrap() > 100, "{s}");
    assert!(s["link"]["dropped_out"].as_u64().unwrap() > 100, "{s}");
    assert!(s["resends"].as_u64().unwrap() > 100, "{s}");
}

#[test]
fn malformed_and_unexpected_datagrams_are_counted_and_ignored() {
    let run = fly("junk", &[], Junk { enabled: true }, Policy::Mission, END_AT);
    check_flight(&run);
    let s = &run.summary;
    assert!(s["garbage"].as_u64().unwrap() >= 1, "{s}");
    assert!(s["bad_crc"].as_u64().unwrap() >= 1, "{s}");
    assert_eq!(s["unknown_ids"], 1, "{s}");
    assert_eq!(s["invalid_setpoints"], 1, "{s}");
    assert!(s["bad_msgs"].as_u64().unwrap() >= 4, "{s}");
    // The count is on the link too, and an unsupported command is answered.
    assert!(run.bad_msgs_reported.unwrap() >= 4);
    assert!(run.acks.contains(&(
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        MavResult::MAV_RESULT_UNSUPPORTED
    )));
}

#[test]
fn offboard_loss_descends_level_and_disarms_on_touch_down() {
    let run = fly("failsafe", &[], Junk::default(), Policy::Failsafe, 8.0);
    let truth = Truth::parse(&run.truth);
    assert!(
        run.statustexts
            .iter()
            .any(|s| s.starts_with("Offboard lost")),
        "{:?}",
        run.statustexts
    );
    assert!(run
        .statustexts
        .iter()
        .any(|s| s.contains("Landed (failsafe)")));
    assert_eq!(run.summary["armed_at_end"], false);
    // The last setpoint is held until the timeout, then a descent (level:
    // nothing to brake from a hover) at
    // 0.5 m/s …
    let descent = truth.between(FAILSAFE_TICKS_AT + 2.5, FAILSAFE_TICKS_AT + 3.2, "vz");
    assert!(!descent.is_empty());
    for (t, vz) in &descent {
        assert!((vz - 0.5).abs() < 0.05, "t {t}: vz {vz}");
    }
    let roll = truth.between(FAILSAFE_TICKS_AT + 1.0, 8.0, "roll");
    assert!(roll.iter().all(|(_, r)| r.abs() < 1e-3));
    // … down to the ground, motors stopped.
    let last = truth.rows.last().unwrap();
    assert_eq!(last[truth.col("z")], 0.0);
    assert!(last[truth.col("w1")] < 1.0);
}

#[test]
fn direct_mode_motor_controls_reach_the_motors_by_the_shared_scaling() {
    let run = fly("direct", &[], Junk::default(), Policy::Direct, 1.0);
    let v = Vehicle::paper();
    let s = ActuatorScaling::new(&v);
    let want = s.control_to_motor(s.motor_to_control(DIRECT_FACTOR * v.hover_speed()));
    let truth = Truth::parse(&run.truth);
    assert!(run
        .statustexts
        .iter()
        .any(|t| t.contains("Offboard (direct) active")));
    let late = truth.between(0.8, 1.0, "w1");
    for name in ["w1", "w2", "w3", "w4"] {
        for (t, w) in truth.between(0.8, 1.0, name) {
            assert!((w - want).abs() < 1e-3, "t {t}: {name} {w} vs {want}");
        }
    }
    assert!(!late.is_empty());
    // 5 % over hover speed is 10 % over the weight: it climbs.
    let z = truth.between(0.99, 1.0, "z");
    assert!(z[0].1 < -0.01, "z {}", z[0].1);
}

#[test]
fn bad_options_are_refused_with_the_reason_and_exit_code_2() {
    for (args, why) in [
        (vec!["--fc", "tcp:1.2.3.4:5"], "udpout:HOST:PORT"),
        (vec!["--loss", "1.5"], "loss"),
        (vec!["--motor-failure", "7@1"], "motor_failure.motor"),
        (vec!["--home", "91,0,0"], "--home"),
        (vec!["--attitude-rate", "0"], "attitude rate"),
        (vec!["--disturbance", "0.3@2:side"], "--disturbance"),
        (vec!["--disturbance", "big"], "AMP@T"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_morphlink-sitl"))
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(why), "{args:?}: {err}");
    }
}

/// Real-time pacing (sped up) on a `udpin:` endpoint: the SITL answers the
/// peer it heard from, acks an arm command and stops at `--duration`.
/// Event-driven: nothing here depends on how fast the machine is.
#[test]
fn real_time_mode_on_udpin_answers_its_peer_and_stops_at_the_duration() {
    let port = {
        let probe = UdpSocket::bind("127.0.0.1:0").unwrap();
        probe.local_addr().unwrap().port()
    };
    let truth_path = tmp("realtime.csv");
    let child = Command::new(env!("CARGO_BIN_EXE_morphlink-sitl"))
        .args([
            "--fc",
            &format!("udpin:127.0.0.1:{port}"),
            "--speed",
            "2",
            "--duration",
            "10",
            "--truth-log",
            &truth_path.display().to_string(),
        ])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut guard = Guard(Some(child));
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let to: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let mut buf = vec![0u8; 65536];
    let mut heartbeat = None;
    let mut ack = None;
    let started = Instant::now();
    while ack.is_none() || heartbeat.is_none() {
        assert!(started.elapsed() < Duration::from_secs(30), "no answer");
        // udpin sends only after hearing from us: say hello (again) and ask
        // to arm until both a heartbeat and the ack came back.
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        });
        let mut out = frame(&hb);
        out.extend(frame(&command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            1.0,
            0,
        )));
        sock.send_to(&out, to).unwrap();
        while let Ok((n, _)) = sock.recv_from(&mut buf) {
            let mut r = MavlinkReader::new(&buf[..n]);
            while let Ok((h, msg)) = r.read_any_message::<MavMessage>() {
                match msg {
                    MavMessage::HEARTBEAT(d) => heartbeat = Some((h, d)),
                    MavMessage::COMMAND_ACK(a) => ack = Some(a),
                    _ => {}
                }
            }
            if ack.is_some() && heartbeat.is_some() {
                break;
            }
        }
    }
    let (h, hb) = heartbeat.unwrap();
    assert_eq!((h.system_id, h.component_id), (1, 1));
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    let ack = ack.unwrap();
    assert_eq!(ack.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
    assert_eq!(ack.result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!((ack.target_system, ack.target_component), (255, 190));
    let mut child = guard.0.take().unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(child.wait().unwrap().success(), "{err}");
    let line = err
        .lines()
        .find_map(|l| l.strip_prefix("SUMMARY "))
        .unwrap();
    let s: serde_json::Value = serde_json::from_str(line).unwrap();
    assert!((s["sim_time"].as_f64().unwrap() - 10.0).abs() < 1e-9, "{s}");
    assert_eq!(s["armed_at_end"], true);
    // Armed, no setpoint: idle motors, still on the ground.
    let truth = Truth::parse(&std::fs::read_to_string(&truth_path).unwrap());
    let last = truth.rows.last().unwrap();
    let (w_min, _) = Vehicle::paper().speed_range();
    assert!((last[truth.col("w1")] - w_min).abs() < 1e-6);
    assert_eq!(last[truth.col("z")], 0.0);
}

#[test]
fn latency_delays_what_the_fc_does_by_that_much_simulated_time() {
    let run = fly(
        "latency",
        &["--latency", "20"],
        Junk::default(),
        Policy::Mission,
        END_AT,
    );
    let truth = Truth::parse(&run.truth);
    // The servo command sent at ARM_AT acts 20 ms later: no arm motion
    // before, motion after.
    let still = truth.between(ARM_AT, ARM_AT + 0.019, "arm");
    assert!(
        still.iter().all(|(_, l)| (l - 0.18).abs() < 1e-6),
        "{:?}",
        still.last()
    );
    let moving = truth.between(ARM_AT + 0.025, ARM_AT + 0.05, "arm");
    assert!(
        moving.iter().all(|(_, l)| *l < 0.18 - 1e-6),
        "{:?}",
        moving[0]
    );
    assert!(moving.last().unwrap().1 < 0.1795, "{:?}", moving.last());
    // The loop still holds its altitude with the delay.
    let z = truth.between(4.0, END_AT, "z");
    assert!(z.iter().all(|(_, z)| (z - HOVER_Z).abs() < 0.02));
}
