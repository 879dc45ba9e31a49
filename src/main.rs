//! The `hippo3d` command line.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use hippo3d::app::case_study_one::{self, Config};
use hippo3d::app::companion::{AutopilotChoice, CompanionOptions, DvlSource, GeoOrigin};
use hippo3d::app::replay::{self, ReplayOptions, ReplayOutputs};
use hippo3d::app::run::{self, RunOptions};
use hippo3d::app::{eval, map_summary, vision_tools};
use hippo3d::config::{load_toml, ProgramParams};
use hippo3d::dive_log::DiveLog;
use hippo3d::link::{Clock, Link, LinkAddr};
use hippo3d::vision::camera::CameraSource;
use hippo3d::vision::vocabulary::TrainOptions;
use hippo3d::vision::Detector;

#[derive(Parser)]
#[command(name = "hippo3d", version, about = "GPS-free navigation for underwater vehicles (Hippo 3D SLAM)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run on the vehicle: read the autopilot's link, run Hippo 3D, send VISION_POSITION_ESTIMATE (until
    /// SIGINT/SIGTERM).
    Run {
        /// The autopilot link: udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT, tcpin:HOST:PORT or
        /// serial:/dev/ttyACM0:115200. On BlueOS use a dedicated endpoint, e.g. tcpout:127.0.0.1:5777.
        #[arg(long)]
        link: String,
        /// Parameter file (default: the built-in defaults, as params/default.toml).
        #[arg(long)]
        params: Option<PathBuf>,
        /// The camera: /dev/video0 or an index, a video file, an rtsp:// URL, a GStreamer pipeline `gst:… !
        /// appsink` (the BlueROV2's stream: `gst:udpsrc port=5600 ! application/x-rtp,payload=96 ! rtph264depay !
        /// avdec_h264 ! videoconvert ! appsink`), or dir:PATH (new images named <UNIX µs>.jpg). Without it the
        /// SLAM runs on odometry alone.
        #[arg(long)]
        camera: Option<String>,
        /// Set the EKF origin: LAT,LON,ALT (degrees, degrees, metres). Without it the origin is left alone.
        #[arg(long)]
        origin: Option<String>,
        /// Where DVL velocities come from: `mavlink` (VISION_POSITION_DELTA) or `wl:HOST:PORT` (a Water Linked
        /// DVL's TCP JSON, port 16171).
        #[arg(long, default_value = "mavlink")]
        dvl: String,
        /// ardupilot, px4, or auto (from the autopilot's HEARTBEAT).
        #[arg(long, default_value = "auto")]
        autopilot: String,
        /// Also send ODOMETRY (331) (overrides companion.send_odometry).
        #[arg(long)]
        odometry: bool,
        /// Write the dive log (MCAP, for Foxglove) here; SIGINT/SIGTERM finish it.
        #[arg(long)]
        mcap: Option<PathBuf>,
        /// Stop by itself after this many seconds.
        #[arg(long)]
        duration: Option<f64>,
        /// Print the end-of-session summary as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Replay a recorded dive (.tlog) through the same pipeline as `run`, with log time as the clock, as fast as
    /// possible.
    Replay {
        /// The .tlog (8-byte big-endian UNIX µs + one MAVLink frame per record).
        tlog: PathBuf,
        /// Parameter file (default: the built-in defaults, as params/default.toml).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Write the published trajectory (the estimates sent) here (TUM format).
        #[arg(long)]
        trajectory: Option<PathBuf>,
        /// Write the dead-reckoning trajectory here (TUM format).
        #[arg(long)]
        dead_reckoning: Option<PathBuf>,
        /// Camera frames (images named <UNIX µs>.jpg on the log's clock), paired with the log by time.
        #[arg(long)]
        frames: Option<PathBuf>,
        /// Pace the replay to the log's real time (same estimates as the fast mode).
        #[arg(long)]
        realtime: bool,
        /// Send the estimates (and heartbeats) to this link, e.g. udpout:127.0.0.1:14550.
        #[arg(long)]
        send: Option<String>,
        /// Write the dive log (MCAP, for Foxglove) here.
        #[arg(long)]
        mcap: Option<PathBuf>,
        /// ardupilot, px4, or auto: whose covariance encoding to use.
        #[arg(long, default_value = "auto")]
        autopilot: String,
        /// Print the summary as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Trajectory errors against the truth: ATE (unaligned and SE(3)-aligned), RPE per 10 m, final error.
    Eval {
        /// The true trajectory (TUM).
        #[arg(long)]
        truth: PathBuf,
        /// An estimated trajectory (TUM); repeat for more.
        #[arg(long, required = true)]
        estimate: Vec<PathBuf>,
        /// Write a PNG: plan view, depth over time, error over time.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Association window, seconds.
        #[arg(long, default_value_t = 0.05)]
        max_dt: f64,
        /// RPE segment length, metres.
        #[arg(long, default_value_t = 10.0)]
        segment: f64,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// A simulated dive end to end: generate it (or reuse it), replay it through the whole pipeline (vision
    /// included), write dive.mcap, demo.png and the trajectories, and compare dead reckoning with Hippo 3D.
    Demo {
        /// The scenario.
        #[arg(long, default_value = "sitl/scenarios/pipeline.toml")]
        scenario: PathBuf,
        /// The output directory.
        #[arg(long, default_value = "demo")]
        out: PathBuf,
        /// Parameter file.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Summarise a dive log (MCAP): duration, topics and counts, experiences, links, loop closures; export the
    /// final map and the published trajectory.
    Map {
        /// The .mcap file.
        file: PathBuf,
        /// Write the final experience map here (JSON: experiences, odometry and loop-closure links).
        #[arg(long)]
        export: Option<PathBuf>,
        /// Write the published trajectory here (TUM).
        #[arg(long)]
        trajectory: Option<PathBuf>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Visual vocabularies.
    Vocab {
        #[command(subcommand)]
        vocab: Vocab,
    },
    /// Benchmarks that print a table (and JSON with --json).
    Bench {
        #[command(subcommand)]
        bench: Bench,
    },
}

#[derive(Subcommand)]
enum Vocab {
    /// Train a vocabulary: k-means (k-means++ seeding, fixed seed) over descriptors sampled from recorded frames.
    Train {
        /// A directory of frames named <UNIX µs>.jpg (repeat for more).
        #[arg(long, required = true)]
        frames: Vec<PathBuf>,
        /// Words (k).
        #[arg(long, default_value_t = 1000)]
        words: usize,
        /// The vocabulary file to write.
        #[arg(short, long)]
        out: PathBuf,
        /// sift or orb (default: vision.detector of the parameters).
        #[arg(long)]
        detector: Option<String>,
        /// Parameter file (its [vision] section: detector, features, preprocessing).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Images used at most (evenly spaced over all frames).
        #[arg(long, default_value_t = 600)]
        max_images: usize,
        /// Descriptors sampled per image at most.
        #[arg(long, default_value_t = 150)]
        per_image: usize,
        /// Descriptors clustered at most.
        #[arg(long, default_value_t = 60_000)]
        max_descriptors: usize,
        /// k-means iterations.
        #[arg(long, default_value_t = 25)]
        iterations: u32,
        /// Seed of the sampling and of k-means++.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

#[derive(Subcommand)]
enum Bench {
    /// Place recognition on a recorded dive's frames against its truth: precision and recall of "matched an
    /// earlier template of the same place" (within --metres and --degrees of a view at least --min-age-s older).
    PlaceRecognition {
        /// The dive directory (frames/, truth.tum), as `hippo3d-sitl generate` writes it.
        dive: PathBuf,
        /// sift or orb (default: vision.detector of the parameters).
        #[arg(long)]
        detector: Option<String>,
        /// Parameter file.
        #[arg(long)]
        params: Option<PathBuf>,
        /// Vocabulary file (default: vision.vocabulary, or params/vocabulary-<detector>.json).
        #[arg(long)]
        vocabulary: Option<PathBuf>,
        /// Same place: within this distance, metres …
        #[arg(long, default_value_t = 2.0)]
        metres: f64,
        /// … and this heading difference, degrees …
        #[arg(long, default_value_t = 30.0)]
        degrees: f64,
        /// … of a view at least this much older, seconds (nearer views are the same pass).
        #[arg(long, default_value_t = 30.0)]
        min_age_s: f64,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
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
        Command::Run { link, params, camera, origin, dvl, autopilot, odometry, mcap, duration, json } => {
            let mut params = load_params(params.as_deref())?;
            params.companion.send_odometry |= odometry;
            let (dvl_source, wl_dvl) = parse_dvl(&dvl)?;
            let options = RunOptions {
                link: LinkAddr::parse(&link)?,
                wl_dvl,
                companion: CompanionOptions {
                    autopilot: parse_autopilot(&autopilot)?,
                    origin: origin.as_deref().map(GeoOrigin::parse).transpose().map_err(anyhow::Error::msg)?,
                    dvl: dvl_source,
                    passive: false,
                },
                duration_s: duration,
                camera: camera.as_deref().map(CameraSource::parse).transpose()?,
                mcap,
            };
            if let Some(d) = duration.filter(|d| !(d.is_finite() && *d > 0.0)) {
                bail!("--duration {d}: must be a positive number of seconds");
            }
            let summary = run::run(&params, options)?;
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                let c = &summary.companion;
                println!(
                    "{:.0} s: {} estimates sent, {} odometry steps, {} experiences, {} loop closures, {} resets, autopilot lost {} / regained {} / rebooted {}, {} bad frames",
                    summary.duration_s,
                    c.estimates,
                    c.steps,
                    summary.experiences,
                    c.loop_closures,
                    c.resets,
                    c.autopilot_lost,
                    c.autopilot_regained,
                    c.autopilot_reboots,
                    summary.bad_frames
                );
            }
            Ok(())
        }
        Command::Replay { tlog, params, trajectory, dead_reckoning, frames, realtime, send, mcap, autopilot, json } => {
            let params = load_params(params.as_deref())?;
            // SIGINT/SIGTERM end the replay as at the end of the log, so the dive log is finished.
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let options = ReplayOptions {
                realtime,
                frames,
                companion: CompanionOptions { autopilot: parse_autopilot(&autopilot)?, ..Default::default() },
                stop: Some(stop.clone()),
            };
            let log = match &mcap {
                Some(path) => {
                    Some(DiveLog::create(path, &params.log).with_context(|| format!("creating {}", path.display()))?)
                }
                None => None,
            };
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()
                .context("starting the async runtime")?;
            runtime.spawn(async move {
                run::shutdown_signal().await;
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
            });
            let link = match send {
                Some(addr) => {
                    let addr = LinkAddr::parse(&addr)?;
                    Some(runtime.block_on(Link::open(&addr, Clock::new())).with_context(|| format!("opening {addr}"))?)
                }
                None => None,
            };
            let mut outputs = ReplayOutputs::new(link, log, None);
            let (summary, output) = replay::replay(&tlog, &params, &options, &mut outputs)?;
            if let Some(link) = &outputs.send {
                runtime.block_on(link.flush(std::time::Duration::from_secs(2)));
            }
            if let Some(path) = &trajectory {
                replay::write_tum(path, &output.published)?;
            }
            if let Some(path) = &dead_reckoning {
                replay::write_tum(path, &output.dead_reckoning)?;
            }
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                println!(
                    "{}: {:.0} s of log, {} odometry steps, {} estimates, {} experiences, {} loop closures, {} resets, {} corrupt records, {:.0}× real time",
                    tlog.display(),
                    summary.duration_s,
                    summary.steps,
                    summary.estimates,
                    summary.experiences,
                    summary.loop_closures,
                    summary.resets,
                    summary.corrupt_records,
                    summary.real_time_factor
                );
                if summary.frames > 0 {
                    println!(
                        "  camera: {} frames, {} looked at ({:.1} ms each), {} templates, {} recognised, {} bad",
                        summary.frames,
                        summary.frames_processed,
                        summary.vision_ms_per_frame,
                        summary.templates,
                        summary.views_recognised,
                        summary.frames_bad
                    );
                }
                for (name, n) in &summary.messages {
                    println!("  {name:<24} {n}");
                }
                for (reason, n) in &summary.rejected_inputs {
                    println!("  refused: {reason:<24} {n}");
                }
            }
            Ok(())
        }
        Command::Eval { truth, estimate, plot, max_dt, segment, json } => {
            if !(max_dt.is_finite() && max_dt > 0.0 && segment.is_finite() && segment > 0.0) {
                bail!("--max-dt and --segment must be positive");
            }
            let truth_poses = eval::read_tum(&truth)?;
            let mut results = Vec::new();
            let mut estimates = Vec::new();
            for path in &estimate {
                let poses = eval::read_tum(path)?;
                let name = path.file_stem().map_or_else(|| path.display().to_string(), |s| s.to_string_lossy().into());
                results.push(eval::evaluate(&name, &truth_poses, &poses, max_dt, segment)?);
                estimates.push(poses);
            }
            if let Some(png) = &plot {
                let positions = |p: &[eval::TimedPose]| p.iter().map(|(t, x)| (*t, x.translation.vector)).collect();
                let mut tracks =
                    vec![hippo3d::app::plot::Track { name: "truth", positions: positions(&truth_poses), error: &[] }];
                for (r, poses) in results.iter().zip(&estimates) {
                    tracks.push(hippo3d::app::plot::Track {
                        name: &r.name,
                        positions: positions(poses),
                        error: &r.error_over_time,
                    });
                }
                let title = results
                    .iter()
                    .map(|r| format!("{} ATE {:.2} m", r.name, r.ate_rmse_m))
                    .collect::<Vec<_>>()
                    .join(", ");
                hippo3d::app::plot::trajectories(png, &title, &tracks)
                    .with_context(|| format!("writing {}", png.display()))?;
            }
            if json {
                println!("{}", serde_json::to_string(&results)?);
            } else {
                println!(
                    "{:<20} {:>6} {:>10} {:>12} {:>10} {:>7} {:>10} {:>9}",
                    "estimate", "poses", "ATE m", "ATE SE3 m", "RPE m", "RPE %", "final m", "path m"
                );
                for r in &results {
                    println!(
                        "{:<20} {:>6} {:>10.3} {:>12.3} {:>10.3} {:>7.2} {:>10.3} {:>9.1}",
                        r.name,
                        r.poses,
                        r.ate_rmse_m,
                        r.ate_aligned_rmse_m,
                        r.rpe_rmse_m,
                        r.rpe_percent,
                        r.final_error_m,
                        r.path_length_m
                    );
                }
            }
            Ok(())
        }
        Command::Demo { scenario, out, params, json } => {
            let params = load_params(params.as_deref())?;
            let r = hippo3d::app::demo::run(&params, &scenario, &out)?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
                return Ok(());
            }
            let rtf = r.replay.real_time_factor;
            println!();
            println!(
                "{:<16} {:>8} {:>11} {:>9} {:>7} {:>14} {:>12}",
                "", "ATE m", "ATE SE3 m", "final m", "RPE %", "loop closures", "× real time"
            );
            let (d, h) = (&r.dead_reckoning, &r.hippo3d);
            println!(
                "{:<16} {:>8.2} {:>11.2} {:>9.2} {:>7.2} {:>14} {:>12}",
                "dead reckoning", d.ate_rmse_m, d.ate_aligned_rmse_m, d.final_error_m, d.rpe_percent, "-", "-"
            );
            println!(
                "{:<16} {:>8.2} {:>11.2} {:>9.2} {:>7.2} {:>14} {:>12.0}",
                "Hippo 3D",
                h.ate_rmse_m,
                h.ate_aligned_rmse_m,
                h.final_error_m,
                h.rpe_percent,
                r.replay.loop_closures,
                rtf
            );
            println!();
            println!(
                "{:.0} s dive, {:.0} m; Hippo 3D ATE = {:.2} × dead reckoning; {} camera views, {} templates, {} recognised",
                r.replay.duration_s, h.path_length_m, r.ate_ratio, r.replay.frames_processed, r.replay.templates, r.replay.views_recognised
            );
            println!(
                "plot: {}   trajectories: {}/hippo3d.tum, {}/dead_reckoning.tum",
                r.plot.display(),
                out.display(),
                out.display()
            );
            println!(
                "open the dive in Foxglove: foxglove-studio {}   (or https://app.foxglove.dev → Open local file)",
                r.mcap.display()
            );
            Ok(())
        }
        Command::Map { file, export, trajectory, json } => {
            let summary = map_summary::summarise(&file)?;
            if let Some(path) = &export {
                std::fs::write(path, serde_json::to_string_pretty(&summary.map)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if let Some(path) = &trajectory {
                replay::write_tum(path, &summary.trajectory)?;
            }
            if json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                println!(
                    "{}: {:.0} s{}, {} experiences, {} links, {} loop closures",
                    file.display(),
                    summary.duration_s,
                    if summary.finished { "" } else { " (not finished: read up to its last whole chunk)" },
                    summary.experiences,
                    summary.links,
                    summary.loop_closures
                );
                for (topic, t) in &summary.topics {
                    println!("  {topic:<26} {:<26} {:>7}", t.schema, t.messages);
                }
            }
            Ok(())
        }
        Command::Vocab {
            vocab:
                Vocab::Train {
                    frames,
                    words,
                    out,
                    detector,
                    params,
                    max_images,
                    per_image,
                    max_descriptors,
                    iterations,
                    seed,
                },
        } => {
            let mut params = load_params(params.as_deref())?;
            if let Some(d) = detector {
                params.vision.detector = parse_detector(&d)?;
            }
            if words < 2 {
                bail!("--words {words}: at least 2");
            }
            let options = TrainOptions {
                words,
                per_image,
                max_descriptors,
                iterations,
                seed,
                trained_on: frames.iter().map(|f| f.display().to_string()).collect(),
            };
            let started = std::time::Instant::now();
            let vocabulary = vision_tools::train(&params.vision, &frames, &options, max_images, &out)?;
            println!(
                "{}: {} words ({}), {:.0} s",
                out.display(),
                vocabulary.len(),
                vocabulary.detector().name(),
                started.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Command::Bench {
            bench: Bench::PlaceRecognition { dive, detector, params, vocabulary, metres, degrees, min_age_s, json },
        } => {
            let mut params = load_params(params.as_deref())?;
            if let Some(d) = detector {
                params.vision.detector = parse_detector(&d)?;
            }
            if let Some(v) = vocabulary {
                params.vision.vocabulary = v.display().to_string();
            }
            let result = vision_tools::place_recognition(&params.vision, &dive, metres, degrees, min_age_s)?;
            if json {
                println!("{}", serde_json::to_string(&result)?);
            } else {
                println!(
                    "{}: {} frames, {} views, {:.0} features/view, {:.1} ms/view for features + histogram",
                    result.detector, result.frames, result.views, result.mean_features, result.features_ms
                );
                println!(
                    "{:>9} {:>9} {:>7} {:>6} {:>6} {:>8} {:>9}",
                    "threshold", "precision", "recall", "right", "wrong", "revisits", "templates"
                );
                for p in std::iter::once(&result.at_threshold).chain(&result.sweep) {
                    println!(
                        "{:>9.2} {:>9.3} {:>7.3} {:>6} {:>6} {:>8} {:>9}",
                        p.threshold, p.precision, p.recall, p.true_matches, p.false_matches, p.revisits, p.templates
                    );
                }
            }
            Ok(())
        }
        Command::Bench { bench: Bench::CaseStudyOne { seeds, wrong_template_rate, params, json, plot } } => {
            bench_case_study_one(&seeds, wrong_template_rate, &params, json, plot)
        }
    }
}

fn load_params(path: Option<&std::path::Path>) -> Result<ProgramParams> {
    match path {
        Some(p) => ProgramParams::load(p),
        None => Ok(ProgramParams::default()),
    }
}

fn parse_autopilot(text: &str) -> Result<AutopilotChoice> {
    Ok(match text {
        "auto" => AutopilotChoice::Auto,
        "ardupilot" | "ardusub" => AutopilotChoice::ArduPilot,
        "px4" => AutopilotChoice::Px4,
        other => bail!("--autopilot {other}: expected auto, ardupilot or px4"),
    })
}

fn parse_detector(text: &str) -> Result<Detector> {
    Ok(match text {
        "sift" => Detector::Sift,
        "orb" => Detector::Orb,
        other => bail!("--detector {other}: expected sift or orb"),
    })
}

fn parse_dvl(text: &str) -> Result<(DvlSource, Option<String>)> {
    if text == "mavlink" {
        return Ok((DvlSource::Mavlink, None));
    }
    match text.strip_prefix("wl:") {
        Some(addr) if addr.rsplit_once(':').is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok()) => {
            Ok((DvlSource::Direct, Some(addr.to_string())))
        }
        _ => bail!("--dvl {text}: expected `mavlink` or `wl:HOST:PORT` (Water Linked TCP JSON, port 16171)"),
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
