//! The dive log and the live view: the dive's topics through the Foxglove SDK, to an MCAP file (`--mcap`) and/or
//! a WebSocket server (`--foxglove`, [`crate::io::foxglove_live`]). Foxglove types go through the SDK's typed
//! schemas (protobuf); our own topics have explicit protobuf schemas ([`hippo3d_msgs`]). Log time = data time
//! (UNIX ns, never decreasing on a topic). Chunks are zstd-compressed and closed every `flush_period_s` of data, so
//! a killed process leaves a file readable up to its last chunk; `finish` writes the summary.
//!
//! Topics: `/tf` (`world` ENU → `ned`, `ned` → `base_link`), `/hippo3d/pose`, `/hippo3d/trajectory` and
//! `/hippo3d/dead_reckoning` (line strips), `/hippo3d/experience_map` (spheres, odometry links, loop-closure
//! links), `/hippo3d/pose_cells` (the x–y activity at the decoded z and yaw), `/hippo3d/status`, `/hippo3d/view`,
//! `/camera/image` (scaled down and re-encoded), `/mavlink/in`, `/mavlink/out` (frames with a decoded summary, in
//! one batch per flush), `/hippo3d/events`.
//!
//! The map and the trajectories grow without being republished whole: an increment (new experiences and links, the
//! trajectory's new segment) is a new scene entity that Foxglove adds to what the topic shows. A full snapshot
//! (deleting the topic's entities, then the whole map or line) follows each loop closure and correction, and comes
//! otherwise at most every `snapshot_period_s` or a quarter of the dive so far, whichever is longer, so that the
//! snapshots' total size grows linearly with the dive. A live client gets a snapshot when it subscribes.
//!
//! It takes plain records ([`Produced`]: frames, estimates, SLAM steps, events) and the core's state, never the
//! companion's types.

pub mod hippo3d_msgs;
pub mod scene;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::Arc;

use foxglove::messages::{CompressedImage, FrameTransforms, Log, PoseInFrame, RawImage, SceneUpdate};
use foxglove::{Channel, Context, Encode, McapWriterHandle, PartialMetadata, SinkId};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;
use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::core::{Hippo3d, MapEvent, StepOutput};
use crate::io::foxglove_live::{LiveError, LiveView};
use crate::vision::frontend::ViewObservation;
use hippo3d_msgs::{Candidate, MavlinkFrame, MavlinkFrames, Status, View};

/// How important a logged event is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    /// Routine.
    Info,
    /// Something is wrong or degraded.
    Warning,
}

/// An event for `/hippo3d/events`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogEvent<'a> {
    /// When, µs on the inputs' clock.
    pub t_us: u64,
    /// How important.
    pub level: LogLevel,
    /// What happened.
    pub text: &'a str,
}

/// An estimate sent to the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateRecord {
    /// The time the estimate refers to, µs on the inputs' clock.
    pub t_us: u64,
    /// The pose sent: map (NED) from body (FRD).
    pub map_from_body: Isometry3<f64>,
}

/// What the product produced up to a time, as plain records: the frames sent, the estimates, the SLAM steps and
/// the events.
#[derive(Debug, Clone, Default)]
pub struct Produced<'a> {
    /// Frames sent (header and message).
    pub messages: &'a [(MavHeader, MavMessage)],
    /// Estimates sent.
    pub estimates: Vec<EstimateRecord>,
    /// SLAM step outputs.
    pub steps: &'a [StepOutput],
    /// Notable events.
    pub events: Vec<LogEvent<'a>>,
}

/// The log cannot be written, or the live view cannot start.
#[derive(Debug, Error)]
pub enum LogError {
    /// The file.
    #[error("{path}: {source}")]
    Io {
        /// Which.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The SDK's MCAP writer.
    #[error("MCAP: {0}")]
    Mcap(#[from] foxglove::FoxgloveError),
    /// The live view.
    #[error(transparent)]
    Live(#[from] LiveError),
    /// A camera image that could not be encoded for the log.
    #[error("camera image for the dive log: {0}")]
    Image(#[from] crate::vision::VisionError),
}

/// Log settings (`[log]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogParams {
    /// Every this many looked-at camera frames one goes to `/camera/image` …
    pub camera_every: usize,
    /// … scaled down to at most this wide, pixels (0: as it came) …
    pub camera_width_px: u32,
    /// … as a JPEG of this quality, 1–100.
    pub camera_jpeg_quality: u8,
    /// `/hippo3d/trajectory` and `/hippo3d/dead_reckoning` get their new segment this often, seconds (data time) …
    pub trajectory_period_s: f64,
    /// … holding one position per this many seconds.
    pub trajectory_spacing_s: f64,
    /// The experience map's new experiences and links are published at most this often, seconds.
    pub map_period_s: f64,
    /// A full snapshot of the map and the trajectories at least this often, seconds (or a quarter of the dive so
    /// far, whichever is longer); and after every loop closure.
    pub snapshot_period_s: f64,
    /// The pose-cell image is published this often, seconds.
    pub pose_cells_period_s: f64,
    /// `/hippo3d/status` is published this often, seconds.
    pub status_period_s: f64,
    /// The DVL counts as lost after this long without an odometry step, seconds (`/hippo3d/status`).
    pub odometry_timeout_s: f64,
    /// A chunk is closed (and written out) at least this often, seconds of data time.
    pub flush_period_s: f64,
    /// Log the MAVLink messages in and out (`/mavlink/in`, `/mavlink/out`).
    pub mavlink: bool,
}

impl Default for LogParams {
    fn default() -> Self {
        Self {
            camera_every: 5,
            camera_width_px: 320,
            camera_jpeg_quality: 75,
            trajectory_period_s: 10.0,
            trajectory_spacing_s: 1.0,
            map_period_s: 5.0,
            snapshot_period_s: 60.0,
            pose_cells_period_s: 1.0,
            status_period_s: 0.5,
            odometry_timeout_s: 1.0,
            flush_period_s: 1.0,
            mavlink: true,
        }
    }
}

impl LogParams {
    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), crate::core::ParamsError> {
        use crate::core::params::{check, positive};
        positive("log.trajectory_period_s", self.trajectory_period_s)?;
        positive("log.trajectory_spacing_s", self.trajectory_spacing_s)?;
        positive("log.map_period_s", self.map_period_s)?;
        positive("log.snapshot_period_s", self.snapshot_period_s)?;
        positive("log.pose_cells_period_s", self.pose_cells_period_s)?;
        positive("log.status_period_s", self.status_period_s)?;
        positive("log.odometry_timeout_s", self.odometry_timeout_s)?;
        positive("log.flush_period_s", self.flush_period_s)?;
        let q = self.camera_jpeg_quality;
        check("log.camera_jpeg_quality", f64::from(q), (1..=100).contains(&q), "must be 1–100")?;
        check("log.camera_every", self.camera_every as f64, self.camera_every >= 1, "must be at least 1")
    }
}

/// Topic, schema name.
const TOPICS: [(&str, &str); 12] = [
    ("/tf", "foxglove.FrameTransforms"),
    ("/hippo3d/pose", "foxglove.PoseInFrame"),
    ("/hippo3d/trajectory", "foxglove.SceneUpdate"),
    ("/hippo3d/dead_reckoning", "foxglove.SceneUpdate"),
    ("/hippo3d/experience_map", "foxglove.SceneUpdate"),
    ("/hippo3d/pose_cells", "foxglove.RawImage"),
    ("/hippo3d/status", "hippo3d.Status"),
    ("/hippo3d/view", "hippo3d.View"),
    ("/camera/image", "foxglove.CompressedImage"),
    ("/mavlink/in", "hippo3d.MavlinkFrames"),
    ("/mavlink/out", "hippo3d.MavlinkFrames"),
    ("/hippo3d/events", "foxglove.Log"),
];

/// The topics a dive log has, with their schema names.
pub fn topics() -> &'static [(&'static str, &'static str)] {
    &TOPICS
}

/// One topic: its typed channel, the last log time written on it and its message count.
struct Topic<T: Encode> {
    channel: Channel<T>,
    name: &'static str,
    last_log_ns: u64,
    count: usize,
}

impl<T: Encode> Topic<T> {
    fn new(context: &Arc<Context>, name: &'static str) -> Self {
        Self { channel: context.channel_builder(name).build::<T>(), name, last_log_ns: 0, count: 0 }
    }

    /// Whether anything listens (a file, or a live client subscribed).
    fn wanted(&self) -> bool {
        self.channel.has_sinks()
    }

    /// Logs `message` at data time `t_us`; the log time never goes backwards on a topic.
    fn log(&mut self, t_us: u64, message: &T) {
        self.log_counting(t_us, message, 1);
    }

    /// Logs `message`, which holds `items` records (a batch of frames), counting them.
    fn log_counting(&mut self, t_us: u64, message: &T, items: usize) {
        let log_time = t_us.saturating_mul(1000).max(self.last_log_ns);
        self.last_log_ns = log_time;
        self.channel.log_with_time(message, log_time);
        self.count += items;
    }

    /// Logs `message` to one live client only (a snapshot for a new subscriber).
    fn log_to(&self, sink: SinkId, t_us: u64, message: &T) {
        let log_time = t_us.saturating_mul(1000).max(self.last_log_ns);
        self.channel.log_with_meta_to_sink(message, PartialMetadata::with_log_time(log_time), Some(sink));
    }
}

/// Every topic's channel.
struct Topics {
    tf: Topic<FrameTransforms>,
    pose: Topic<PoseInFrame>,
    trajectory: Topic<SceneUpdate>,
    dead_reckoning: Topic<SceneUpdate>,
    map: Topic<SceneUpdate>,
    pose_cells: Topic<RawImage>,
    status: Topic<Status>,
    view: Topic<View>,
    camera: Topic<CompressedImage>,
    mavlink_in: Topic<MavlinkFrames>,
    mavlink_out: Topic<MavlinkFrames>,
    events: Topic<Log>,
}

/// MAVLink frames waiting for their batch (logged at each flush).
#[derive(Default)]
struct Batch {
    frames: Vec<MavlinkFrame>,
}

impl Batch {
    /// Logs the frames gathered as one message at the first one's time, and starts a new batch.
    fn log_to(&mut self, topic: &mut Topic<MavlinkFrames>) {
        if let Some(first) = self.frames.first() {
            let t_us = first.timestamp_us;
            let n = self.frames.len();
            topic.log_counting(t_us, &MavlinkFrames { frames: std::mem::take(&mut self.frames) }, n);
        }
    }
}

impl Topics {
    fn new(context: &Arc<Context>) -> Self {
        Self {
            tf: Topic::new(context, "/tf"),
            pose: Topic::new(context, "/hippo3d/pose"),
            trajectory: Topic::new(context, "/hippo3d/trajectory"),
            dead_reckoning: Topic::new(context, "/hippo3d/dead_reckoning"),
            map: Topic::new(context, "/hippo3d/experience_map"),
            pose_cells: Topic::new(context, "/hippo3d/pose_cells"),
            status: Topic::new(context, "/hippo3d/status"),
            view: Topic::new(context, "/hippo3d/view"),
            camera: Topic::new(context, "/camera/image"),
            mavlink_in: Topic::new(context, "/mavlink/in"),
            mavlink_out: Topic::new(context, "/mavlink/out"),
            events: Topic::new(context, "/hippo3d/events"),
        }
    }

    fn counts(&self) -> BTreeMap<&'static str, usize> {
        let t = self;
        [
            (t.tf.name, t.tf.count),
            (t.pose.name, t.pose.count),
            (t.trajectory.name, t.trajectory.count),
            (t.dead_reckoning.name, t.dead_reckoning.count),
            (t.map.name, t.map.count),
            (t.pose_cells.name, t.pose_cells.count),
            (t.status.name, t.status.count),
            (t.view.name, t.view.count),
            (t.camera.name, t.camera.count),
            (t.mavlink_in.name, t.mavlink_in.count),
            (t.mavlink_out.name, t.mavlink_out.count),
            (t.events.name, t.events.count),
        ]
        .into_iter()
        .collect()
    }
}

fn us(seconds: f64) -> u64 {
    (seconds * 1e6).round() as u64
}

/// When the next full snapshot is due after one at `last_us`: `period_s` later, or a quarter of the time since
/// `start_us`, whichever is longer.
fn snapshot_due(t_us: u64, last_us: u64, start_us: u64, period_s: f64) -> bool {
    let spacing = us(period_s).max(last_us.saturating_sub(start_us) / 4);
    t_us >= last_us.saturating_add(spacing)
}

/// A trajectory published as line segments, with a full snapshot now and then.
struct Track {
    positions: Vec<Vector3<f64>>,
    last_t_us: Option<u64>,
    /// Positions already published (the next segment starts with the last of them).
    published: usize,
    segments: u64,
    last_snapshot_us: Option<u64>,
    rgba: [f64; 4],
}

impl Track {
    fn new(rgba: [f64; 4]) -> Self {
        Self { positions: Vec::new(), last_t_us: None, published: 0, segments: 0, last_snapshot_us: None, rgba }
    }

    fn push(&mut self, t_us: u64, position: Vector3<f64>, spacing_us: u64) {
        if self.last_t_us.is_none_or(|t| t_us >= t + spacing_us) {
            self.last_t_us = Some(t_us);
            self.positions.push(position);
        }
    }

    fn snapshot(&self, t_us: u64) -> SceneUpdate {
        scene::trajectory(t_us, &self.positions, None, self.rgba)
    }

    /// What to publish at `t_us`: a snapshot when one is due, else the new segment, else nothing.
    fn update(&mut self, t_us: u64, start_us: u64, params: &LogParams) -> Option<SceneUpdate> {
        if self.published == self.positions.len() {
            return None;
        }
        let due = self.last_snapshot_us.is_none_or(|last| snapshot_due(t_us, last, start_us, params.snapshot_period_s));
        let update = if due {
            self.last_snapshot_us = Some(t_us);
            self.snapshot(t_us)
        } else {
            self.segments += 1;
            let from = self.published.saturating_sub(1);
            scene::trajectory(t_us, &self.positions[from..], Some(self.segments), self.rgba)
        };
        self.published = self.positions.len();
        Some(update)
    }
}

/// What of the experience map has been published.
#[derive(Default)]
struct MapState {
    experiences: usize,
    links: usize,
    increments: u64,
    last_snapshot_us: Option<u64>,
    /// Increments since the last snapshot.
    grown: bool,
    /// A loop closure since the last publication.
    closure: bool,
    /// The map was correcting at the last publication (a settled snapshot follows).
    correcting: bool,
}

/// The last SLAM step, for `/hippo3d/status`.
#[derive(Clone, Copy)]
struct LastStep {
    t_us: u64,
    position_sigma_m: f64,
    yaw_sigma_rad: f64,
    map_from_body: Isometry3<f64>,
    odom_from_body: Isometry3<f64>,
}

/// An open dive log (file and/or live view).
pub struct DiveLog {
    // The topics are declared before the writer and the server so that they close first.
    topics: Topics,
    mcap: Option<McapWriterHandle<BufWriter<File>>>,
    live: Option<LiveView>,
    _context: Arc<Context>,
    params: LogParams,
    start_us: Option<u64>,
    next_flush_us: u64,
    next_trajectory_us: u64,
    next_map_us: u64,
    next_cells_us: u64,
    next_status_us: u64,
    map: MapState,
    trajectory: Track,
    dead_reckoning: Track,
    last_step: Option<LastStep>,
    loop_closures: u32,
    recognitions: u32,
    views: usize,
    mavlink_in: Batch,
    mavlink_out: Batch,
}

const TRAJECTORY_RGBA: [f64; 4] = [0.95, 0.75, 0.1, 1.0];
const DEAD_RECKONING_RGBA: [f64; 4] = [0.6, 0.6, 0.6, 0.9];

impl DiveLog {
    /// A dive log to the file `path` only.
    pub fn create(path: &Path, params: &LogParams) -> Result<Self, LogError> {
        Self::open_with(Some(path), None, params)
    }

    /// A dive log to the file `mcap` and/or a live view on `foxglove` (`HOST:PORT`); `None` when neither is asked.
    pub fn open(mcap: Option<&Path>, foxglove: Option<&str>, params: &LogParams) -> Result<Option<Self>, LogError> {
        if mcap.is_none() && foxglove.is_none() {
            return Ok(None);
        }
        Self::open_with(mcap, foxglove, params).map(Some)
    }

    fn open_with(mcap: Option<&Path>, foxglove: Option<&str>, params: &LogParams) -> Result<Self, LogError> {
        let context = Context::new();
        let mcap = match mcap {
            Some(path) => {
                let file =
                    File::create(path).map_err(|source| LogError::Io { path: path.display().to_string(), source })?;
                let options = foxglove::McapWriteOptions::new()
                    .compression(Some(foxglove::McapCompression::Zstd))
                    // Chunks are closed by `flush_period_s`, not by size; compressed on this thread.
                    .chunk_size(None)
                    .compression_threads(0)
                    .profile("");
                Some(context.mcap_writer_with_options(options).create(BufWriter::new(file))?)
            }
            None => None,
        };
        let live = foxglove.map(|addr| LiveView::start(&context, addr)).transpose()?;
        Ok(Self {
            topics: Topics::new(&context),
            mcap,
            live,
            _context: context,
            params: params.clone(),
            start_us: None,
            next_flush_us: 0,
            next_trajectory_us: 0,
            next_map_us: 0,
            next_cells_us: 0,
            next_status_us: 0,
            map: MapState::default(),
            trajectory: Track::new(TRAJECTORY_RGBA),
            dead_reckoning: Track::new(DEAD_RECKONING_RGBA),
            last_step: None,
            loop_closures: 0,
            recognitions: 0,
            views: 0,
            mavlink_in: Batch::default(),
            mavlink_out: Batch::default(),
        })
    }

    /// The live view's address, when there is one.
    pub fn live_addr(&self) -> Option<std::net::SocketAddr> {
        self.live.as_ref().map(LiveView::addr)
    }

    /// Messages logged per topic (MAVLink frames for `/mavlink/*`, which go out in batches).
    pub fn counts(&self) -> BTreeMap<&'static str, usize> {
        self.topics.counts()
    }

    fn maybe_flush(&mut self, t_us: u64) -> Result<(), LogError> {
        if t_us >= self.next_flush_us {
            self.log_mavlink_batches();
            if self.next_flush_us != 0 {
                if let Some(mcap) = &self.mcap {
                    mcap.flush()?;
                }
            }
            self.next_flush_us = t_us + us(self.params.flush_period_s);
        }
        Ok(())
    }

    fn log_mavlink_batches(&mut self) {
        self.mavlink_in.log_to(&mut self.topics.mavlink_in);
        self.mavlink_out.log_to(&mut self.topics.mavlink_out);
    }

    fn start(&mut self, t_us: u64) -> u64 {
        if self.start_us.is_none() {
            self.start_us = Some(t_us);
            self.topics.tf.log(t_us, &scene::world_from_ned(t_us));
        }
        self.start_us.unwrap_or(t_us)
    }

    /// A MAVLink message received at `t_us`.
    pub fn mavlink_in(&mut self, t_us: u64, header: &MavHeader, message: &MavMessage) -> Result<(), LogError> {
        self.start(t_us);
        if self.params.mavlink && self.topics.mavlink_in.wanted() {
            self.mavlink_in.frames.push(mavlink_frame(t_us, header, message));
        }
        self.maybe_flush(t_us)
    }

    /// What the companion produced up to `t_us`, with the SLAM's state for the map and pose-cell views.
    pub fn companion(&mut self, t_us: u64, drained: &Produced, slam: &Hippo3d) -> Result<(), LogError> {
        let start_us = self.start(t_us);
        self.answer_new_subscribers(t_us, slam);
        if self.params.mavlink && self.topics.mavlink_out.wanted() {
            for (header, message) in drained.messages {
                self.mavlink_out.frames.push(mavlink_frame(t_us, header, message));
            }
        }
        let spacing = us(self.params.trajectory_spacing_s);
        for p in &drained.estimates {
            let tf = scene::transform(p.t_us, scene::MAP_FRAME, scene::BODY_FRAME, &p.map_from_body);
            self.topics.tf.log(p.t_us, &tf);
            self.topics.pose.log(p.t_us, &scene::pose_in_map(p.t_us, &p.map_from_body));
            self.trajectory.push(p.t_us, p.map_from_body.translation.vector, spacing);
        }
        for s in drained.steps {
            self.dead_reckoning.push(s.t_us, s.odom_from_body.translation.vector, spacing);
            self.last_step = Some(LastStep {
                t_us: s.t_us,
                position_sigma_m: s.position_sigma_m,
                yaw_sigma_rad: s.yaw_sigma_rad,
                map_from_body: s.map_from_body,
                odom_from_body: s.odom_from_body,
            });
            for event in &s.events {
                if matches!(event, MapEvent::LoopClosure { .. }) {
                    self.loop_closures += 1;
                    self.map.closure = true;
                }
            }
        }
        for e in &drained.events {
            let level = match e.level {
                LogLevel::Info => foxglove::messages::log::Level::Info,
                LogLevel::Warning => foxglove::messages::log::Level::Warning,
            };
            let log = Log {
                timestamp: Some(scene::stamp(e.t_us)),
                level: level as i32,
                message: e.text.to_string(),
                name: "hippo3d".to_string(),
                file: String::new(),
                line: 0,
            };
            self.topics.events.log(e.t_us, &log);
        }
        if t_us >= self.next_trajectory_us {
            self.next_trajectory_us = t_us + us(self.params.trajectory_period_s);
            for (track, topic) in [
                (&mut self.trajectory, &mut self.topics.trajectory),
                (&mut self.dead_reckoning, &mut self.topics.dead_reckoning),
            ] {
                if let Some(update) = track.update(t_us, start_us, &self.params) {
                    topic.log(t_us, &update);
                }
            }
        }
        if t_us >= self.next_map_us {
            if let Some(update) = self.map_update(t_us, start_us, slam) {
                self.next_map_us = t_us + us(self.params.map_period_s);
                self.topics.map.log(t_us, &update);
            }
        }
        if t_us >= self.next_cells_us && slam.experience_map().is_some() {
            self.next_cells_us = t_us + us(self.params.pose_cells_period_s);
            if self.topics.pose_cells.wanted() {
                self.topics.pose_cells.log(t_us, &scene::pose_cell_image(t_us, slam));
            }
        }
        if t_us >= self.next_status_us && self.last_step.is_some() {
            self.next_status_us = t_us + us(self.params.status_period_s);
            let status = self.status(t_us, slam);
            self.topics.status.log(t_us, &status);
        }
        self.maybe_flush(t_us)
    }

    /// The map's update at `t_us`: a snapshot after a loop closure or while the map is correcting (and once when
    /// it has settled), or when one is due; otherwise the new experiences and links; otherwise nothing.
    fn map_update(&mut self, t_us: u64, start_us: u64, slam: &Hippo3d) -> Option<SceneUpdate> {
        let map = slam.experience_map()?;
        let correcting = map.is_correcting();
        let grown = map.experiences().len() > self.map.experiences || map.links().len() > self.map.links;
        let periodic = (grown || self.map.grown)
            && self
                .map
                .last_snapshot_us
                .is_none_or(|last| snapshot_due(t_us, last, start_us, self.params.snapshot_period_s));
        let snapshot =
            self.map.last_snapshot_us.is_none() || self.map.closure || correcting || self.map.correcting || periodic;
        let update = if snapshot {
            self.map.last_snapshot_us = Some(t_us);
            self.map.grown = false;
            scene::experience_map(t_us, map, 0, 0, 0)
        } else if grown {
            self.map.increments += 1;
            self.map.grown = true;
            scene::experience_map(t_us, map, self.map.experiences, self.map.links, self.map.increments)
        } else {
            return None;
        };
        self.map.experiences = map.experiences().len();
        self.map.links = map.links().len();
        self.map.closure = false;
        self.map.correcting = correcting;
        Some(update)
    }

    fn status(&self, t_us: u64, slam: &Hippo3d) -> Status {
        let map = slam.experience_map();
        let step = self.last_step;
        let age_s = step.map_or(f64::MAX, |s| t_us.saturating_sub(s.t_us) as f64 * 1e-6);
        let count = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
        Status {
            position_sigma_m: step.map_or(0.0, |s| s.position_sigma_m),
            yaw_sigma_deg: step.map_or(0.0, |s| s.yaw_sigma_rad.to_degrees()),
            experiences: count(map.map_or(0, |m| m.experiences().len())),
            links: count(map.map_or(0, |m| m.links().len())),
            loop_closures: self.loop_closures,
            templates: count(slam.view_cells().len()),
            recognitions: self.recognitions,
            dvl_ok: age_s <= self.params.odometry_timeout_s,
            odometry_age_s: age_s.min(1e9),
            dead_reckoning_difference_m: step
                .map_or(0.0, |s| (s.map_from_body.translation.vector - s.odom_from_body.translation.vector).norm()),
            depth_m: step.map_or(0.0, |s| s.map_from_body.translation.vector.z),
        }
    }

    /// A live client that subscribes to a scene topic gets the whole scene at once (the topic otherwise carries
    /// increments), and one that subscribes to `/tf` the static `world` → `ned`.
    fn answer_new_subscribers(&mut self, t_us: u64, slam: &Hippo3d) {
        let Some(live) = &self.live else { return };
        for (sink, topic) in live.new_subscriptions() {
            match topic.as_str() {
                "/tf" => self.topics.tf.log_to(sink, t_us, &scene::world_from_ned(t_us)),
                "/hippo3d/experience_map" => {
                    if let Some(map) = slam.experience_map() {
                        self.topics.map.log_to(sink, t_us, &scene::experience_map(t_us, map, 0, 0, 0));
                    }
                }
                "/hippo3d/trajectory" => self.topics.trajectory.log_to(sink, t_us, &self.trajectory.snapshot(t_us)),
                "/hippo3d/dead_reckoning" => {
                    self.topics.dead_reckoning.log_to(sink, t_us, &self.dead_reckoning.snapshot(t_us))
                }
                _ => {}
            }
        }
    }

    /// Whether the next view's image goes to `/camera/image` (every `camera_every`-th, when anything listens).
    pub fn image_due(&self) -> bool {
        self.views % self.params.camera_every == 0 && self.topics.camera.wanted()
    }

    /// A camera frame looked at, decoded, with what vision made of it: the image is encoded for the log when due.
    pub fn view_image(&mut self, image: &opencv::core::Mat, view: &ViewObservation) -> Result<(), LogError> {
        let jpeg = if self.image_due() {
            crate::io::camera::log_jpeg(image, self.params.camera_width_px, self.params.camera_jpeg_quality)?
        } else {
            Vec::new()
        };
        self.view(&jpeg, view)
    }

    /// A camera frame looked at, with what vision made of it (`jpeg`: the image as the log keeps it, made with
    /// [`crate::io::camera::log_jpeg`] when [`Self::image_due`]; empty otherwise).
    pub fn view(&mut self, jpeg: &[u8], view: &ViewObservation) -> Result<(), LogError> {
        self.recognitions += u32::from(!view.new);
        let message = View {
            template: view.template,
            score: view.score,
            new_template: view.new,
            features: u32::try_from(view.features).unwrap_or(u32::MAX),
            candidates: view
                .candidates
                .iter()
                .map(|&(template, similarity, inliers)| Candidate { template, similarity, inliers })
                .collect(),
            heading_measured: view.heading_change_rad.is_some(),
            heading_change_deg: view.heading_change_rad.map_or(0.0, f64::to_degrees),
            offset_measured: view.offset_from_template_m.is_some(),
            offset_forward_m: view.offset_from_template_m.map_or(0.0, |o| o[0]),
            offset_starboard_m: view.offset_from_template_m.map_or(0.0, |o| o[1]),
        };
        self.topics.view.log(view.t_us, &message);
        if self.views % self.params.camera_every == 0 && !jpeg.is_empty() && self.topics.camera.wanted() {
            let image = CompressedImage {
                timestamp: Some(scene::stamp(view.t_us)),
                frame_id: "camera".to_string(),
                data: foxglove::bytes::Bytes::copy_from_slice(jpeg),
                format: "jpeg".to_string(),
            };
            self.topics.camera.log(view.t_us, &image);
        }
        self.views += 1;
        Ok(())
    }

    /// Writes the final map and trajectories, closes the file (with its summary) and stops the live view.
    pub fn finish(mut self, t_us: u64, slam: &Hippo3d) -> Result<(), LogError> {
        self.log_mavlink_batches();
        if let Some(map) = slam.experience_map() {
            self.topics.map.log(t_us, &scene::experience_map(t_us, map, 0, 0, 0));
        }
        for (track, topic) in
            [(&self.trajectory, &mut self.topics.trajectory), (&self.dead_reckoning, &mut self.topics.dead_reckoning)]
        {
            if !track.positions.is_empty() {
                topic.log(t_us, &track.snapshot(t_us));
            }
        }
        if let Some(live) = self.live.take() {
            live.stop();
        }
        if let Some(mcap) = self.mcap.take() {
            mcap.close()?;
        }
        Ok(())
    }
}

fn mavlink_frame(t_us: u64, header: &MavHeader, message: &MavMessage) -> MavlinkFrame {
    use mavlink::Message;
    MavlinkFrame {
        name: message.message_name().to_string(),
        message_id: message.message_id(),
        system_id: header.system_id,
        component_id: u32::from(header.component_id),
        frame: crate::io::frames::encode_v2(*header, message),
        timestamp_us: t_us,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshots_are_spaced_by_the_period_or_a_quarter_of_the_dive() {
        let s = 1_000_000;
        assert!(!snapshot_due(59 * s, 0, 0, 60.0));
        assert!(snapshot_due(60 * s, 0, 0, 60.0));
        // An hour in, the next snapshot waits a quarter of an hour.
        assert!(!snapshot_due(3600 * s + 800 * s, 3600 * s, 0, 60.0));
        assert!(snapshot_due(3600 * s + 900 * s, 3600 * s, 0, 60.0));
    }

    #[test]
    fn a_track_publishes_a_snapshot_then_segments_that_join() {
        let params = LogParams::default();
        let mut track = Track::new([1.0; 4]);
        let s = 1_000_000;
        for t in 0..30 {
            track.push(t * s, Vector3::new(t as f64, 0.0, 0.0), s);
        }
        let first = track.update(30 * s, 0, &params).unwrap();
        assert_eq!(first.deletions.len(), 1, "a snapshot replaces what the topic showed");
        assert_eq!(first.entities[0].lines[0].points.len(), 30);
        assert!(track.update(31 * s, 0, &params).is_none(), "nothing new");
        for t in 30..40 {
            track.push(t * s, Vector3::new(t as f64, 0.0, 0.0), s);
        }
        let segment = track.update(40 * s, 0, &params).unwrap();
        assert!(segment.deletions.is_empty());
        assert_eq!(segment.entities[0].id, "trajectory/segment/1");
        let points = &segment.entities[0].lines[0].points;
        assert_eq!((points.len(), points[0].x), (11, 29.0), "it starts where the last one ended");
    }
}
