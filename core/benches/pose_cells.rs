//! One pose-cell step (attractor dynamics + path integration) at the default size and at the classic RatSLAM size,
//! with a settled packet moving at 0.5 m/s sampled at 10 Hz and turning slowly; and a whole Hippo 3D step.
//! `cargo bench --bench pose_cells` (or `make bench`).

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use hippo3d_core::params::PoseCellParams;
use hippo3d_core::pose_cells::{CellCoord, PoseCellMotion, PoseCells};

fn pose_cell_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("pose_cell_step");
    for (n_z, label) in [(11, "21x21x11x36"), (1, "21x21x1x36")] {
        let params = PoseCellParams { n_z, ..PoseCellParams::default() };
        let mut cells = PoseCells::new(&params, CellCoord { x: 10.0, y: 10.0, z: 0.0, yaw: 3.0 });
        let motion =
            PoseCellMotion { heading_frame_xy_m: [0.05, 0.0], down_m: 0.002, dyaw_rad: 0.003, attitude_yaw_rad: 0.0 };
        for _ in 0..100 {
            cells.step(&motion);
        }
        group.bench_function(BenchmarkId::from_parameter(label), |b| {
            b.iter(|| {
                cells.step(black_box(&motion));
            })
        });
    }
    group.finish();
}

criterion_group!(benches, pose_cell_step);
criterion_main!(benches);
