//! The paper's Case Study One (§IV-B.1) as a benchmark: the bio-inspired part of the system (pose cells, view
//! cells, experience map) on a known 3-D path where each place's visual template is given, with a fraction of
//! wrong templates, and odometry is the truth with noise.
//!
//! The path: `laps` laps, each a rectangle survey of `survey_length_m` × `survey_width_m` at the upper depth, a
//! vertical transit to the lower depth, the same rectangle flown the other way round, and a transit back up; the
//! vehicle turns at a limited rate and changes depth at a limited speed. Odometry at `odometry_rate_hz`: forward,
//! lateral and vertical body speeds with Gaussian noise (the paper's noise), and the heading integrated from a
//! yaw-rate gyro with optional noise and a constant bias (the `gyro-bias` variant). Places are learned as a real
//! front end learns templates: a view farther than `place_size_xy_m` horizontally or `place_size_z_m` vertically
//! (an ellipsoid) from every place learned in its heading sector (one of eight) learns a new place where it is;
//! otherwise it shows the nearest one. So the first time along a path a place is kept from where it was learned to
//! where the next one is, and later it is recognised around where it was learned, from before it to after it, as
//! `bench place-recognition` measures the SIFT front end doing. The template of a place is its index. Each view
//! observation is the true place's template, replaced with probability R
//! by a wrong one: by default a *stored* place's (a template seen before, as a real front end fails: it returns
//! another place it knows), drawn per view or kept for a whole visit of a place; or, as a variant, an id drawn
//! uniformly from as many ids as a grid of such places around the survey holds (which almost never hits a stored
//! template).
//!
//! The odometry noise and the views draw from separate random streams, and each view draws the same numbers
//! whatever R is, so runs at different R of one seed share their odometry and their wrong views are nested.
//! Both the online pose and the final map (each experience's corrected position against the truth where it was
//! made, the paper's Fig. 6-d) are scored against dead reckoning.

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
    /// How far from every learned place (of its heading sector) a view learns a new one, horizontally, metres.
    pub place_size_xy_m: f64,
    /// The same vertically, metres.
    pub place_size_z_m: f64,
    /// Margin around the survey of the grid of places whose ids uniform wrong templates are drawn from, metres.
    pub place_margin_m: f64,
    /// Where a wrong template comes from.
    pub wrong_templates: WrongTemplates,
    /// How long a wrong template lasts.
    pub wrong_template_persistence: Persistence,
}

/// Where a wrong template comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WrongTemplates {
    /// A stored place: one of the templates seen so far, not the true one (a front end confusing two places it
    /// knows).
    Stored,
    /// An id drawn uniformly from every place of the grid around the survey (mostly never seen).
    Uniform,
}

/// How long a wrong template lasts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Persistence {
    /// Each view is wrong on its own, with probability R.
    Frame,
    /// A visit of a place (the views until the true place changes) is wrong with probability R, all of it with the
    /// same wrong template: a look-alike seen for as long as the vehicle is there.
    Visit,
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
            yaw_rate_noise_radps: 0.0,
            yaw_rate_bias_radps: 0.0,
            place_size_xy_m: 2.0,
            place_size_z_m: 1.5,
            place_margin_m: 4.0,
            wrong_templates: WrongTemplates::Stored,
            wrong_template_persistence: Persistence::Frame,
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
    /// The final map against the truth (the paper's Fig. 6-d): RMS distance of each experience's corrected
    /// position from the true position where it was made, metres.
    pub final_map_rmse_m: f64,
    /// final map / dead-reckoning ATE.
    pub final_map_ratio: f64,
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

/// Heading sectors of a place: a forward camera sees a place differently from another heading.
const HEADING_SECTORS: u64 = 8;
const HEADING_SECTOR_RAD: f64 = std::f64::consts::TAU / HEADING_SECTORS as f64;

/// How many places of the place sizes a grid around the survey (with `place_margin_m`) holds, in every heading
/// sector: the range of uniform wrong ids.
fn grid_places(s: &Scenario) -> u64 {
    let m = s.place_margin_m;
    let cells = |extent_m: f64, size_m: f64| (extent_m / size_m).ceil() as u64;
    cells(s.survey_length_m + 2.0 * m, s.place_size_xy_m)
        * cells(s.survey_width_m + 2.0 * m, s.place_size_xy_m)
        * cells((s.upper_depth_m - s.lower_depth_m).abs() + 2.0 * m, s.place_size_z_m)
        * HEADING_SECTORS
}

/// The view stream of a run: which template each view observation shows. Its random numbers are its own, and
/// every view draws the same ones whatever R is.
struct Views<'a> {
    scenario: &'a Scenario,
    /// See [`grid_places`].
    grid_places: u64,
    rng: ChaCha8Rng,
    /// Templates seen so far (the stored places), in the order first seen.
    stored: Vec<u64>,
    /// The places learned so far, by template: where each was learned (true position) and its heading sector.
    learned: Vec<(Vector3<f64>, u64)>,
    /// The true place of the current visit, and its wrong template if the visit is a wrong one.
    visit: Option<(u64, Option<u64>)>,
}

impl<'a> Views<'a> {
    fn new(scenario: &'a Scenario, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(VIEW_STREAM);
        Self { scenario, grid_places: grid_places(scenario), rng, stored: Vec::new(), learned: Vec::new(), visit: None }
    }

    /// The place (and so the template id) of a true pose: the nearest learned place of its heading sector, within
    /// the place sizes (an ellipsoid), or a new place learned here.
    fn place_of(&mut self, position: &Vector3<f64>, yaw: f64) -> u64 {
        let s = self.scenario;
        let sector = (yaw / HEADING_SECTOR_RAD).round().rem_euclid(HEADING_SECTORS as f64) as u64;
        let apart = |p: &Vector3<f64>| {
            let d = position - p;
            (d.x * d.x + d.y * d.y) / (s.place_size_xy_m * s.place_size_xy_m)
                + d.z * d.z / (s.place_size_z_m * s.place_size_z_m)
        };
        let nearest = self
            .learned
            .iter()
            .enumerate()
            .filter(|(_, (_, sec))| *sec == sector)
            .map(|(id, (p, _))| (id, apart(p)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match nearest {
            Some((id, d2)) if d2 <= 1.0 => id as u64,
            _ => {
                self.learned.push((*position, sector));
                (self.learned.len() - 1) as u64
            }
        }
    }

    /// The template of a view at the true pose, at wrong-template rate `r`.
    fn template(&mut self, sample: &TruthSample, r: f64) -> u64 {
        let truth = self.place_of(&sample.position, sample.yaw);
        let (draw, pick): (f64, u64) = (self.rng.gen(), self.rng.gen());
        let wrong = match self.scenario.wrong_template_persistence {
            Persistence::Frame => (draw < r).then(|| self.wrong_template(truth, pick)).flatten(),
            Persistence::Visit => match self.visit {
                Some((place, wrong)) if place == truth => wrong,
                _ => {
                    let wrong = (draw < r).then(|| self.wrong_template(truth, pick)).flatten();
                    self.visit = Some((truth, wrong));
                    wrong
                }
            },
        };
        let template = wrong.unwrap_or(truth);
        if !self.stored.contains(&template) {
            self.stored.push(template);
        }
        template
    }

    /// A wrong template for a view of `truth`, from `pick`: none while no other place is stored.
    fn wrong_template(&self, truth: u64, pick: u64) -> Option<u64> {
        match self.scenario.wrong_templates {
            WrongTemplates::Uniform => Some(pick % self.grid_places),
            WrongTemplates::Stored => {
                let others = || self.stored.iter().copied().filter(move |&t| t != truth);
                let n = others().count() as u64;
                (n > 0).then(|| others().nth((pick % n.max(1)) as usize)).flatten()
            }
        }
    }
}

/// The random streams of a seed: the odometry noise and the views draw from separate ones.
const ODOMETRY_STREAM: u64 = 1;
const VIEW_STREAM: u64 = 2;
/// A dead reckoning this close to the truth (RMS, metres) is exact: perfect odometry, up to rounding.
const DR_EXACT_M: f64 = 1e-6;

/// Runs one seed at wrong-template rate `r`.
pub fn run(config: &Config, seed: u64, r: f64) -> Result<(RunResult, RunTrace)> {
    let s = &config.scenario;
    let truth = truth_path(s);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(ODOMETRY_STREAM);
    let mut views = Views::new(s, seed);
    let speed_noise = Normal::new(0.0, s.speed_noise_mps)?;
    let rate_noise = Normal::new(0.0, s.yaw_rate_noise_radps)?;
    let dt = 1.0 / s.odometry_rate_hz;
    let dt_us = (1e6 * dt).round() as u64;
    let t0_us = 1_000_000;

    let mut slam = Hippo3d::new(config.slam.clone())?;
    let mut trace = RunTrace::default();
    let start_position = truth.first().map(|t| t.position).unwrap_or_default();
    let mut gyro_yaw = truth.first().map(|t| t.yaw).unwrap_or(0.0);
    let mut loop_closures = 0;
    let started = Instant::now();
    for (i, sample) in truth.iter().enumerate() {
        let t_us = t0_us + i as u64 * dt_us;
        if i % s.view_every_samples.max(1) == 0 {
            let template = views.template(sample, r.clamp(0.0, 1.0));
            slam.add_view(ViewInput::unmeasured(t_us, template, 1.0))?;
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
            camera_s: 0.0,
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
    // The final map: each experience against the truth of the sample it was made at.
    let mut map_errors_sq = Vec::new();
    if let Some(map) = slam.experience_map() {
        for e in map.experiences() {
            let position = e.map_from_experience.translation.vector;
            trace.experiences.push(position);
            let i = (e.t_us.saturating_sub(t0_us) / dt_us.max(1)) as usize;
            if let Some(true_position) = trace.truth.get(i) {
                map_errors_sq.push((position - true_position).norm_squared());
            }
        }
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
    let final_map = (map_errors_sq.iter().sum::<f64>() / map_errors_sq.len().max(1) as f64).sqrt();
    // With perfect odometry dead reckoning is exact (to rounding): there is no ratio, only the map's metres.
    let ratio = |x: f64| if dr_ate > DR_EXACT_M { x / dr_ate } else { f64::NAN };
    let result = RunResult {
        seed,
        dr_ate_rmse_m: dr_ate,
        map_ate_rmse_m: map_ate,
        ratio: ratio(map_ate),
        dr_final_error_m: final_error(&trace.dead_reckoning),
        map_final_error_m: final_error(&trace.published),
        final_map_rmse_m: final_map,
        final_map_ratio: ratio(final_map),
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
    /// The variant ([`Variant`]).
    pub variant: String,
    /// Wrong-template rate R.
    pub wrong_template_rate: f64,
    /// Number of runs.
    pub runs: usize,
    /// Median of map/DR ATE (the online pose).
    pub median_ratio: f64,
    /// Largest map/DR ATE.
    pub max_ratio: f64,
    /// Median of final map / DR ATE.
    pub median_final_map_ratio: f64,
    /// Largest final map / DR ATE.
    pub max_final_map_ratio: f64,
    /// Mean dead-reckoning ATE, metres.
    pub mean_dr_ate_rmse_m: f64,
    /// Mean map ATE, metres.
    pub mean_map_ate_rmse_m: f64,
    /// Largest map ATE, metres.
    pub max_map_ate_rmse_m: f64,
    /// Largest final map RMS error from the truth, metres.
    pub max_final_map_rmse_m: f64,
    /// Mean loop closures per run.
    pub mean_loop_closures: f64,
    /// Mean steps per second.
    pub mean_steps_per_s: f64,
    /// Runs in which the map beat dead reckoning.
    pub runs_map_better: usize,
}

/// Summarises the runs of a variant.
pub fn summarise(runs: &[RunResult], variant: Variant, r: f64) -> Summary {
    let n = runs.len().max(1) as f64;
    let (median_ratio, max_ratio) = super::bench_dives::median_and_worst(runs.iter().map(|r| r.ratio).collect());
    let (median_final, max_final) =
        super::bench_dives::median_and_worst(runs.iter().map(|r| r.final_map_ratio).collect());
    Summary {
        variant: variant.name().to_string(),
        wrong_template_rate: r,
        runs: runs.len(),
        median_ratio,
        max_ratio,
        median_final_map_ratio: median_final,
        max_final_map_ratio: max_final,
        mean_dr_ate_rmse_m: runs.iter().map(|r| r.dr_ate_rmse_m).sum::<f64>() / n,
        mean_map_ate_rmse_m: runs.iter().map(|r| r.map_ate_rmse_m).sum::<f64>() / n,
        max_map_ate_rmse_m: runs.iter().map(|r| r.map_ate_rmse_m).fold(0.0, f64::max),
        max_final_map_rmse_m: runs.iter().map(|r| r.final_map_rmse_m).fold(0.0, f64::max),
        mean_loop_closures: runs.iter().map(|r| r.loop_closures as f64).sum::<f64>() / n,
        mean_steps_per_s: runs.iter().map(|r| r.steps_per_s).sum::<f64>() / n,
        runs_map_better: runs.iter().filter(|r| r.ratio < 1.0).count(),
    }
}

/// A named variant of the benchmark, applied on top of the parameter file's scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// The file as it is: the paper's noise (speed only), wrong templates from stored places, per view.
    Paper,
    /// A gyro with noise (σ 0.005 rad/s) and a bias (0.0003 rad/s, about 1°/min): the heading drifts too, and the
    /// SLAM's yaw σ grows at the shipped default rate.
    GyroBias,
    /// Wrong templates kept for a whole visit of a place (a look-alike seen for as long as the vehicle is there).
    PerVisit,
    /// Wrong templates drawn uniformly from every place of the grid (the earlier benchmark's).
    Uniform,
    /// Perfect odometry and perfect views (R = 0 whatever is asked), and the SLAM told so (its σ grows 0.1 % of the
    /// path): the map must do no harm.
    Perfect,
}

impl Variant {
    /// Every variant, in the order the bench reports them.
    pub const ALL: [Variant; 5] =
        [Variant::Paper, Variant::GyroBias, Variant::PerVisit, Variant::Uniform, Variant::Perfect];

    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Paper => "paper",
            Variant::GyroBias => "gyro-bias",
            Variant::PerVisit => "per-visit",
            Variant::Uniform => "uniform",
            Variant::Perfect => "perfect",
        }
    }

    /// Parses `all` or a comma-separated list of names.
    pub fn parse_list(spec: &str) -> Result<Vec<Variant>, String> {
        if spec.trim() == "all" {
            return Ok(Self::ALL.to_vec());
        }
        spec.split(',')
            .map(|name| {
                Self::ALL.into_iter().find(|v| v.name() == name.trim()).ok_or_else(|| {
                    let names: Vec<&str> = Self::ALL.iter().map(|v| v.name()).collect();
                    format!("variant `{}`: expected all or one of {}", name.trim(), names.join(", "))
                })
            })
            .collect()
    }

    /// The configuration and wrong-template rate this variant runs with.
    pub fn apply(self, config: &Config, r: f64) -> (Config, f64) {
        let mut c = config.clone();
        let s = &mut c.scenario;
        match self {
            Variant::Paper => {}
            Variant::GyroBias => {
                s.yaw_rate_noise_radps = GYRO_NOISE_RADPS;
                s.yaw_rate_bias_radps = GYRO_BIAS_RADPS;
                // The SLAM is told its heading drifts (the shipped default, about this gyro's bias), and so its
                // position drifts with the path.
                c.slam.uncertainty.yaw_per_second = crate::core::Params::default().uncertainty.yaw_per_second;
                c.slam.uncertainty.per_metre = GYRO_BIAS_PER_METRE;
            }
            Variant::PerVisit => s.wrong_template_persistence = Persistence::Visit,
            Variant::Uniform => s.wrong_templates = WrongTemplates::Uniform,
            Variant::Perfect => {
                s.speed_noise_mps = 0.0;
                s.yaw_rate_noise_radps = 0.0;
                s.yaw_rate_bias_radps = 0.0;
                // The SLAM is told its odometry is good (honest σ): a recognition then hardly moves it.
                c.slam.uncertainty.per_metre = PERFECT_PER_METRE;
                c.slam.uncertainty.random_walk_m_per_sqrt_s = 0.0;
                c.slam.uncertainty.yaw_per_second = 0.0;
                return (c, 0.0);
            }
        }
        (c, r)
    }
}

/// The `gyro-bias` variant's gyro: white noise, radians per second, and a constant bias, radians per second.
const GYRO_NOISE_RADPS: f64 = 0.005;
const GYRO_BIAS_RADPS: f64 = 0.0003;

/// The `gyro-bias` variant's position σ growth with the path, metres per metre: a heading that drifts turns the
/// path's length into position error (the growth this benchmark ran with before its σ became a random walk).
const GYRO_BIAS_PER_METRE: f64 = 0.005;

/// The `perfect` variant's position σ growth, metres per metre of path: odometry known to be good.
const PERFECT_PER_METRE: f64 = 0.001;

/// Seeds that parameters are chosen on, and the held-out ones (README).
pub const DEVELOPMENT_SEEDS: std::ops::RangeInclusive<u64> = 1..=10;
/// See [`DEVELOPMENT_SEEDS`].
pub const HELD_OUT_SEEDS: std::ops::RangeInclusive<u64> = 11..=40;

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

/// What `hippo3d bench case-study-one` runs.
#[derive(Debug, Clone)]
pub struct BenchOptions<'a> {
    /// Seeds, as [`parse_seeds`] reads them; `None`: the development seeds, or the held-out ones.
    pub seeds: Option<&'a str>,
    /// Run the held-out seeds (and refuse others).
    pub held_out: bool,
    /// Wrong-template rate R.
    pub r: f64,
    /// Variants, as [`Variant::parse_list`] reads them.
    pub variants: &'a str,
    /// The parameter file.
    pub params: &'a Path,
    /// One JSON object instead of the tables.
    pub json: bool,
    /// A plot of the first variant's first seed.
    pub plot: Option<&'a Path>,
}

/// `hippo3d bench case-study-one`: runs the seeds of each variant, prints a row per seed and a summary per variant
/// (or one JSON object), and plots the first seed when asked.
pub fn bench(o: &BenchOptions) -> Result<()> {
    if !(0.0..=1.0).contains(&o.r) {
        bail!("--wrong-template-rate {}: must be in [0, 1]", o.r);
    }
    let seeds = match o.seeds {
        Some(spec) => parse_seeds(spec).map_err(anyhow::Error::msg)?,
        None if o.held_out => HELD_OUT_SEEDS.collect(),
        None => DEVELOPMENT_SEEDS.collect(),
    };
    if o.held_out {
        if let Some(s) = seeds.iter().find(|s| !HELD_OUT_SEEDS.contains(s)) {
            bail!("--held-out: seed {s} is not in the held-out range {HELD_OUT_SEEDS:?} (README)");
        }
    } else if let Some(s) = seeds.iter().find(|s| HELD_OUT_SEEDS.contains(s)) {
        bail!("seed {s} is held out: use --held-out to run it (and tune nothing on it)");
    }
    let variants = Variant::parse_list(o.variants).map_err(anyhow::Error::msg)?;
    let config: Config = crate::config::load_toml(o.params)?;
    config.slam.validate().with_context(|| format!("{}", o.params.display()))?;
    let mut results = Vec::new();
    for (v, &variant) in variants.iter().enumerate() {
        let (config, r) = variant.apply(&config, o.r);
        let mut runs = Vec::new();
        for (i, &seed) in seeds.iter().enumerate() {
            let (result, trace) = run(&config, seed, r)
                .with_context(|| format!("case study one, variant {}, seed {seed}", variant.name()))?;
            if v == 0 && i == 0 {
                if let Some(path) = o.plot {
                    super::plot::case_study_one(path, &trace, &result)
                        .with_context(|| format!("writing {}", path.display()))?;
                }
            }
            if !o.json {
                if i == 0 {
                    println!("variant {} (R = {r:.2})", variant.name());
                    println!(
                        "{:>5} {:>9} {:>10} {:>7} {:>12} {:>10} {:>11} {:>6} {:>6} {:>6} {:>8}",
                        "seed",
                        "DR ATE m",
                        "map ATE m",
                        "ratio",
                        "final map m",
                        "map ratio",
                        "map final m",
                        "loops",
                        "exps",
                        "views",
                        "steps/s"
                    );
                }
                println!(
                    "{:>5} {:>9.2} {:>10.2} {:>7.3} {:>12.2} {:>10.3} {:>11.2} {:>6} {:>6} {:>6} {:>8.0}",
                    result.seed,
                    result.dr_ate_rmse_m,
                    result.map_ate_rmse_m,
                    result.ratio,
                    result.final_map_rmse_m,
                    result.final_map_ratio,
                    result.map_final_error_m,
                    result.loop_closures,
                    result.experiences,
                    result.view_cells,
                    result.steps_per_s
                );
            }
            runs.push(result);
        }
        let summary = summarise(&runs, variant, r);
        if !o.json {
            println!("{}", summary.text());
        }
        results.push((runs, summary));
    }
    if o.json {
        let variants: Vec<serde_json::Value> = results
            .iter()
            .map(|(runs, summary)| serde_json::json!({ "variant": summary.variant, "runs": runs, "summary": summary }))
            .collect();
        let (runs, summary) = &results[0];
        println!("{}", serde_json::json!({ "runs": runs, "summary": summary, "variants": variants }));
    } else if results.len() > 1 {
        println!("\nsummary");
        for (_, summary) in &results {
            println!("{}", summary.text());
        }
    }
    Ok(())
}

impl Summary {
    /// One line.
    pub fn text(&self) -> String {
        format!(
            "{:<10} R = {:.2}: {} runs, online median ratio {:.3}, worst {:.3}; final map median ratio {:.3}, worst \
             {:.3}; map better on {}/{}, mean DR ATE {:.2} m, mean map ATE {:.2} m (worst {:.2} m), worst final map \
             {:.2} m, mean loop closures {:.1}, {:.0} steps/s",
            self.variant,
            self.wrong_template_rate,
            self.runs,
            self.median_ratio,
            self.max_ratio,
            self.median_final_map_ratio,
            self.max_final_map_ratio,
            self.runs_map_better,
            self.runs,
            self.mean_dr_ate_rmse_m,
            self.mean_map_ate_rmse_m,
            self.max_map_ate_rmse_m,
            self.max_final_map_rmse_m,
            self.mean_loop_closures,
            self.mean_steps_per_s
        )
    }
}
