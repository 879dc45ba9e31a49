//! How the experience-map correction scales: time per step while a loop-closure correction runs, steps to converge,
//! and how close the corrected map is to the fixed point of Eq. 10, at 10³, 10⁴ and 10⁵ experiences.
//!
//! `cargo run --release -p hippo3d-core --example correction_scaling [-- --sizes 1000,10000,100000]
//!  [--scenarios ring,survey] [--params 'TOML keys of [experience_map]'] [--max-steps N] [--repeat R]`
//!
//! Scenarios (all deterministic):
//! - `ring`: N experiences one metre apart round a circle, dead-reckoned with a 1 % scale error, a 10° yaw drift over
//!   the ring and noise; then one loop closure from the last experience to the first. Every step after it runs one
//!   correction step.
//! - `survey`: a lawnmower survey of 50 lines 10 m apart (about N experiences in all), then a tie line back across
//!   them that recognises each line where it crosses it: a loop closure every 10 steps, 49 in all, while the
//!   vehicle keeps moving (one new experience a step). Time per step counts the map update and the correction.
//!
//! Prints a table, then one JSON object per row. Time is the wall time of the map's update and correction only (no
//! pose cells), per step, the fastest of R runs (3 by default; each step does the same work in every run, so this
//! leaves out what else the machine was doing). `settle` is the steps from the last loop closure until the
//! correction is done (`+`: not done within --max-steps); `resid` the largest distance of an experience from the
//! average of its links' estimates (0 at the fixed point of Eq. 10); RMS0 and RMS the error against the truth
//! before and after the correction.

use std::time::Instant;

use hippo3d_core::experience_map::{level_pose, yaw_of, ExperienceMap};
use hippo3d_core::params::Params;
use hippo3d_core::pose_cells::CellCoord;
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const CELL: CellCoord = CellCoord { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 };

struct Row {
    scenario: &'static str,
    experiences: usize,
    links: usize,
    steps_correcting: usize,
    steps_after_last_closure: usize,
    converged: bool,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    total_s: f64,
    residual_m: f64,
    residual_rad: f64,
    rms_before_m: f64,
    rms_after_m: f64,
}

fn new_map(params: &Params) -> ExperienceMap {
    ExperienceMap::new(
        &params.experience_map,
        [21, 21, 11, 36],
        [0.5, 0.25, 10f64.to_radians()],
        Isometry3::identity(),
        CELL,
        None,
        0,
    )
}

/// Dead reckoning of one true step: 1 % long, `bias_rad` of yaw drift, and noise.
fn measured(rng: &mut ChaCha8Rng, step: &Isometry3<f64>, bias_rad: f64) -> Isometry3<f64> {
    let t = step.translation.vector * 1.01
        + Vector3::new(rng.gen_range(-0.02..0.02), rng.gen_range(-0.02..0.02), rng.gen_range(-0.005..0.005));
    level_pose(t, yaw_of(&step.rotation) + bias_rad + rng.gen_range(-0.2f64..0.2).to_radians())
}

fn rms(map: &ExperienceMap, truth: &[Vector3<f64>]) -> f64 {
    let e = map.experiences();
    let sum: f64 =
        e.iter().zip(truth).map(|(e, t)| (e.map_from_experience.translation.vector - t).norm_squared()).sum();
    (sum / truth.len().min(e.len()).max(1) as f64).sqrt()
}

/// The largest distance of an experience from the average of its links' estimates (the fixed point of Eq. 10 has
/// none), metres and radians.
fn fixed_point_residual(map: &ExperienceMap) -> (f64, f64) {
    let e = map.experiences();
    let mut sum = vec![Vector3::zeros(); e.len()];
    let mut sc = vec![(0.0, 0.0); e.len()];
    let mut n = vec![0.0; e.len()];
    for l in map.links() {
        for (i, est) in [
            (l.to, e[l.from].map_from_experience * l.from_to),
            (l.from, e[l.to].map_from_experience * l.from_to.inverse()),
        ] {
            sum[i] += est.translation.vector;
            let (s, c) = yaw_of(&est.rotation).sin_cos();
            sc[i].0 += s;
            sc[i].1 += c;
            n[i] += 1.0;
        }
    }
    let (mut dm, mut dr) = (0.0f64, 0.0f64);
    for i in 1..e.len() {
        let own = &e[i].map_from_experience;
        dm = dm.max((sum[i] / n[i] - own.translation.vector).norm());
        let yaw = sc[i].0.atan2(sc[i].1);
        let d = (yaw - yaw_of(&own.rotation) + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        dr = dr.max(d.abs());
    }
    (dm, dr)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() as f64 * p) as usize).min(sorted.len() - 1)]
}

/// Steps `correct` until the correction is done (or `max_steps`), timing each step.
fn settle(map: &mut ExperienceMap, times: &mut Vec<f64>, max_steps: usize) -> (usize, bool) {
    let mut steps = 0;
    while map.is_correcting() && steps < max_steps {
        let t0 = Instant::now();
        map.correct();
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        steps += 1;
    }
    (steps, !map.is_correcting())
}

fn ring(params: &Params, n: usize, max_steps: usize) -> (Row, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let mut map = new_map(params);
    let turn = std::f64::consts::TAU / n as f64;
    let step = level_pose(Vector3::new(1.0, 0.0, 0.0), turn);
    let bias = 10f64.to_radians() / n as f64;
    let mut truth = vec![Vector3::zeros()];
    let mut pose = Isometry3::identity();
    let mut current = 0;
    for _ in 1..n {
        pose *= step;
        truth.push(pose.translation.vector);
        current = map.extend(current, measured(&mut rng, &step, bias), CELL, None, 0, 0.0).0;
    }
    // Back at the start: the last experience is one true step before the first.
    let rms_before_m = rms(&map, &truth);
    let t0 = Instant::now();
    map.close_loop(current, 0, step, 0, 0.0);
    let mut times = Vec::new();
    let (steps, converged) = settle(&mut map, &mut times, max_steps);
    let total_s = t0.elapsed().as_secs_f64();
    (row("ring", &map, &truth, steps, steps, converged, total_s, rms_before_m), times)
}

fn survey(params: &Params, n: usize, max_steps: usize) -> (Row, Vec<f64>) {
    const LINES: usize = 50;
    const SPACING: usize = 10;
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64 + 1);
    let mut map = new_map(params);
    let line_len = (n.saturating_sub(LINES * SPACING * 3 / 2) / LINES).max(4);
    let bias = 0.01f64.to_radians();
    // True poses of the experiences; each new one is dead-reckoned from `from`.
    let mut truth = vec![Isometry3::identity()];
    let mut add = |map: &mut ExperienceMap, truth: &mut Vec<Isometry3<f64>>, from: usize, to: Isometry3<f64>| {
        let step = truth[from].inverse() * to;
        truth.push(to);
        map.extend(from, measured(&mut rng, &step, bias), CELL, None, 0, 0.0).0
    };
    let mut current = 0;
    let mut crossings = Vec::new();
    let x_cross = (line_len / 2) as f64;
    for line in 0..LINES {
        let heading = if line % 2 == 0 { 0.0 } else { std::f64::consts::PI };
        let y = (line * SPACING) as f64;
        let x0 = if line % 2 == 0 { 0.0 } else { (line_len - 1) as f64 };
        let dir = if line % 2 == 0 { 1.0 } else { -1.0 };
        for j in 0..line_len {
            let x = x0 + dir * j as f64;
            if !(line == 0 && j == 0) {
                current = add(&mut map, &mut truth, current, level_pose(Vector3::new(x, y, 0.0), heading));
            }
            if x == x_cross {
                crossings.push(current);
            }
        }
        if line + 1 < LINES {
            // Across to the next line, 1 m a step.
            let x = x0 + dir * line_len as f64;
            for k in 0..SPACING {
                let p = level_pose(Vector3::new(x, y + k as f64, 0.0), std::f64::consts::FRAC_PI_2);
                current = add(&mut map, &mut truth, current, p);
            }
        }
    }
    let positions = |truth: &[Isometry3<f64>]| truth.iter().map(|p| p.translation.vector).collect::<Vec<_>>();
    let rms_before_m = rms(&map, &positions(&truth));
    // The tie line: from the last line's crossing back across all the lines, recognising each line where it
    // crosses it (a loop closure), one experience a step.
    let mut times = Vec::new();
    let t0 = Instant::now();
    let mut steps = 0;
    let mut at = crossings[LINES - 1];
    for k in (0..LINES - 1).rev() {
        let target = crossings[k];
        for s in 1..=SPACING {
            let t1 = Instant::now();
            if s < SPACING {
                let y = ((k + 1) * SPACING - s) as f64;
                let p = level_pose(Vector3::new(x_cross, y, 0.0), -std::f64::consts::FRAC_PI_2);
                at = add(&mut map, &mut truth, at, p);
            } else {
                let from_to = truth[at].inverse() * truth[target];
                map.close_loop(at, target, from_to, 0, 0.0);
                at = target;
            }
            map.correct();
            times.push(t1.elapsed().as_secs_f64() * 1e3);
            steps += 1;
        }
    }
    let (after, converged) = settle(&mut map, &mut times, max_steps);
    let total_s = t0.elapsed().as_secs_f64();
    (row("survey", &map, &positions(&truth), steps + after, after, converged, total_s, rms_before_m), times)
}

#[allow(clippy::too_many_arguments)]
fn row(
    scenario: &'static str,
    map: &ExperienceMap,
    truth: &[Vector3<f64>],
    steps_correcting: usize,
    steps_after_last_closure: usize,
    converged: bool,
    total_s: f64,
    rms_before_m: f64,
) -> Row {
    let (residual_m, residual_rad) = fixed_point_residual(map);
    Row {
        scenario,
        experiences: map.experiences().len(),
        links: map.links().len(),
        steps_correcting,
        steps_after_last_closure,
        converged,
        p50_ms: 0.0,
        p99_ms: 0.0,
        max_ms: 0.0,
        total_s,
        residual_m,
        residual_rad,
        rms_before_m,
        rms_after_m: rms(map, truth),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let sizes: Vec<usize> = arg("--sizes")
        .unwrap_or_else(|| "1000,10000,100000".into())
        .split(',')
        .map(|s| s.trim().parse().expect("--sizes: a list of numbers"))
        .collect();
    let scenarios = arg("--scenarios").unwrap_or_else(|| "ring,survey".into());
    let max_steps: usize = arg("--max-steps").map_or(1_000_000, |s| s.parse().expect("--max-steps: a number"));
    let repeat: usize = arg("--repeat").map_or(3, |s| s.parse().expect("--repeat: a number")).max(1);
    let text = arg("--params").map(|p| format!("[experience_map]\n{}\n", p.replace("\\n", "\n"))).unwrap_or_default();
    let params = Params::from_toml_str(&text).expect("--params: experience_map keys");
    let mut rows = Vec::new();
    println!(
        "{:>8} {:>8} {:>8} {:>7} {:>7} {:>9} {:>9} {:>9} {:>8} {:>10} {:>10} {:>9} {:>9}",
        "scenario",
        "exps",
        "links",
        "steps",
        "settle",
        "p50 ms",
        "p99 ms",
        "max ms",
        "total s",
        "resid m",
        "resid rad",
        "RMS0 m",
        "RMS m"
    );
    for scenario in scenarios.split(',') {
        for &n in &sizes {
            // The runs are deterministic: each step does the same work every time, so the fastest of the repeats
            // is that step's time without what else the machine was doing.
            let mut best: Vec<f64> = Vec::new();
            let mut r = None;
            for _ in 0..repeat {
                let (row, times) = match scenario.trim() {
                    "ring" => ring(&params, n, max_steps),
                    "survey" => survey(&params, n, max_steps),
                    other => panic!("unknown scenario {other}"),
                };
                if best.is_empty() {
                    best = times;
                } else {
                    best.iter_mut().zip(&times).for_each(|(b, t)| *b = b.min(*t));
                }
                r = Some(row);
            }
            let mut r = r.expect("at least one run");
            best.sort_by(f64::total_cmp);
            r.p50_ms = percentile(&best, 0.5);
            r.p99_ms = percentile(&best, 0.99);
            r.max_ms = best.last().copied().unwrap_or(0.0);
            println!(
                "{:>8} {:>8} {:>8} {:>7} {:>6}{} {:>9.3} {:>9.3} {:>9.3} {:>8.2} {:>10.2e} {:>10.2e} {:>9.2} {:>9.3}",
                r.scenario,
                r.experiences,
                r.links,
                r.steps_correcting,
                r.steps_after_last_closure,
                if r.converged { " " } else { "+" },
                r.p50_ms,
                r.p99_ms,
                r.max_ms,
                r.total_s,
                r.residual_m,
                r.residual_rad,
                r.rms_before_m,
                r.rms_after_m
            );
            rows.push(r);
        }
    }
    for r in &rows {
        println!(
            "{{\"scenario\":\"{}\",\"experiences\":{},\"links\":{},\"steps_correcting\":{},\"steps_after_last_closure\":{},\"converged\":{},\"p50_ms\":{:.4},\"p99_ms\":{:.4},\"max_ms\":{:.4},\"total_s\":{:.3},\"residual_m\":{:.3e},\"residual_rad\":{:.3e},\"rms_before_m\":{:.4},\"rms_after_m\":{:.4}}}",
            r.scenario,
            r.experiences,
            r.links,
            r.steps_correcting,
            r.steps_after_last_closure,
            r.converged,
            r.p50_ms,
            r.p99_ms,
            r.max_ms,
            r.total_s,
            r.residual_m,
            r.residual_rad,
            r.rms_before_m,
            r.rms_after_m
        );
    }
}
