//! The paper's Case Study One (§IV-B.1) as a benchmark: the bio-inspired part of the system (pose cells, view
//! cells, experience map) on a known 3-D path where each place's visual template is given, with a fraction of
//! wrong templates, and odometry is the truth with noise.
//!
//! The path: `laps` laps, each a rectangle survey of `survey_length_m` × `survey_width_m` at the upper depth, a
//! vertical transit to the lower depth, the same rectangle flown the other way round, and a transit back up; the
//! vehicle turns at a limited rate and changes depth at a limited speed. Odometry at `odometry_rate_hz`: forward,
//! lateral and vertical body speeds with Gaussian noise, and the heading integrated from a yaw-rate gyro with
//! Gaussian noise and a constant bias, so that dead reckoning really drifts. Places are the cells of a grid of
//! `place_size_xy_m` × `place_size_xy_m` × `place_size_z_m` crossed with the heading rounded to the nearest of four
//! sectors (0°, 90°, 180°, 270°); the template of a place is its id. Each view observation is the true place's
//! template, replaced with probability R by a template drawn uniformly from every place of the grid around the
//! survey.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::core::pose_cells::wrapped_delta;
use crate::core::{BodyMotion, Hippo3d, MapEvent, OdometryInput, Params, ViewInput};

/// The benchmark's scenario and noise model (`[scenario]` in `params/case-study-one.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Number of laps.
    pub laps: usize,
    /// Survey rectangle along north, metres.
    pub survey_length_m: f64,
    /// Survey rectangle along east, metres.
    pub survey_width_m: f64,
    /// Depth of the upper survey, metres.
    pub upper_depth_m: f64,
    /// Depth of the lower survey, metres.
    pub lower_depth_m: f64,
    /// Forward speed, metres per second.
    pub speed_mps: f64,
    /// Largest vertical speed, metres per second.
    pub vertical_speed_mps: f64,
    /// Largest turn rate, radians per second.
    pub max_yaw_rate_radps: f64,
    /// Odometry rate, hertz.
    pub odometry_rate_hz: f64,
    /// A view observation every this many odometry samples.
    pub view_every_samples: usize,
    /// σ of the white noise on each body speed component, metres per second.
    pub speed_noise_mps: f64,
    /// σ of the white noise on the yaw rate, radians per second.
    pub yaw_rate_noise_radps: f64,
    /// Constant yaw-rate bias, radians per second.
    pub yaw_rate_bias_radps: f64,
    /// Horizontal size of a place, metres.
    pub place_size_xy_m: f64,
    /// Vertical size of a place, metres.
    pub place_size_z_m: f64,
    /// Margin of the place grid around the survey from which wrong templates are drawn, metres.
    pub place_margin_m: f64,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            laps: 3,
            survey_length_m: 40.0,
            survey_width_m: 20.0,
            upper_depth_m: 4.0,
            lower_depth_m: 7.0,
            speed_mps: 0.5,
            vertical_speed_mps: 0.2,
            max_yaw_rate_radps: 0.3,
            odometry_rate_hz: 10.0,
            view_every_samples: 2,
            speed_noise_mps: 0.05,
            yaw_rate_noise_radps: 0.005,
            yaw_rate_bias_radps: 0.0003,
            place_size_xy_m: 2.0,
            place_size_z_m: 1.5,
            place_margin_m: 4.0,
        }
    }
}

/// The whole benchmark configuration: `[scenario]` and `[slam]` (core parameters; missing keys take the
/// defaults of `params/default.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Path and noise model.
    pub scenario: Scenario,
    /// Core parameters.
    pub slam: Params,
}

/// One run's measurements.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// The seed of the noise and the wrong templates.
    pub seed: u64,
    /// Dead-reckoning absolute trajectory error (RMSE, no alignment), metres.
    pub dr_ate_rmse_m: f64,
    /// Published-pose absolute trajectory error (RMSE, no alignment), metres.
    pub map_ate_rmse_m: f64,
    /// map / dead reckoning.
    pub ratio: f64,
    /// Dead-reckoning error at the end, metres.
    pub dr_final_error_m: f64,
    /// Published-pose error at the end, metres.
    pub map_final_error_m: f64,
    /// Loop closures.
    pub loop_closures: usize,
    /// Experiences at the end.
    pub experiences: usize,
    /// View cells at the end.
    pub view_cells: usize,
    /// Odometry steps per second of wall time.
    pub steps_per_s: f64,
}

/// What a run produced over time, for the plot.
#[derive(Debug, Clone, Default)]
pub struct RunTrace {
    /// Time, seconds.
    pub t_s: Vec<f64>,
    /// True positions (NED), metres.
    pub truth: Vec<Vector3<f64>>,
    /// Dead-reckoned positions, metres.
    pub dead_reckoning: Vec<Vector3<f64>>,
    /// Published positions, metres.
    pub published: Vec<Vector3<f64>>,
    /// Experience positions at the end, metres.
    pub experiences: Vec<Vector3<f64>>,
    /// Times of loop closures, seconds.
    pub loop_closures_s: Vec<f64>,
}

/// The true trajectory: position (NED, m), yaw (rad), body velocity (FRD, m/s) and yaw rate (rad/s) per sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Position, NED, metres.
    pub position: Vector3<f64>,
    /// Heading, radians.
    pub yaw: f64,
    /// Body velocity, FRD, metres per second.
    pub body_velocity: Vector3<f64>,
    /// Yaw rate, radians per second.
    pub yaw_rate: f64,
}

/// Generates the true path.
pub fn truth_path(s: &Scenario) -> Vec<TruthSample> {
    let (l, w) = (s.survey_length_m, s.survey_width_m);
    let (up, down) = (s.upper_depth_m, s.lower_depth_m);
    let mut waypoints = Vec::new();
    for _ in 0..s.laps {
        for (x, y) in [(l, 0.0), (l, w), (0.0, w), (0.0, 0.0)] {
            waypoints.push(Vector3::new(x, y, up));
        }
        waypoints.push(Vector3::new(0.0, 0.0, down));
        for (x, y) in [(0.0, w), (l, w), (l, 0.0), (0.0, 0.0)] {
            waypoints.push(Vector3::new(x, y, down));
        }
        waypoints.push(Vector3::new(0.0, 0.0, up));
    }
    let dt = 1.0 / s.odometry_rate_hz;
    let mut position = Vector3::new(0.0, 0.0, up);
    let mut yaw: f64 = 0.0;
    let mut out = Vec::new();
    for target in waypoints {
        let mut guard = 0;
        loop {
            let to = target - position;
            let horizontal = to.xy().norm();
            if horizontal < 0.3 && to.z.abs() < 0.05 {
                break;
            }
            guard += 1;
            if guard > 100_000 {
                break;
            }
            let mut yaw_rate = 0.0;
            let mut forward = 0.0;
            if horizontal >= 0.3 {
                let wanted = to.y.atan2(to.x);
                let err = wrapped_delta(wanted, yaw, std::f64::consts::TAU);
                yaw_rate = (err / dt).clamp(-s.max_yaw_rate_radps, s.max_yaw_rate_radps);
                // Slow down in sharp turns and near the waypoint.
                forward = (s.speed_mps * err.cos().max(0.0)).min(horizontal / dt).max(0.05 * s.speed_mps);
            }
            let vz = (to.z / dt).clamp(-s.vertical_speed_mps, s.vertical_speed_mps);
            let yaw_mid = yaw + 0.5 * yaw_rate * dt;
            position += Vector3::new(forward * yaw_mid.cos(), forward * yaw_mid.sin(), vz) * dt;
            yaw = wrapped_delta(yaw + yaw_rate * dt, 0.0, std::f64::consts::TAU);
            out.push(TruthSample { position, yaw, body_velocity: Vector3::new(forward, 0.0, vz), yaw_rate });
        }
    }
    out
}

/// The place (and so the template id) of a true pose.
fn place_of(s: &Scenario, position: &Vector3<f64>, yaw: f64, grid: &PlaceGrid) -> u64 {
    let ix = ((position.x - grid.origin.x) / s.place_size_xy_m).floor().clamp(0.0, grid.n[0] as f64 - 1.0) as u64;
    let iy = ((position.y - grid.origin.y) / s.place_size_xy_m).floor().clamp(0.0, grid.n[1] as f64 - 1.0) as u64;
    let iz = ((position.z - grid.origin.z) / s.place_size_z_m).floor().clamp(0.0, grid.n[2] as f64 - 1.0) as u64;
    let sector = (yaw / HEADING_SECTOR_RAD).round().rem_euclid(HEADING_SECTORS as f64) as u64;
    ((sector * grid.n[2] + iz) * grid.n[1] + iy) * grid.n[0] + ix
}

/// Heading sectors of a place: a forward camera sees a place differently from another heading.
const HEADING_SECTORS: u64 = 8;
const HEADING_SECTOR_RAD: f64 = std::f64::consts::TAU / HEADING_SECTORS as f64;

struct PlaceGrid {
    origin: Vector3<f64>,
    n: [u64; 3],
}

impl PlaceGrid {
    fn new(s: &Scenario) -> Self {
        let m = s.place_margin_m;
        let origin = Vector3::new(-m, -m, s.upper_depth_m.min(s.lower_depth_m) - m);
        let extent = Vector3::new(
            s.survey_length_m + 2.0 * m,
            s.survey_width_m + 2.0 * m,
            (s.upper_depth_m - s.lower_depth_m).abs() + 2.0 * m,
        );
        let n = [
            (extent.x / s.place_size_xy_m).ceil() as u64,
            (extent.y / s.place_size_xy_m).ceil() as u64,
            (extent.z / s.place_size_z_m).ceil() as u64,
        ];
        Self { origin, n }
    }

    fn places(&self) -> u64 {
        self.n.iter().product::<u64>() * HEADING_SECTORS
    }
}

/// Runs one seed at wrong-template rate `r`.
pub fn run(config: &Config, seed: u64, r: f64) -> Result<(RunResult, RunTrace)> {
    let s = &config.scenario;
    let truth = truth_path(s);
    let grid = PlaceGrid::new(s);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let speed_noise = Normal::new(0.0, s.speed_noise_mps)?;
    let rate_noise = Normal::new(0.0, s.yaw_rate_noise_radps)?;
    let dt = 1.0 / s.odometry_rate_hz;
    let dt_us = (1e6 * dt).round() as u64;

    let mut slam = Hippo3d::new(config.slam.clone())?;
    let mut trace = RunTrace::default();
    let start_position = truth.first().map(|t| t.position).unwrap_or_default();
    let mut gyro_yaw = truth.first().map(|t| t.yaw).unwrap_or(0.0);
    let mut loop_closures = 0;
    let started = Instant::now();
    for (i, sample) in truth.iter().enumerate() {
        let t_us = 1_000_000 + i as u64 * dt_us;
        if i % s.view_every_samples.max(1) == 0 {
            let template = if rng.gen_bool(r.clamp(0.0, 1.0)) {
                rng.gen_range(0..grid.places())
            } else {
                place_of(s, &sample.position, sample.yaw, &grid)
            };
            slam.add_view(ViewInput { t_us, template, score: 1.0 })?;
        }
        if i > 0 {
            gyro_yaw += (sample.yaw_rate + s.yaw_rate_bias_radps + rate_noise.sample(&mut rng)) * dt;
        }
        let v = sample.body_velocity
            + Vector3::new(speed_noise.sample(&mut rng), speed_noise.sample(&mut rng), speed_noise.sample(&mut rng));
        let out = slam.step(&OdometryInput {
            t_us,
            motion: BodyMotion::Velocity(v),
            ned_from_body: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), gyro_yaw),
            depth_m: None,
            bridged_s: 0.0,
            lost_s: 0.0,
        })?;
        for e in &out.events {
            if let MapEvent::LoopClosure { .. } = e {
                loop_closures += 1;
                trace.loop_closures_s.push(i as f64 * dt);
            }
        }
        trace.t_s.push(i as f64 * dt);
        trace.truth.push(sample.position - start_position);
        trace.dead_reckoning.push(out.odom_from_body.translation.vector);
        trace.published.push(out.map_from_body.translation.vector);
    }
    let elapsed = started.elapsed().as_secs_f64();
    if let Some(map) = slam.experience_map() {
        trace.experiences = map.experiences().iter().map(|e| e.map_from_experience.translation.vector).collect();
    }
    let rmse = |est: &[Vector3<f64>]| {
        let n = est.len().max(1) as f64;
        (est.iter().zip(&trace.truth).map(|(e, t)| (e - t).norm_squared()).sum::<f64>() / n).sqrt()
    };
    let final_error = |est: &[Vector3<f64>]| match (est.last(), trace.truth.last()) {
        (Some(e), Some(t)) => (e - t).norm(),
        _ => 0.0,
    };
    let dr_ate = rmse(&trace.dead_reckoning);
    let map_ate = rmse(&trace.published);
    let result = RunResult {
        seed,
        dr_ate_rmse_m: dr_ate,
        map_ate_rmse_m: map_ate,
        ratio: if dr_ate > 0.0 { map_ate / dr_ate } else { f64::NAN },
        dr_final_error_m: final_error(&trace.dead_reckoning),
        map_final_error_m: final_error(&trace.published),
        loop_closures,
        experiences: slam.experience_map().map_or(0, |m| m.experiences().len()),
        view_cells: slam.view_cells().len(),
        steps_per_s: truth.len() as f64 / elapsed.max(1e-9),
    };
    Ok((result, trace))
}

/// Aggregate over runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Wrong-template rate R.
    pub wrong_template_rate: f64,
    /// Number of runs.
    pub runs: usize,
    /// Median of map/DR ATE.
    pub median_ratio: f64,
    /// Largest map/DR ATE.
    pub max_ratio: f64,
    /// Mean dead-reckoning ATE, metres.
    pub mean_dr_ate_rmse_m: f64,
    /// Mean map ATE, metres.
    pub mean_map_ate_rmse_m: f64,
    /// Mean loop closures per run.
    pub mean_loop_closures: f64,
    /// Mean steps per second.
    pub mean_steps_per_s: f64,
    /// Runs in which the map beat dead reckoning.
    pub runs_map_better: usize,
}

/// Summarises runs.
pub fn summarise(runs: &[RunResult], r: f64) -> Summary {
    let n = runs.len().max(1) as f64;
    let mut ratios: Vec<f64> = runs.iter().map(|r| r.ratio).collect();
    ratios.sort_by(f64::total_cmp);
    let median = if ratios.is_empty() {
        f64::NAN
    } else if ratios.len() % 2 == 1 {
        ratios[ratios.len() / 2]
    } else {
        0.5 * (ratios[ratios.len() / 2 - 1] + ratios[ratios.len() / 2])
    };
    Summary {
        wrong_template_rate: r,
        runs: runs.len(),
        median_ratio: median,
        max_ratio: ratios.last().copied().unwrap_or(f64::NAN),
        mean_dr_ate_rmse_m: runs.iter().map(|r| r.dr_ate_rmse_m).sum::<f64>() / n,
        mean_map_ate_rmse_m: runs.iter().map(|r| r.map_ate_rmse_m).sum::<f64>() / n,
        mean_loop_closures: runs.iter().map(|r| r.loop_closures as f64).sum::<f64>() / n,
        mean_steps_per_s: runs.iter().map(|r| r.steps_per_s).sum::<f64>() / n,
        runs_map_better: runs.iter().filter(|r| r.ratio < 1.0).count(),
    }
}

/// Parses a seed list: `N` (seeds 1..=N), `A-B` (inclusive) or `a,b,c`.
pub fn parse_seeds(spec: &str) -> Result<Vec<u64>, String> {
    let spec = spec.trim();
    let bad = || format!("seeds `{spec}`: expected N, A-B or a,b,c");
    if spec.contains(',') {
        return spec.split(',').map(|s| s.trim().parse::<u64>().map_err(|_| bad())).collect();
    }
    if let Some((a, b)) = spec.split_once('-') {
        let (a, b): (u64, u64) = (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?);
        if a > b || b - a > 100_000 {
            return Err(bad());
        }
        return Ok((a..=b).collect());
    }
    let n: u64 = spec.parse().map_err(|_| bad())?;
    if n == 0 || n > 100_000 {
        return Err(bad());
    }
    Ok((1..=n).collect())
}

/// `hippo3d bench case-study-one`: runs the seeds, prints a row per seed and the summary (or one JSON object), and
/// plots the first seed when asked.
pub fn bench(seeds: &str, r: f64, params: &Path, json: bool, plot: Option<&Path>) -> Result<()> {
    if !(0.0..=1.0).contains(&r) {
        bail!("--wrong-template-rate {r}: must be in [0, 1]");
    }
    let seeds = parse_seeds(seeds).map_err(anyhow::Error::msg)?;
    let config: Config = crate::config::load_toml(params)?;
    config.slam.validate().with_context(|| format!("{}", params.display()))?;
    let mut runs = Vec::new();
    for (i, &seed) in seeds.iter().enumerate() {
        let (result, trace) = run(&config, seed, r).with_context(|| format!("case study one, seed {seed}"))?;
        if i == 0 {
            if let Some(path) = plot {
                super::plot::case_study_one(path, &trace, &result)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
        }
        if !json {
            if i == 0 {
                println!(
                    "{:>5} {:>12} {:>12} {:>7} {:>12} {:>12} {:>6} {:>6} {:>6} {:>9}",
                    "seed",
                    "DR ATE m",
                    "map ATE m",
                    "ratio",
                    "DR final m",
                    "map final m",
                    "loops",
                    "exps",
                    "views",
                    "steps/s"
                );
            }
            println!(
                "{:>5} {:>12.2} {:>12.2} {:>7.3} {:>12.2} {:>12.2} {:>6} {:>6} {:>6} {:>9.0}",
                result.seed,
                result.dr_ate_rmse_m,
                result.map_ate_rmse_m,
                result.ratio,
                result.dr_final_error_m,
                result.map_final_error_m,
                result.loop_closures,
                result.experiences,
                result.view_cells,
                result.steps_per_s
            );
        }
        runs.push(result);
    }
    let summary = summarise(&runs, r);
    if json {
        println!("{}", serde_json::json!({ "runs": runs, "summary": summary }));
    } else {
        println!(
            "R = {:.2}: {} runs, median ratio {:.3}, max ratio {:.3}, map better on {}/{}, mean DR ATE {:.2} m, mean map ATE {:.2} m, mean loop closures {:.1}, {:.0} steps/s",
            r,
            summary.runs,
            summary.median_ratio,
            summary.max_ratio,
            summary.runs_map_better,
            summary.runs,
            summary.mean_dr_ate_rmse_m,
            summary.mean_map_ate_rmse_m,
            summary.mean_loop_closures,
            summary.mean_steps_per_s
        );
    }
    Ok(())
}
