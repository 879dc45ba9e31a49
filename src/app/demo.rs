//! `hippo3d demo`: a simulated dive end to end. The simulator (its own binary, `hippo3d-sitl`, which shares no code
//! with the SLAM) makes the dive, or an earlier one of the same scenario is reused; the dive is replayed through
//! the whole pipeline (vision included) into an MCAP log, the trajectories and a plot, and a table compares dead
//! reckoning with Hippo 3D.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::eval::{self, Errors};
use super::replay::{self, ReplayOptions, ReplayOutputs, ReplaySummary};
use crate::config::ProgramParams;
use crate::dive_log::DiveLog;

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
    /// See `mcap`.
    pub plot: PathBuf,
}

/// The simulator's binary: next to this one (a cargo build puts both in target/<profile>/), else on PATH.
fn sitl_binary() -> PathBuf {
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
    let truth = eval::read_tum(&dive.join("truth.tum"))?;
    let duration_s = truth.last().map_or(0.0, |t| t.0) - truth.first().map_or(0.0, |t| t.0);
    let bar = ProgressBar::new(duration_s.max(1.0) as u64);
    bar.set_style(
        ProgressStyle::with_template("replaying {bar:40} {pos}/{len} s of dive ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mcap = out.join("dive.mcap");
    let log = DiveLog::create(&mcap, &params.log).with_context(|| format!("creating {}", mcap.display()))?;
    let mut sink = ReplayOutputs::new(None, Some(log), Some(bar));
    let options = ReplayOptions { frames: Some(dive.join("frames")), ..Default::default() };
    let (summary, output) = replay::replay(&dive.join("dive.tlog"), params, &options, &mut sink)?;
    let est_path = out.join("hippo3d.tum");
    let dr_path = out.join("dead_reckoning.tum");
    replay::write_tum(&est_path, &output.published)?;
    replay::write_tum(&dr_path, &output.dead_reckoning)?;
    let to_seconds = |poses: &[replay::Stamped]| -> Vec<eval::TimedPose> {
        poses.iter().map(|(t, p)| (*t as f64 * 1e-6, *p)).collect()
    };
    let (est, dr) = (to_seconds(&output.published), to_seconds(&output.dead_reckoning));
    let dead_reckoning = eval::evaluate("dead reckoning", &truth, &dr, 0.05, 10.0)?;
    let hippo3d = eval::evaluate("Hippo 3D", &truth, &est, 0.05, 10.0)?;
    let plot = out.join("demo.png");
    let positions = |p: &[eval::TimedPose]| p.iter().map(|(t, x)| (*t, x.translation.vector)).collect();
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
        ate_ratio: hippo3d.ate_rmse_m / dead_reckoning.ate_rmse_m,
        dead_reckoning,
        hippo3d,
        replay: summary,
        mcap,
        plot,
    })
}
