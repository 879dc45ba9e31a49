//! The experience map: Eq. 10 correction, the anchor, yaw averaging.

use hippo3d_core::experience_map::{circular_mean, level_pose, mean_yaw, yaw_of, ExperienceMap};
use hippo3d_core::params::ExperienceMapParams;
use hippo3d_core::pose_cells::CellCoord;
use nalgebra::{Isometry3, Quaternion, UnitQuaternion, Vector3};

const CELL: CellCoord = CellCoord { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 };

fn params() -> ExperienceMapParams {
    ExperienceMapParams { max_sweeps_per_step: 10_000, ..ExperienceMapParams::default() }
}

/// A 10 m square flown with a yaw drift of 1.5° per experience and a 2 % scale error, as dead reckoning
/// measures it; returns the map with the true positions of its experiences.
fn drifted_square(per_side: usize) -> (ExperienceMap, Vec<Vector3<f64>>) {
    let mut map = ExperienceMap::new(
        &params(),
        [21, 21, 11, 36],
        [0.5, 0.25, 10f64.to_radians()],
        Isometry3::identity(),
        CELL,
        None,
        0,
    );
    let step = 10.0 / per_side as f64;
    let mut truth = vec![Vector3::zeros()];
    let mut true_pose = Isometry3::identity();
    let mut current = 0;
    for side in 0..4 {
        for i in 0..per_side {
            let turn = if i == per_side - 1 { std::f64::consts::FRAC_PI_2 } else { 0.0 };
            let true_step = level_pose(Vector3::new(step, 0.0, 0.0), turn);
            true_pose *= true_step;
            let measured = level_pose(Vector3::new(step * 1.02, 0.0, 0.05), turn + 1.5f64.to_radians());
            let last = side == 3 && i == per_side - 1;
            if last {
                // Back at the start: the view recognises the anchor, one true step ahead of the current experience.
                map.close_loop(current, 0, true_step, 0, 0.0);
            } else {
                let (id, _) = map.extend(current, measured, CELL, None, 0, 0.0);
                current = id;
                truth.push(true_pose.translation.vector);
            }
        }
    }
    (map, truth)
}

fn rms_error(map: &ExperienceMap, truth: &[Vector3<f64>]) -> f64 {
    let sum: f64 = map
        .experiences()
        .iter()
        .zip(truth)
        .map(|(e, t)| (e.map_from_experience.translation.vector - t).norm_squared())
        .sum();
    (sum / truth.len() as f64).sqrt()
}

#[test]
fn a_drifted_square_loop_with_one_closure_converges() {
    let (mut map, truth) = drifted_square(10);
    let before = rms_error(&map, &truth);
    let anchor = map.experiences()[0].map_from_experience;
    let mut sweeps = 0;
    while map.is_correcting() {
        sweeps += map.correct().0;
        assert!(sweeps < 200_000, "the correction does not converge");
    }
    let after = rms_error(&map, &truth);
    assert!(before > 1.0, "the square really drifted ({before:.2} m)");
    assert!(after < 0.35 * before, "RMS error {before:.2} m → {after:.2} m");
    // The loop residual is spread over the links: the closure is nearly consistent now.
    let closure = map.links().iter().find(|l| l.loop_closure).unwrap();
    let last = &map.experiences()[closure.from].map_from_experience;
    let residual =
        (last * closure.from_to).translation.vector - map.experiences()[0].map_from_experience.translation.vector;
    assert!(residual.norm() < 0.5, "closure residual {:.2} m", residual.norm());
    assert_eq!(map.experiences()[0].map_from_experience, anchor, "the anchor moved");
}

#[test]
fn the_anchor_never_moves() {
    let (mut map, _) = drifted_square(5);
    let anchor = map.experiences()[0].map_from_experience;
    for _ in 0..100 {
        map.correct();
        assert_eq!(map.experiences()[0].map_from_experience, anchor);
    }
}

#[test]
fn correction_stops_when_moves_are_tiny_and_a_sweep_cap_bounds_a_step() {
    let capped = ExperienceMapParams { max_sweeps_per_step: 3, ..ExperienceMapParams::default() };
    let mut map = ExperienceMap::new(
        &capped,
        [21, 21, 11, 36],
        [0.5, 0.25, 10f64.to_radians()],
        Isometry3::identity(),
        CELL,
        None,
        0,
    );
    let (a, _) = map.extend(0, level_pose(Vector3::new(1.0, 0.0, 0.0), 0.0), CELL, None, 0, 0.0);
    map.close_loop(a, 0, level_pose(Vector3::new(-1.5, 0.0, 0.0), 0.0), 0, 0.0);
    let (sweeps, _) = map.correct();
    assert_eq!(sweeps, 3, "a step runs at most max_sweeps_per_step");
    assert!(map.is_correcting());
    while map.is_correcting() {
        map.correct();
    }
    // Fixed point of Eq. 10 for two nodes: the average of the two link estimates, 1.25 m.
    let x = map.experiences()[a].map_from_experience.translation.x;
    assert!((x - 1.25).abs() < 0.01, "x = {x}");
    assert_eq!(map.correct(), (0, 0.0), "a converged map does no work");
}

#[test]
fn quaternion_yaw_averaging_is_sign_flip_invariant() {
    let q = |yaw_deg: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
    let flip = |u: UnitQuaternion<f64>| UnitQuaternion::new_unchecked(Quaternion::from(-u.into_inner().coords));
    let a = [q(170.0), flip(q(-170.0)), q(180.0), flip(q(175.0))];
    let m = mean_yaw(&a).unwrap();
    // 170°, 190°, 180°, 175° average to 178.75° (across the ±180° seam, whatever the quaternions' signs).
    assert!((m.to_degrees().rem_euclid(360.0) - 178.75).abs() < 0.1, "mean {}°", m.to_degrees());
    for deg in [-179.0, -90.0, 0.0, 45.0, 179.0] {
        assert!((yaw_of(&flip(q(deg))) - deg.to_radians()).abs() < 1e-12);
    }
    // With roll and pitch the yaw is still the heading.
    let tilted = UnitQuaternion::from_euler_angles(0.2, -0.1, 1.0);
    assert!((yaw_of(&tilted) - 1.0).abs() < 1e-12);
    assert!((yaw_of(&flip(tilted)) - 1.0).abs() < 1e-12);
    assert_eq!(circular_mean(&[0.0, std::f64::consts::PI]), None);
}

/// A view recognised along 5 m of path (six experiences of one view cell, 1 m apart on x, made at 10–15 s with a
/// σ 0.1 m below the estimate's), and an estimate at x = 5.8 m, σ `sigma_m`, that has just moved to the last of
/// them. With `same_path`, the estimate's σ last started again before they were made (at 1 s): they were placed by
/// its own dead reckoning, moments ago; otherwise after (at 20 s): they are independent of it. Returns where the
/// body is put (x, metres) and its σ.
fn recognise_along_a_stretch(sigma_m: f64, same_path: bool) -> (f64, f64) {
    use hippo3d_core::experience_map::{ClosureGate, MapChange};
    let cell = |x_m: f64| CellCoord { x: 2.0 * x_m, ..CELL };
    let mut map = ExperienceMap::new(
        &params(),
        [41, 41, 11, 36],
        [0.5, 0.25, 10f64.to_radians()],
        level_pose(Vector3::new(-1.0, 0.0, 0.0), 0.0),
        cell(-1.0),
        None,
        0,
    );
    let gate = |sigma_m: f64| ClosureGate {
        path_m: 0.0,
        sigma_m,
        yaw_sigma_rad: 0.0,
        depth_measured: true,
        base_m: 0.2,
        sigmas: 4.0,
        unmeasured_m: 0.0,
        chain_start_us: if same_path { 1_000_000 } else { 20_000_000 },
    };
    // An update that changes nothing sets the σ that experiences are made with.
    assert_eq!(
        map.update(cell(-1.0), None, &Isometry3::identity(), 0, gate((sigma_m - 0.1).max(0.0))),
        MapChange::None
    );
    let mut current = 0;
    for k in 0..6 {
        let t_us = (10 + k) * 1_000_000;
        let (id, _) = map.extend(current, Isometry3::translation(1.0, 0.0, 0.0), cell(k as f64), Some(0), t_us, 0.0);
        current = id;
    }
    // The estimate reached x = 5.8 m by another branch (its own view), with nothing measured of the loop between.
    let (elsewhere, _) = map.extend(0, Isometry3::translation(6.8, 0.0, 0.0), cell(14.0), Some(1), 0, 0.0);
    map.set_current(elsewhere);
    let gate = gate(sigma_m);
    match map.update(cell(5.0), Some(0), &Isometry3::identity(), 0, gate) {
        MapChange::Moved { to, body_in_to, sigma_m, .. } => {
            assert_eq!(to, current, "the pose cells chose the last experience of the view");
            let at = map.experiences()[to].map_from_experience * body_in_to;
            (at.translation.vector.x, sigma_m)
        }
        other => panic!("expected a move to the recognised view, got {other:?}"),
    }
}

/// A certain estimate is the fusion with the experience next to it (the others are unlikely); an estimate made
/// uncertain by lost motion is not pulled onto whichever experience of a long-recognised view lies next to its
/// error, but to where the view's experiences put it, with the σ that leaves.
#[test]
fn a_view_seen_along_a_stretch_places_an_uncertain_estimate_among_its_experiences() {
    let (x, sigma) = recognise_along_a_stretch(0.2, false);
    let nearest_fusion = 5.0 + 0.8 / (1.0 + 0.2f64.powi(2));
    assert!(
        (x - nearest_fusion).abs() < 0.02,
        "certain: x {x:.3} m, the fusion with the nearest {nearest_fusion:.3} m"
    );
    assert!(sigma < 0.2, "certain: σ {sigma:.3} m");

    let (x, sigma) = recognise_along_a_stretch(5.0, false);
    assert!(x > 2.0 && x < 4.0, "uncertain: x {x:.2} m should be among the view's experiences (0–5 m), not at 5 m");
    assert!(sigma > 1.4 && sigma < 2.5, "uncertain: σ {sigma:.2} m should be about the stretch's spread (1.7 m)");
}

/// Experiences made moments ago by the estimate's own dead reckoning share its error: recognising their view
/// says almost nothing new, so the estimate is neither pulled back along the path to them nor made certain.
#[test]
fn a_view_just_passed_on_the_same_path_does_not_pull_the_estimate_back() {
    let (x, sigma) = recognise_along_a_stretch(5.0, true);
    assert!(x > 5.5, "x {x:.2} m: pulled back toward experiences its own odometry placed");
    assert!(sigma > 4.5, "σ {sigma:.2} m: the recognition made the estimate certain of what it already knew");
}

/// Whether a view recognised with the pose cells at `offset` (horizontal m, depth m, yaw rad) from where its
/// experience was made re-uses that experience (a loop closure) or makes a new one, with cells of `cell_xy_m`.
fn recognised_at(offset: (f64, f64, f64), cell_xy_m: f64) -> bool {
    use hippo3d_core::experience_map::{ClosureGate, MapChange};
    let cell_size = [cell_xy_m, 0.25, 10f64.to_radians()];
    let at = |x_m: f64, z_m: f64, yaw_rad: f64| CellCoord {
        x: 10.0 + x_m / cell_size[0],
        y: 10.0,
        z: 5.0 + z_m / cell_size[1],
        yaw: 5.0 + yaw_rad / cell_size[2],
    };
    let mut map = ExperienceMap::new(&params(), [81, 81, 21, 36], cell_size, Isometry3::identity(), CELL, None, 0);
    let (seen, _) = map.extend(0, Isometry3::translation(5.0, 0.0, 0.0), at(0.0, 0.0, 0.0), Some(0), 0, 0.0);
    let (elsewhere, _) = map.extend(seen, Isometry3::translation(9.0, 0.0, 0.0), at(15.0, 0.0, 0.0), Some(1), 0, 0.0);
    map.set_current(elsewhere);
    let gate = ClosureGate {
        path_m: 0.0,
        sigma_m: 1.0,
        yaw_sigma_rad: 0.1,
        depth_measured: true,
        base_m: 0.2,
        sigmas: 0.0,
        unmeasured_m: 0.0,
        chain_start_us: 0,
    };
    let (d, z, yaw) = offset;
    match map.update(at(d, z, yaw), Some(0), &Isometry3::identity(), 1, gate) {
        MapChange::Moved { to, .. } => {
            assert_eq!(to, seen);
            true
        }
        MapChange::Created { .. } => false,
        other => panic!("unexpected {other:?}"),
    }
}

/// The pose cells match an experience within per-axis thresholds in metres and radians (the defaults: 1.5 m
/// horizontally, 0.75 m in depth, 30° in yaw, combined as an ellipsoid), whatever the size of a cell.
#[test]
fn an_experience_is_matched_within_per_axis_thresholds_in_metres_and_radians() {
    for cell_xy_m in [0.5, 0.25] {
        let cases = [
            ((1.4, 0.0, 0.0), true),
            ((1.6, 0.0, 0.0), false),
            ((0.0, 0.7, 0.0), true),
            ((0.0, 0.8, 0.0), false),
            ((0.0, -0.7, 0.0), true),
            ((0.0, 0.0, 25f64.to_radians()), true),
            ((0.0, 0.0, 35f64.to_radians()), false),
            // Within each threshold alone, but together outside the ellipsoid: (1.2/1.5)² + (0.6/0.75)² = 1.28.
            ((1.0, 0.5, 0.0), true),
            ((1.2, 0.6, 0.0), false),
        ];
        for (offset, matched) in cases {
            assert_eq!(recognised_at(offset, cell_xy_m), matched, "offset {offset:?}, cells of {cell_xy_m} m");
        }
    }
}
