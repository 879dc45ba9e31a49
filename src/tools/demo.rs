//! `hippo3d demo`: a simulated dive end to end. The simulator (its own binary, `hippo3d-sitl`, which shares no code
//! with the SLAM) makes the dive, or an earlier one of the same scenario is reused; the dive is replayed through
//! the whole pipeline (vision included) into an MCAP log, the trajectories and a plot, and a table compares dead
//! reckoning with Hippo 3D.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::bench_dives::{self, DiveRun, DiveSteps};
use super::eval::{self, Errors};
use crate::config::ProgramParams;
use crate::io::dive_log::DiveLog;
use crate::io::tum;
use crate::replay::{self, ReplayOptions, ReplayOutputs, ReplaySummary};

/// What the demo measured.
#[derive(Debug, Clone, Serialize)]
pub struct DemoResult {
    /// Dead reckoning's errors.
    pub dead_reckoning: Errors,
    /// Hippo 3D's errors.
    pub hippo3d: Errors,
    /// Hippo 3D ATE / dead-reckoning ATE.
    pub ate_ratio: f64,
    /// The replay.
    pub replay: ReplaySummary,
    /// Files written.
    pub mcap: PathBuf,
    /// The dive log's size, bytes.
    pub mcap_bytes: u64,
    /// See `mcap`.
    pub plot: PathBuf,
    /// The dive scored as `hippo3d bench dives` scores its dives.
    pub scored: DiveRun,
}

/// The scenario's `seed` (the simulator requires one), which names the dive in the bench's row.
fn scenario_seed(scenario: &Path) -> Result<u64> {
    let text = std::fs::read_to_string(scenario).with_context(|| format!("reading {}", scenario.display()))?;
    let table: toml::Table = text.parse().with_context(|| format!("parsing {}", scenario.display()))?;
    match table.get("seed") {
        Some(toml::Value::Integer(n)) if *n >= 0 => Ok(*n as u64),
        Some(other) => bail!("{}: seed must be a non-negative integer, not {other}", scenario.display()),
        None => bail!("{}: the scenario names no seed", scenario.display()),
    }
}

/// The simulator's binary: next to this one (a cargo build puts both in target/<profile>/), else on PATH.
pub(crate) fn sitl_binary() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(|d| d.join("hippo3d-sitl")))
        .filter(|p| p.exists())
        .unwrap_or_else(|| PathBuf::from("hippo3d-sitl"))
}

/// Generates the dive of `scenario` into `dir`, unless `dir` already holds the dive of the same scenario text.
pub fn ensure_dive(scenario: &Path, dir: &Path) -> Result<bool> {
    let text = std::fs::read_to_string(scenario).with_context(|| format!("reading {}", scenario.display()))?;
    let have = std::fs::read_to_string(dir.join("scenario.toml")).ok();
    if have.as_deref() == Some(text.as_str()) && dir.join("dive.tlog").exists() && dir.join("truth.tum").exists() {
        return Ok(false);
    }
    eprintln!("generating the dive of {} (once; later runs reuse it)…", scenario.display());
    let status = Command::new(sitl_binary())
        .arg("generate")
        .arg("--scenario")
        .arg(scenario)
        .arg("--out")
        .arg(dir)
        .status()
        .context("running hippo3d-sitl (build the workspace: `make demo` does)")?;
    if !status.success() {
        bail!("hippo3d-sitl generate failed ({status})");
    }
    Ok(true)
}

/// Runs the demo: dive (generated or reused) → replay with vision → MCAP, trajectories, plot, errors.
pub fn run(params: &ProgramParams, scenario: &Path, out: &Path) -> Result<DemoResult> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let dive = out.join("dive");
    ensure_dive(scenario, &dive)?;
    let truth = tum::read_tum(&dive.join("truth.tum"))?;
    let duration_s = truth.last().map_or(0.0, |t| t.0) - truth.first().map_or(0.0, |t| t.0);
    let bar = ProgressBar::new(duration_s.max(1.0) as u64);
    bar.set_style(
        ProgressStyle::with_template("replaying {bar:40} {pos}/{len} s of dive ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mcap = out.join("dive.mcap");
    let log = DiveLog::create(&mcap, &params.log).with_context(|| format!("creating {}", mcap.display()))?;
    let mut sink = (ReplayOutputs::new(None, Some(log), Some(bar)), DiveSteps::default());
    let options = ReplayOptions { frames: Some(dive.join("frames")), ..Default::default() };
    let params = &bench_dives::for_scenario_camera(params, &dive.join("scenario.toml"))?;
    let (summary, output) = replay::replay(&dive.join("dive.tlog"), params, &options, &mut sink)?;
    // The bench's row for this dive (`hippo3d bench dives`): the same scores as the evaluation's.
    let name = scenario.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let tlog = dive.join("dive.tlog");
    let scored = bench_dives::score_dive(&name, scenario_seed(scenario)?, &tlog, &truth, &summary, &output, &sink.1)?;
    let est_path = out.join("hippo3d.tum");
    let dr_path = out.join("dead_reckoning.tum");
    tum::write_tum(&est_path, &output.published)?;
    tum::write_tum(&dr_path, &output.dead_reckoning)?;
    let to_seconds =
        |poses: &[tum::Stamped]| -> Vec<tum::TimedPose> { poses.iter().map(|(t, p)| (*t as f64 * 1e-6, *p)).collect() };
    let (est, dr) = (to_seconds(&output.published), to_seconds(&output.dead_reckoning));
    let dead_reckoning = eval::evaluate("dead reckoning", &truth, &dr, 0.05, 10.0)?;
    let hippo3d = eval::evaluate("Hippo 3D", &truth, &est, 0.05, 10.0)?;
    let plot = out.join("demo.png");
    let positions = |p: &[tum::TimedPose]| p.iter().map(|(t, x)| (*t, x.translation.vector)).collect();
    let tracks = [
        super::plot::Track { name: "truth", positions: positions(&truth), error: &[] },
        super::plot::Track {
            name: "dead reckoning",
            positions: positions(&dr),
            error: &dead_reckoning.error_over_time,
        },
        super::plot::Track { name: "Hippo 3D", positions: positions(&est), error: &hippo3d.error_over_time },
    ];
    let title = format!(
        "{}: ATE dead reckoning {:.2} m, Hippo 3D {:.2} m ({} loop closures)",
        scenario.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into_owned()),
        dead_reckoning.ate_rmse_m,
        hippo3d.ate_rmse_m,
        summary.loop_closures
    );
    super::plot::trajectories(&plot, &title, &tracks).with_context(|| format!("writing {}", plot.display()))?;
    Ok(DemoResult {
        scored,
        ate_ratio: hippo3d.ate_rmse_m / dead_reckoning.ate_rmse_m,
        dead_reckoning,
        hippo3d,
        mcap_bytes: std::fs::metadata(&mcap).map(|m| m.len()).with_context(|| format!("reading {}", mcap.display()))?,
        replay: summary,
        mcap,
        plot,
    })
}

impl DemoResult {
    /// The demo's table: dead reckoning against Hippo 3D, and where the outputs are.
    pub fn text(&self, out: &Path) -> String {
        let (d, h) = (&self.dead_reckoning, &self.hippo3d);
        let bench = std::iter::once("as hippo3d bench dives scores it:".to_string())
            .chain(bench_dives::table(std::slice::from_ref(&self.scored)))
            .collect::<Vec<_>>()
            .join("\n");
        [
            String::new(),
            format!(
                "{:<16} {:>8} {:>11} {:>9} {:>7} {:>14} {:>12}",
                "", "ATE m", "ATE SE3 m", "final m", "RPE %", "loop closures", "× real time"
            ),
            format!(
                "{:<16} {:>8.2} {:>11.2} {:>9.2} {:>7.2} {:>14} {:>12}",
                "dead reckoning", d.ate_rmse_m, d.ate_aligned_rmse_m, d.final_error_m, d.rpe_percent, "-", "-"
            ),
            format!(
                "{:<16} {:>8.2} {:>11.2} {:>9.2} {:>7.2} {:>14} {:>12.0}",
                "Hippo 3D",
                h.ate_rmse_m,
                h.ate_aligned_rmse_m,
                h.final_error_m,
                h.rpe_percent,
                self.replay.loop_closures,
                self.replay.real_time_factor
            ),
            String::new(),
            format!(
                "{:.0} s dive, {:.0} m; Hippo 3D ATE = {:.2} × dead reckoning; {} camera views, {} templates, {} recognised",
                self.replay.duration_s,
                h.path_length_m,
                self.ate_ratio,
                self.replay.frames_processed,
                self.replay.templates,
                self.replay.views_recognised
            ),
            bench,
            format!(
                "plot: {}   trajectories: {}/hippo3d.tum, {}/dead_reckoning.tum",
                self.plot.display(),
                out.display(),
                out.display()
            ),
            format!(
                "dive log: {:.1} MB ({:.1} MB per hour of dive); open it in Foxglove: foxglove-studio {}   (or \
                 https://app.foxglove.dev → Open local file)",
                self.mcap_bytes as f64 * 1e-6,
                self.mcap_bytes as f64 * 1e-6 * 3600.0 / self.replay.duration_s.max(1.0),
                self.mcap.display()
            ),
        ]
        .join("\n")
    }
}
