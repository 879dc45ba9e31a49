//! Properties of the pose-cell network.

use hippo3d_core::params::PoseCellParams;
use hippo3d_core::pose_cells::{wrapped_delta, CellCoord, PoseCellMotion, PoseCells};
use proptest::prelude::*;

fn settled(params: &PoseCellParams, centre: CellCoord) -> PoseCells {
    let mut cells = PoseCells::new(params, centre);
    for _ in 0..30 {
        cells.attractor_dynamics();
    }
    cells
}

fn assert_valid(cells: &PoseCells) {
    let activity = cells.activity();
    assert!(activity.iter().all(|v| v.is_finite() && *v >= 0.0), "activity must be finite and non-negative");
    let sum: f64 = activity.iter().map(|&v| v as f64).sum();
    assert!((sum - 1.0).abs() < 1e-4, "activity sums to {sum}");
}

fn delta(a: CellCoord, b: CellCoord, dims: [usize; 4]) -> [f64; 4] {
    [
        wrapped_delta(a.x, b.x, dims[0] as f64),
        wrapped_delta(a.y, b.y, dims[1] as f64),
        wrapped_delta(a.z, b.z, dims[2] as f64),
        wrapped_delta(a.yaw, b.yaw, dims[3] as f64),
    ]
}

/// The motion that moves the packet by `cells_per_step` along `axis` (for x/y, along the packet's heading, which is
/// yaw cell 0 = north, or 9 = east).
fn motion_along(params: &PoseCellParams, axis: usize, cells_per_step: f64) -> PoseCellMotion {
    let mut m = PoseCellMotion::default();
    match axis {
        0 | 1 => m.heading_frame_xy_m = [cells_per_step * params.cell_size_xy_m, 0.0],
        2 => m.down_m = cells_per_step * params.cell_size_z_m,
        _ => m.dyaw_rad = cells_per_step * std::f64::consts::TAU / params.n_yaw as f64,
    }
    m.attitude_yaw_rad = if axis == 1 { std::f64::consts::FRAC_PI_2 } else { 0.0 };
    m
}

proptest! {
    // A fixed seed: CI explores the same cases every run (set PROPTEST_CASES to explore more locally).
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(48),
        rng_seed: proptest::test_runner::RngSeed::Fixed(20_261_214),
        ..ProptestConfig::default()
    })]

    /// Activity stays finite, non-negative and sums to 1 after every step, whatever the motion and injections.
    #[test]
    fn mass_is_conserved(
        motions in prop::collection::vec((-3.0f64..3.0, -3.0f64..3.0, -1.0f64..1.0, -0.5f64..0.5), 1..40),
        injections in prop::collection::vec((0u32..174_636, 0.0f32..0.5), 0..20),
    ) {
        let params = PoseCellParams::default();
        let mut cells = PoseCells::new(&params, CellCoord { x: 3.0, y: 17.0, z: 9.0, yaw: 30.0 });
        for (i, (f, r, d, w)) in motions.iter().enumerate() {
            if let Some(&(cell, weight)) = injections.get(i) {
                cells.inject(&[(cell, weight)], 1.0);
            }
            cells.step(&PoseCellMotion { heading_frame_xy_m: [*f, *r], down_m: *d, dyaw_rad: *w, attitude_yaw_rad: 0.0 });
            assert_valid(&cells);
        }
    }

    /// The decoded centre moves by v·t (within 0.1 cell) along each axis, across the wrap seam: speeds from 0.05 to
    /// 1.7 cells per step, distances up to 40 % of the axis (8.4 cells in x and y). Along x and y the yaw layers'
    /// blending leaves a residual error of up to about 1 % of the distance (see the note on path integration).
    #[test]
    fn decoded_peak_moves_by_v_t_across_the_seam(
        axis in 0usize..4,
        speed in 0.05f64..1.7,
        backwards in any::<bool>(),
        distance_fraction in 0.1f64..0.4,
        start_offset in -0.45f64..0.45,
    ) {
        let params = PoseCellParams::default();
        let dims = [params.n_x, params.n_y, params.n_z, params.n_yaw];
        let steps = ((distance_fraction * dims[axis] as f64 / speed).round() as usize).max(1);
        let cells_per_step = if backwards { -speed } else { speed };
        // Start half the travel before the seam so that the motion crosses it.
        let travel = cells_per_step * steps as f64;
        let mut start = [10.0, 10.0, 5.0, if axis == 1 { 9.0 } else { 0.0 }];
        start[axis] = (-(travel / 2.0) + start_offset).rem_euclid(dims[axis] as f64);
        let centre = CellCoord { x: start[0], y: start[1], z: start[2], yaw: start[3] };
        let mut cells = settled(&params, centre);
        let before = cells.decode();
        let motion = motion_along(&params, axis, cells_per_step);
        for _ in 0..steps {
            cells.step(&motion);
        }
        let after = cells.decode();
        let moved = delta(after, before, dims);
        // Compare modulo the ring: the travel may exceed half the axis.
        let expected = wrapped_delta(travel, 0.0, dims[axis] as f64);
        prop_assert!(wrapped_delta(moved[axis], expected, dims[axis] as f64).abs() < 0.1,
            "axis {axis}: moved {moved:?}, expected {expected}");
        for (other, m) in moved.iter().enumerate() {
            if other != axis {
                prop_assert!(m.abs() < 0.1, "axis {other} moved by {m} while moving along {axis}");
            }
        }
        assert_valid(&cells);
    }
}

#[test]
fn packet_is_stable_at_rest_for_1000_steps() {
    let params = PoseCellParams::default();
    let start = CellCoord { x: 20.3, y: 0.2, z: 10.4, yaw: 35.6 };
    let mut cells = settled(&params, start);
    let first = cells.decode();
    for _ in 0..1000 {
        cells.step(&PoseCellMotion::default());
    }
    assert_valid(&cells);
    let d = delta(cells.decode(), first, [21, 21, 11, 36]);
    assert!(d.iter().all(|v| v.abs() < 1e-3), "drifted at rest by {d:?}");
    let d0 = delta(first, start, [21, 21, 11, 36]);
    assert!(d0.iter().all(|v| v.abs() < 1e-3), "decoded {first:?} for a packet started at {start:?}");
}

#[test]
fn small_networks_work_classic_ratslam_and_3d_mode() {
    for (n_z, n_yaw) in [(1, 36), (11, 1), (1, 1)] {
        let params = PoseCellParams { n_z, n_yaw, ..PoseCellParams::default() };
        let mut cells = settled(&params, CellCoord { x: 5.0, y: 5.0, z: 0.0, yaw: 0.0 });
        let before = cells.decode();
        // 3-D mode takes the heading from the attitude: heading east moves +y.
        let motion = PoseCellMotion {
            heading_frame_xy_m: [0.1, 0.0],
            down_m: 0.05,
            dyaw_rad: 0.01,
            attitude_yaw_rad: if n_yaw == 1 { std::f64::consts::FRAC_PI_2 } else { 0.0 },
        };
        for _ in 0..50 {
            cells.step(&motion);
            assert_valid(&cells);
        }
        let after = cells.decode();
        let d = delta(after, before, [21, 21, n_z, n_yaw]);
        if n_yaw == 1 {
            assert!((d[1] - 10.0).abs() < 0.1 && d[0].abs() < 0.1, "{n_z}x{n_yaw}: moved {d:?}");
            assert_eq!(after.yaw, 0.0, "a single yaw cell decodes to 0");
        } else {
            assert!(d[0] > 9.0, "{n_z}x{n_yaw}: moved {d:?}");
        }
        if n_z == 1 {
            assert_eq!(after.z, 0.0);
        } else {
            assert!(
                (d[2] - 10.0f64.rem_euclid(11.0) + 11.0).rem_euclid(11.0) < 0.1 || (d[2] + 1.0).abs() < 0.1,
                "z moved {}",
                d[2]
            );
        }
    }
}

#[test]
fn injection_far_away_needs_several_views_to_move_the_packet() {
    let params = PoseCellParams::default();
    let mut cells = settled(&params, CellCoord { x: 5.0, y: 5.0, z: 5.0, yaw: 0.0 });
    let there = settled(&params, CellCoord { x: 15.0, y: 15.0, z: 5.0, yaw: 18.0 });
    let (_, pmax) = there.max_cell();
    let links: Vec<(u32, f32)> =
        there.strongest_cells(0.05, 256).into_iter().map(|(i, w)| (i, w * pmax * 0.3)).collect();
    cells.inject(&links, 1.0);
    cells.step(&PoseCellMotion::default());
    let d = cells.decode();
    assert!((d.x - 5.0).abs() < 0.5, "one view must not snap the packet: {d:?}");
    for _ in 0..10 {
        cells.inject(&links, 1.0);
        cells.step(&PoseCellMotion::default());
    }
    let d = cells.decode();
    assert!((d.x - 15.0).abs() < 0.5 && (d.y - 15.0).abs() < 0.5, "consistent views move the packet: {d:?}");
}

#[test]
fn serde_round_trip_keeps_the_network() {
    let params = PoseCellParams::default();
    let mut cells = settled(&params, CellCoord { x: 1.3, y: 2.7, z: 3.1, yaw: 4.9 });
    cells.step(&PoseCellMotion {
        heading_frame_xy_m: [0.13, -0.07],
        down_m: 0.02,
        dyaw_rad: 0.01,
        attitude_yaw_rad: 0.0,
    });
    let text = serde_json::to_string(&cells).unwrap();
    let mut back: PoseCells = serde_json::from_str(&text).unwrap();
    assert_eq!(back.activity(), cells.activity());
    let m = PoseCellMotion { heading_frame_xy_m: [0.2, 0.1], down_m: -0.03, dyaw_rad: 0.02, attitude_yaw_rad: 0.0 };
    for _ in 0..20 {
        back.step(&m);
        cells.step(&m);
    }
    assert_eq!(back.activity(), cells.activity());
    assert_eq!(back.decode(), cells.decode());
}
