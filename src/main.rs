//! The `hippo3d` command line: parses the arguments (`cli.rs`) and hands each command to the module that does it.

mod cli;

use anyhow::{bail, Context, Result};
use clap::Parser;

use cli::{Bench, Cli, Command, Vocab};
use hippo3d::companion::{CompanionOptions, GeoOrigin};
use hippo3d::io::camera::CameraSource;
use hippo3d::io::frames::Signing;
use hippo3d::io::link::LinkAddr;
use hippo3d::replay::{ReplayOptions, ReplayTargets};
use hippo3d::run::RunOptions;
use hippo3d::tools::{bench_dives, bench_multi_dive, case_study_one, demo, eval, map_summary, soak, vision_tools};
use hippo3d::vision::vocabulary::TrainOptions;

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Run(args) => run(args),
        Command::Replay(args) => replay(args),
        Command::Eval(args) => evaluate(args),
        Command::Demo(args) => run_demo(args),
        Command::Map(args) => map(args),
        Command::Vocab { vocab: Vocab::Train(args) } => train_vocabulary(args),
        Command::Bench { bench: Bench::PlaceRecognition(args) } => place_recognition(args),
        Command::Bench { bench: Bench::Dives(a) } => {
            let params = cli::load_params(a.params.as_deref())?;
            let default = if a.held_out { bench_dives::DEFAULT_HELD_OUT_SEEDS } else { bench_dives::DEVELOPMENT_SEEDS };
            let seeds = bench_dives::parse_seeds(a.seeds.as_deref().unwrap_or(default)).map_err(anyhow::Error::msg)?;
            let scenarios: Vec<String> = a.scenarios.split(',').map(|s| s.trim().to_string()).collect();
            let scenarios_dir = std::path::Path::new("sitl/scenarios");
            let result = bench_dives::run(&params, scenarios_dir, &scenarios, &seeds, a.held_out, &a.dives)?;
            print(a.json, &result, || result.text())
        }
        Command::Bench { bench: Bench::MultiDive(a) } => {
            let params = cli::load_params(a.params.as_deref())?;
            let seed = a.seed.unwrap_or(if a.held_out { 201 } else { 1 });
            if a.held_out != bench_dives::is_held_out(seed) {
                bail!(
                    "seed {seed}: the held-out seeds {:?} go with --held-out, and only they",
                    bench_dives::HELD_OUT_SEEDS
                );
            }
            let sites: Vec<String> =
                a.scenarios.split(',').map(str::trim).filter(|s| !s.is_empty()).map(String::from).collect();
            let scenarios_dir = std::path::Path::new("sitl/scenarios");
            let result = bench_multi_dive::run(&params, scenarios_dir, &a.dives, &sites, seed)?;
            print(a.json, &result, || result.text())
        }
        Command::Bench { bench: Bench::Soak(a) } => {
            let params = cli::load_params(a.params.as_deref())?;
            let result = soak::run(&params, &a.scenario, &a.dive, a.hours)?;
            print(a.json, &result, || result.text())
        }
        Command::Bench { bench: Bench::CaseStudyOne(a) } => case_study_one::bench(&case_study_one::BenchOptions {
            seeds: a.seeds.as_deref(),
            held_out: a.held_out,
            r: a.wrong_template_rate,
            variants: &a.variants,
            params: &a.params,
            json: a.json,
            plot: a.plot.as_deref(),
        }),
    }
}

/// Prints a summary as one JSON object, or as its text.
/// A reader that closed the pipe (`hippo3d map … | head`) has what it wanted: that is not an error.
fn print<T: serde::Serialize>(json: bool, value: &T, text: impl FnOnce() -> String) -> Result<()> {
    use std::io::Write;
    let out = if json { serde_json::to_string(value)? } else { text() };
    match writeln!(std::io::stdout().lock(), "{out}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other.context("writing to stdout"),
    }
}

fn run(a: cli::RunArgs) -> Result<()> {
    let mut params = cli::load_params(a.params.as_deref())?;
    params.companion.send_odometry |= a.odometry;
    let (dvl, wl_dvl) = cli::parse_dvl(&a.dvl)?;
    if let Some(d) = a.duration.filter(|d| !(d.is_finite() && *d > 0.0)) {
        bail!("--duration {d}: must be a positive number of seconds");
    }
    let options = RunOptions {
        link: LinkAddr::parse(&a.link)?,
        wl_dvl,
        companion: CompanionOptions {
            autopilot: cli::parse_autopilot(&a.autopilot)?,
            origin: a.origin.as_deref().map(GeoOrigin::parse).transpose().map_err(anyhow::Error::msg)?,
            dvl,
            passive: false,
        },
        duration_s: a.duration,
        camera: a.camera.as_deref().map(CameraSource::parse).transpose()?,
        mcap: a.mcap,
        foxglove: a.foxglove,
        maps: a.maps.options(),
        signing: a
            .signing_key
            .as_deref()
            .map(|path| Signing::key_from_file(path).map(|key| Signing::new(key, 0)))
            .transpose()?,
    };
    let summary = hippo3d::run::run(&params, options)?;
    print(a.json, &summary, || summary.text())
}

fn replay(a: cli::ReplayArgs) -> Result<()> {
    let params = cli::load_params(a.params.as_deref())?;
    let options = ReplayOptions {
        realtime: a.realtime,
        frames: a.frames,
        companion: CompanionOptions { autopilot: cli::parse_autopilot(&a.autopilot)?, ..Default::default() },
        stop: None,
        maps: a.maps.options(),
    };
    let targets = ReplayTargets {
        mcap: a.mcap,
        send: a.send.as_deref().map(LinkAddr::parse).transpose()?,
        trajectory: a.trajectory,
        dead_reckoning: a.dead_reckoning,
        foxglove: a.foxglove,
    };
    let summary = hippo3d::replay::replay_command(&a.tlog, &params, options, targets)?;
    print(a.json, &summary, || summary.text(&a.tlog))
}

fn evaluate(a: cli::EvalArgs) -> Result<()> {
    if !(a.max_dt.is_finite() && a.max_dt > 0.0 && a.segment.is_finite() && a.segment > 0.0) {
        bail!("--max-dt and --segment must be positive");
    }
    let results = eval::evaluate_files(&a.truth, &a.estimate, a.max_dt, a.segment, a.plot.as_deref())?;
    print(a.json, &results, || eval::table(&results))
}

fn run_demo(a: cli::DemoArgs) -> Result<()> {
    let params = cli::load_params(a.params.as_deref())?;
    let result = demo::run(&params, &a.scenario, &a.out)?;
    print(a.json, &result, || result.text(&a.out))
}

fn map(a: cli::MapArgs) -> Result<()> {
    if map_summary::is_map_file(&a.file) {
        let summary = map_summary::summarise_map_file(&a.file)?;
        if let Some(path) = &a.export {
            std::fs::write(path, serde_json::to_string_pretty(&summary.map)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        if a.trajectory.is_some() {
            bail!(
                "{}: a map file holds no trajectory (a dive log does: hippo3d map DIVE.mcap --trajectory)",
                a.file.display()
            );
        }
        return print(a.json, &summary, || summary.text(&a.file));
    }
    let summary = map_summary::summarise(&a.file)?;
    if let Some(path) = &a.export {
        std::fs::write(path, serde_json::to_string_pretty(&summary.map)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &a.trajectory {
        hippo3d::io::tum::write_tum(path, &summary.trajectory)?;
    }
    print(a.json, &summary, || summary.text(&a.file))
}

fn train_vocabulary(a: cli::VocabTrainArgs) -> Result<()> {
    let mut params = cli::load_params(a.params.as_deref())?;
    if let Some(d) = &a.detector {
        params.vision.detector = cli::parse_detector(d)?;
    }
    if a.words < 2 {
        bail!("--words {}: at least 2", a.words);
    }
    let options = TrainOptions {
        words: a.words,
        per_image: a.per_image,
        max_descriptors: a.max_descriptors,
        iterations: a.iterations,
        seed: a.seed,
        trained_on: a.frames.iter().map(|f| f.display().to_string()).collect(),
    };
    let started = std::time::Instant::now();
    let vocabulary = vision_tools::train(&params.vision, &a.frames, &options, a.max_images, &a.out)?;
    println!(
        "{}: {} words ({}), {:.0} s",
        a.out.display(),
        vocabulary.len(),
        vocabulary.detector().name(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn place_recognition(a: cli::PlaceRecognitionArgs) -> Result<()> {
    let mut params = cli::load_params(a.params.as_deref())?;
    if let Some(d) = &a.detector {
        params.vision.detector = cli::parse_detector(d)?;
    }
    if let Some(v) = &a.vocabulary {
        params.vision.vocabulary = v.display().to_string();
    }
    let result = vision_tools::place_recognition(&params.vision, &a.dive, a.metres, a.degrees, a.min_age_s)?;
    print(a.json, &result, || result.text())
}
