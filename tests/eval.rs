//! Trajectory errors on hand-made trajectories with known answers.

use hippo3d::io::tum::TimedPose;
use hippo3d::tools::eval::{associate, evaluate, umeyama};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// A straight line north at 1 m/s, a pose every second, heading north.
fn line(n: usize) -> Vec<TimedPose> {
    (0..n).map(|i| (i as f64, Isometry3::translation(i as f64, 0.0, 0.0))).collect()
}

#[test]
fn a_constant_offset_is_the_unaligned_ate_and_vanishes_when_aligned() {
    let truth = line(50);
    let est: Vec<TimedPose> = truth.iter().map(|(t, p)| (*t, Translation3::new(0.0, 1.0, 0.0) * p)).collect();
    let e = evaluate("offset", &truth, &est, 0.01, 10.0).unwrap();
    assert!((e.ate_rmse_m - 1.0).abs() < 1e-9, "{e:?}");
    assert!(e.ate_aligned_rmse_m < 1e-6, "{e:?}");
    assert!(e.rpe_rmse_m < 1e-9, "a rigid offset has no relative error");
    assert!((e.final_error_m - 1.0).abs() < 1e-9);
    assert!((e.path_length_m - 49.0).abs() < 1e-9);
    assert_eq!(e.poses, 50);
}

#[test]
fn a_rotated_copy_aligns_exactly_and_umeyama_recovers_the_rotation() {
    let truth: Vec<TimedPose> = (0..40)
        .map(|i| (i as f64, Isometry3::translation((i as f64 * 0.3).sin() * 5.0, i as f64, (i % 3) as f64)))
        .collect();
    let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7);
    let motion = Isometry3::from_parts(Translation3::new(3.0, -2.0, 0.5), q);
    let est: Vec<TimedPose> = truth.iter().map(|(t, p)| (*t, motion * p)).collect();
    let e = evaluate("rotated", &truth, &est, 0.01, 10.0).unwrap();
    assert!(e.ate_rmse_m > 1.0 && e.ate_aligned_rmse_m < 1e-6, "{e:?}");
    let a: Vec<Vector3<f64>> = est.iter().map(|p| p.1.translation.vector).collect();
    let b: Vec<Vector3<f64>> = truth.iter().map(|p| p.1.translation.vector).collect();
    let (r, t) = umeyama(&a, &b);
    let back = motion.inverse();
    assert!((r - back.rotation.to_rotation_matrix().matrix()).norm() < 1e-9);
    assert!((t - back.translation.vector).norm() < 1e-9);
}

#[test]
fn a_scale_error_shows_in_the_rpe_per_10_m() {
    // 1 % too long: every 10 m segment is 0.1 m too long.
    let truth = line(101);
    let est: Vec<TimedPose> =
        truth.iter().map(|(t, p)| (*t, Isometry3::translation(p.translation.x * 1.01, 0.0, 0.0))).collect();
    let e = evaluate("scale", &truth, &est, 0.01, 10.0).unwrap();
    assert!((e.rpe_rmse_m - 0.1).abs() < 1e-9 && (e.rpe_percent - 1.0).abs() < 1e-7, "{e:?}");
    assert!((e.final_error_m - 1.0).abs() < 1e-9);
    // RMSE of 0.01·i for i = 0..=100.
    let expected = ((0..=100).map(|i| (0.01 * i as f64).powi(2)).sum::<f64>() / 101.0).sqrt();
    assert!((e.ate_rmse_m - expected).abs() < 1e-9);
}

#[test]
fn association_takes_the_nearest_truth_within_the_window() {
    let truth = line(10);
    let est = vec![(2.004, Isometry3::identity()), (5.5, Isometry3::identity()), (20.0, Isometry3::identity())];
    let pairs = associate(&truth, &est, 0.01);
    assert_eq!(pairs.len(), 1, "5.5 is 0.5 s from any truth pose, 20 is past the end");
    assert_eq!(pairs[0].1 .0, 2.0);
    assert!(evaluate("few", &truth, &est, 0.01, 10.0).is_err(), "too few poses is an error, not NaN");
}
