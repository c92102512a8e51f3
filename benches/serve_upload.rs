//! Mission upload to the real `morphlink serve` over loopback (issue 5 §7):
//! a generated 500-item mission, from MISSION_COUNT to the final
//! MISSION_ACK, planning included. A second case has the same 500 items
//! with the last waypoint's altitude NaN, refused by validation before
//! any planning: the protocol's share of the time.
//!
//! `cargo build --release --workspace && cargo bench --bench serve_upload`

use morphlink_test_station::rig as serve_rig;

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use mavlink::dialects::common::MavMissionResult;
use morphlink::mission::cmd;
use serve_rig::{zigzag_mission, Bins, Gcs, Serve};

fn uploads(c: &mut Criterion) {
    let rig = Bins::find().and_then(|b| {
        let serve = Serve::start(&b, &[])?;
        let gcs = Gcs::connect(serve.gcs, 255)?;
        Ok((serve, gcs))
    });
    let (_serve, mut gcs) = match rig {
        Ok(r) => r,
        Err(e) => {
            eprintln!("serve_upload: {e}");
            std::process::exit(2);
        }
    };
    let good = zigzag_mission(500);
    let mut bad = good.clone();
    if let Some(wp) = bad
        .iter_mut()
        .rev()
        .find(|i| i.command == cmd::NAV_WAYPOINT)
    {
        wp.z = f64::NAN;
    }

    let mut g = c.benchmark_group("serve_upload");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(12));
    g.bench_function("500_items_planned_until_final_ack", |b| {
        b.iter(|| {
            let u = gcs.upload(black_box(&good), 120.0);
            match u {
                Ok(u) if u.result == MavMissionResult::MAV_MISSION_ACCEPTED => u.total,
                other => panic!("500-item upload not accepted: {other:?}"),
            }
        })
    });
    g.bench_function("500_items_refused_at_validation", |b| {
        b.iter(|| {
            let u = gcs.upload(black_box(&bad), 120.0);
            match u {
                Ok(u) if u.result != MavMissionResult::MAV_MISSION_ACCEPTED => u.total,
                other => panic!("the NaN mission was not refused: {other:?}"),
            }
        })
    });
    g.finish();
}

criterion_group!(serve_upload, uploads);
criterion_main!(serve_upload);
