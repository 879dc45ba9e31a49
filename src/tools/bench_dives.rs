//! `hippo3d bench dives`: the held-out evaluation on simulated dives. For each scenario and seed it generates the dive
//! with `hippo3d-sitl` (or reuses it: a dive is kept under `dives/bench/<scenario>-seed<N>/`, keyed by the scenario's
//! text and the seed), replays it with its camera frames, and scores the published estimate and the dead reckoning
//! against the truth: ATE and their ratio, loop closures and false ones (a closure after which the error grew by more
//! than 1 m), and for each DVL lock loss the error before it, just after it, and the path travelled until the error
//! is back under 1.5× its pre-loss value.
//!
//! Parameters are chosen on the development seeds only (`--seeds`, default 1–4; every seed outside the held-out
//! ranges is a development seed); `--held-out` runs the ranges written in the README (201–210, the clean one, and
//! 101–110 with `--seeds`), on which nothing was tuned.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use anyhow::{bail, Context, Result};
use mavlink::dialects::ardupilotmega::MavMessage;
use serde::Serialize;

use crate::companion::{Companion, Drained};
use crate::config::ProgramParams;
use crate::core::MapEvent;
use crate::io::tlog::TlogReader;
use crate::io::tum::{self, TimedPose};
use crate::replay::{self, ReplayOptions, ReplaySink};
use crate::tools::eval;

/// The held-out seeds (README, "Seeds: development and held out"): 101–110, the first range, and 201–210, declared
/// fresh on 2026-12-25 once 101–110 had been looked into (its figures are no longer clean).
pub const HELD_OUT_SEEDS: [std::ops::RangeInclusive<u64>; 2] = [101..=110, 201..=210];
/// The held-out seeds `--held-out` runs without `--seeds`: the range still clean (README).
pub const DEFAULT_HELD_OUT_SEEDS: &str = "201-210";

/// Whether `seed` is held out (on which nothing may be tuned).
pub fn is_held_out(seed: u64) -> bool {
    HELD_OUT_SEEDS.iter().any(|r| r.contains(&seed))
}
/// The development seeds' default.
pub const DEVELOPMENT_SEEDS: &str = "1-4";
/// The scenarios of the evaluation.
pub const SCENARIOS: &str = "quay,reef,sand,pipeline-dives";

/// A closure is false when the error this long after it exceeds the error just before it by `FALSE_CLOSURE_M`.
const AFTER_CLOSURE_S: f64 = 3.0;
const FALSE_CLOSURE_M: f64 = 1.0;
/// A DVL silence longer than this is a lock loss, seconds.
const LOSS_MIN_S: f64 = 2.0;
/// A lock loss is on a revisited path when, within `RECOVERY_PATH_M` of true path after the DVL came back, the
/// vehicle passes within `REVISIT_M` horizontally (and `REVISIT_DEPTH_M` in depth) of where it was at least
/// `REVISIT_MIN_AGE_S` before the loss began: an earlier pass the map holds, which recognition can re-anchor on
/// (the place-recognition bench's "same place" without the heading). Elsewhere (a first pass) nothing can.
const REVISIT_M: f64 = 2.0;
/// See `REVISIT_M`, metres.
const REVISIT_DEPTH_M: f64 = 1.0;
/// See `REVISIT_M`, seconds.
const REVISIT_MIN_AGE_S: f64 = 30.0;
/// The recovery distance after a lock loss, metres of true path.
const RECOVERY_PATH_M: f64 = 30.0;

/// The seeds of `--seeds`: `N` is seed N (a dive's seed names the dive, unlike Case Study One's count of runs),
/// `A-B` the range, `a,b,c` the list.
pub fn parse_seeds(spec: &str) -> Result<Vec<u64>, String> {
    match spec.trim().parse::<u64>() {
        Ok(n) => Ok(vec![n]),
        Err(_) => crate::tools::case_study_one::parse_seeds(spec),
    }
}

/// One lock loss and the recovery after it.
#[derive(Debug, Clone, Serialize)]
pub struct LockLoss {
    /// When it began (s since the dive's start) and how long it lasted, seconds.
    pub t_s: f64,
    /// See `t_s`.
    pub duration_s: f64,
    /// The published estimate's error just before the loss, and 1 s after the DVL came back, metres.
    pub error_before_m: f64,
    /// See `error_before_m`.
    pub error_after_m: f64,
    /// True path travelled after the loss until the error was back under 1.5× its pre-loss value (and 0.3 m at
    /// least), metres; `None`: never in this dive.
    pub recovered_after_m: Option<f64>,
    /// The path within 30 m after the loss revisits an earlier pass (`REVISIT_M`): the target is on these.
    pub on_revisited_path: bool,
    /// True path from the DVL's return to the dive's end, metres: under 30 m, a loss not yet recovered may still
    /// be within the target.
    pub path_left_m: f64,
}

/// One dive's result.
#[derive(Debug, Clone, Serialize)]
pub struct DiveRun {
    /// Scenario name and seed.
    pub scenario: String,
    /// See `scenario`.
    pub seed: u64,
    /// ATE RMSE of dead reckoning and of the published estimate, both at dead reckoning's instants
    /// (`at_instants_of`), metres, and Hippo 3D / dead reckoning.
    pub dead_reckoning_ate_m: f64,
    /// See `dead_reckoning_ate_m`.
    pub hippo3d_ate_m: f64,
    /// See `dead_reckoning_ate_m`.
    pub ratio: f64,
    /// Loop closures, and those after which the error grew by more than 1 m.
    pub loop_closures: usize,
    /// See `loop_closures`.
    pub false_closures: usize,
    /// Views recognised and views looked at.
    pub views_recognised: usize,
    /// See `views_recognised`.
    pub views: usize,
    /// The lock losses.
    pub lock_losses: Vec<LockLoss>,
    /// The final map against the truth (the paper's Fig. 6-d): the RMS distance of each experience's corrected
    /// position from where the vehicle truly was when it was made, metres; and dead reckoning's RMS error at the
    /// same times, metres.
    pub final_map_m: f64,
    /// See `final_map_m`.
    pub dead_reckoning_at_experiences_m: f64,
    /// The ratio no loop-closing method can beat online on this dive: that of an estimate that is dead reckoning
    /// until Hippo 3D's first loop closure (there is nothing to close before) and exact after it (NaN without a
    /// closure).
    pub first_pass_floor_ratio: f64,
    /// Hippo 3D's ATE over dead reckoning's from the first loop closure on: how much the map helps once it can
    /// (NaN without a closure).
    pub ratio_after_first_closure: f64,
    /// How honest the published σ is: the fraction of (step, horizontal axis) pairs whose true error along the
    /// axis is within the step's one-sigma position uncertainty (≈ 0.68 for an honest Gaussian σ).
    pub sigma_coverage: f64,
    /// `sigma_coverage` of the steps before the first loop closure (dead reckoning: σ grown from the start) and
    /// from it on (NaN where there are none).
    pub sigma_coverage_before_first_closure: f64,
    /// See `sigma_coverage_before_first_closure`.
    pub sigma_coverage_after_first_closure: f64,
}

/// Median and worst ratio.
#[derive(Debug, Clone, Serialize)]
pub struct RatioSummary {
    /// Dives.
    pub dives: usize,
    /// Median of the ratios.
    pub median_ratio: f64,
    /// Worst ratio.
    pub worst_ratio: f64,
    /// False closures in all.
    pub false_closures: usize,
    /// Median of the dives' `first_pass_floor_ratio` and of their `ratio_after_first_closure` (NaNs left out).
    pub median_first_pass_floor_ratio: f64,
    /// See `median_first_pass_floor_ratio`.
    pub median_ratio_after_first_closure: f64,
    /// Mean of the dives' `sigma_coverage`.
    pub sigma_coverage: f64,
    /// Mean of the dives' `sigma_coverage_before_first_closure` and of their `sigma_coverage_after_first_closure`
    /// (NaNs left out).
    pub sigma_coverage_before_first_closure: f64,
    /// See `sigma_coverage_before_first_closure`.
    pub sigma_coverage_after_first_closure: f64,
    /// Lock losses, and how many recovered within 30 m of travel.
    pub lock_losses: usize,
    /// See `lock_losses`.
    pub recovered_within_30m: usize,
    /// Of `lock_losses`, those on a revisited path ([`LockLoss::on_revisited_path`]), and how many of them
    /// recovered within 30 m of travel (the target: all).
    pub lock_losses_on_revisited_path: usize,
    /// See `lock_losses_on_revisited_path`.
    pub recovered_within_30m_on_revisited_path: usize,
}

/// The whole evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct DivesResult {
    /// `development` or `held-out`.
    pub seeds: String,
    /// Every dive.
    pub runs: Vec<DiveRun>,
    /// Over all dives, with `per_scenario` beside.
    pub summary: Summary,
}

/// See [`DivesResult`].
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Median ratio over all dives.
    pub median_ratio: f64,
    /// Worst ratio over all dives.
    pub worst_ratio: f64,
    /// Over all dives.
    pub all: RatioSummary,
    /// Per scenario.
    pub per_scenario: BTreeMap<String, RatioSummary>,
}

/// Records when loop closures happened (data time, µs), each step's pose and position σ, and the final map.
#[derive(Default)]
pub(crate) struct DiveSteps {
    closures_us: Vec<u64>,
    /// Data time, seconds; published position; its one-sigma uncertainty, metres.
    sigmas: Vec<(TimedPose, f64)>,
    /// Each experience of the final map: when it was made (data time, seconds) and its corrected pose.
    experiences: Vec<TimedPose>,
}

impl ReplaySink for DiveSteps {
    fn take(&mut self, _t_us: u64, drained: &Drained, _companion: &Companion) -> Result<()> {
        for step in &drained.steps {
            if step.events.iter().any(|e| matches!(e, MapEvent::LoopClosure { .. })) {
                self.closures_us.push(step.t_us);
            }
            self.sigmas.push(((step.t_us as f64 * 1e-6, step.map_from_body), step.position_sigma_m));
        }
        Ok(())
    }

    fn finish(&mut self, _t_us: u64, companion: &Companion) -> Result<()> {
        if let Some(map) = companion.slam().experience_map() {
            self.experiences =
                map.experiences().iter().map(|e| (e.t_us as f64 * 1e-6, e.map_from_experience)).collect();
        }
        Ok(())
    }
}

/// The RMS of the experiences' distances from the truth when they were made, and of dead reckoning's errors
/// (`dr_errors`, over time) at the same times, metres (NaN without experiences within the truth's time).
fn final_map_errors(truth: &[TimedPose], experiences: &[TimedPose], dr_errors: &[(f64, f64)]) -> (f64, f64) {
    let pairs = eval::associate(truth, experiences, 0.05);
    let map = rms(pairs.iter().map(|(e, t)| (e.1.translation.vector - t.1.translation.vector).norm()));
    let dr = rms(pairs.iter().filter_map(|(e, _)| error_at(dr_errors, e.0)));
    (map, dr)
}

/// The root mean square of `values` (NaN for none).
fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(sum, n), v| (sum + v * v, n + 1));
    (sum / n as f64).sqrt()
}

/// The first-pass floor and the ratio after the first closure (see [`DiveRun`]): `dr` and `est` are the errors
/// over time (time, error), `first_closure` the time of the first loop closure, seconds.
fn first_pass_scores(dr: &[(f64, f64)], est: &[(f64, f64)], first_closure: Option<f64>) -> (f64, f64) {
    let Some(t) = first_closure else { return (f64::NAN, f64::NAN) };
    let from_closure = |errors: &[(f64, f64)]| rms(errors.iter().filter(|(te, _)| *te >= t).map(|(_, e)| *e));
    let floor = rms(dr.iter().map(|&(te, e)| if te < t { e } else { 0.0 })) / rms(dr.iter().map(|(_, e)| *e));
    (floor, from_closure(est) / from_closure(dr))
}

/// Per step that the truth covers: its time (seconds) and how many of its north and east errors are within its σ
/// (0, 1 or 2).
fn sigma_hits(truth: &[TimedPose], sigmas: &[(TimedPose, f64)]) -> Vec<(f64, usize)> {
    let estimate: Vec<TimedPose> = sigmas.iter().map(|(p, _)| *p).collect();
    let sigma_at: std::collections::HashMap<u64, f64> = sigmas.iter().map(|((t, _), s)| (t.to_bits(), *s)).collect();
    eval::associate(truth, &estimate, 0.05)
        .iter()
        .map(|((t, e), (_, g))| {
            let sigma = sigma_at.get(&t.to_bits()).copied().unwrap_or(0.0);
            let d = e.translation.vector - g.translation.vector;
            (*t, [d.x, d.y].iter().filter(|v| v.abs() <= sigma).count())
        })
        .collect()
}

/// The fraction of (step, north or east) pairs among `hits` ([`sigma_hits`]) at `times` (seconds) whose true error
/// along the axis is within the step's σ (NaN where there are none).
fn sigma_coverage(hits: &[(f64, usize)], times: impl Fn(f64) -> bool) -> f64 {
    let (steps, within) =
        hits.iter().filter(|(t, _)| times(*t)).fold((0usize, 0usize), |(n, w), (_, h)| (n + 1, w + h));
    if steps == 0 {
        return f64::NAN;
    }
    within as f64 / (2 * steps) as f64
}

fn ensure_dive(scenario: &Path, seed: u64, dir: &Path) -> Result<()> {
    ensure_dive_from(scenario, seed, None, dir)
}

/// As [`ensure_dive`]; with `second`, (world seed, start waypoint): a dive of the site of that world seed, with
/// `seed`'s path noise, starting at that waypoint (`hippo3d-sitl generate --world-seed --start-waypoint`).
pub(crate) fn ensure_dive_from(scenario: &Path, seed: u64, second: Option<(u64, usize)>, dir: &Path) -> Result<()> {
    let text = std::fs::read_to_string(scenario).with_context(|| format!("reading {}", scenario.display()))?;
    let mut key = format!("{text}\nseed = {seed}\n");
    if let Some((world, start)) = second {
        key.push_str(&format!("world_seed = {world}\nstart_waypoint = {start}\n"));
    }
    let key_file = dir.join("bench-key.txt");
    let complete = dir.join("dive.tlog").exists() && dir.join("truth.tum").exists() && dir.join("frames").exists();
    if complete && std::fs::read_to_string(&key_file).ok().as_deref() == Some(key.as_str()) {
        return Ok(());
    }
    eprintln!("generating {} seed {seed} into {} (once; later runs reuse it)…", scenario.display(), dir.display());
    let mut command = Command::new(crate::tools::demo::sitl_binary());
    command.arg("generate").arg("--scenario").arg(scenario).arg("--seed").arg(seed.to_string());
    if let Some((world, start)) = second {
        command.args(["--world-seed", &world.to_string(), "--start-waypoint", &start.to_string()]);
    }
    let status = command
        .arg("--out")
        .arg(dir)
        .stdout(std::process::Stdio::from(std::io::stderr())) // our stdout may be --json
        .status()
        .context("running hippo3d-sitl (build the workspace first)")?;
    if !status.success() {
        bail!("hippo3d-sitl generate failed ({status})");
    }
    std::fs::write(key_file, key)?;
    Ok(())
}

/// The DVL's silences (from the VISION_POSITION_DELTA stamps): (start, end), UNIX seconds.
fn lock_losses(tlog: &[u8]) -> Vec<(f64, f64)> {
    let mut losses = Vec::new();
    let mut last: Option<f64> = None;
    for record in TlogReader::new(tlog) {
        if matches!(record.message, MavMessage::VISION_POSITION_DELTA(_)) {
            let t = record.unix_us as f64 * 1e-6;
            if let Some(prev) = last.filter(|prev| t - prev > LOSS_MIN_S) {
                losses.push((prev, t));
            }
            last = Some(t);
        }
    }
    losses
}

/// The error at time `t` (the nearest sample at or after it).
fn error_at(errors: &[(f64, f64)], t: f64) -> Option<f64> {
    let i = errors.partition_point(|(te, _)| *te < t);
    errors.get(i).map(|(_, e)| *e)
}

/// True path length between two times, metres.
/// Whether the true path within `RECOVERY_PATH_M` after `t1` (the DVL back) passes where the vehicle was at
/// least `REVISIT_MIN_AGE_S` before `t0` (the loss's start), within `REVISIT_M` horizontally and
/// `REVISIT_DEPTH_M` in depth.
fn revisits_after(truth: &[TimedPose], t0: f64, t1: f64) -> bool {
    let earlier = &truth[..truth.partition_point(|(t, _)| *t < t0 - REVISIT_MIN_AGE_S)];
    let mut path_m = 0.0;
    let after = &truth[truth.partition_point(|(t, _)| *t < t1)..];
    for (i, (_, pose)) in after.iter().enumerate() {
        if i > 0 {
            path_m += (pose.translation.vector - after[i - 1].1.translation.vector).norm();
        }
        if path_m > RECOVERY_PATH_M {
            break;
        }
        let p = pose.translation.vector;
        let near = |(_, q): &TimedPose| {
            let d = q.translation.vector - p;
            d.x.hypot(d.y) <= REVISIT_M && d.z.abs() <= REVISIT_DEPTH_M
        };
        if earlier.iter().any(near) {
            return true;
        }
    }
    false
}

fn path_between(truth: &[TimedPose], t0: f64, t1: f64) -> f64 {
    let a = truth.partition_point(|(t, _)| *t < t0);
    let b = truth.partition_point(|(t, _)| *t <= t1);
    truth[a.min(truth.len())..b.min(truth.len())]
        .windows(2)
        .map(|w| (w[1].1.translation.vector - w[0].1.translation.vector).norm())
        .sum()
}

/// `params` with the companion's camera (`vision.camera_pitch_down_deg`, `camera_hfov_deg`) set to the camera of
/// the scenario file `scenario` (its `[camera]` `pitch_down_deg` and `hfov_deg`), as a pilot configures the
/// companion for the vehicle's camera. Where the scenario is silent, `params` stay (the defaults are the
/// simulator's camera).
pub fn for_scenario_camera(params: &ProgramParams, scenario: &Path) -> Result<ProgramParams> {
    let text = std::fs::read_to_string(scenario).with_context(|| format!("reading {}", scenario.display()))?;
    let table: toml::Table = text.parse().with_context(|| format!("parsing {}", scenario.display()))?;
    let mut params = params.clone();
    let camera = table.get("camera").and_then(|c| c.as_table());
    let degrees =
        |key: &str| camera.and_then(|c| c.get(key)).and_then(|v| v.as_float().or(v.as_integer().map(|i| i as f64)));
    if let Some(pitch) = degrees("pitch_down_deg") {
        params.vision.camera_pitch_down_deg = pitch;
    }
    if let Some(hfov) = degrees("hfov_deg") {
        params.vision.camera_hfov_deg = hfov;
    }
    params.vision.validate().with_context(|| format!("the camera of {}", scenario.display()))?;
    Ok(params)
}

/// Replays one dive (with the companion configured for the camera of its `scenario.toml`) and scores it.
pub fn run_dive(params: &ProgramParams, name: &str, seed: u64, dir: &Path) -> Result<DiveRun> {
    let tlog = dir.join("dive.tlog");
    let options = ReplayOptions { frames: Some(dir.join("frames")), ..Default::default() };
    let mut steps = DiveSteps::default();
    let params = &for_scenario_camera(params, &dir.join("scenario.toml"))?;
    let (summary, output) = replay::replay(&tlog, params, &options, &mut steps)?;
    let truth = tum::read_tum(&dir.join("truth.tum"))?;
    score_dive(name, seed, &tlog, &truth, &summary, &output, &steps)
}

/// The poses of `published` at the instants of `reference`'s. The ratio compares Hippo 3D with dead reckoning at
/// the same instants, those of dead reckoning's positions: Hippo 3D publishes more often (with the attitude) and
/// also through DVL gaps, where dead reckoning has no position to compare.
fn at_instants_of(published: &[tum::Stamped], reference: &[tum::Stamped]) -> Vec<tum::Stamped> {
    let instants: std::collections::HashSet<u64> = reference.iter().map(|(t, _)| *t).collect();
    published.iter().filter(|(t, _)| instants.contains(t)).copied().collect()
}

/// Scores a replay of the dive `tlog` against its `truth`, `steps` recorded by the replay's sink.
pub(crate) fn score_dive(
    name: &str,
    seed: u64,
    tlog: &Path,
    truth: &[TimedPose],
    summary: &replay::ReplaySummary,
    output: &replay::ReplayOutput,
    steps: &DiveSteps,
) -> Result<DiveRun> {
    let seconds =
        |poses: &[tum::Stamped]| -> Vec<TimedPose> { poses.iter().map(|(t, p)| (*t as f64 * 1e-6, *p)).collect() };
    let dr = eval::evaluate("dead reckoning", truth, &seconds(&output.dead_reckoning), 0.05, 10.0)?;
    let published = at_instants_of(&output.published, &output.dead_reckoning);
    let est = eval::evaluate("Hippo 3D", truth, &seconds(&published), 0.05, 10.0)?;
    // Closures and lock losses are judged on everything published: how the estimate moved, not against DR.
    let every = eval::evaluate("Hippo 3D", truth, &seconds(&output.published), 0.05, 10.0)?;
    let errors = &every.error_over_time;
    let false_closures = steps
        .closures_us
        .iter()
        .filter(|t_us| {
            let t = **t_us as f64 * 1e-6;
            match (error_at(errors, t - 0.2), error_at(errors, t + AFTER_CLOSURE_S)) {
                (Some(before), Some(after)) => after - before > FALSE_CLOSURE_M,
                _ => false,
            }
        })
        .count();
    let (final_map_m, dead_reckoning_at_experiences_m) =
        final_map_errors(truth, &steps.experiences, &dr.error_over_time);
    let first_closure = steps.closures_us.first().map(|t| *t as f64 * 1e-6);
    let (first_pass_floor_ratio, ratio_after_first_closure) =
        first_pass_scores(&dr.error_over_time, &est.error_over_time, first_closure);
    let start_s = truth.first().map_or(0.0, |p| p.0);
    let bytes = std::fs::read(tlog)?;
    let lock_losses = lock_losses(&bytes)
        .into_iter()
        .filter_map(|(t0, t1)| {
            let before = error_at(errors, t0 - 0.2)?;
            let after = error_at(errors, t1 + 1.0)?;
            let threshold = (1.5 * before).max(0.3);
            let i = errors.partition_point(|(t, _)| *t < t1);
            let recovered_at = errors[i..].iter().find(|(_, e)| *e < threshold).map(|(t, _)| *t);
            Some(LockLoss {
                t_s: t0 - start_s,
                duration_s: t1 - t0,
                error_before_m: before,
                error_after_m: after,
                recovered_after_m: recovered_at.map(|t| path_between(truth, t1, t)),
                on_revisited_path: revisits_after(truth, t0, t1),
                path_left_m: path_between(truth, t1, f64::INFINITY),
            })
        })
        .collect();
    let hits = sigma_hits(truth, &steps.sigmas);
    Ok(DiveRun {
        scenario: name.to_string(),
        seed,
        dead_reckoning_ate_m: dr.ate_rmse_m,
        hippo3d_ate_m: est.ate_rmse_m,
        ratio: est.ate_rmse_m / dr.ate_rmse_m,
        loop_closures: summary.loop_closures,
        false_closures,
        views_recognised: summary.views_recognised,
        views: summary.frames_processed,
        lock_losses,
        final_map_m,
        dead_reckoning_at_experiences_m,
        first_pass_floor_ratio,
        ratio_after_first_closure,
        sigma_coverage: sigma_coverage(&hits, |_| true),
        sigma_coverage_before_first_closure: sigma_coverage(&hits, |t| first_closure.is_none_or(|c| t < c)),
        sigma_coverage_after_first_closure: sigma_coverage(&hits, |t| first_closure.is_some_and(|c| t >= c)),
    })
}

/// The median and the largest of `ratios` (NaN for none).
pub(crate) fn median_and_worst(mut ratios: Vec<f64>) -> (f64, f64) {
    ratios.sort_by(f64::total_cmp);
    let median = match ratios.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => ratios[n / 2],
        n => 0.5 * (ratios[n / 2 - 1] + ratios[n / 2]),
    };
    (median, ratios.last().copied().unwrap_or(f64::NAN))
}

/// The median of the numbers among `values` (NaN for none).
fn median_of(values: impl Iterator<Item = f64>) -> f64 {
    median_and_worst(values.filter(|v| !v.is_nan()).collect()).0
}

/// The mean of the numbers among `values` (NaN for none).
fn mean_of(values: impl Iterator<Item = f64>) -> f64 {
    let numbers: Vec<f64> = values.filter(|v| !v.is_nan()).collect();
    numbers.iter().sum::<f64>() / numbers.len() as f64
}

/// Back under 1.5× its pre-loss error within `RECOVERY_PATH_M` of travel.
fn recovered_within(loss: &LockLoss) -> bool {
    loss.recovered_after_m.is_some_and(|m| m <= RECOVERY_PATH_M)
}

fn summarise(runs: &[&DiveRun]) -> RatioSummary {
    let (median, worst) = median_and_worst(runs.iter().map(|r| r.ratio).collect());
    let losses: Vec<&LockLoss> = runs.iter().flat_map(|r| &r.lock_losses).collect();
    RatioSummary {
        dives: runs.len(),
        median_ratio: median,
        worst_ratio: worst,
        false_closures: runs.iter().map(|r| r.false_closures).sum(),
        median_first_pass_floor_ratio: median_of(runs.iter().map(|r| r.first_pass_floor_ratio)),
        median_ratio_after_first_closure: median_of(runs.iter().map(|r| r.ratio_after_first_closure)),
        sigma_coverage: mean_of(runs.iter().map(|r| r.sigma_coverage)),
        sigma_coverage_before_first_closure: mean_of(runs.iter().map(|r| r.sigma_coverage_before_first_closure)),
        sigma_coverage_after_first_closure: mean_of(runs.iter().map(|r| r.sigma_coverage_after_first_closure)),
        lock_losses: losses.len(),
        recovered_within_30m: losses.iter().filter(|l| recovered_within(l)).count(),
        lock_losses_on_revisited_path: losses.iter().filter(|l| l.on_revisited_path).count(),
        recovered_within_30m_on_revisited_path: losses
            .iter()
            .filter(|l| l.on_revisited_path && recovered_within(l))
            .count(),
    }
}

/// Runs the evaluation: `scenarios` (names of `sitl/scenarios/*.toml`) × `seeds`, dives kept under `dives`.
pub fn run(
    params: &ProgramParams,
    scenarios_dir: &Path,
    scenarios: &[String],
    seeds: &[u64],
    held_out: bool,
    dives: &Path,
) -> Result<DivesResult> {
    if held_out {
        if let Some(s) = seeds.iter().find(|&&s| !is_held_out(s)) {
            bail!("--held-out: seed {s} is not in the held-out ranges {HELD_OUT_SEEDS:?} (README)");
        }
    } else if let Some(s) = seeds.iter().find(|&&s| is_held_out(s)) {
        bail!("seed {s} is held out: use --held-out to run it (and tune nothing on it)");
    }
    let mut runs = Vec::new();
    for name in scenarios {
        let scenario = scenarios_dir.join(format!("{name}.toml"));
        for &seed in seeds {
            let dir = dives.join(format!("{name}-seed{seed}"));
            ensure_dive(&scenario, seed, &dir)?;
            let run = run_dive(params, name, seed, &dir).with_context(|| format!("{name} seed {seed}"))?;
            eprintln!(
                "{name} seed {seed}: dead reckoning {:.2} m, Hippo 3D {:.2} m, ratio {:.3}, {} closures ({} false)",
                run.dead_reckoning_ate_m, run.hippo3d_ate_m, run.ratio, run.loop_closures, run.false_closures
            );
            runs.push(run);
        }
    }
    let all = summarise(&runs.iter().collect::<Vec<_>>());
    let per_scenario = scenarios
        .iter()
        .map(|name| (name.clone(), summarise(&runs.iter().filter(|r| &r.scenario == name).collect::<Vec<_>>())))
        .collect();
    Ok(DivesResult {
        seeds: if held_out { "held-out" } else { "development" }.to_string(),
        summary: Summary { median_ratio: all.median_ratio, worst_ratio: all.worst_ratio, all, per_scenario },
        runs,
    })
}

/// The table's header and one row per dive.
pub fn table(runs: &[DiveRun]) -> Vec<String> {
    let mut lines = vec!["scenario        seed   DR ATE m  Hippo ATE m  ratio  floor  after 1st  map m (DR)   closures  false  recognised  within 1σ  lock losses: before → after m, recovered after m".to_string()];
    for r in runs {
        let losses: Vec<String> = r
            .lock_losses
            .iter()
            .map(|l| {
                let rec = match l.recovered_after_m {
                    Some(m) => format!("{:.0}", m.max(0.0)),
                    None if l.path_left_m < RECOVERY_PATH_M => format!("not yet: {:.0} m left", l.path_left_m),
                    None => "never".to_string(),
                };
                let first_pass = if l.on_revisited_path { "" } else { ", first pass" };
                format!("{:.1}→{:.1} ({rec}{first_pass})", l.error_before_m, l.error_after_m)
            })
            .collect();
        lines.push(format!(
            "{:<15} {:>4}  {:>9.2}  {:>11.2}  {:>5.3}  {:>5.3}  {:>9.3}  {:>5.2} ({:.2})  {:>8}  {:>5}  {:>5}/{:<5} {:>8.0}%  {}",
            r.scenario,
            r.seed,
            r.dead_reckoning_ate_m,
            r.hippo3d_ate_m,
            r.ratio,
            r.first_pass_floor_ratio,
            r.ratio_after_first_closure,
            r.final_map_m,
            r.dead_reckoning_at_experiences_m,
            r.loop_closures,
            r.false_closures,
            r.views_recognised,
            r.views,
            100.0 * r.sigma_coverage,
            losses.join(", ")
        ));
    }
    lines
}

impl DivesResult {
    /// The table.
    pub fn text(&self) -> String {
        let mut lines = vec![format!("bench dives ({} seeds)", self.seeds)];
        lines.extend(table(&self.runs));
        let row = |name: &str, s: &RatioSummary| {
            format!(
                "{name:<15} {} dives: median ratio {:.3}, worst {:.3} (median first-pass floor {:.3}, after the first closure {:.3}), {} false closures, {}/{} lock losses recovered within 30 m ({}/{} on revisited paths), true error within 1σ {:.0} % of the time (per axis; honest: 68 %; before the first closure {:.0} %, after it {:.0} %)",
                s.dives, s.median_ratio, s.worst_ratio, s.median_first_pass_floor_ratio, s.median_ratio_after_first_closure, s.false_closures, s.recovered_within_30m, s.lock_losses, s.recovered_within_30m_on_revisited_path, s.lock_losses_on_revisited_path, 100.0 * s.sigma_coverage,
                100.0 * s.sigma_coverage_before_first_closure, 100.0 * s.sigma_coverage_after_first_closure
            )
        };
        lines.push(row("all", &self.summary.all));
        for (name, s) in &self.summary.per_scenario {
            lines.push(row(name, s));
        }
        lines.join("\n")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{ATTITUDE_DATA, VISION_POSITION_DELTA_DATA};

    fn record(bytes: &mut Vec<u8>, t_s: f64, message: &MavMessage) {
        let unix_us = 1_700_000_000_000_000u64 + (t_s * 1e6) as u64;
        bytes.extend_from_slice(&unix_us.to_be_bytes());
        let header = mavlink::MavHeader { system_id: 1, component_id: 1, sequence: 0 };
        bytes.extend(crate::io::frames::encode_v2(header, message));
    }

    #[test]
    fn a_single_seed_is_that_seed() {
        assert_eq!(parse_seeds("101"), Ok(vec![101]));
        assert_eq!(parse_seeds("101-103"), Ok(vec![101, 102, 103]));
        assert_eq!(parse_seeds("1,5"), Ok(vec![1, 5]));
        assert!(parse_seeds("x").is_err());
    }

    #[test]
    fn both_held_out_ranges_are_refused_without_held_out() {
        for seed in [101, 110, 201, 210] {
            assert!(is_held_out(seed), "{seed}");
        }
        for seed in [1, 8, 100, 111, 200, 211, 501] {
            assert!(!is_held_out(seed), "{seed}");
        }
        let refused = run(&ProgramParams::default(), Path::new("."), &["quay".into()], &[205], false, Path::new("."));
        assert!(refused.unwrap_err().to_string().contains("held out"));
    }

    #[test]
    fn lock_losses_are_the_dvl_silences() {
        let mut bytes = Vec::new();
        let dvl = MavMessage::VISION_POSITION_DELTA(VISION_POSITION_DELTA_DATA::default());
        let attitude = MavMessage::ATTITUDE(ATTITUDE_DATA::default());
        for k in 0..300 {
            let t = k as f64 * 0.1;
            record(&mut bytes, t, &attitude);
            // Silent from 10 s to 16 s, and 1 s from 20 s (not a loss: shorter than LOSS_MIN_S).
            if k % 2 == 0 && !(101..160).contains(&k) && !(201..210).contains(&k) {
                record(&mut bytes, t, &dvl);
            }
        }
        let losses = lock_losses(&bytes);
        assert_eq!(losses.len(), 1, "{losses:?}");
        let (a, b) = losses[0];
        assert!(((b - a) - 6.0).abs() < 1e-3, "{losses:?}");
    }

    #[test]
    fn hippo3d_is_scored_at_the_instants_of_dead_reckoning() {
        let at = |t_us: u64| (t_us, nalgebra::Isometry3::translation(t_us as f64, 0.0, 0.0));
        // Published at 20 Hz and through a gap (0.6–1.0 s) where the DVL, and so dead reckoning, is silent.
        let published: Vec<_> = (0..=20).map(|k| at(k * 50_000)).collect();
        let dead_reckoning: Vec<_> = [0, 200_000, 400_000, 1_000_000].into_iter().map(at).collect();
        let scored: Vec<u64> = at_instants_of(&published, &dead_reckoning).iter().map(|(t, _)| *t).collect();
        assert_eq!(scored, [0, 200_000, 400_000, 1_000_000]);
    }

    #[test]
    fn the_summary_takes_the_median_and_the_worst() {
        let run = |ratio: f64, recovered: Option<f64>, on_revisited_path: bool| DiveRun {
            scenario: "s".into(),
            seed: 1,
            dead_reckoning_ate_m: 1.0,
            hippo3d_ate_m: ratio,
            ratio,
            loop_closures: 1,
            false_closures: 0,
            views_recognised: 0,
            views: 0,
            lock_losses: vec![LockLoss {
                t_s: 0.0,
                duration_s: 5.0,
                error_before_m: 1.0,
                error_after_m: 2.0,
                recovered_after_m: recovered,
                on_revisited_path,
                path_left_m: 100.0,
            }],
            final_map_m: 0.5,
            dead_reckoning_at_experiences_m: 1.0,
            first_pass_floor_ratio: 0.2,
            ratio_after_first_closure: ratio,
            sigma_coverage: 0.5,
            sigma_coverage_before_first_closure: if recovered.is_some() { 0.9 } else { f64::NAN },
            sigma_coverage_after_first_closure: 0.6,
        };
        let runs = [
            run(0.3, Some(10.0), true),
            run(0.9, None, true),
            run(0.5, Some(40.0), false),
            run(0.4, Some(30.0), false),
        ];
        let s = summarise(&runs.iter().collect::<Vec<_>>());
        assert_eq!((s.dives, s.median_ratio, s.worst_ratio), (4, 0.45, 0.9));
        assert_eq!((s.lock_losses, s.recovered_within_30m), (4, 2));
        assert_eq!((s.lock_losses_on_revisited_path, s.recovered_within_30m_on_revisited_path), (2, 1));
        assert!((s.sigma_coverage_before_first_closure - 0.9).abs() < 1e-12, "a dive's NaN is left out of the mean");
        assert!((s.sigma_coverage_after_first_closure - 0.6).abs() < 1e-12);
    }

    #[test]
    fn a_lock_loss_is_on_a_revisited_path_when_the_next_30_m_pass_an_older_pass() {
        use nalgebra::Isometry3;
        // Out along north at 0.5 m/s for 100 s (50 m), then back along a line 1.5 m (then 3 m) to the east.
        let track = |east_back_m: f64| -> Vec<TimedPose> {
            (0..=400)
                .map(|i| {
                    let t = i as f64 * 0.5;
                    let (north, east) =
                        if t <= 100.0 { (0.5 * t, 0.0) } else { (50.0 - 0.5 * (t - 100.0), east_back_m) };
                    (t, Isometry3::translation(north, east, 5.0))
                })
                .collect()
        };
        let beside = track(1.5);
        // A loss on the way back: the path after it runs along the way out.
        assert!(revisits_after(&beside, 120.0, 125.0));
        // A loss on the way out: nothing older than 30 s lies near the next 30 m (the path ahead is new).
        assert!(!revisits_after(&beside, 40.0, 45.0));
        // The way back 3 m from the way out is another path.
        assert!(!revisits_after(&track(3.0), 120.0, 125.0));
        // Shortly before the turn, the way back reaches the older way out within the next 30 m: revisited.
        assert!(revisits_after(&beside, 90.0, 95.0));
        // Earlier, the 30 m end before it does (the way out of the last 30 s before the loss is not older).
        assert!(!revisits_after(&beside, 80.0, 85.0));
    }

    #[test]
    fn the_first_pass_floor_is_dead_reckoning_until_the_first_closure() {
        // Dead reckoning 1 m off for 2 s, then 3 m off for 2 s; the estimate is dead reckoning until its first
        // closure at 2 s, then 1 m off.
        let dr: Vec<(f64, f64)> = (0..4).map(|i| (i as f64, if i < 2 { 1.0 } else { 3.0 })).collect();
        let est: Vec<(f64, f64)> = (0..4).map(|i| (i as f64, 1.0)).collect();
        let (floor, after) = first_pass_scores(&dr, &est, Some(2.0));
        assert!(
            (floor - (2.0f64 / 20.0).sqrt()).abs() < 1e-12,
            "floor {floor}: RMS of 1, 1, 0, 0 over RMS of 1, 1, 3, 3"
        );
        assert!((after - 1.0 / 3.0).abs() < 1e-12, "after {after}");
        let (floor, after) = first_pass_scores(&dr, &est, None);
        assert!(floor.is_nan() && after.is_nan(), "no closure: nothing to score");
    }

    #[test]
    fn the_final_map_is_scored_where_the_vehicle_was_when_each_experience_was_made() {
        use nalgebra::Isometry3;
        let at = |t: f64, x: f64| (t, Isometry3::translation(x, 0.0, 0.0));
        // The vehicle moves 1 m/s north; the map's experiences were made at 1 s and 3 s, one of them 2 m off.
        let truth: Vec<TimedPose> = (0..=40).map(|i| at(i as f64 * 0.1, i as f64 * 0.1)).collect();
        let experiences = [at(1.0, 1.0), at(3.0, 5.0)];
        // Dead reckoning 0.5 m off at 1 s and 1.5 m off at 3 s.
        let dr_errors = [(1.0, 0.5), (3.0, 1.5)];
        let (map, dr) = final_map_errors(&truth, &experiences, &dr_errors);
        assert!((map - 2f64.sqrt()).abs() < 1e-9, "map {map}: RMS of 0 and 2 m");
        assert!((dr - 1.25f64.sqrt()).abs() < 1e-9, "dead reckoning {dr}: RMS of 0.5 and 1.5 m");
        let (map, dr) = final_map_errors(&truth, &[], &dr_errors);
        assert!(map.is_nan() && dr.is_nan(), "no map is no score, not 0 m");
    }
}
