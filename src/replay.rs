//! `hippo3d replay`: a recorded dive through the same companion logic as `run`, with log time as the clock, as fast
//! as possible (or paced to real time with `realtime`); the same inputs give the same estimates.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::companion::{Companion, CompanionOptions, Drained, Event, Level};
use crate::config::ProgramParams;
use crate::io::camera::list_frames;
use crate::io::dive_log::{DiveLog, EstimateRecord, LogEvent, LogLevel, Produced};
use crate::io::link::{Clock, Link, LinkAddr};
use crate::io::map_file::{DiveRecord, MapFile};
use crate::io::tlog::TlogReader;
use crate::io::tum::write_tum;
use crate::vision::frontend::{FrameOdometry, FrameUse, ViewFrontEnd, ViewObservation};
use mavlink::dialects::ardupilotmega::MavMessage;

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReplaySummary {
    /// Records read, by message name.
    pub messages: BTreeMap<String, usize>,
    /// Corrupt or truncated records skipped.
    pub corrupt_records: usize,
    /// Records whose timestamp was off the log's time line (skipped).
    pub bad_stamps: usize,
    /// Refused inputs by reason.
    pub rejected_inputs: BTreeMap<String, usize>,
    /// Inputs the core refused.
    pub core_rejections: usize,
    /// DVL gaps bridged (by the camera's motion, or by holding the last velocity), and the time bridged, seconds.
    pub dvl_gaps_bridged: usize,
    /// See `dvl_gaps_bridged`.
    pub dvl_bridged_s: f64,
    /// Of `dvl_bridged_s`, the time whose motion the camera measured, seconds.
    pub dvl_camera_s: f64,
    /// Odometry steps.
    pub steps: usize,
    /// Camera frames available, frames looked at (after gating), frames that did not decode.
    pub frames: usize,
    /// See `frames`.
    pub frames_processed: usize,
    /// See `frames`.
    pub frames_bad: usize,
    /// Frames only tracked (registered on the last image) for the camera's motion through a DVL gap.
    pub frames_tracked: usize,
    /// Templates made, and views that recognised an earlier template.
    pub templates: usize,
    /// See `templates`.
    pub views_recognised: usize,
    /// Bytes the templates hold in memory (histograms, inverted index, verification keypoints and descriptors).
    pub template_bytes: usize,
    /// Mean vision time per frame looked at or tracked, milliseconds.
    pub vision_ms_per_frame: f64,
    /// View observations given to the SLAM.
    pub views: usize,
    /// Experiences at the end.
    pub experiences: usize,
    /// Links between experiences at the end (odometry and loop closures).
    pub links: usize,
    /// Loop closures.
    pub loop_closures: usize,
    /// Estimates published, and resets announced in them.
    pub estimates: usize,
    /// See `estimates`.
    pub resets: usize,
    /// Log time covered, seconds.
    pub duration_s: f64,
    /// Stopped early by SIGINT/SIGTERM.
    pub interrupted: bool,
    /// With `--map-in`: the map loaded (how long it took), and when the vehicle was found on it.
    pub map: Option<MapReport>,
    /// Log time / wall time.
    pub real_time_factor: f64,
    /// The barometer used for depth (`scaled_pressure`, `scaled_pressure2`, `scaled_pressure3`), if any.
    pub depth_source: Option<String>,
    /// Streams needed for navigation that are not in the log, said plainly.
    pub missing_inputs: Vec<String>,
    /// Messages ignored because of who sent them, by message and source.
    pub ignored: BTreeMap<String, usize>,
}

/// Record stamps may step back this far (µs) …
const MAX_BACKWARD_US: u64 = 1_000_000;
/// … or forward this far before the next record must confirm them.
const MAX_FORWARD_US: u64 = 5_000_000;

use crate::io::tum::Stamped;

/// What a replay produced besides its summary.
#[derive(Debug, Default)]
pub struct ReplayOutput {
    /// The published estimates (what `run` would have sent).
    pub published: Vec<Stamped>,
    /// The vehicle's own dead reckoning (DVL and attitude, without the camera) at each odometry sample.
    pub dead_reckoning: Vec<Stamped>,
    /// Events.
    pub events: Vec<Event>,
    /// The first odometry step and the step that found the vehicle on a loaded map: data time, µs, and odometry
    /// path, metres.
    pub first_step: Option<(u64, f64)>,
    /// See `first_step`.
    pub relocalised: Option<(u64, f64)>,
}

/// Receives what the replay produces as it goes (frames to send, MCAP logging).
pub trait ReplaySink {
    /// Everything the companion produced up to `t_us` (and the companion, for its SLAM's state).
    fn take(&mut self, t_us: u64, drained: &Drained, companion: &Companion) -> Result<()>;

    /// A message read from the log at `t_us`.
    fn mavlink_in(&mut self, _t_us: u64, _header: &mavlink::MavHeader, _message: &MavMessage) -> Result<()> {
        Ok(())
    }

    /// The replay ended at `t_us` (after the companion's shutdown).
    fn finish(&mut self, _t_us: u64, _companion: &Companion) -> Result<()> {
        Ok(())
    }

    /// A camera frame was looked at (the decoded image and what vision made of it).
    fn view(&mut self, _image: &opencv::core::Mat, _view: &ViewObservation) -> Result<()> {
        Ok(())
    }
}

impl ReplaySink for () {
    fn take(&mut self, _: u64, _: &Drained, _: &Companion) -> Result<()> {
        Ok(())
    }
}

/// Two sinks, each given everything (the first first).
impl<A: ReplaySink, B: ReplaySink> ReplaySink for (A, B) {
    fn take(&mut self, t_us: u64, drained: &Drained, companion: &Companion) -> Result<()> {
        self.0.take(t_us, drained, companion)?;
        self.1.take(t_us, drained, companion)
    }

    fn mavlink_in(&mut self, t_us: u64, header: &mavlink::MavHeader, message: &MavMessage) -> Result<()> {
        self.0.mavlink_in(t_us, header, message)?;
        self.1.mavlink_in(t_us, header, message)
    }

    fn finish(&mut self, t_us: u64, companion: &Companion) -> Result<()> {
        self.0.finish(t_us, companion)?;
        self.1.finish(t_us, companion)
    }

    fn view(&mut self, image: &opencv::core::Mat, view: &ViewObservation) -> Result<()> {
        self.0.view(image, view)?;
        self.1.view(image, view)
    }
}

/// Where a replay's outputs go: the estimates to a link (`--send`), everything to the dive log (`--mcap`), the
/// log time to a progress bar.
pub struct ReplayOutputs {
    /// Send every frame the companion produces here.
    pub send: Option<Link>,
    /// The dive log.
    pub log: Option<DiveLog>,
    /// Advanced to the seconds of log replayed.
    pub progress: Option<indicatif::ProgressBar>,
    first_us: Option<u64>,
}

impl ReplayOutputs {
    /// Outputs to any of a link, a dive log and a progress bar.
    pub fn new(send: Option<Link>, log: Option<DiveLog>, progress: Option<indicatif::ProgressBar>) -> Self {
        Self { send, log, progress, first_us: None }
    }
}

impl ReplaySink for ReplayOutputs {
    fn take(&mut self, t_us: u64, drained: &Drained, companion: &Companion) -> Result<()> {
        let t0 = *self.first_us.get_or_insert(t_us);
        if let Some(bar) = &self.progress {
            bar.set_position((t_us - t0) / 1_000_000);
        }
        if let Some(link) = &self.send {
            for (header, message) in &drained.messages {
                link.send_blocking(crate::io::frames::encode_v2(*header, message));
            }
        }
        if let Some(log) = &mut self.log {
            log.companion(t_us, &produced(drained), companion.slam())?;
        }
        Ok(())
    }

    fn mavlink_in(&mut self, t_us: u64, header: &mavlink::MavHeader, message: &MavMessage) -> Result<()> {
        if let Some(log) = &mut self.log {
            log.mavlink_in(t_us, header, message)?;
        }
        Ok(())
    }

    fn view(&mut self, image: &opencv::core::Mat, view: &ViewObservation) -> Result<()> {
        if let Some(log) = &mut self.log {
            log.view_image(image, view)?;
        }
        Ok(())
    }

    fn finish(&mut self, t_us: u64, companion: &Companion) -> Result<()> {
        if let Some(bar) = &self.progress {
            bar.finish_and_clear();
        }
        if let Some(log) = self.log.take() {
            log.finish(t_us, companion.slam())?;
        }
        Ok(())
    }
}

/// The companion's output as the dive log's plain records (used by both drivers).
pub(crate) fn produced(drained: &Drained) -> Produced<'_> {
    Produced {
        messages: &drained.messages,
        estimates: drained
            .published
            .iter()
            .map(|p| EstimateRecord { t_us: p.t_us, map_from_body: p.map_from_body })
            .collect(),
        steps: &drained.steps,
        events: drained
            .events
            .iter()
            .map(|e| LogEvent {
                t_us: e.t_us,
                level: match e.level {
                    Level::Info => LogLevel::Info,
                    Level::Warning => LogLevel::Warning,
                },
                text: &e.text,
            })
            .collect(),
    }
}

/// Maps from earlier dives for a session (`--map-in`, `--map-out`, `--require-map`).
#[derive(Debug, Clone, Default)]
pub struct MapOptions {
    /// Start from this map (the vehicle may be anywhere on its site).
    pub map_in: Option<PathBuf>,
    /// Write the map here at the end (and on SIGINT/SIGTERM): the loaded one grown by this dive, or this dive's.
    pub map_out: Option<PathBuf>,
    /// A map that does not load is an error (otherwise a warning, and the dive starts an empty map).
    pub require_map: bool,
}

impl MapOptions {
    /// Whether a vision front end must exist for the map's templates even without a camera.
    pub fn any(&self) -> bool {
        self.map_in.is_some() || self.map_out.is_some()
    }
}

/// What became of the maps of a session.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MapReport {
    /// The map loaded, if one was.
    pub loaded: Option<PathBuf>,
    /// Why the map given was not used (it did not load and `--require-map` was not given).
    pub refused: Option<String>,
    /// Experiences and templates it had.
    pub loaded_experiences: usize,
    /// See `loaded_experiences`.
    pub loaded_templates: usize,
    /// Reading and checking it took, seconds.
    pub load_s: f64,
    /// Found on the map: data time since the first odometry step, seconds, and odometry path, metres.
    pub relocalised_after_s: Option<f64>,
    /// See `relocalised_after_s`.
    pub relocalised_after_m: Option<f64>,
    /// The map written, and its size in bytes.
    pub written: Option<PathBuf>,
    /// See `written`.
    pub written_bytes: u64,
}

/// A map loaded for a new dive, with the dives that made it.
pub struct LoadedMap {
    /// The SLAM on the map (after `begin_dive`).
    pub slam: crate::core::Hippo3d,
    /// The dives that built it.
    pub dives: Vec<DiveRecord>,
}

/// The map to start from: read, checked against this run's vocabulary and parameters, and made ready for a new dive
/// (its templates go into `vision`). A map that does not load is an error with `require_map`; otherwise it is
/// reported (warning) and the dive starts an empty map.
pub fn load_map(
    options: &MapOptions,
    params: &ProgramParams,
    vision: Option<&mut ViewFrontEnd>,
    report: &mut MapReport,
) -> Result<Option<LoadedMap>> {
    let Some(path) = &options.map_in else { return Ok(None) };
    let started = Instant::now();
    let name = path.display().to_string();
    let loaded = MapFile::load(path).and_then(|map| {
        if let Some(vision) = vision.as_deref() {
            map.check_fits(&name, &params.slam, vision)?;
        }
        Ok(map)
    });
    let loaded = loaded.and_then(|map| {
        let (experiences, templates) =
            (map.slam.experience_map().map_or(0, |m| m.experiences().len()), map.templates.len());
        map.into_new_dive(&name, &params.slam, vision).map(|(slam, dives)| (slam, dives, experiences, templates))
    });
    report.load_s = started.elapsed().as_secs_f64();
    match loaded {
        Ok((slam, dives, experiences, templates)) => {
            report.loaded = Some(path.clone());
            report.loaded_experiences = experiences;
            report.loaded_templates = templates;
            tracing::info!(
                "map {name}: {experiences} experiences, {templates} templates from {} dive(s), loaded in {:.2} s",
                dives.len(),
                report.load_s
            );
            Ok(Some(LoadedMap { slam, dives }))
        }
        Err(e) if options.require_map => Err(e).context("--require-map"),
        Err(e) => {
            tracing::warn!("{e}: starting an empty map");
            report.refused = Some(e.to_string());
            Ok(None)
        }
    }
}

/// What a session starts with: the vision front end (for the camera, and for a map's templates even without one),
/// the dives that built the loaded map, and the report so far.
pub struct MapSession {
    /// The front end, when there is a camera or a map.
    pub front: Option<ViewFrontEnd>,
    /// The dives of the loaded map (none without one).
    pub earlier_dives: Vec<DiveRecord>,
    /// What became of the maps so far.
    pub report: MapReport,
}

/// Makes the vision front end when `camera` or a map needs it, and puts `companion` on the `--map-in` map.
pub fn open_maps(
    options: &MapOptions,
    params: &ProgramParams,
    camera: bool,
    companion: &mut Companion,
) -> Result<MapSession> {
    let mut front = match camera || options.any() {
        true => Some(ViewFrontEnd::from_params(&params.vision).context("vision front end")?),
        false => None,
    };
    let mut report = MapReport::default();
    let earlier_dives = match load_map(options, params, front.as_mut(), &mut report)? {
        Some(loaded) => {
            companion.load_map(loaded.slam, params.map.clone());
            loaded.dives
        }
        None => Vec::new(),
    };
    Ok(MapSession { front, earlier_dives, report })
}

/// Writes the map of this dive (the loaded one grown by it) to `--map-out`, whole (a temporary file, then rename).
pub fn save_map(
    options: &MapOptions,
    companion: &Companion,
    vision: Option<&ViewFrontEnd>,
    earlier: &[DiveRecord],
    this_dive: DiveRecord,
    report: &mut MapReport,
) -> Result<()> {
    let Some(path) = &options.map_out else { return Ok(()) };
    let vision = vision.context("a map needs the vision front end (its vocabulary and templates)")?;
    let map = MapFile::of(companion.slam(), vision, earlier, this_dive);
    map.save(path).with_context(|| format!("writing the map {}", path.display()))?;
    report.written = Some(path.clone());
    report.written_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(())
}

/// How to replay.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Pace the log to wall time (the estimates are the same as fast mode's).
    pub realtime: bool,
    /// Camera frames named `<UNIX µs>.<ext>` on the log's clock, paired with the log by their times.
    pub frames: Option<std::path::PathBuf>,
    /// Companion options (the replay is made passive: no commands).
    pub companion: CompanionOptions,
    /// Set (by a signal handler) to stop early: the replay ends as at the end of the log, sinks finished.
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// Maps from earlier dives.
    pub maps: MapOptions,
}

/// Replays `tlog` through the companion; `sink` sees every output as it is made.
pub fn replay(
    tlog: &Path,
    params: &ProgramParams,
    options: &ReplayOptions,
    sink: &mut dyn ReplaySink,
) -> Result<(ReplaySummary, ReplayOutput)> {
    let bytes = std::fs::read(tlog).with_context(|| format!("reading {}", tlog.display()))?;
    let started = Instant::now();
    let companion_options = CompanionOptions { passive: true, ..options.companion.clone() };
    let mut companion =
        Companion::new(params.slam.clone(), params.inputs.clone(), params.companion.clone(), companion_options)?;
    companion.keep_dvl_dead_reckoning();
    let mut summary = ReplaySummary::default();
    let mut output = ReplayOutput::default();
    let mut reader = TlogReader::new(&bytes);
    let (mut first, mut last) = (None, None);
    let collect =
        |companion: &mut Companion, sink: &mut dyn ReplaySink, t_us: u64, output: &mut ReplayOutput| -> Result<()> {
            let drained = companion.drain();
            sink.take(t_us, &drained, companion)?;
            output.published.extend(drained.published.iter().map(|p| (p.t_us, p.map_from_body)));
            output.dead_reckoning.extend(drained.dead_reckoning.iter().copied());
            output.events.extend(drained.events);
            for s in &drained.steps {
                output.first_step.get_or_insert((s.t_us, companion.distance_m()));
                if s.events.iter().any(|e| matches!(e, crate::core::MapEvent::Relocalised { .. })) {
                    output.relocalised.get_or_insert((s.t_us, companion.distance_m()));
                }
            }
            Ok(())
        };
    let mut records = reader.by_ref().peekable();
    let frames = match &options.frames {
        Some(dir) => list_frames(dir).with_context(|| format!("camera frames in {}", dir.display()))?,
        None => Vec::new(),
    };
    let MapSession { mut front, earlier_dives, report: mut map_report } =
        open_maps(&options.maps, params, options.frames.is_some(), &mut companion)?;
    summary.frames = frames.len();
    let mut next_frame = 0;
    let mut vision_s = 0.0;
    while let Some(record) = records.next() {
        if options.stop.as_ref().is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed)) {
            summary.interrupted = true;
            break;
        }
        let t_us = record.unix_us;
        // A stamp far off the log's time line (a corrupted stamp that still looks like a date) is believed only if
        // the next record agrees with it; otherwise the record is skipped and counted.
        if let Some(prev) = last {
            let plausible = |t: u64, from: u64| t + MAX_BACKWARD_US >= from && t <= from + MAX_FORWARD_US;
            if !plausible(t_us, prev) && !records.peek().is_some_and(|next| plausible(next.unix_us, t_us)) {
                summary.bad_stamps += 1;
                continue;
            }
        }
        // The companion's clock never goes backwards: a record stamped a little earlier than the last is taken at
        // the last time (the fuser refuses out-of-order DVL data by its own stamps).
        let t_us = last.map_or(t_us, |l: u64| t_us.max(l));
        let t0 = *first.get_or_insert(t_us);
        last = Some(t_us);
        if options.realtime {
            let due = Duration::from_micros(t_us - t0);
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        // The frames taken up to this record, in time order, each looked at when the gate lets it through.
        while let (Some(front), Some((frame_us, path))) = (front.as_mut(), frames.get(next_frame)) {
            if *frame_us > t_us {
                break;
            }
            next_frame += 1;
            let odometry = FrameOdometry {
                distance_m: companion.distance_m(),
                altitude_m: companion.altitude_m(*frame_us),
                dvl_silent_s: companion.dvl_silent_s(*frame_us),
                attitude_rpy_rad: companion.attitude_rpy_rad(),
                position_m: companion.odometry_position_m(*frame_us),
            };
            let frame_use = front.frame_use(*frame_us, &odometry);
            if frame_use == FrameUse::Skip {
                continue;
            }
            let started = Instant::now();
            let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            let image = match crate::vision::features::decode(&bytes, &path.display().to_string()) {
                Ok(image) => image,
                Err(e) => {
                    summary.frames_bad += 1;
                    tracing::debug!("{e}: skipped");
                    continue;
                }
            };
            if frame_use == FrameUse::Track {
                if let Some(m) = front.track(*frame_us, &odometry, &image)? {
                    companion.on_camera_motion(m.from_us, m.to_us, m.heading_change_rad, m.offset_m);
                }
                vision_s += started.elapsed().as_secs_f64();
                summary.frames_tracked += 1;
                continue;
            }
            let view = front.process(*frame_us, &odometry, &image)?;
            if let Some(m) = view.camera_motion {
                companion.on_camera_motion(m.from_us, m.to_us, m.heading_change_rad, m.offset_m);
            }
            vision_s += started.elapsed().as_secs_f64();
            summary.frames_processed += 1;
            summary.views_recognised += usize::from(!view.new);
            companion.on_view(view.view_input());
            sink.view(&image, &view)?;
        }
        use mavlink::Message;
        *summary.messages.entry(record.message.message_name().to_string()).or_default() += 1;
        companion.tick(t_us);
        companion.on_mavlink(t_us, &record.header, &record.message);
        sink.mavlink_in(t_us, &record.header, &record.message)?;
        collect(&mut companion, sink, t_us, &mut output)?;
    }
    if let Some(t_us) = last {
        companion.shutdown(t_us);
        collect(&mut companion, sink, t_us, &mut output)?;
        sink.finish(t_us, &companion)?;
    }
    if let (Some((t0, d0)), Some((t, d))) = (output.first_step, output.relocalised) {
        map_report.relocalised_after_s = Some(t.saturating_sub(t0) as f64 * 1e-6);
        map_report.relocalised_after_m = Some(d - d0);
    }
    let record = DiveRecord {
        source: tlog.display().to_string(),
        start_us: first.unwrap_or(0),
        end_us: last.unwrap_or(0),
        experiences: companion.slam().experience_map().map_or(0, |m| m.experiences().len()),
        templates: front.as_ref().map_or(0, |f| f.templates()),
    };
    save_map(&options.maps, &companion, front.as_ref(), &earlier_dives, record, &mut map_report)?;
    if options.maps.any() {
        summary.map = Some(map_report);
    }
    summary.missing_inputs = companion.missing_inputs();
    summary.depth_source = companion.stats.depth_source.clone();
    summary.ignored = companion.stats.ignored.clone();
    let stats = &companion.stats;
    summary.corrupt_records = reader.corrupt_records;
    summary.dvl_gaps_bridged = companion.fuser().gaps_bridged;
    summary.dvl_bridged_s = companion.fuser().bridged_s;
    summary.dvl_camera_s = companion.fuser().camera_s;
    summary.rejected_inputs = companion.fuser().rejected.iter().map(|(k, v)| (k.to_string(), *v)).collect();

    summary.core_rejections = stats.core_rejections;
    summary.steps = stats.steps;
    summary.views = stats.views;
    summary.templates = front.as_ref().map_or(0, |f| f.templates());
    summary.template_bytes = front.as_ref().map_or(0, |f| f.template_bytes());
    summary.vision_ms_per_frame = vision_s * 1e3 / (summary.frames_processed + summary.frames_tracked).max(1) as f64;
    summary.loop_closures = stats.loop_closures;
    summary.estimates = stats.estimates;
    summary.resets = stats.resets;
    summary.experiences = companion.slam().experience_map().map_or(0, |m| m.experiences().len());
    summary.links = companion.slam().experience_map().map_or(0, |m| m.links().len());
    summary.duration_s = match (first, last) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-6,
        _ => 0.0,
    };
    summary.real_time_factor = summary.duration_s / started.elapsed().as_secs_f64().max(1e-9);
    Ok((summary, output))
}

/// Where `hippo3d replay` writes: the dive log, a link to send the estimates to, the trajectories.
#[derive(Debug, Clone, Default)]
pub struct ReplayTargets {
    /// Write the dive log (MCAP) here.
    pub mcap: Option<PathBuf>,
    /// Send the estimates (and heartbeats) to this link.
    pub send: Option<LinkAddr>,
    /// Write the published trajectory (TUM) here.
    pub trajectory: Option<PathBuf>,
    /// Write the dead-reckoning trajectory (TUM) here.
    pub dead_reckoning: Option<PathBuf>,
    /// Serve the dive log's topics live to Foxglove on this `HOST:PORT`.
    pub foxglove: Option<String>,
}

/// `hippo3d replay`: replays `tlog` into the targets; SIGINT/SIGTERM end the replay as at the end of the log, so
/// the dive log is finished.
pub fn replay_command(
    tlog: &Path,
    params: &ProgramParams,
    mut options: ReplayOptions,
    targets: ReplayTargets,
) -> Result<ReplaySummary> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    options.stop = Some(stop.clone());
    let log = DiveLog::open(targets.mcap.as_deref(), targets.foxglove.as_deref(), &params.log).with_context(|| {
        format!("the dive log ({})", targets.mcap.as_ref().map_or("live".into(), |p| p.display().to_string()))
    })?;
    if let Some(addr) = log.as_ref().and_then(DiveLog::live_addr) {
        eprintln!("foxglove: serving on ws://{addr}");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.spawn(async move {
        crate::run::shutdown_signal().await;
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    let link = match &targets.send {
        Some(addr) => {
            Some(runtime.block_on(Link::open(addr, Clock::new())).with_context(|| format!("opening {addr}"))?)
        }
        None => None,
    };
    let mut outputs = ReplayOutputs::new(link, log, None);
    let (summary, output) = replay(tlog, params, &options, &mut outputs)?;
    if let Some(link) = &outputs.send {
        runtime.block_on(link.flush(Duration::from_secs(2)));
    }
    if let Some(path) = &targets.trajectory {
        write_tum(path, &output.published)?;
    }
    if let Some(path) = &targets.dead_reckoning {
        write_tum(path, &output.dead_reckoning)?;
    }
    Ok(summary)
}

impl ReplaySummary {
    /// The summary as text: one line, the camera's line, the messages by name and the refusals by reason.
    pub fn text(&self, tlog: &Path) -> String {
        let mut lines = vec![format!(
            "{}: {:.0} s of log, {} odometry steps, {} estimates, {} experiences, {} loop closures, {} resets, {} corrupt records, {:.0}× real time",
            tlog.display(),
            self.duration_s,
            self.steps,
            self.estimates,
            self.experiences,
            self.loop_closures,
            self.resets,
            self.corrupt_records,
            self.real_time_factor
        )];
        if self.frames > 0 {
            lines.push(format!(
                "  camera: {} frames, {} looked at and {} tracked ({:.1} ms each), {} templates ({:.1} KB each), {} recognised, {} bad",
                self.frames,
                self.frames_processed,
                self.frames_tracked,
                self.vision_ms_per_frame,
                self.templates,
                self.template_bytes as f64 / 1e3 / self.templates.max(1) as f64,
                self.views_recognised,
                self.frames_bad
            ));
        }
        if self.dvl_gaps_bridged > 0 {
            lines.push(format!(
                "  DVL gaps: {} bridged, {:.1} s, of which the camera measured {:.1} s",
                self.dvl_gaps_bridged, self.dvl_bridged_s, self.dvl_camera_s
            ));
        }
        lines.extend(self.missing_inputs.iter().map(|text| format!("  missing: {text}")));
        if let Some(source) = &self.depth_source {
            lines.push(format!("  depth from {}", source.to_uppercase()));
        }
        lines.extend(self.messages.iter().map(|(name, n)| format!("  {name:<24} {n}")));
        lines.extend(self.rejected_inputs.iter().map(|(reason, n)| format!("  refused: {reason:<24} {n}")));
        lines.extend(self.ignored.iter().map(|(source, n)| format!("  ignored: {source:<24} {n}")));
        lines.join("\n")
    }
}
