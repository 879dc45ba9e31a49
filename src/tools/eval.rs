//! `hippo3d eval`: trajectory errors against the truth, by the standard definitions.
//!
//! - Association: each estimate pose with the truth pose nearest in time (within `max_dt_s`).
//! - ATE: RMSE of the position differences, without alignment, and after the rigid-body (SE(3)) alignment that
//!   minimises it (Umeyama 1991, without scale).
//! - RPE per 10 m: for every pose i and the first pose j at least `segment_m` further along the true path, the
//!   norm of the difference between the estimated and the true relative translation (expressed in pose i's frame);
//!   RMSE over all pairs, in metres, and as a percentage of the segment.
//! - Final error: the position difference at the last associated pose.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::plot::Track;
use crate::io::tum::{read_tum, TimedPose};
use nalgebra::{Isometry3, Matrix3, Vector3};
use serde::Serialize;

/// Errors of one estimate.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Errors {
    /// The estimate's name (its file).
    pub name: String,
    /// Poses associated with the truth.
    pub poses: usize,
    /// ATE RMSE without alignment, metres.
    pub ate_rmse_m: f64,
    /// ATE RMSE after SE(3) alignment, metres.
    pub ate_aligned_rmse_m: f64,
    /// RPE RMSE over segments of `segment_m`, metres, and as a percentage of the segment.
    pub rpe_rmse_m: f64,
    /// See `rpe_rmse_m`.
    pub rpe_percent: f64,
    /// Segment length of the RPE, metres.
    pub segment_m: f64,
    /// Position error at the last associated pose, metres.
    pub final_error_m: f64,
    /// Length of the true path over the associated poses, metres.
    pub path_length_m: f64,
    /// Error over time: (t s, position error m, unaligned).
    #[serde(skip)]
    pub error_over_time: Vec<(f64, f64)>,
}

/// Associates `estimate` with `truth`: pairs (estimate, truth) nearest in time, within `max_dt_s`.
pub fn associate(truth: &[TimedPose], estimate: &[TimedPose], max_dt_s: f64) -> Vec<(TimedPose, TimedPose)> {
    let mut pairs = Vec::with_capacity(estimate.len());
    for e in estimate {
        let i = truth.partition_point(|t| t.0 < e.0);
        let best = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter(|&k| k < truth.len())
            .min_by(|&a, &b| (truth[a].0 - e.0).abs().total_cmp(&(truth[b].0 - e.0).abs()));
        if let Some(k) = best.filter(|&k| (truth[k].0 - e.0).abs() <= max_dt_s) {
            pairs.push((*e, truth[k]));
        }
    }
    pairs
}

/// The rigid transform (rotation, translation) minimising Σ |R·a + t − b|² (Umeyama, no scale).
pub fn umeyama(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> (Matrix3<f64>, Vector3<f64>) {
    let n = a.len().max(1) as f64;
    let ma = a.iter().sum::<Vector3<f64>>() / n;
    let mb = b.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        cov += (q - mb) * (p - ma).transpose();
    }
    cov /= n;
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u.unwrap_or_else(Matrix3::identity), svd.v_t.unwrap_or_else(Matrix3::identity));
    let mut s = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = u * s * v_t;
    (r, mb - r * ma)
}

fn rmse(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        (sum / n as f64).sqrt()
    }
}

/// The errors of `estimate` against `truth`.
pub fn evaluate(
    name: &str,
    truth: &[TimedPose],
    estimate: &[TimedPose],
    max_dt_s: f64,
    segment_m: f64,
) -> Result<Errors> {
    let pairs = associate(truth, estimate, max_dt_s);
    if pairs.len() < 2 {
        bail!("{name}: only {} poses within {max_dt_s} s of a truth pose (are the clocks the same?)", pairs.len());
    }
    let est: Vec<Vector3<f64>> = pairs.iter().map(|(e, _)| e.1.translation.vector).collect();
    let gt: Vec<Vector3<f64>> = pairs.iter().map(|(_, t)| t.1.translation.vector).collect();
    let errors: Vec<f64> = est.iter().zip(&gt).map(|(e, t)| (e - t).norm()).collect();
    let (r, t) = umeyama(&est, &gt);
    let aligned = rmse(est.iter().zip(&gt).map(|(e, g)| (r * e + t - g).norm()));
    // Distance along the true path.
    let mut along = vec![0.0];
    for w in gt.windows(2) {
        along.push(along.last().copied().unwrap_or(0.0) + (w[1] - w[0]).norm());
    }
    let mut rpe = Vec::new();
    let mut j = 0;
    for i in 0..pairs.len() {
        j = j.max(i);
        while j < pairs.len() && along[j] - along[i] < segment_m {
            j += 1;
        }
        if j >= pairs.len() {
            break;
        }
        let rel = |a: &Isometry3<f64>, b: &Isometry3<f64>| (a.inverse() * b).translation.vector;
        let e = rel(&pairs[i].0 .1, &pairs[j].0 .1) - rel(&pairs[i].1 .1, &pairs[j].1 .1);
        rpe.push(e.norm());
    }
    let rpe_rmse = rmse(rpe.iter().copied());
    Ok(Errors {
        name: name.to_string(),
        poses: pairs.len(),
        ate_rmse_m: rmse(errors.iter().copied()),
        ate_aligned_rmse_m: aligned,
        rpe_rmse_m: rpe_rmse,
        rpe_percent: 100.0 * rpe_rmse / segment_m,
        segment_m,
        final_error_m: *errors.last().unwrap_or(&f64::NAN),
        path_length_m: *along.last().unwrap_or(&0.0),
        error_over_time: pairs.iter().zip(&errors).map(|((e, _), err)| (e.0, *err)).collect(),
    })
}

/// `hippo3d eval`: each estimate file against the truth file, and a plot of all of them when asked.
pub fn evaluate_files(
    truth: &Path,
    estimates: &[PathBuf],
    max_dt_s: f64,
    segment_m: f64,
    plot: Option<&Path>,
) -> Result<Vec<Errors>> {
    let truth_poses = read_tum(truth)?;
    let mut results = Vec::new();
    let mut poses_of = Vec::new();
    for path in estimates {
        let poses = read_tum(path)?;
        let name = path.file_stem().map_or_else(|| path.display().to_string(), |s| s.to_string_lossy().into());
        results.push(evaluate(&name, &truth_poses, &poses, max_dt_s, segment_m)?);
        poses_of.push(poses);
    }
    if let Some(png) = plot {
        let positions = |p: &[TimedPose]| p.iter().map(|(t, x)| (*t, x.translation.vector)).collect();
        let mut tracks = vec![Track { name: "truth", positions: positions(&truth_poses), error: &[] }];
        for (r, poses) in results.iter().zip(&poses_of) {
            tracks.push(Track { name: &r.name, positions: positions(poses), error: &r.error_over_time });
        }
        let title =
            results.iter().map(|r| format!("{} ATE {:.2} m", r.name, r.ate_rmse_m)).collect::<Vec<_>>().join(", ");
        super::plot::trajectories(png, &title, &tracks).with_context(|| format!("writing {}", png.display()))?;
    }
    Ok(results)
}

/// The errors as a table, one estimate per row.
pub fn table(results: &[Errors]) -> String {
    let mut lines = vec![format!(
        "{:<20} {:>6} {:>10} {:>12} {:>10} {:>7} {:>10} {:>9}",
        "estimate", "poses", "ATE m", "ATE SE3 m", "RPE m", "RPE %", "final m", "path m"
    )];
    for r in results {
        lines.push(format!(
            "{:<20} {:>6} {:>10.3} {:>12.3} {:>10.3} {:>7.2} {:>10.3} {:>9.1}",
            r.name,
            r.poses,
            r.ate_rmse_m,
            r.ate_aligned_rmse_m,
            r.rpe_rmse_m,
            r.rpe_percent,
            r.final_error_m,
            r.path_length_m
        ));
    }
    lines.join("\n")
}
