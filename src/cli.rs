//! The command line's definitions (clap) and the parsing of argument values. No behaviour: `main.rs` dispatches
//! each command to the module that does it.

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::{Args, Parser, Subcommand};

use hippo3d::companion::{AutopilotChoice, DvlSource};
use hippo3d::config::ProgramParams;
use hippo3d::vision::Detector;

#[derive(Parser)]
#[command(name = "hippo3d", version, about = "GPS-free navigation for underwater vehicles (Hippo 3D SLAM)")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run on the vehicle: read the autopilot's link, run Hippo 3D, send VISION_POSITION_ESTIMATE (until
    /// SIGINT/SIGTERM).
    Run(RunArgs),
    /// Replay a recorded dive (.tlog) through the same pipeline as `run`, with log time as the clock, as fast as
    /// possible.
    Replay(ReplayArgs),
    /// Trajectory errors against the truth: ATE (unaligned and SE(3)-aligned), RPE per 10 m, final error.
    Eval(EvalArgs),
    /// A simulated dive end to end: generate it (or reuse it), replay it through the whole pipeline (vision
    /// included), write dive.mcap, demo.png and the trajectories, and compare dead reckoning with Hippo 3D.
    Demo(DemoArgs),
    /// Summarise a dive log (MCAP): duration, topics and counts, experiences, links, loop closures; export the
    /// final map and the published trajectory.
    Map(MapArgs),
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
pub enum Vocab {
    /// Train a vocabulary: k-means (k-means++ seeding, fixed seed) over descriptors sampled from recorded frames.
    Train(VocabTrainArgs),
}

#[derive(Subcommand)]
pub enum Bench {
    /// Place recognition on a recorded dive's frames against its truth: precision and recall of "matched an
    /// earlier template of the same place" (within --metres and --degrees of a view at least --min-age-s older).
    PlaceRecognition(PlaceRecognitionArgs),
    /// The paper's Case Study One: template-id views with wrong templates, noisy odometry, known truth.
    CaseStudyOne(CaseStudyOneArgs),
    /// A long generated dive replayed as on the vehicle: resident memory, SLAM step time (median, p99), map size
    /// and the correction's cost at each simulated hour.
    Soak(SoakArgs),
    /// Simulated dives (quay, reef, sand, pipeline) generated or reused, replayed with their frames and scored
    /// against the truth: ATE vs dead reckoning, closures and false closures, recovery after each lock loss.
    Dives(DivesArgs),
    /// Maps that outlive a dive: per site, dive 1 with --map-out, then dive 2 (another path, another start) with
    /// --map-in and without; dive 2's ATE in the site frame, the path until it is found on the map, false fixes,
    /// the map's size and load time.
    MultiDive(MultiDiveArgs),
}

/// `bench multi-dive`.
#[derive(Args)]
pub struct MultiDiveArgs {
    /// Dive 1's seed (its world's too); dive 2 has this + 500 (default: development seed 1; --held-out: 201).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run a held-out seed (README), on which no parameter was chosen.
    #[arg(long)]
    pub held_out: bool,
    /// Sites, comma-separated (default: pipeline-dives, reef, quay).
    #[arg(long, default_value = "")]
    pub scenarios: String,
    /// Where the generated dives are kept (and reused).
    #[arg(long, default_value = "dives/bench")]
    pub dives: PathBuf,
    /// Parameter file (default: the built-in defaults).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `bench dives`.
#[derive(Args)]
pub struct DivesArgs {
    /// Seeds: N, A-B or a,b,c (default: the development seeds 1-4; with --held-out, 201-210, the clean held-out
    /// range; 101-110, looked into since, with --seeds).
    #[arg(long)]
    pub seeds: Option<String>,
    /// Run the held-out seeds (README: 101-110 and 201-210), on which no parameter was chosen.
    #[arg(long)]
    pub held_out: bool,
    /// Scenarios of sitl/scenarios/, comma-separated.
    #[arg(long, default_value = "quay,reef,sand,pipeline-dives")]
    pub scenarios: String,
    /// Where the generated dives are kept (and reused).
    #[arg(long, default_value = "dives/bench")]
    pub dives: PathBuf,
    /// Parameter file (default: the built-in defaults).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Print `runs` and `summary` as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `bench soak`.
#[derive(Args)]
pub struct SoakArgs {
    /// Hours of dive.
    #[arg(long, default_value_t = 4.0)]
    pub hours: f64,
    /// The scenario (its laps are set to fill the hours).
    #[arg(long, default_value = "sitl/scenarios/soak.toml")]
    pub scenario: PathBuf,
    /// Where the generated dive is kept (and reused).
    #[arg(long, default_value = "dives/soak")]
    pub dive: PathBuf,
    /// Parameter file (default: the built-in defaults).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Print the result as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Run on the vehicle: read the autopilot's link, run Hippo 3D, send VISION_POSITION_ESTIMATE (until
#[derive(Args)]
pub struct RunArgs {
    /// The autopilot link: udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT, tcpin:HOST:PORT or
    /// serial:/dev/ttyACM0:115200. On BlueOS use a dedicated endpoint, e.g. tcpout:127.0.0.1:5777.
    #[arg(long)]
    pub link: String,
    /// Parameter file (default: the built-in defaults, as params/default.toml).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// The camera: /dev/video0 or an index, a video file, an rtsp:// URL, a GStreamer pipeline `gst:… !
    /// appsink` (the BlueROV2's stream: `gst:udpsrc port=5600 ! application/x-rtp,payload=96 ! rtph264depay !
    /// avdec_h264 ! videoconvert ! appsink`), or dir:PATH (new images named <UNIX µs>.jpg). Without it the
    /// SLAM runs on odometry alone.
    #[arg(long)]
    pub camera: Option<String>,
    /// Set the EKF origin: LAT,LON,ALT (degrees, degrees, metres). Without it the origin is left alone.
    #[arg(long)]
    pub origin: Option<String>,
    /// Where DVL velocities come from: `mavlink` (VISION_POSITION_DELTA) or `wl:HOST:PORT` (a Water Linked
    /// DVL's TCP JSON, port 16171).
    #[arg(long, default_value = "mavlink")]
    pub dvl: String,
    /// ardupilot, px4, or auto (from the autopilot's HEARTBEAT).
    #[arg(long, default_value = "auto")]
    pub autopilot: String,
    /// Also send ODOMETRY (331) (overrides companion.send_odometry).
    #[arg(long)]
    pub odometry: bool,
    /// Write the dive log (MCAP, for Foxglove) here; SIGINT/SIGTERM finish it.
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// Serve the dive log's topics live to the Foxglove app on HOST:PORT (WebSocket), e.g. the companion's tether
    /// address 192.168.2.2:8765. Off by default; a slow viewer loses messages, the navigation never waits.
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// MAVLink 2 signing: the key shared with the autopilot, in a file (64 hex digits, or a passphrase whose SHA-256
    /// is the key, as MAVProxy and QGroundControl make it). Unsigned and badly signed frames are then refused (and
    /// counted), and everything sent is signed.
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// Maps from earlier dives.
    #[command(flatten)]
    pub maps: MapFileArgs,
    /// Stop by itself after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print the end-of-session summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Replay a recorded dive (.tlog) through the same pipeline as `run`, with log time as the clock, as fast as
#[derive(Args)]
pub struct ReplayArgs {
    /// The .tlog (8-byte big-endian UNIX µs + one MAVLink frame per record).
    pub tlog: PathBuf,
    /// Parameter file (default: the built-in defaults, as params/default.toml).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Write the published trajectory (the estimates sent) here (TUM format).
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// Write the dead-reckoning trajectory here (TUM format).
    #[arg(long)]
    pub dead_reckoning: Option<PathBuf>,
    /// Camera frames (images named <UNIX µs>.jpg on the log's clock), paired with the log by time.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Pace the replay to the log's real time (same estimates as the fast mode).
    #[arg(long)]
    pub realtime: bool,
    /// Send the estimates (and heartbeats) to this link, e.g. udpout:127.0.0.1:14550.
    #[arg(long)]
    pub send: Option<String>,
    /// Write the dive log (MCAP, for Foxglove) here.
    #[arg(long)]
    pub mcap: Option<PathBuf>,
    /// Serve the dive log's topics live to the Foxglove app on HOST:PORT (WebSocket); with --realtime, as the dive
    /// went.
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// ardupilot, px4, or auto: whose covariance encoding to use.
    #[arg(long, default_value = "auto")]
    pub autopilot: String,
    /// Maps from earlier dives.
    #[command(flatten)]
    pub maps: MapFileArgs,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Maps that outlive a dive (`run` and `replay`).
#[derive(Args, Debug, Clone, Default)]
pub struct MapFileArgs {
    /// Start from this map of the site (written by --map-out on an earlier dive): the vehicle may start anywhere
    /// on it and is found by the views of mapped places ([map] publish_before_fix says what is sent until then).
    #[arg(long, value_name = "FILE")]
    pub map_in: Option<PathBuf>,
    /// Write the map at the end of the session, and on SIGINT/SIGTERM (the loaded map grown by this dive).
    #[arg(long, value_name = "FILE")]
    pub map_out: Option<PathBuf>,
    /// Stop with an error when the --map-in map cannot be used (otherwise: a warning, and an empty map).
    #[arg(long, requires = "map_in")]
    pub require_map: bool,
}

impl MapFileArgs {
    /// The drivers' map options.
    pub fn options(&self) -> hippo3d::replay::MapOptions {
        hippo3d::replay::MapOptions {
            map_in: self.map_in.clone(),
            map_out: self.map_out.clone(),
            require_map: self.require_map,
        }
    }
}

/// Trajectory errors against the truth: ATE (unaligned and SE(3)-aligned), RPE per 10 m, final error.
#[derive(Args)]
pub struct EvalArgs {
    /// The true trajectory (TUM).
    #[arg(long)]
    pub truth: PathBuf,
    /// An estimated trajectory (TUM); repeat for more.
    #[arg(long, required = true)]
    pub estimate: Vec<PathBuf>,
    /// Write a PNG: plan view, depth over time, error over time.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Association window, seconds.
    #[arg(long, default_value_t = 0.05)]
    pub max_dt: f64,
    /// RPE segment length, metres.
    #[arg(long, default_value_t = 10.0)]
    pub segment: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// A simulated dive end to end: generate it (or reuse it), replay it through the whole pipeline (vision
#[derive(Args)]
pub struct DemoArgs {
    /// The scenario.
    #[arg(long, default_value = "sitl/scenarios/pipeline.toml")]
    pub scenario: PathBuf,
    /// The output directory.
    #[arg(long, default_value = "demo")]
    pub out: PathBuf,
    /// Parameter file.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Summarise a dive log (MCAP): duration, topics and counts, experiences, links, loop closures; export the
#[derive(Args)]
pub struct MapArgs {
    /// A dive log (.mcap) or a map file (--map-out).
    pub file: PathBuf,
    /// Write the final experience map here (JSON: experiences, odometry and loop-closure links).
    #[arg(long)]
    pub export: Option<PathBuf>,
    /// Write the published trajectory here (TUM).
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Train a vocabulary: k-means (k-means++ seeding, fixed seed) over descriptors sampled from recorded frames.
#[derive(Args)]
pub struct VocabTrainArgs {
    /// A directory of frames named <UNIX µs>.jpg (repeat for more).
    #[arg(long, required = true)]
    pub frames: Vec<PathBuf>,
    /// Words (k).
    #[arg(long, default_value_t = 1000)]
    pub words: usize,
    /// The vocabulary file to write.
    #[arg(short, long)]
    pub out: PathBuf,
    /// sift or orb (default: vision.detector of the parameters).
    #[arg(long)]
    pub detector: Option<String>,
    /// Parameter file (its [vision] section: detector, features, preprocessing).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Images used at most (evenly spaced over all frames).
    #[arg(long, default_value_t = 600)]
    pub max_images: usize,
    /// Descriptors sampled per image at most.
    #[arg(long, default_value_t = 150)]
    pub per_image: usize,
    /// Descriptors clustered at most.
    #[arg(long, default_value_t = 60_000)]
    pub max_descriptors: usize,
    /// k-means iterations.
    #[arg(long, default_value_t = 25)]
    pub iterations: u32,
    /// Seed of the sampling and of k-means++.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Place recognition on a recorded dive's frames against its truth: precision and recall of "matched an
#[derive(Args)]
pub struct PlaceRecognitionArgs {
    /// The dive directory (frames/, truth.tum), as `hippo3d-sitl generate` writes it.
    pub dive: PathBuf,
    /// sift or orb (default: vision.detector of the parameters).
    #[arg(long)]
    pub detector: Option<String>,
    /// Parameter file.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Vocabulary file (default: vision.vocabulary, or params/vocabulary-<detector>.json).
    #[arg(long)]
    pub vocabulary: Option<PathBuf>,
    /// Same place: within this distance, metres …
    #[arg(long, default_value_t = 2.0)]
    pub metres: f64,
    /// … and this heading difference, degrees …
    #[arg(long, default_value_t = 30.0)]
    pub degrees: f64,
    /// … of a view at least this much older, seconds (nearer views are the same pass).
    #[arg(long, default_value_t = 30.0)]
    pub min_age_s: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// The paper's Case Study One: template-id views with wrong templates, noisy odometry, known truth.
#[derive(Args)]
pub struct CaseStudyOneArgs {
    /// Seeds: N (1..=N), A-B, or a,b,c (default: the development seeds 1-10, or with --held-out 11-40).
    #[arg(long)]
    pub seeds: Option<String>,
    /// Run the held-out seeds 11-40 (README); other seeds are refused with it, and these without it.
    #[arg(long)]
    pub held_out: bool,
    /// Probability R that a view is replaced by a wrong template.
    #[arg(long, default_value_t = 0.2)]
    pub wrong_template_rate: f64,
    /// Variants: all, or a list of paper (the file), gyro-bias, per-visit, uniform, perfect.
    #[arg(long, default_value = "paper")]
    pub variants: String,
    /// The benchmark's parameter file ([scenario] and [slam]).
    #[arg(long, default_value = "params/case-study-one.toml")]
    pub params: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write a PNG like the paper's Fig. 6 (of the first seed).
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

pub fn load_params(path: Option<&std::path::Path>) -> Result<ProgramParams> {
    match path {
        Some(p) => ProgramParams::load(p),
        None => Ok(ProgramParams::default()),
    }
}

pub fn parse_autopilot(text: &str) -> Result<AutopilotChoice> {
    Ok(match text {
        "auto" => AutopilotChoice::Auto,
        "ardupilot" | "ardusub" => AutopilotChoice::ArduPilot,
        "px4" => AutopilotChoice::Px4,
        other => bail!("--autopilot {other}: expected auto, ardupilot or px4"),
    })
}

pub fn parse_detector(text: &str) -> Result<Detector> {
    Ok(match text {
        "sift" => Detector::Sift,
        "orb" => Detector::Orb,
        other => bail!("--detector {other}: expected sift or orb"),
    })
}

pub fn parse_dvl(text: &str) -> Result<(DvlSource, Option<String>)> {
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
