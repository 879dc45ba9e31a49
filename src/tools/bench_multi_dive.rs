//! `hippo3d bench multi-dive`: maps that outlive a dive. For each site, dive 1 is replayed with `--map-out`; dive 2
//! of the same site (another seed's path noise, starting at another waypoint) is replayed twice, with `--map-in`
//! and without. Both are scored in the site's frame: with the map, the estimate is in dive 1's map frame (dive 1's
//! start in the site); without it, and for dead reckoning, in dive 2's own frame given a perfect initial fix (dive
//! 2's start in the site).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use nalgebra::{Isometry3, Translation3, Vector3};
use serde::Serialize;

use crate::config::ProgramParams;
use crate::io::tum::{self, Stamped, TimedPose};
use crate::replay::{self, MapOptions, ReplayOptions};
use crate::tools::bench_dives::{ensure_dive_from, for_scenario_camera, median_and_worst};
use crate::tools::eval;

/// The sites: scenario, and the waypoint dive 2 starts at.
pub const SITES: [(&str, usize); 3] = [("pipeline-dives", 3), ("reef", 2), ("quay", 1)];
/// Dive 2's seed is dive 1's plus this (its own path noise, sensor noise and lock losses; the same world).
const SECOND_DIVE_SEED: u64 = 500;
/// A fix that leaves the estimate farther than this from the truth is a false relocalisation, metres.
const FALSE_FIX_M: f64 = 2.0;

/// One site's two dives.
#[derive(Debug, Clone, Serialize)]
pub struct SiteRun {
    /// The scenario.
    pub scenario: String,
    /// Dive 1's seed (and the world's), dive 2's seed, and the waypoint dive 2 starts at.
    pub seed: u64,
    /// See `seed`.
    pub second_seed: u64,
    /// See `seed`.
    pub start_waypoint: usize,
    /// The map after dive 1: experiences, templates, file size, and bytes per 100 experiences.
    pub map_experiences: usize,
    /// See `map_experiences`.
    pub map_templates: usize,
    /// See `map_experiences`.
    pub map_bytes: u64,
    /// See `map_experiences`.
    pub map_mb_per_100_experiences: f64,
    /// Reading and checking the map at dive 2's start, seconds.
    pub map_load_s: f64,
    /// Dive 2's ATE in the site frame: dead reckoning from a perfect initial fix, Hippo 3D with the map, without it.
    pub dead_reckoning_ate_m: f64,
    /// See `dead_reckoning_ate_m`.
    pub with_map_ate_m: f64,
    /// See `dead_reckoning_ate_m`.
    pub without_map_ate_m: f64,
    /// With the map / dead reckoning, and without the map / dead reckoning.
    pub with_map_ratio: f64,
    /// See `with_map_ratio`.
    pub without_map_ratio: f64,
    /// Odometry path until the vehicle was found on the map, metres (none: never).
    pub relocalised_after_m: Option<f64>,
    /// The error just after the fix, metres, and whether it was a false relocalisation (> 2 m).
    pub error_after_fix_m: Option<f64>,
    /// See `error_after_fix_m`.
    pub false_relocalisations: usize,
    /// The ratio no dive 2 placed on dive 1's map can beat: dive 2 exact until its fix, then each of its true
    /// positions off by the error of dive 1's map there (the experience made nearest to it, its map position against
    /// where dive 1 truly was when it was made, in the site frame), over dead reckoning's ATE (NaN without a fix).
    /// A map whose heading the first dive could not observe sets it.
    pub map_floor_ratio: f64,
    /// Dive 2's loop closures with the map and without.
    pub with_map_closures: usize,
    /// See `with_map_closures`.
    pub without_map_closures: usize,
}

/// Every site's result.
#[derive(Debug, Clone, Serialize)]
pub struct MultiDiveResult {
    /// Per site.
    pub runs: Vec<SiteRun>,
    /// Median and worst of `with_map_ratio` over the sites.
    pub median_ratio: f64,
    /// See `median_ratio`.
    pub worst_ratio: f64,
}

/// Where a dive started in the site's frame: the first line of its `truth-site.tum`, or (a dive generated before
/// that file existed) the first waypoint of its scenario copy, where the vehicle starts.
fn site_start(dir: &Path) -> Result<Vector3<f64>> {
    let site = dir.join("truth-site.tum");
    if site.exists() {
        let truth = tum::read_tum(&site)?;
        return truth.first().map(|p| p.1.translation.vector).context("empty truth-site.tum");
    }
    let text = std::fs::read_to_string(dir.join("scenario.toml")).context("the dive's scenario.toml")?;
    let value: toml::Value = toml::from_str(&text).context("the dive's scenario.toml")?;
    let first = value
        .get("path")
        .and_then(|p| p.get("waypoints"))
        .and_then(|w| w.get(0))
        .and_then(|w| w.as_array())
        .context("scenario.toml has no path.waypoints")?;
    let c = |i: usize| first.get(i).and_then(|v| v.as_float().or_else(|| v.as_integer().map(|n| n as f64)));
    Ok(Vector3::new(c(0).unwrap_or(0.0), c(1).unwrap_or(0.0), c(2).unwrap_or(0.0)))
}

fn shifted(poses: &[Stamped], by: Vector3<f64>) -> Vec<TimedPose> {
    poses.iter().map(|(t, p)| (*t as f64 * 1e-6, Translation3::from(by) * *p)).collect()
}

fn site_truth(dir: &Path, start: Vector3<f64>) -> Result<Vec<TimedPose>> {
    let truth = tum::read_tum(&dir.join("truth.tum"))?;
    Ok(truth.into_iter().map(|(t, p): (f64, Isometry3<f64>)| (t, Translation3::from(start) * p)).collect())
}

/// Runs one site.
pub fn run_site(
    params: &ProgramParams,
    scenarios_dir: &Path,
    dives: &Path,
    name: &str,
    seed: u64,
    start: usize,
) -> Result<SiteRun> {
    let scenario = scenarios_dir.join(format!("{name}.toml"));
    let first_dir = dives.join(format!("{name}-seed{seed}"));
    let second_seed = seed + SECOND_DIVE_SEED;
    let second_dir = dives.join(format!("{name}-seed{second_seed}-world{seed}-from{start}"));
    ensure_dive_from(&scenario, seed, None, &first_dir)?;
    ensure_dive_from(&scenario, second_seed, Some((seed, start)), &second_dir)?;
    // Both dives are of one site, with one vehicle and camera.
    let params = &for_scenario_camera(params, &first_dir.join("scenario.toml"))?;
    let map: PathBuf = first_dir.join("map.h3m");
    let with =
        |maps: MapOptions, dir: &Path| ReplayOptions { frames: Some(dir.join("frames")), maps, ..Default::default() };
    eprintln!("{name}: dive 1 (seed {seed}) with --map-out …");
    let map_out = MapOptions { map_out: Some(map.clone()), ..Default::default() };
    let (first, _) = replay::replay(&first_dir.join("dive.tlog"), params, &with(map_out, &first_dir), &mut ())?;
    let tlog = second_dir.join("dive.tlog");
    eprintln!("{name}: dive 2 (seed {second_seed}, from waypoint {start}) with --map-in …");
    let started = Instant::now();
    let map_in = MapOptions { map_in: Some(map.clone()), require_map: true, ..Default::default() };
    let (on_map, on_map_out) = replay::replay(&tlog, params, &with(map_in, &second_dir), &mut ())?;
    eprintln!("{name}: dive 2 without the map ({:.0} s for the last) …", started.elapsed().as_secs_f64());
    let (alone, alone_out) = replay::replay(&tlog, params, &with(MapOptions::default(), &second_dir), &mut ())?;

    let (start1, start2) = (site_start(&first_dir)?, site_start(&second_dir)?);
    let truth = site_truth(&second_dir, start2)?;
    let score = |label: &str, poses: Vec<TimedPose>| eval::evaluate(label, &truth, &poses, 0.05, 10.0);
    let dr = score("dead reckoning", shifted(&alone_out.dead_reckoning, start2))?;
    // Before the fix the estimate is in the provisional frame, dive 2's odometry from its start: scored, as dead
    // reckoning is, with the perfect initial fix; from the fix on, in dive 1's map frame.
    let fixed_at = on_map_out.relocalised.map_or(u64::MAX, |(t, _)| t);
    let (before, after): (Vec<Stamped>, Vec<Stamped>) = on_map_out.published.iter().partition(|(t, _)| *t < fixed_at);
    let with_map = score("with the map", [shifted(&before, start2), shifted(&after, start1)].concat())?;
    let without_map = score("without the map", shifted(&alone_out.published, start2))?;
    let report = on_map.map.clone().unwrap_or_default();
    let written = first.map.clone().unwrap_or_default();
    let error_after_fix_m = on_map_out.relocalised.and_then(|(t_us, _)| {
        let t = t_us as f64 * 1e-6 + 1.0;
        let i = with_map.error_over_time.partition_point(|(s, _)| *s < t);
        with_map.error_over_time.get(i).map(|(_, e)| *e)
    });
    let map_experiences = report.loaded_experiences;
    let made = made_in_site(&map, &site_truth(&first_dir, start1)?, start1)?;
    let map_floor_ratio = match on_map_out.relocalised {
        Some((t_us, _)) => map_floor_m(&made, &truth, t_us as f64 * 1e-6) / dr.ate_rmse_m,
        None => f64::NAN,
    };
    Ok(SiteRun {
        scenario: name.to_string(),
        seed,
        second_seed,
        start_waypoint: start,
        map_experiences,
        map_templates: report.loaded_templates,
        map_bytes: written.written_bytes,
        map_mb_per_100_experiences: written.written_bytes as f64 * 1e-6 * 100.0 / map_experiences.max(1) as f64,
        map_load_s: report.load_s,
        dead_reckoning_ate_m: dr.ate_rmse_m,
        with_map_ate_m: with_map.ate_rmse_m,
        without_map_ate_m: without_map.ate_rmse_m,
        with_map_ratio: with_map.ate_rmse_m / dr.ate_rmse_m,
        without_map_ratio: without_map.ate_rmse_m / dr.ate_rmse_m,
        relocalised_after_m: report.relocalised_after_m,
        error_after_fix_m,
        false_relocalisations: usize::from(error_after_fix_m.is_some_and(|e| e > FALSE_FIX_M)),
        map_floor_ratio,
        with_map_closures: on_map.loop_closures,
        without_map_closures: alone.loop_closures,
    })
}

/// Each experience of the map file `map` (a first dive's, in its map frame from the dive's start `start`): its map
/// position in the site frame, and where that dive truly was when it was made (`truth`, in the site frame).
fn made_in_site(map: &Path, truth: &[TimedPose], start: Vector3<f64>) -> Result<Vec<(Vector3<f64>, Vector3<f64>)>> {
    let file = crate::io::map_file::MapFile::load(map)?;
    let experiences = file.slam.experience_map().map(|m| m.experiences().to_vec()).unwrap_or_default();
    let at: Vec<TimedPose> =
        experiences.iter().map(|e| (e.t_us as f64 * 1e-6, Translation3::from(start) * e.map_from_experience)).collect();
    Ok(eval::associate(truth, &at, 0.05)
        .into_iter()
        .map(|((_, mapped), (_, true_pose))| (mapped.translation.vector, true_pose.translation.vector))
        .collect())
}

/// The RMS error of a dive placed exactly on a map (`made`: each experience's map position and true position,
/// site frame) from `fixed_at_s` on, and exact before: at each true pose of `truth` (site frame), the map's error
/// at the experience made nearest to it, metres (NaN without experiences or poses).
fn map_floor_m(made: &[(Vector3<f64>, Vector3<f64>)], truth: &[TimedPose], fixed_at_s: f64) -> f64 {
    if made.is_empty() || truth.is_empty() {
        return f64::NAN;
    }
    let squares: f64 = truth
        .iter()
        .filter(|(t, _)| *t >= fixed_at_s)
        .map(|(_, pose)| {
            let p = pose.translation.vector;
            let nearest = made.iter().min_by(|a, b| (a.1 - p).norm().total_cmp(&(b.1 - p).norm()));
            nearest.map_or(0.0, |(mapped, true_at)| (mapped - true_at).norm_squared())
        })
        .sum();
    (squares / truth.len() as f64).sqrt()
}

/// Runs the sites (all of [`SITES`] unless `only` names some) on dive-1 seed `seed`.
pub fn run(
    params: &ProgramParams,
    scenarios_dir: &Path,
    dives: &Path,
    only: &[String],
    seed: u64,
) -> Result<MultiDiveResult> {
    let mut runs = Vec::new();
    for (name, start) in SITES.iter().filter(|(n, _)| only.is_empty() || only.iter().any(|o| o == n)) {
        let run = run_site(params, scenarios_dir, dives, name, seed, *start).with_context(|| name.to_string())?;
        eprintln!("{}", run_line(&run));
        runs.push(run);
    }
    let (median_ratio, worst_ratio) = median_and_worst(runs.iter().map(|r| r.with_map_ratio).collect());
    Ok(MultiDiveResult { worst_ratio, median_ratio, runs })
}

fn run_line(r: &SiteRun) -> String {
    let opt = |v: Option<f64>| v.map_or("never".to_string(), |v| format!("{v:.1}"));
    format!(
        "{:<15} {:>4} {:>5} {:>4}  {:>8.2}  {:>9.2} {:>6.3} {:>6.3}  {:>9.2} {:>6.3}  {:>11}  {:>8}  {:>5}  {:>6} {:>5.2} MB ({:.2} MB/100 exp) {:.3} s",
        r.scenario,
        r.seed,
        r.second_seed,
        r.start_waypoint,
        r.dead_reckoning_ate_m,
        r.with_map_ate_m,
        r.with_map_ratio,
        r.map_floor_ratio,
        r.without_map_ate_m,
        r.without_map_ratio,
        opt(r.relocalised_after_m),
        opt(r.error_after_fix_m),
        r.false_relocalisations,
        r.map_experiences,
        r.map_bytes as f64 * 1e-6,
        r.map_mb_per_100_experiences,
        r.map_load_s
    )
}

impl MultiDiveResult {
    /// The table.
    pub fn text(&self) -> String {
        let mut lines = vec![
            "bench multi-dive: dive 2 of each site, in the site frame".to_string(),
            "scenario        seed seed2 from  DR ATE m  map ATE m  ratio  floor  alone ATE  ratio  found after m  error m  false  map: experiences, size, load".to_string(),
        ];
        lines.extend(self.runs.iter().map(run_line));
        lines.push(format!("with the map: median ratio {:.3}, worst {:.3}", self.median_ratio, self.worst_ratio));
        lines.join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_map_floor_is_the_error_of_the_nearest_experience_after_the_fix() {
        // Two experiences: one where it was made, one 1 m off (north). Four true poses, two of them before the fix.
        let made =
            [(Vector3::new(0.0, 0.0, 0.0), Vector3::zeros()), (Vector3::new(11.0, 0.0, 0.0), Vector3::x() * 10.0)];
        let at = |t: f64, north: f64| (t, Isometry3::translation(north, 0.5, 0.0));
        let truth = [at(0.0, 9.0), at(1.0, 1.0), at(2.0, 9.5), at(3.0, 0.5)];
        // After the fix at 2 s: one pose near the 1 m error, one near the exact one; before it, exact.
        assert!((map_floor_m(&made, &truth, 2.0) - (1.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!((map_floor_m(&made, &truth, 0.0) - (2.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!(map_floor_m(&[], &truth, 0.0).is_nan());
    }
}
