//! Cost of the plant's RK4 step, simulated seconds per wall second in
//! process, and the lockstep loop over loopback UDP.
//!
//! `cargo bench -p morphlink-sim --bench plant`; figures in docs/benchmarks.md.

use criterion::{criterion_group, criterion_main, Criterion};
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};
use morphlink_sim::link::Endpoint;
use morphlink_sim::sitl::{Sitl, SitlOptions};
use morphlink_sim::{ActuatorCommand, Plant, PlantConfig};
use morphlink_vehicle::{ActuatorScaling, Vehicle};
use nalgebra::Vector3;
use std::hint::black_box;
use std::net::UdpSocket;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

fn plant_step(c: &mut Criterion) {
    let v = Vehicle::paper();
    let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -1.0), 0.15);
    let mut p = Plant::with_state(v.clone(), PlantConfig::default(), s);
    let cmd = ActuatorCommand::hover(&v, 0.15);
    c.bench_function("plant_step_rk4_1khz", |b| {
        b.iter(|| {
            p.step(black_box(&cmd));
        })
    });
    // With every optional effect on: drag, wind + gusts, motor and
    // measurement noise.
    let mut cfg = PlantConfig::default();
    cfg.drag.enabled = true;
    cfg.wind.enabled = true;
    cfg.wind.velocity = [1.0, 0.5, 0.0];
    cfg.wind.gust_std = [0.5, 0.5, 0.2];
    cfg.motor_noise.enabled = true;
    cfg.measurement_noise.amplitude = 0.01;
    let mut p = Plant::with_state(v.clone(), cfg, s);
    c.bench_function("plant_step_rk4_1khz_all_effects", |b| {
        b.iter(|| {
            p.step(black_box(&cmd));
        })
    });
}

/// 10 s of simulated hover at trim, no controllers: what `morphlink sim`'s
/// physics alone costs.
fn hover_10s(p: &Plant, cmd: &ActuatorCommand) -> Plant {
    let mut p = p.clone();
    p.advance(cmd, 10.0);
    assert_eq!(p.steps(), 10_000);
    p
}

/// CPU time this thread has run, from the scheduler's own accounting (wall
/// time on a shared machine counts the time other processes hold the core).
fn thread_cpu_time() -> Option<Duration> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = s.split_whitespace().next()?.parse().ok()?;
    Some(Duration::from_nanos(ns))
}

fn in_process(c: &mut Criterion) {
    let v = Vehicle::paper();
    let s = Plant::hover_state(&v, Vector3::new(0.0, 0.0, -1.0), 0.15);
    let p = Plant::with_state(v.clone(), PlantConfig::default(), s);
    let cmd = ActuatorCommand::hover(&v, 0.15);
    let mut g = c.benchmark_group("in_process");
    g.sample_size(20);
    g.bench_function("in_process_10s_hover", |b| {
        b.iter(|| hover_10s(black_box(&p), black_box(&cmd)))
    });
    g.finish();
    // The figure the target is stated in, from 20 more runs: the median
    // run's wall time, and the CPU time the thread really got.
    let mut wall = Vec::new();
    let cpu0 = thread_cpu_time();
    for _ in 0..20 {
        let t = Instant::now();
        black_box(hover_10s(&p, &cmd));
        wall.push(t.elapsed().as_secs_f64());
    }
    let cpu = cpu0
        .zip(thread_cpu_time())
        .map(|(a, b)| (b - a).as_secs_f64() / 20.0);
    wall.sort_by(f64::total_cmp);
    let median = wall[wall.len() / 2];
    print!(
        "in-process hover, 10 s simulated at 1 kHz, no controllers: {:.3} ms wall (median of 20), sim/wall = {:.0}",
        median * 1e3,
        10.0 / median
    );
    match cpu {
        Some(cpu) => println!("; {:.3} ms CPU, sim/CPU-s = {:.0}", cpu * 1e3, 10.0 / cpu),
        None => println!(),
    }
}

/// One lockstep hover of `sim_seconds`: the SITL in a thread, a client
/// answering every ATTITUDE (250 Hz) with a SET_ATTITUDE_TARGET. Returns the
/// wall time.
fn lockstep_hover(sim_seconds: f64) -> Duration {
    let v = Vehicle::paper();
    let scaling = ActuatorScaling::new(&v);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let port = sock.local_addr().unwrap().port();
    let ep: Endpoint = format!("udpout:127.0.0.1:{port}").parse().unwrap();
    let mut o = SitlOptions::new(ep, v.clone());
    o.lockstep = true;
    o.duration = Some(sim_seconds);
    o.initial_state = Some(Plant::hover_state(&v, Vector3::new(0.0, 0.0, -1.0), 0.18));
    let sitl = Sitl::new(o).unwrap();
    let started = Instant::now();
    let handle = std::thread::spawn(move || sitl.run(&AtomicBool::new(false)).unwrap());
    let hdr = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let mut buf = vec![0u8; 65536];
    let end_ms = (sim_seconds * 1000.0) as u32 - 4;
    let thrust = scaling.thrust_to_normalized(v.weight());
    'outer: loop {
        let (n, from) = sock.recv_from(&mut buf).unwrap();
        let mut r = MavlinkReader::new(&buf[..n]);
        while let Ok((_, msg)) = r.read_any_message::<MavMessage>() {
            if let MavMessage::ATTITUDE(a) = msg {
                let mut out = Vec::new();
                if a.time_boot_ms == 0 {
                    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                        param1: 1.0,
                        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        target_system: 1,
                        target_component: 1,
                        ..Default::default()
                    });
                    mavlink::write_versioned_msg(&mut out, MavlinkVersion::V2, hdr, &arm).unwrap();
                }
                let sp = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                    time_boot_ms: a.time_boot_ms,
                    q: [1.0, 0.0, 0.0, 0.0],
                    thrust,
                    target_system: 1,
                    target_component: 1,
                    type_mask: AttitudeTargetTypemask::from_bits_truncate(7),
                    ..Default::default()
                });
                mavlink::write_versioned_msg(&mut out, MavlinkVersion::V2, hdr, &sp).unwrap();
                sock.send_to(&out, from).unwrap();
                if a.time_boot_ms >= end_ms {
                    break 'outer;
                }
            }
        }
    }
    let summary = handle.join().unwrap();
    let wall = started.elapsed();
    assert!((summary.sim_time - sim_seconds).abs() < 1e-6);
    wall
}

fn lockstep(c: &mut Criterion) {
    let mut g = c.benchmark_group("lockstep_udp_loopback");
    g.sample_size(10);
    g.bench_function("hover_2s_250hz", |b| {
        b.iter_custom(|iters| (0..iters).map(|_| lockstep_hover(2.0)).sum())
    });
    g.finish();
    let wall = lockstep_hover(10.0).as_secs_f64();
    println!(
        "lockstep hover, 10 s simulated at 250 Hz over loopback UDP: {:.3} s wall, sim/wall = {:.1}",
        wall,
        10.0 / wall
    );
}

criterion_group!(benches, plant_step, in_process, lockstep);
criterion_main!(benches);
