//! Time per step of the experience-map correction while a loop-closure correction runs, at 10³, 10⁴ and 10⁵
//! experiences (the bounded solve), and at 300 (a small map: the whole sweeps of old). The map is a drifted ring
//! closed at its start; a step is one `ExperienceMap::correct` call, and when the correction finishes the map is
//! restored (untimed) to its state just after the closure. `cargo bench -p hippo3d-core --bench correction`; the
//! example `correction_scaling` reports p50/p99 and the steps to converge. Also timed: the σ of the experience
//! halfway round the ring from the origin (`ExperienceMap::sigma_from_origin_m`, the search a move of the estimate
//! to an older experience runs, at its worst: all of the ring is searched).

use std::time::{Duration, Instant};

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use hippo3d_core::experience_map::{level_pose, ExperienceMap};
use hippo3d_core::params::{ExperienceMapParams, UncertaintyParams};
use hippo3d_core::pose_cells::CellCoord;
use nalgebra::{Isometry3, Vector3};

const CELL: CellCoord = CellCoord { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 };

/// `n` experiences a metre apart round a circle, dead-reckoned 1 % long with 10° of yaw drift in all, and the loop
/// closure from the last one to the first.
fn closed_ring(n: usize) -> ExperienceMap {
    let mut map = ExperienceMap::new(
        &ExperienceMapParams::default(),
        [21, 21, 11, 36],
        [0.5, 0.25, 10f64.to_radians()],
        Isometry3::identity(),
        CELL,
        None,
        0,
    );
    let turn = std::f64::consts::TAU / n as f64;
    let measured = level_pose(Vector3::new(1.01, 0.0, 0.001), turn + 10f64.to_radians() / n as f64);
    let mut current = 0;
    for _ in 1..n {
        current = map.extend(current, measured, CELL, None, 0, 0.0).0;
    }
    map.close_loop(current, 0, level_pose(Vector3::new(1.0, 0.0, 0.0), turn), 0, 0.0);
    map
}

fn correction_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("correction_step");
    group.sample_size(20).measurement_time(Duration::from_secs(5));
    for n in [300, 1_000, 10_000, 100_000] {
        let closed = closed_ring(n);
        let mut map = closed.clone();
        group.bench_function(BenchmarkId::from_parameter(n), |b| {
            b.iter_custom(|iterations| {
                let mut total = Duration::ZERO;
                for _ in 0..iterations {
                    if !map.is_correcting() {
                        map = closed.clone();
                    }
                    let start = Instant::now();
                    black_box(map.correct());
                    total += start.elapsed();
                }
                total
            })
        });
    }
    group.finish();
}

fn sigma_from_origin(c: &mut Criterion) {
    let mut group = c.benchmark_group("sigma_from_origin");
    group.sample_size(20).measurement_time(Duration::from_secs(5));
    for n in [1_000, 10_000, 100_000] {
        let map = closed_ring(n);
        let u = UncertaintyParams::default();
        group.bench_function(BenchmarkId::from_parameter(n), |b| {
            b.iter(|| black_box(map.sigma_from_origin_m(black_box(n / 2), &u)))
        });
    }
    group.finish();
}

criterion_group!(benches, correction_step, sigma_from_origin);
criterion_main!(benches);
