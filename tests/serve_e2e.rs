//! `morphlink serve` end to end: the real binary, the real SITL in
//! lockstep, and a ground station speaking MAVLink over UDP. Waits are
//! event-driven (the next matching message) with bounded deadlines.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    MavCmd, MavMessage, MavMissionResult, MavMissionType, MavModeFlag, MavProtocolCapability,
    MavResult, MavType, COMMAND_LONG_DATA, MISSION_COUNT_DATA, MISSION_REQUEST_INT_DATA,
    MISSION_REQUEST_LIST_DATA,
};
use morphlink::gcs::command::command_long;
use morphlink::gcs::mission_protocol::{item_from_int, item_to_int};
use morphlink::mission::{load_mission_file, GeoPoint, LocalProjection, MissionItem};
use morphlink_test_station::rig::{Bins, Serve};
use morphlink_test_station::Station;

struct Proc(Child);
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sitl_bin() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_morphlink")).with_file_name("morphlink-sitl")
}

struct Rig {
    _serve: Serve,
    _sitl: Proc,
    gcs: Gcs,
    truth: PathBuf,
}

/// Start `serve` on free ports (port 0, learnt from its LISTEN lines),
/// then the SITL in lockstep sending to the service's FC port.
fn rig(name: &str, extra: &[&str]) -> Rig {
    rig_with(name, extra, &[])
}

/// The directory of rig `name`'s files (truth log, anything passed in).
fn rig_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("morphlink-serve-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// As [`rig`], with more SITL arguments.
fn rig_with(name: &str, extra: &[&str], sitl_extra: &[&str]) -> Rig {
    let dir = rig_dir(name);
    let bins = Bins {
        morphlink: env!("CARGO_BIN_EXE_morphlink").into(),
        sitl: sitl_bin(),
    };
    let serve = Serve::start(&bins, extra).unwrap();
    let (gcs_addr, fc_addr) = (serve.gcs, serve.fc);
    assert!(
        sitl_bin().exists(),
        "build morphlink-sitl first (cargo test --workspace)"
    );
    let truth = dir.join("truth.csv");
    let sitl = Proc(
        Command::new(sitl_bin())
            .args([
                "--fc",
                &format!("udpout:{fc_addr}"),
                "--lockstep",
                "--truth-log",
            ])
            .arg(&truth)
            .args(sitl_extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let gcs = Gcs::new(gcs_addr);
    Rig {
        _serve: serve,
        _sitl: sitl,
        gcs,
        truth,
    }
}

/// The shared test ground station, with this file's mission and command
/// steps.
struct Gcs(Station);

impl std::ops::Deref for Gcs {
    type Target = Station;
    fn deref(&self) -> &Station {
        &self.0
    }
}

impl std::ops::DerefMut for Gcs {
    fn deref_mut(&mut self) -> &mut Station {
        &mut self.0
    }
}

impl Gcs {
    fn new(to: SocketAddr) -> Gcs {
        let mut g = Gcs(Station::connect(to, Duration::from_millis(200)).unwrap());
        g.heartbeat();
        g
    }

    fn command(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        self.command_texts(command, p).0
    }

    /// A command's result and the STATUSTEXTs before its ACK (a refusal
    /// says why there).
    fn command_texts(&mut self, command: MavCmd, p: [f32; 7]) -> (MavResult, Vec<String>) {
        self.send(&command_long(command, p, (1, 1), 0));
        let mut texts = Vec::new();
        let result = self.wait(5.0, |m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            MavMessage::STATUSTEXT(s) => {
                texts.push(text(&s.text[..]));
                None
            }
            _ => None,
        });
        (result, texts)
    }

    /// Until a STATUSTEXT containing `end` (or a failsafe's): the
    /// MISSION_ITEM_REACHED seqs and the STATUSTEXTs seen.
    fn fly_until(&mut self, end: &str) -> (Vec<u16>, Vec<String>) {
        let (mut reached, mut texts) = (Vec::new(), Vec::new());
        self.wait(600.0, |m| match m {
            MavMessage::MISSION_ITEM_REACHED(r) => {
                reached.push(r.seq);
                None
            }
            MavMessage::STATUSTEXT(s) => {
                let t = text(&s.text[..]);
                let done = t.contains(end) || t.contains("Failsafe");
                texts.push(t);
                done.then_some(())
            }
            _ => None,
        });
        (reached, texts)
    }

    /// Upload `items` (must be accepted), then arm.
    fn upload_and_arm(&mut self, items: &[MissionItem]) {
        let (ack, texts) = self.upload(items);
        assert_eq!(ack, MavMissionResult::MAV_MISSION_ACCEPTED, "{texts:?}");
        assert_eq!(
            self.command(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0., 0., 0., 0., 0., 0.]
            ),
            MavResult::MAV_RESULT_ACCEPTED
        );
    }

    /// Upload; returns the final ACK code and the STATUSTEXTs seen.
    fn upload(&mut self, items: &[MissionItem]) -> (MavMissionResult, Vec<String>) {
        self.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        }));
        let mut texts = Vec::new();
        loop {
            enum Got {
                Req(u16),
                Ack(MavMissionResult),
            }
            let got = self.wait(240.0, |m| match m {
                MavMessage::MISSION_REQUEST_INT(r) => Some(Got::Req(r.seq)),
                MavMessage::MISSION_ACK(a) => Some(Got::Ack(a.mavtype)),
                MavMessage::STATUSTEXT(s) => {
                    texts.push(text(&s.text[..]));
                    None
                }
                _ => None,
            });
            match got {
                Got::Req(s) => {
                    let it = item_to_int(&items[s as usize], 1, 1).unwrap();
                    self.send(&MavMessage::MISSION_ITEM_INT(it));
                }
                Got::Ack(a) => {
                    // The plan summary / refusal follows or precedes the ACK.
                    // (a refusal's text comes before its ACK, a success's
                    // summary after it).
                    if a == MavMissionResult::MAV_MISSION_ACCEPTED {
                        let extra = self.wait(3.0, |m| match m {
                            MavMessage::STATUSTEXT(s) => Some(text(&s.text[..])),
                            _ => None,
                        });
                        texts.push(extra);
                    }
                    return (a, texts);
                }
            }
        }
    }

    fn download(&mut self) -> Vec<MissionItem> {
        self.send(&MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        ));
        let n = self.wait(5.0, |m| match m {
            MavMessage::MISSION_COUNT(c) => Some(c.count),
            _ => None,
        });
        (0..n)
            .map(|s| {
                self.send(&MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq: s,
                    target_system: 1,
                    target_component: 1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                }));
                self.wait(5.0, |m| match m {
                    MavMessage::MISSION_ITEM_INT(d) if d.seq == s => Some(item_from_int(d)),
                    _ => None,
                })
            })
            .collect()
    }
}

fn text(b: &[u8]) -> String {
    let end = b.iter().position(|c| *c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

fn mission(name: &str) -> Vec<MissionItem> {
    load_mission_file(&repo().join("mission").join(name)).unwrap()
}

/// A shipped (MAV_FRAME_GLOBAL_RELATIVE_ALT) item's point in local NED
/// about the SITL's default home, m.
fn ned(it: &MissionItem) -> [f64; 3] {
    let (n, e) = LocalProjection::new(GeoPoint::DEFAULT_HOME).project(it.x, it.y);
    [n, e, -it.z]
}

fn same(a: &MissionItem, b: &MissionItem) -> bool {
    let f = |x: f64, y: f64| (x.is_nan() && y.is_nan()) || (x - y).abs() <= 1e-6 * x.abs().max(1.0);
    a.seq == b.seq
        && a.command == b.command
        && a.frame == b.frame
        && a.params.iter().zip(b.params).all(|(x, y)| f(*x, y))
        && f(a.x, b.x)
        && f(a.y, b.y)
        && f(a.z, b.z)
}

#[test]
fn identity_commands_and_atomic_mission_uploads() {
    let mut r = rig("identity", &[]);
    let g = &mut r.gcs;
    let hb = g.wait(5.0, |m| match m {
        MavMessage::HEARTBEAT(h) => Some(h.clone()),
        _ => None,
    });
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert!(!hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));

    // AUTOPILOT_VERSION on REQUEST_MESSAGE(148), with the capability bits.
    assert_eq!(
        g.command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0., 0., 0., 0., 0., 0.]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let caps = g.wait(5.0, |m| match m {
        MavMessage::AUTOPILOT_VERSION(v) => Some(v.capabilities),
        _ => None,
    });
    for c in [
        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2,
    ] {
        assert!(caps.contains(c), "{caps:?} lacks {c:?}");
    }
    // Unsupported command, and a refused transition (no plan).
    assert_eq!(
        g.command(
            MavCmd::MAV_CMD_DO_SET_SERVO,
            [1.0, 1500.0, 0., 0., 0., 0., 0.]
        ),
        MavResult::MAV_RESULT_UNSUPPORTED
    );
    assert_eq!(
        g.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
        MavResult::MAV_RESULT_DENIED
    );

    // Telemetry relayed from the SITL.
    g.wait(5.0, |m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    g.wait(5.0, |m| match m {
        MavMessage::NAMED_VALUE_FLOAT(n) if text(&n.name[..]) == "ARM_LEN" => Some(()),
        _ => None,
    });

    // The flyable mission is planned and accepted with its summary.
    let good = mission("paper_corridor.plan");
    let (ack, texts) = g.upload(&good);
    assert_eq!(ack, MavMissionResult::MAV_MISSION_ACCEPTED, "{texts:?}");
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("legs ") && t.contains("planned in")),
        "{texts:?}"
    );

    // The 2 s one is infeasible: refused with a reason, old mission kept.
    let (ack, texts) = g.upload(&mission("paper_corridor_2s.plan"));
    assert_ne!(ack, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert!(texts.iter().any(|t| t.contains("refused")), "{texts:?}");
    let back = g.download();
    assert_eq!(back.len(), good.len());
    for (a, b) in back.iter().zip(&good) {
        assert!(same(a, b), "{a:?} != {b:?}");
    }
}

#[test]
fn flies_the_paper_mission_end_to_end() {
    let mut r = rig("fly", &[]);
    let g = &mut r.gcs;
    g.wait(5.0, |m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    let good = mission("paper_corridor.plan");
    g.upload_and_arm(&good);
    assert_eq!(
        g.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let (reached, texts) = g.fly_until("Landed: disarmed");
    assert!(texts.iter().any(|t| t == "Landed: disarmed"), "{texts:?}");
    // One MISSION_ITEM_REACHED per navigation waypoint of the plan.
    let nav: Vec<u16> = good
        .iter()
        .filter(|i| i.command == 16 && i.seq > 0)
        .map(|i| i.seq)
        .collect();
    assert_eq!(reached, nav, "{texts:?}");
    // The SITL's truth log: every waypoint passed closely, the corridor
    // leg (item 4 applies to the leg from item 3 to item 5) flown with a
    // non-negative clearance D − |offset| − arm, landed at home.
    let rows = truth_rows(&r.truth);
    let p = |r: &[f64]| [r[1], r[2], r[3]];
    let dist = |a: [f64; 3], b: [f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let closest = |w: [f64; 3]| {
        (0..rows.len())
            .min_by(|&i, &j| dist(p(&rows[i]), w).total_cmp(&dist(p(&rows[j]), w)))
            .unwrap()
    };
    for it in good.iter().filter(|i| i.command == 16 && i.seq > 0) {
        let w = ned(it);
        let d = dist(p(&rows[closest(w)]), w);
        assert!(d < 0.15, "waypoint {} missed by {d:.3} m", it.seq);
    }
    let corridor = good.iter().find(|i| i.command == 31010).unwrap();
    let (d_phys, _) = (corridor.params[1], corridor.params[0]);
    let (a, b) = (ned(&good[3]), ned(&good[5]));
    let (ia, ib) = (closest(a), closest(b));
    assert!(ia < ib);
    let len = dist(a, b);
    let u: Vec<f64> = (0..3).map(|k| (b[k] - a[k]) / len).collect();
    let mut min_clearance = f64::INFINITY;
    for r in &rows[ia..=ib] {
        let ap: Vec<f64> = (0..3).map(|k| r[1 + k] - a[k]).collect();
        let s: f64 = (0..3).map(|k| ap[k] * u[k]).sum();
        let off = (0..3)
            .map(|k| (ap[k] - s * u[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        min_clearance = min_clearance.min(d_phys - off - r[13]);
    }
    assert!(
        min_clearance >= 0.0,
        "corridor clearance {min_clearance:.4} m"
    );
    let tilt = rows
        .iter()
        .map(|r| r[7].abs().max(r[8].abs()))
        .fold(0.0, f64::max);
    assert!(tilt < 0.6, "max tilt {tilt:.3} rad");
    let last = rows.last().unwrap();
    assert!(
        last[3].abs() < 0.02 && last[1].hypot(last[2]) < 0.2,
        "ended at {last:?}"
    );
    eprintln!(
        "flown: min corridor clearance {min_clearance:.4} m, max tilt {tilt:.3} rad, end {:?}",
        p(last)
    );
}

/// Complete numeric rows of the truth CSV (the last one may be cut off
/// when the SITL is killed): t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,arm,...
fn truth_rows(path: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..4], &["t", "x", "y", "z"]);
    assert_eq!(header[13], "arm");
    lines
        .map(|l| {
            l.split(',')
                .map(|v| v.parse::<f64>())
                .collect::<Result<Vec<_>, _>>()
        })
        .filter_map(|r| r.ok().filter(|r| r.len() == header.len()))
        .collect()
}

/// A local-NED item (frame 1), seq as given.
fn local(seq: u16, command: u16, x: f64, y: f64, z: f64) -> MissionItem {
    MissionItem {
        seq,
        frame: 1,
        command,
        current: seq == 0,
        autocontinue: true,
        params: [0.0, 0.0, 0.0, f64::NAN],
        x,
        y,
        z,
    }
}

/// Once the FC's state is in: upload the paper mission, arm, start it.
fn start_paper_mission(g: &mut Gcs) {
    g.wait(5.0, |m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    g.upload_and_arm(&mission("paper_corridor.plan"));
    assert_eq!(
        g.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
}

#[test]
fn mid_flight_upload_takes_over_and_a_refused_one_changes_nothing() {
    let mut r = rig("replan", &[]);
    let g = &mut r.gcs;
    start_paper_mission(g);
    let reached = |g: &mut Gcs, secs: f64| {
        g.wait(secs, |m| match m {
            MavMessage::MISSION_ITEM_REACHED(r) => Some(r.seq),
            _ => None,
        })
    };
    assert_eq!(reached(g, 300.0), 2);

    // Refused mid-flight (corridor narrower than the arms): the old
    // mission goes on, its next waypoint reached.
    let (ack, texts) = g.upload(&mission("too_narrow.plan"));
    assert_eq!(
        ack,
        MavMissionResult::MAV_MISSION_INVALID_PARAM1,
        "{texts:?}"
    );
    assert!(texts.iter().any(|t| t.contains("refused")), "{texts:?}");
    assert_eq!(reached(g, 300.0), 3);

    // Accepted mid-flight: a take-off (not flown again), two waypoints,
    // land. It takes over on the corridor leg, from the moving reference.
    let new = vec![
        local(0, 22, 0.0, 0.0, -1.0),
        local(1, 16, 2.0, 3.0, -2.5),
        local(2, 16, 0.5, 0.5, -1.5),
        local(3, 21, 0.5, 0.5, 0.0),
    ];
    let (ack, texts) = g.upload(&new);
    assert_eq!(ack, MavMissionResult::MAV_MISSION_ACCEPTED, "{texts:?}");
    let (seen, texts) = g.fly_until("Landed: disarmed");
    assert_eq!(
        texts.last().map(String::as_str),
        Some("Landed: disarmed"),
        "{texts:?}"
    );
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("New mission takes over in")),
        "{texts:?}"
    );
    assert_eq!(seen, vec![1, 2], "the new mission's waypoints, in order");
    // The download is the new mission.
    let back = g.download();
    assert_eq!(back.len(), new.len());
    assert!(back.iter().zip(&new).all(|(a, b)| same(a, b)), "{back:?}");

    // Truth: both new waypoints passed closely, no tilt spike at the seam,
    // landed under the last waypoint. (Where the take-over happens depends
    // on how fast the lockstep SITL runs against the planning time; the
    // seam's continuity is the unit test's.)
    let rows = truth_rows(&r.truth);
    let dist = |r: &[f64], w: [f64; 3]| {
        ((r[1] - w[0]).powi(2) + (r[2] - w[1]).powi(2) + (r[3] - w[2]).powi(2)).sqrt()
    };
    let near = |w: [f64; 3]| {
        rows.iter()
            .map(|r| dist(r, w))
            .fold(f64::INFINITY, f64::min)
    };
    for w in [[2.0, 3.0, -2.5], [0.5, 0.5, -1.5]] {
        assert!(
            near(w) < 0.15,
            "new waypoint {w:?} missed by {:.3} m",
            near(w)
        );
    }
    let tilt = rows
        .iter()
        .map(|r| r[7].abs().max(r[8].abs()))
        .fold(0.0, f64::max);
    assert!(tilt < 0.6, "max tilt {tilt:.3} rad");
    let last = rows.last().unwrap();
    assert!(
        last[3].abs() < 0.02 && (last[1] - 0.5).hypot(last[2] - 0.5) < 0.2,
        "ended at {last:?}"
    );
}

fn home_position(g: &mut Gcs) -> (f64, f64, f64) {
    assert_eq!(
        g.command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [242.0, 0., 0., 0., 0., 0., 0.]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    g.wait(5.0, |m| match m {
        MavMessage::HOME_POSITION(h) => Some((
            h.latitude as f64 * 1e-7,
            h.longitude as f64 * 1e-7,
            h.altitude as f64 * 1e-3,
        )),
        _ => None,
    })
}

#[test]
fn home_is_learnt_from_the_fc_and_global_missions_fly_about_it() {
    // The SITL far from the default home; serve without --home.
    let (lat, lon, alt) = (-33.865, 151.209, 30.0);
    let mut r = rig_with("home", &[], &["--home=-33.865,151.209,30"]);
    let g = &mut r.gcs;
    g.wait(5.0, |m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    let (hl, ho, ha) = home_position(g);
    assert!(
        (hl - lat).abs() < 2e-7 && (ho - lon).abs() < 2e-7 && (ha - alt).abs() < 0.01,
        "home {hl}, {ho}, {ha}"
    );
    // A mission in GLOBAL_RELATIVE_ALT without a home item: take off to
    // 1.5 m, a waypoint 4 m north and 3 m east of home at 2 m, land there.
    let (dlat, dlon) = (
        (4.0 / 6_371_000.0f64).to_degrees(),
        (3.0 / (6_371_000.0 * lat.to_radians().cos())).to_degrees(),
    );
    let global = |seq, command, x, y, z| MissionItem {
        frame: 3,
        ..local(seq, command, x, y, z)
    };
    let items = vec![
        global(0, 22, lat, lon, 1.5),
        global(1, 16, lat + dlat, lon + dlon, 2.0),
        global(2, 21, lat + dlat, lon + dlon, 0.0),
    ];
    let (ack, texts) = g.upload(&items);
    assert_eq!(ack, MavMissionResult::MAV_MISSION_ACCEPTED, "{texts:?}");
    for (c, p) in [
        (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
        (MavCmd::MAV_CMD_MISSION_START, 0.0),
    ] {
        assert_eq!(
            g.command(c, [p, 0., 0., 0., 0., 0., 0.]),
            MavResult::MAV_RESULT_ACCEPTED
        );
    }
    let mut seen = Vec::new();
    g.wait(300.0, |m| match m {
        MavMessage::MISSION_ITEM_REACHED(r) => {
            seen.push(r.seq);
            None
        }
        MavMessage::STATUSTEXT(s) => {
            let t = text(&s.text[..]);
            (t.contains("Landed: disarmed") || t.contains("Failsafe")).then_some(t)
        }
        _ => None,
    });
    assert_eq!(seen, vec![1]);
    let rows = truth_rows(&r.truth);
    let near = rows
        .iter()
        .map(|r| ((r[1] - 4.0).powi(2) + (r[2] - 3.0).powi(2) + (r[3] + 2.0).powi(2)).sqrt())
        .fold(f64::INFINITY, f64::min);
    assert!(near < 0.15, "waypoint (4, 3, -2) missed by {near:.3} m");
    drop(r);

    // --home overrides what the FC says.
    let mut r = rig("home-override", &["--home", "10,20,100"]);
    r.gcs.wait(5.0, |m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    let (hl, ho, ha) = home_position(&mut r.gcs);
    assert!((hl - 10.0).abs() < 1e-7 && (ho - 20.0).abs() < 1e-7 && (ha - 100.0).abs() < 1e-3);
}

#[test]
fn signing_key_signs_the_ground_station_link_only() {
    use mavlink::{SigningConfig, SigningData};
    let dir = std::env::temp_dir().join(format!("morphlink-serve-{}-key", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("key.txt");
    std::fs::write(&key_file, "ground station passphrase").unwrap();
    let key = morphlink::link::signing::load_key(&key_file).unwrap();
    // The SITL does not sign: the FC link must take it unsigned.
    let mut r = rig("signed", &["--signing-key", key_file.to_str().unwrap()]);
    let g = &mut r.gcs;
    let ack = |g: &mut Gcs, cmd: MavCmd, p1: f32| {
        g.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p1,
            command: cmd,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        g.wait_opt(2.0, |m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == cmd => Some(a.result),
            _ => None,
        })
    };
    // Unsigned from the ground station: ignored.
    assert_eq!(ack(g, MavCmd::MAV_CMD_REQUEST_MESSAGE, 148.0), None);
    let signing = SigningData::from_config(SigningConfig::new(key, 1, true, false));
    g.signer = Some(Box::new(move |h, m| {
        morphlink::link::signing::encode_signed(&signing, h, m)
    }));
    // Telemetry goes only to a peer that sent a correctly signed HEARTBEAT.
    g.heartbeat();
    assert_eq!(
        ack(g, MavCmd::MAV_CMD_REQUEST_MESSAGE, 148.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    // Arming needs fresh FC state: the unsigned SITL's telemetry got in.
    assert_eq!(
        ack(g, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    // Everything to the ground station is signed, the FC's relayed
    // GLOBAL_POSITION_INT (passed on, not the service's own) included.
    let (mut own, mut relayed) = (0, 0);
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline && (own < 5 || relayed < 5) {
        for f in g.recv() {
            assert!(f.signed, "unsigned frame {} to the GCS", f.msg_id);
            if f.msg_id == 33 {
                relayed += 1;
            } else {
                own += 1;
            }
        }
    }
    assert!(own >= 5 && relayed >= 5, "{own} {relayed}");
}

/// Numeric rows of a CSV with the named columns picked out.
fn csv_columns(path: &Path, names: &[&str]) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let idx: Vec<usize> = names
        .iter()
        .map(|n| header.iter().position(|h| h == n).unwrap())
        .collect();
    lines
        .filter_map(|l| {
            let f: Vec<f64> = l.split(',').filter_map(|v| v.parse().ok()).collect();
            (f.len() == header.len()).then(|| idx.iter().map(|&i| f[i]).collect())
        })
        .collect()
}

/// MISSION_START with param1 = `first`; then, until the mission ends in
/// hover, the MISSION_ITEM_REACHED seqs and the STATUSTEXTs.
fn start_and_fly(g: &mut Gcs, first: f32) -> (Vec<u16>, Vec<String>) {
    let mut p = [0.0; 7];
    p[0] = first;
    assert_eq!(
        g.command(MavCmd::MAV_CMD_MISSION_START, p),
        MavResult::MAV_RESULT_ACCEPTED
    );
    g.fly_until("Mission complete")
}

fn mission_current(g: &mut Gcs) -> u16 {
    g.wait(5.0, |m| match m {
        MavMessage::MISSION_CURRENT(c) => Some(c.seq),
        _ => None,
    })
}

#[test]
fn mission_start_restarts_a_completed_mission_and_starts_at_param1() {
    let log = rig_dir("resume").join("flight.csv");
    let mut r = rig("resume", &["--flight-log", log.to_str().unwrap()]);
    let g = &mut r.gcs;
    g.wait(5.0, |m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    // A short square ending in hover, its second leg in a corridor that
    // needs a short arm (so a start there must morph on the way).
    let mut corridor = local(2, 31010, 0.0, 0.0, 0.0);
    corridor.frame = 2;
    corridor.params = [0.15, 0.2, 0.0, 0.0];
    let items = vec![
        local(0, 22, 0.0, 0.0, -1.0),
        local(1, 16, 3.0, 0.0, -1.5),
        corridor,
        local(3, 16, 3.0, 3.0, -1.5),
        local(4, 16, 0.0, 3.0, -1.0),
        local(5, 16, 0.0, 0.0, -1.0),
    ];
    let nav = [1, 3, 4, 5];
    g.upload_and_arm(&items);

    // Invalid first items: DENIED with a reason, still armed on the
    // ground at item 0.
    for bad in [6.0, 99.0, 2.5, -1.0, f32::INFINITY] {
        let mut p = [0.0; 7];
        p[0] = bad;
        let (res, why) = g.command_texts(MavCmd::MAV_CMD_MISSION_START, p);
        assert_eq!(res, MavResult::MAV_RESULT_DENIED, "first item {bad}");
        assert!(why.iter().any(|t| t.contains("first item")), "{why:?}");
    }
    let mode = g.wait(5.0, |m| match m {
        MavMessage::HEARTBEAT(h) => Some(h.custom_mode),
        _ => None,
    });
    // PX4 AUTO.LOITER (main 4, sub 3): armed on the ground, holding.
    assert_eq!(mode, 4 << 16 | 3 << 24, "armed on the ground");
    assert_eq!(mission_current(g), 0);

    // The whole mission, then a bare MISSION_START flies all of it again.
    for run in 0..2 {
        let (reached, texts) = start_and_fly(g, 0.0);
        assert_eq!(reached, nav, "run {run}: {texts:?}");
        assert_eq!(
            texts.last().map(String::as_str),
            Some("Mission complete: holding"),
            "run {run}: {texts:?}"
        );
        // Completed: what a MISSION_START flies next is the first leg.
        assert_eq!(mission_current(g), nav[0], "run {run}");
    }

    // From hover at the end, param1 = 3 (a middle waypoint, the corridor
    // leg's end): to item 1's point, then items 3, 4, 5 from rest there.
    let (reached, texts) = start_and_fly(g, 3.0);
    assert_eq!(reached, [3, 4, 5], "{texts:?}");
    assert_eq!(
        texts.last().map(String::as_str),
        Some("Mission complete: holding"),
        "{texts:?}"
    );
    // The logs are buffered: a second of hold (many more rows at lockstep
    // speed) puts the mission's rows on disk.
    for _ in 0..2 {
        g.wait(5.0, |m| matches!(m, MavMessage::HEARTBEAT(_)).then_some(()));
    }

    // Tracking error, the SITL's truth against the reference flown at the
    // same FC time, in each of the three mission phases. Starting mid-plan
    // from rest used to step the reference to the plan's speed there (and
    // trip FS_TRACK_ERR, 2 m); flown as planned it stays within about 1 cm.
    let truth: HashMap<i64, [f64; 3]> = csv_columns(&r.truth, &["t", "x", "y", "z"])
        .into_iter()
        .map(|v| ((v[0] * 1000.0).round() as i64, [v[1], v[2], v[3]]))
        .collect();
    let steps = csv_columns(&log, &["t", "mode", "x_ref", "y_ref", "z_ref"]);
    let mut phases: Vec<f64> = Vec::new();
    let mut in_mission = false;
    for s in &steps {
        let mission = s[1] == 3.0;
        if mission && !in_mission {
            phases.push(0.0);
        }
        in_mission = mission;
        let Some(p) = truth.get(&((s[0] * 1000.0).round() as i64)) else {
            continue;
        };
        if mission {
            let e = ((p[0] - s[2]).powi(2) + (p[1] - s[3]).powi(2) + (p[2] - s[4]).powi(2)).sqrt();
            let last = phases.last_mut().unwrap();
            *last = last.max(e);
        }
    }
    eprintln!("max tracking error per mission phase: {phases:?}");
    assert_eq!(phases.len(), 3, "{phases:?}");
    for (k, e) in phases.iter().enumerate() {
        assert!(*e < 0.1, "phase {k}: tracking error {e:.3} m");
    }
}

/// Missions as real ground stations send them (issue 12): a take-off-only
/// one (take off, hover, land) and one shaped like ArduPilot's autotest
/// `copter_mission.txt` (CONDITION_YAW, LOITER_TIME, DO_JUMP, RTL), both
/// accepted and flown to the landing.
#[test]
fn a_takeoff_only_mission_and_a_copter_shaped_one_are_flown() {
    let mut r = rig("real-missions", &[]);
    let g = &mut r.gcs;
    g.wait(5.0, |m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    let hover = morphlink::mission::parse_waypoints(
        "QGC WPL 110\n\
         0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488\t1\n\
         1\t0\t3\t22\t0\t0\t0\t0\t47.397742\t8.545594\t2\t1\n\
         2\t0\t3\t19\t3\t0\t0\t0\t0\t0\t2\t1\n\
         3\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1\n",
    )
    .unwrap();
    g.upload_and_arm(&hover);
    let (reached, texts) = start_and_fly(g, 0.0);
    assert!(reached.is_empty(), "no waypoint: {reached:?}");
    let (_, more) = g.fly_until("Landed: disarmed");
    assert!(
        more.iter().any(|t| t == "Landed: disarmed"),
        "{texts:?} {more:?}"
    );
    // Truth: up to 2 m, held there at least the loiter's 3 s, back down.
    let rows = truth_rows(&r.truth);
    let top = rows.iter().map(|r| -r[3]).fold(f64::MIN, f64::max);
    assert!((top - 2.0).abs() < 0.1, "top {top}");
    let at_top: Vec<f64> = rows
        .iter()
        .filter(|r| (r[3] + 2.0).abs() < 0.05)
        .map(|r| r[0])
        .collect();
    let held = at_top.last().unwrap() - at_top.first().unwrap();
    assert!(held >= 3.0, "held {held} s");
    assert!(rows.last().unwrap()[3] > -0.1, "landed");

    // The copter mission: accepted with the warning for its CONDITION_YAW,
    // flown with items 8 and 9 twice (DO_JUMP), then RTL lands at home.
    let copter =
        load_mission_file(&repo().join("tests/data/copter_mission_shape.waypoints")).unwrap();
    let (ack, texts) = g.upload(&copter);
    assert_eq!(ack, MavMissionResult::MAV_MISSION_ACCEPTED, "{texts:?}");
    // The warning follows the plan's summary.
    let (_, texts) = g.fly_until("ignored");
    assert_eq!(
        texts.last().map(String::as_str),
        Some("item 3: yaw cmd ignored: plan keeps heading 0")
    );
    assert_eq!(
        g.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let (reached, _) = start_and_fly(g, 0.0);
    assert_eq!(reached, vec![2, 5, 6, 7, 8, 9, 8, 9]);
    let (_, texts) = g.fly_until("Landed: disarmed");
    assert!(
        texts.iter().any(|t| t == "Returning to launch"),
        "{texts:?}"
    );
    let last = truth_rows(&r.truth).last().unwrap().clone();
    assert!(last[1].hypot(last[2]) < 0.2 && last[3] > -0.1, "{last:?}");
}

/// Tilt (rad) of a truth row: the angle between body down and NED down.
fn row_tilt(r: &[f64]) -> f64 {
    (r[7].cos() * r[8].cos()).clamp(-1.0, 1.0).acos()
}

/// Crash checks on the SITL's truth: the largest tilt, and the speed of
/// every touch-down after take-off (the row before z reaches the ground).
fn tilt_and_touchdowns(rows: &[Vec<f64>]) -> (f64, Vec<f64>) {
    let tilt = rows.iter().map(|r| row_tilt(r)).fold(0.0, f64::max);
    let speed = |r: &[f64]| (r[4].powi(2) + r[5].powi(2) + r[6].powi(2)).sqrt();
    let touchdowns = rows
        .windows(2)
        .filter(|w| w[0][3] < 0.0 && w[1][3] >= 0.0)
        .map(|w| speed(&w[0]))
        .collect();
    (tilt, touchdowns)
}

/// The paper mission with the FC's telemetry stalled for `secs` from 13 s
/// after arming (mid-mission, in the corridor): the service must not fly
/// on stale state, must resume (or leave the FC its landing) without a
/// crash, and must say what happened. Returns the STATUSTEXTs.
fn stall_mid_mission(name: &str, secs: f64) -> Vec<String> {
    let stall = format!("13:{secs}");
    let mut r = rig_with(name, &[], &["--stall", &stall]);
    let g = &mut r.gcs;
    start_paper_mission(g);
    // Until landed, or held after the state came back.
    let mut texts = Vec::new();
    g.wait(300.0, |m| match m {
        MavMessage::STATUSTEXT(s) => {
            let t = text(&s.text[..]);
            let done = t.contains("Landed") || t.contains("back after") && t.contains("holding");
            texts.push(t);
            done.then_some(())
        }
        _ => None,
    });
    // A few seconds more of flight (hover, or on the ground) in the log;
    // a landing the FC took over is reported meanwhile.
    let mut end = std::time::Instant::now() + Duration::from_secs(3);
    while std::time::Instant::now() < end {
        if let Some(t) = g.wait_opt(0.5, |m| match m {
            MavMessage::STATUSTEXT(s) => Some(text(&s.text[..])),
            _ => None,
        }) {
            if t.contains("the FC is landing") {
                end = std::time::Instant::now() + Duration::from_secs(60);
            }
            let landed = t.contains("Landed");
            texts.push(t);
            if landed {
                end = end.min(std::time::Instant::now() + Duration::from_secs(2));
            }
        }
    }
    let rows = truth_rows(&r.truth);
    let (tilt, touchdowns) = tilt_and_touchdowns(&rows);
    eprintln!(
        "stall {secs} s: max tilt {:.1} deg, touch-downs {touchdowns:?} m/s, texts {texts:?}",
        tilt.to_degrees()
    );
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("Failsafe: FC state stale")),
        "{texts:?}"
    );
    assert!(
        tilt < 45f64.to_radians(),
        "tilt {:.1} deg",
        tilt.to_degrees()
    );
    assert!(touchdowns.iter().all(|v| *v <= 1.0), "{touchdowns:?}");
    assert!(!texts.iter().any(|t| t.contains("Crash")), "{texts:?}");
    let last = rows.last().unwrap();
    if texts.iter().any(|t| t.starts_with("Landed")) {
        // On the ground, motors stopped.
        assert!(last[3] >= -0.01, "{last:?}");
        assert!(last[15..19].iter().all(|w| *w < 1.0), "{last:?}");
    } else {
        // Hovering: the last second still, clear of the ground.
        let t_end = last[0];
        for r in rows.iter().filter(|r| r[0] > t_end - 1.0) {
            let v = (r[4].powi(2) + r[5].powi(2) + r[6].powi(2)).sqrt();
            assert!(v < 0.1 && r[3] < -0.3, "not hovering: {r:?}");
        }
    }
    texts
}

#[test]
fn fc_stale_half_a_second_mid_mission_brakes_and_holds() {
    let texts = stall_mid_mission("stall-0.5", 0.5);
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("FC state back after 0.5")),
        "{texts:?}"
    );
}

#[test]
fn fc_stale_two_seconds_mid_mission_the_fc_lands_and_the_service_follows() {
    let texts = stall_mid_mission("stall-2", 2.0);
    assert!(
        texts.iter().any(|t| t.contains("the FC is landing")),
        "{texts:?}"
    );
    // Whichever saw the touch-down first (the FC at once, the service's
    // land detector after its dwell) disarmed.
    assert!(
        texts.iter().any(|t| t.starts_with("Landed: disarmed")),
        "{texts:?}"
    );
}

#[test]
fn fc_stale_five_seconds_mid_mission_lands_without_a_crash() {
    let texts = stall_mid_mission("stall-5", 5.0);
    assert!(texts.iter().any(|t| t.starts_with("Landed")), "{texts:?}");
}

#[test]
fn disarm_on_the_ground_works_whatever_the_mode() {
    use mavlink::dialects::common::{MavParamType, PARAM_SET_DATA};
    let mut r = rig("disarm-ground", &[]);
    let g = &mut r.gcs;
    g.wait(5.0, |m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    let set = |g: &mut Gcs, name: &str, value: f32| {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        g.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        let got = g.wait(5.0, |m| match m {
            MavMessage::PARAM_VALUE(p) if text(&p.param_id[..]) == name => Some(p.param_value),
            _ => None,
        });
        assert_eq!(got, value);
    };
    let arm = |g: &mut Gcs, p1: f32| {
        g.command_texts(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [p1, 0., 0., 0., 0., 0., 0.],
        )
    };
    let takeoff = [0., 0., 0., 0., 0., 0., 1.0];
    // A take-off so slow (0.05 m/s: 1 mm in its first 2 s) that the
    // vehicle is still on the ground right after it is accepted, while the
    // mode says take-off (lockstep runs fast: no waiting for a heartbeat).
    set(g, "TKO_SPEED", 0.05);
    assert_eq!(arm(g, 1.0).0, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(
        g.command(MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let (res, texts) = arm(g, 0.0);
    assert_eq!(res, MavResult::MAV_RESULT_ACCEPTED, "{texts:?}");
    g.wait(5.0, |m| match m {
        MavMessage::HEARTBEAT(h)
            if !h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED) =>
        {
            Some(())
        }
        _ => None,
    });
    // In the air it is refused (a force disarm is the only way).
    set(g, "TKO_SPEED", 0.5);
    assert_eq!(arm(g, 1.0).0, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(
        g.command(MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff),
        MavResult::MAV_RESULT_ACCEPTED
    );
    g.fly_until("Holding");
    let (res, texts) = arm(g, 0.0);
    assert_eq!(res, MavResult::MAV_RESULT_DENIED, "{texts:?}");
    assert!(texts.iter().any(|t| t.contains("in flight")), "{texts:?}");
    assert_eq!(
        g.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    g.fly_until("Landed: disarmed");
    let rows = truth_rows(&r.truth);
    let (tilt, touchdowns) = tilt_and_touchdowns(&rows);
    assert!(
        tilt < 0.3 && touchdowns.iter().all(|v| *v < 0.5),
        "{touchdowns:?}"
    );
}
