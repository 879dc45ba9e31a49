//! The `hippo3d` command line.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use hippo3d::app::case_study_one::{self, Config};
use hippo3d::app::replay;
use hippo3d::config::{load_toml, ProgramParams};

#[derive(Parser)]
#[command(name = "hippo3d", version, about = "GPS-free navigation for underwater vehicles (Hippo 3D SLAM)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Replay a recorded dive (.tlog) through the pipeline with log time as the clock, as fast as possible.
    /// (Odometry only for now: camera frames, MCAP and --send come with the vision and MCAP issues.)
    Replay {
        /// The .tlog (8-byte big-endian UNIX µs + one MAVLink frame per record).
        tlog: PathBuf,
        /// Parameter file (default: the built-in defaults, as params/default.toml).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Write the published trajectory here (TUM format).
        #[arg(long)]
        trajectory: Option<PathBuf>,
        /// Print the summary as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Benchmarks that print a table (and JSON with --json).
    Bench {
        #[command(subcommand)]
        bench: Bench,
    },
}

#[derive(Subcommand)]
enum Bench {
    /// The paper's Case Study One: template-id views with wrong templates, noisy odometry, known truth.
    CaseStudyOne {
        /// Seeds: N (1..=N), A-B, or a,b,c.
        #[arg(long, default_value = "1-10")]
        seeds: String,
        /// Probability R that a view is replaced by a wrong template drawn uniformly.
        #[arg(long, default_value_t = 0.2)]
        wrong_template_rate: f64,
        /// The benchmark's parameter file ([scenario] and [slam]).
        #[arg(long, default_value = "params/case-study-one.toml")]
        params: PathBuf,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        /// Write a PNG like the paper's Fig. 6 (of the first seed).
        #[arg(long)]
        plot: Option<PathBuf>,
    },
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Replay { tlog, params, trajectory, json } => {
            let params = match params {
                Some(p) => ProgramParams::load(&p)?,
                None => ProgramParams::default(),
            };
            let (summary, poses) = replay::replay(&tlog, &params.slam, &params.inputs)?;
            if let Some(path) = &trajectory {
                replay::write_tum(path, &poses)?;
            }
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                println!(
                    "{}: {:.0} s of log, {} odometry steps, {} experiences, {} loop closures, {} corrupt records, {:.0}× real time",
                    tlog.display(),
                    summary.duration_s,
                    summary.steps,
                    summary.experiences,
                    summary.loop_closures,
                    summary.corrupt_records,
                    summary.real_time_factor
                );
                for (name, n) in &summary.messages {
                    println!("  {name:<24} {n}");
                }
                for (reason, n) in &summary.rejected_inputs {
                    println!("  refused: {reason:<24} {n}");
                }
            }
            Ok(())
        }
        Command::Bench { bench: Bench::CaseStudyOne { seeds, wrong_template_rate, params, json, plot } } => {
            bench_case_study_one(&seeds, wrong_template_rate, &params, json, plot)
        }
    }
}

fn bench_case_study_one(
    seeds: &str,
    r: f64,
    params: &std::path::Path,
    json: bool,
    plot: Option<PathBuf>,
) -> Result<()> {
    if !(0.0..=1.0).contains(&r) {
        bail!("--wrong-template-rate {r}: must be in [0, 1]");
    }
    let seeds = case_study_one::parse_seeds(seeds).map_err(anyhow::Error::msg)?;
    let config: Config = load_toml(params)?;
    config.slam.validate().with_context(|| format!("{}", params.display()))?;
    let mut runs = Vec::new();
    for (i, &seed) in seeds.iter().enumerate() {
        let (result, trace) =
            case_study_one::run(&config, seed, r).with_context(|| format!("case study one, seed {seed}"))?;
        if i == 0 {
            if let Some(path) = &plot {
                hippo3d::app::plot::case_study_one(path, &trace, &result)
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
    let summary = case_study_one::summarise(&runs, r);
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
