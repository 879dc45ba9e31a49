//! `hippo3d bench soak`: a long generated dive (`sitl/scenarios/soak.toml`, made as long as asked) replayed through
//! the companion as on the vehicle, reporting for each simulated hour the resident memory, the SLAM step time
//! (median, p99, max), the map's size and the cost of its correction. What grows with the dive shows here.
//!
//! The dive is replayed without camera frames (rendering hours of them would take hours). The views come instead
//! from the truth, as a place recogniser that is always right: a template per 3 m × 3 m cell and 90° heading sector,
//! observed every metre travelled. So the map is built, revisited and corrected as on a real survey, and the view
//! cells grow with the area covered, not with time. Vision's own cost is measured by `cargo bench --bench vision`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use mavlink::dialects::ardupilotmega::MavMessage;
use serde::Serialize;

use crate::companion::{Companion, CompanionOptions};
use crate::config::ProgramParams;
use crate::core::ViewInput;
use crate::io::tlog::TlogReader;
use crate::io::tum::read_tum;

/// One simulated hour of the soak.
#[derive(Debug, Clone, Serialize)]
pub struct SoakHour {
    /// The hour (1 = the first hour of the dive).
    pub hour: usize,
    /// Resident memory at the end of the hour, MB.
    pub rss_mb: f64,
    /// SLAM steps (one per DVL delta) in the hour.
    pub steps: usize,
    /// Step time (the companion's handling of one DVL delta: fusion, the SLAM step, the output), milliseconds.
    pub step_median_ms: f64,
    /// See `step_median_ms`.
    pub step_p99_ms: f64,
    /// See `step_median_ms`.
    pub step_max_ms: f64,
    /// Experiences, links and loop closures at the end of the hour.
    pub experiences: usize,
    /// See `experiences`.
    pub links: usize,
    /// See `experiences`.
    pub loop_closures: usize,
    /// View cells at the end of the hour.
    pub view_cells: usize,
    /// Steps taken while the map correction was running, and their mean time, milliseconds: the correction's cost.
    pub correction_steps: usize,
    /// See `correction_steps`.
    pub correction_step_mean_ms: f64,
}

/// The soak's result.
#[derive(Debug, Clone, Serialize)]
pub struct SoakResult {
    /// The dive replayed.
    pub dive: PathBuf,
    /// Hours of dive replayed.
    pub hours: f64,
    /// Per hour.
    pub per_hour: Vec<SoakHour>,
    /// Peak resident memory, MB.
    pub peak_rss_mb: f64,
    /// Resident memory once the dive (its .tlog and truth, which the vehicle does not hold) was loaded, before the
    /// first step, MB: the companion's own memory is the peak less this.
    pub baseline_rss_mb: f64,
    /// Last hour's step p99 over the first hour's.
    pub p99_growth: f64,
    /// Wall time, seconds.
    pub wall_s: f64,
}

/// Places: 3 m cells and 90° sectors; a view every metre of travel.
const PLACE_M: f64 = 3.0;
const VIEW_EVERY_M: f64 = 1.0;

/// The process's resident memory, MB (Linux; 0 elsewhere).
fn rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Generates (or reuses) the soak dive of `hours` hours in `dir`.
fn ensure_soak_dive(scenario: &Path, hours: f64, dir: &Path) -> Result<()> {
    let text = std::fs::read_to_string(scenario).with_context(|| format!("reading {}", scenario.display()))?;
    let mut value: toml::Table = toml::from_str(&text).with_context(|| format!("parsing {}", scenario.display()))?;
    // Enough laps for the hours asked (a lap is about four minutes); the replay stops at `hours`.
    let laps = (hours * 3600.0 / 200.0).ceil() as i64 + 1;
    if let Some(toml::Value::Table(path)) = value.get_mut("path") {
        path.insert("laps".into(), toml::Value::Integer(laps));
    }
    let wanted = toml::to_string(&value)?;
    let key = dir.join("soak-key.toml");
    if std::fs::read_to_string(&key).ok().as_deref() == Some(wanted.as_str()) && dir.join("dive.tlog").exists() {
        return Ok(());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let scenario_file = dir.join("soak-scenario.toml");
    std::fs::write(&scenario_file, &wanted)?;
    eprintln!("generating a {hours} h dive into {} (once; later runs reuse it)…", dir.display());
    let status = Command::new(crate::tools::demo::sitl_binary())
        .args(["generate", "--no-frames", "--scenario"])
        .arg(&scenario_file)
        .arg("--out")
        .arg(dir)
        .stdout(std::process::Stdio::from(std::io::stderr())) // our stdout may be --json
        .status()
        .context("running hippo3d-sitl (build the workspace first)")?;
    if !status.success() {
        bail!("hippo3d-sitl generate failed ({status})");
    }
    std::fs::write(&key, wanted)?;
    Ok(())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Runs the soak on `hours` hours of dive, generated from `scenario` into `dir` (reused when it is there).
pub fn run(params: &ProgramParams, scenario: &Path, dir: &Path, hours: f64) -> Result<SoakResult> {
    if !(hours.is_finite() && hours > 0.0 && hours <= 12.0) {
        bail!("--hours {hours}: must be in (0, 12]");
    }
    ensure_soak_dive(scenario, hours, dir)?;
    let started = Instant::now();
    let bytes = std::fs::read(dir.join("dive.tlog")).context("reading the soak dive")?;
    let truth = read_tum(&dir.join("truth.tum"))?;
    let mut companion = Companion::new(
        params.slam.clone(),
        params.inputs.clone(),
        params.companion.clone(),
        CompanionOptions { passive: true, ..CompanionOptions::default() },
    )?;
    let baseline_rss_mb = rss_mb();
    let mut per_hour = Vec::new();
    let mut step_ms: Vec<f64> = Vec::new();
    let (mut correction_steps, mut correction_ms) = (0usize, 0.0f64);
    let mut first_us = None;
    let mut truth_i = 0usize;
    let mut travelled_m = 0.0;
    let mut next_view_m = 0.0;
    let mut last_truth: Option<nalgebra::Vector3<f64>> = None;
    let mut peak = 0.0f64;
    let close_hour = |hour: usize, c: &Companion, step_ms: &mut Vec<f64>, cs: &mut usize, cms: &mut f64| {
        step_ms.sort_by(f64::total_cmp);
        let map = c.slam().experience_map();
        let h = SoakHour {
            hour,
            rss_mb: rss_mb(),
            steps: step_ms.len(),
            step_median_ms: percentile(step_ms, 0.5),
            step_p99_ms: percentile(step_ms, 0.99),
            step_max_ms: step_ms.last().copied().unwrap_or(0.0),
            experiences: map.map_or(0, |m| m.experiences().len()),
            links: map.map_or(0, |m| m.links().len()),
            loop_closures: c.stats.loop_closures,
            view_cells: c.slam().view_cells().len(),
            correction_steps: *cs,
            correction_step_mean_ms: if *cs > 0 { *cms / *cs as f64 } else { 0.0 },
        };
        step_ms.clear();
        (*cs, *cms) = (0, 0.0);
        h
    };
    for record in TlogReader::new(&bytes) {
        let t_us = record.unix_us;
        let t0 = *first_us.get_or_insert(t_us);
        let elapsed_h = (t_us - t0) as f64 / 3.6e9;
        if elapsed_h >= hours {
            break;
        }
        if elapsed_h >= (per_hour.len() + 1) as f64 {
            let h = close_hour(per_hour.len() + 1, &companion, &mut step_ms, &mut correction_steps, &mut correction_ms);
            peak = peak.max(h.rss_mb);
            per_hour.push(h);
        }
        // Views from the truth, every metre travelled.
        let t_s = t_us as f64 * 1e-6;
        while truth_i + 1 < truth.len() && truth[truth_i + 1].0 <= t_s {
            truth_i += 1;
            let p = truth[truth_i].1.translation.vector;
            if let Some(prev) = last_truth {
                travelled_m += (p - prev).xy().norm();
            }
            last_truth = Some(p);
            if travelled_m >= next_view_m {
                next_view_m = travelled_m + VIEW_EVERY_M;
                let yaw = crate::core::experience_map::yaw_of(&truth[truth_i].1.rotation);
                let sector = ((yaw / std::f64::consts::FRAC_PI_2).round() as i64).rem_euclid(4);
                let (i, j) = ((p.x / PLACE_M).floor() as i64, (p.y / PLACE_M).floor() as i64);
                let template = ((i + 10_000) as u64) * 100_000_000 + ((j + 10_000) as u64) * 10 + sector as u64;
                companion.on_view(ViewInput::unmeasured(t_us, template, 1.0));
            }
        }
        companion.tick(t_us);
        let is_step = matches!(record.message, MavMessage::VISION_POSITION_DELTA(_));
        let correcting = companion.slam().experience_map().is_some_and(|m| m.is_correcting());
        let step_started = Instant::now();
        companion.on_mavlink(t_us, &record.header, &record.message);
        if is_step {
            let ms = step_started.elapsed().as_secs_f64() * 1e3;
            step_ms.push(ms);
            if correcting {
                correction_steps += 1;
                correction_ms += ms;
            }
        }
        let _ = companion.drain();
    }
    if !step_ms.is_empty() {
        let h = close_hour(per_hour.len() + 1, &companion, &mut step_ms, &mut correction_steps, &mut correction_ms);
        peak = peak.max(h.rss_mb);
        per_hour.push(h);
    }
    let p99_growth = match (per_hour.first(), per_hour.last()) {
        (Some(a), Some(b)) if a.step_p99_ms > 0.0 => b.step_p99_ms / a.step_p99_ms,
        _ => 1.0,
    };
    Ok(SoakResult {
        dive: dir.to_path_buf(),
        hours,
        per_hour,
        peak_rss_mb: peak,
        baseline_rss_mb,
        p99_growth,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

impl SoakResult {
    /// The table.
    pub fn text(&self) -> String {
        let mut lines = vec![
            format!("soak: {:.1} h of dive ({}) in {:.0} s", self.hours, self.dive.display(), self.wall_s),
            "hour  RSS MB   steps  median ms  p99 ms  max ms  experiences  links  closures  view cells  correcting steps (mean ms)"
                .to_string(),
        ];
        for h in &self.per_hour {
            lines.push(format!(
                "{:>4}  {:>6.1}  {:>6}  {:>9.3}  {:>6.3}  {:>6.2}  {:>11}  {:>5}  {:>8}  {:>10}  {:>8} ({:.3})",
                h.hour,
                h.rss_mb,
                h.steps,
                h.step_median_ms,
                h.step_p99_ms,
                h.step_max_ms,
                h.experiences,
                h.links,
                h.loop_closures,
                h.view_cells,
                h.correction_steps,
                h.correction_step_mean_ms
            ));
        }
        lines.push(format!(
            "peak RSS {:.1} MB (target ≤ 300; {:.1} MB of it is the dive loaded by the bench); last hour's step p99 / first hour's = {:.2} (target ≤ 1.5)",
            self.peak_rss_mb, self.baseline_rss_mb, self.p99_growth
        ));
        lines.join("\n")
    }
}
