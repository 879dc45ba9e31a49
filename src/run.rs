//! `hippo3d run`: the live companion. Tasks joined by bounded channels around the deterministic [`Companion`]:
//! the link task (UDP/TCP/serial, reconnecting), a direct DVL reader when asked, and the main loop, which stamps
//! nothing itself (inputs are stamped on one monotonic clock where they arrive) and ticks the companion every few
//! milliseconds. Nothing here waits on the SLAM's output or the camera: a full queue drops, it does not block.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;
use serde::Serialize;
use tokio::io::AsyncBufReadExt;
use tokio::sync::mpsc;

use crate::companion::{Companion, CompanionOptions, CompanionStats, Level};
use crate::config::ProgramParams;
use crate::io::camera::{log_jpeg, Camera, CameraSource};
use crate::io::dive_log::{DiveLog, LogParams};
use crate::io::frames::{encode_v2_signed, FrameSplitter, Signing};
use crate::io::link::{Clock, Link, LinkAddr, LinkEvent};
use crate::io::map_file::DiveRecord;
use crate::io::water_linked::{DvlReader, DvlReport};
use crate::replay::{open_maps, save_map, MapOptions, MapReport, MapSession};
use crate::vision::frontend::{CameraMotion, FrameOdometry, FrameUse, ViewFrontEnd, ViewObservation};

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The autopilot link.
    pub link: LinkAddr,
    /// A Water Linked DVL's TCP JSON address (`HOST:PORT`), read directly instead of VISION_POSITION_DELTA.
    pub wl_dvl: Option<String>,
    /// Companion options (autopilot kind, origin, DVL source).
    pub companion: CompanionOptions,
    /// Stop by itself after this long, seconds (tests; default: until SIGINT/SIGTERM).
    pub duration_s: Option<f64>,
    /// The camera, when there is one.
    pub camera: Option<CameraSource>,
    /// Write the dive log (MCAP) here.
    pub mcap: Option<std::path::PathBuf>,
    /// MAVLink 2 signing: refuse unsigned and badly signed frames, sign ours.
    pub signing: Option<Signing>,
    /// Serve the dive log's topics live to Foxglove on this `HOST:PORT` (the tether's address).
    pub foxglove: Option<String>,
    /// Maps from earlier dives.
    pub maps: MapOptions,
}

/// What a session did, printed at the end.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunSummary {
    /// Seconds run.
    pub duration_s: f64,
    /// With `--map-in`/`--map-out`: the maps loaded and written.
    pub map: Option<MapReport>,
    /// Companion counters.
    pub companion: CompanionStats,
    /// Frames that did not parse.
    pub bad_frames: usize,
    /// With signing on: valid frames refused as unsigned, and as badly signed.
    pub unsigned_refused: usize,
    /// See `unsigned_refused`.
    pub bad_signatures: usize,
    /// Frames dropped on a full send queue.
    pub send_drops: usize,
    /// Received chunks dropped because the main loop fell behind.
    pub receive_drops: usize,
    /// Link connections that went down.
    pub link_downs: usize,
    /// DVL reports read directly, and lines that were not reports.
    pub dvl_reports: usize,
    /// See `dvl_reports`.
    pub dvl_bad_lines: usize,
    /// Inputs refused, by reason.
    pub rejected_inputs: std::collections::BTreeMap<String, usize>,
    /// Experiences in the map at the end.
    pub experiences: usize,
    /// Camera frames read, frames dropped because vision was busy, frames that did not decode.
    pub camera_frames: usize,
    /// See `camera_frames`.
    pub camera_frames_dropped: usize,
    /// See `camera_frames`.
    pub camera_frames_bad: usize,
    /// Views processed, templates made, views recognising an earlier template.
    pub views: usize,
    /// See `views`.
    pub templates: usize,
    /// See `views`.
    pub views_recognised: usize,
}

/// Runs the companion until SIGINT/SIGTERM (or `duration_s`), then stops sending, says so and returns.
pub fn run(params: &ProgramParams, options: RunOptions) -> Result<RunSummary> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(run_async(params, options))
}

enum VisionMessage {
    /// A view, the templates so far, and the frame as JPEG when the dive log asked for it.
    View(ViewObservation, usize, Vec<u8>),
    /// A frame tracked through a DVL gap: the camera's motion from the last image.
    Motion(CameraMotion),
    CameraDown(String),
    CameraUp(String),
}

/// Counters the camera thread shares.
#[derive(Default)]
struct CameraCounters {
    frames: AtomicUsize,
    dropped: AtomicUsize,
    bad: AtomicUsize,
}

/// What the vision thread reads of the odometry: the distance along the path (its gate), the altitude above
/// the seabed (its registrations), f64 bits (NaN: no altitude), and when the DVL last reported (µs on the
/// session's clock; `u64::MAX` before it did).
#[derive(Debug)]
struct VisionOdometry {
    distance_m: AtomicU64,
    altitude_m: AtomicU64,
    dvl_us: AtomicU64,
    /// The attitude's roll, pitch and yaw, radians, f64 bits (NaN: none yet).
    attitude_rpy_rad: [AtomicU64; 3],
    /// The odometry's position (NED, metres) at `position_us` and its velocity (m/s), f64 bits (NaN: none).
    position_m: [AtomicU64; 3],
    velocity_mps: [AtomicU64; 3],
    position_us: AtomicU64,
}

impl VisionOdometry {
    fn new() -> Self {
        Self {
            distance_m: AtomicU64::new(0f64.to_bits()),
            altitude_m: AtomicU64::new(f64::NAN.to_bits()),
            dvl_us: AtomicU64::new(u64::MAX),
            attitude_rpy_rad: std::array::from_fn(|_| AtomicU64::new(f64::NAN.to_bits())),
            position_m: std::array::from_fn(|_| AtomicU64::new(f64::NAN.to_bits())),
            velocity_mps: std::array::from_fn(|_| AtomicU64::new(f64::NAN.to_bits())),
            position_us: AtomicU64::new(0),
        }
    }

    fn store(&self, companion: &Companion, now_us: u64) {
        let altitude_m = companion.altitude_m(now_us).unwrap_or(f64::NAN);
        self.distance_m.store(companion.distance_m().to_bits(), Ordering::Relaxed);
        self.altitude_m.store(altitude_m.to_bits(), Ordering::Relaxed);
        self.dvl_us.store(companion.fuser().last_dvl_us().unwrap_or(u64::MAX), Ordering::Relaxed);
        let rpy = companion.attitude_rpy_rad().unwrap_or([f64::NAN; 3]);
        let position = companion.odometry_position_m(now_us).unwrap_or([f64::NAN; 3]);
        let velocity = companion.odometry_velocity_mps().unwrap_or([f64::NAN; 3]);
        let stores = [(&self.attitude_rpy_rad, rpy), (&self.position_m, position), (&self.velocity_mps, velocity)];
        for (stored, values) in stores {
            for (s, v) in stored.iter().zip(values) {
                s.store(v.to_bits(), Ordering::Relaxed);
            }
        }
        self.position_us.store(now_us, Ordering::Relaxed);
    }

    /// What the odometry says at a frame taken at `t_us`.
    fn at(&self, t_us: u64) -> FrameOdometry {
        let dvl_us = self.dvl_us.load(Ordering::Relaxed);
        FrameOdometry {
            distance_m: f64::from_bits(self.distance_m.load(Ordering::Relaxed)),
            altitude_m: Some(f64::from_bits(self.altitude_m.load(Ordering::Relaxed))).filter(|a| a.is_finite()),
            dvl_silent_s: if dvl_us == u64::MAX { 0.0 } else { t_us.saturating_sub(dvl_us) as f64 * 1e-6 },
            attitude_rpy_rad: load(&self.attitude_rpy_rad),
            position_m: self.position_at(t_us),
        }
    }

    /// The odometry's position at `t_us`, from the stored one moved by its velocity (at most a second).
    fn position_at(&self, t_us: u64) -> Option<[f64; 3]> {
        let dt_s = (t_us as f64 - self.position_us.load(Ordering::Relaxed) as f64) * 1e-6;
        let (p, v) = (load(&self.position_m)?, load(&self.velocity_mps)?);
        (dt_s.abs() <= 1.0).then(|| std::array::from_fn(|i| p[i] + v[i] * dt_s))
    }
}

/// Three f64 stored as bits; `None` when any is not finite.
fn load(values: &[AtomicU64; 3]) -> Option<[f64; 3]> {
    Some(values.each_ref().map(|a| f64::from_bits(a.load(Ordering::Relaxed))))
        .filter(|v| v.iter().all(|a| a.is_finite()))
}

/// The camera and vision threads: the camera thread reads frames and stamps them on arrival; the vision thread
/// looks at the newest one when the gate lets it through. A frame arriving while vision is busy is dropped.
#[allow(clippy::too_many_arguments)]
fn spawn_vision(
    source: CameraSource,
    mut front: ViewFrontEnd,
    log_images: Option<LogParams>,
    clock: Clock,
    odometry: Arc<VisionOdometry>,
    stop: Arc<AtomicBool>,
    tx: mpsc::Sender<VisionMessage>,
    counters: Arc<CameraCounters>,
) -> Result<std::thread::JoinHandle<ViewFrontEnd>> {
    let (frame_tx, frame_rx) = std::sync::mpsc::sync_channel::<(u64, opencv::core::Mat)>(1);
    let name = source.to_string();
    let camera_stop = stop.clone();
    let camera_tx = tx.clone();
    std::thread::Builder::new().name("camera".into()).spawn(move || {
        let mut camera = Camera::new(source);
        camera.skip_existing();
        let mut down = false;
        while !camera_stop.load(Ordering::Relaxed) {
            let frame = camera.read();
            counters.bad.store(camera.bad_frames, Ordering::Relaxed);
            if camera.is_down() != down {
                down = camera.is_down();
                let message =
                    if down { VisionMessage::CameraDown(name.clone()) } else { VisionMessage::CameraUp(name.clone()) };
                let _ = camera_tx.try_send(message);
            }
            match frame {
                Ok(Some(frame)) => {
                    let t_us = clock.now_us();
                    counters.frames.fetch_add(1, Ordering::Relaxed);
                    if frame_tx.try_send((t_us, frame.image)).is_err() {
                        counters.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                Err(e) => {
                    tracing::warn!("camera: {e}");
                    std::thread::sleep(Duration::from_millis(200));
                }
            }
        }
    })?;
    let vision = std::thread::Builder::new().name("vision".into()).spawn(move || {
        let mut processed = 0usize;
        while !stop.load(Ordering::Relaxed) {
            let Ok((t_us, image)) = frame_rx.recv_timeout(Duration::from_millis(100)) else { continue };
            let at = odometry.at(t_us);
            match front.frame_use(t_us, &at) {
                FrameUse::Skip => continue,
                FrameUse::Track => {
                    match front.track(t_us, &at, &image) {
                        Ok(Some(motion)) => {
                            if tx.blocking_send(VisionMessage::Motion(motion)).is_err() {
                                break;
                            }
                        }
                        Ok(None) => {}
                        Err(e) => tracing::warn!("vision: {e}"),
                    }
                    continue;
                }
                FrameUse::View => {}
            }
            match front.process(t_us, &at, &image) {
                Ok(view) => {
                    let templates = front.templates();
                    // The dive log keeps every Nth looked-at frame: encode only those.
                    let mut jpeg = Vec::new();
                    if let Some(log) = log_images.as_ref().filter(|log| processed % log.camera_every == 0) {
                        match log_jpeg(&image, log.camera_width_px, log.camera_jpeg_quality) {
                            Ok(bytes) => jpeg = bytes,
                            Err(e) => tracing::warn!("{e}"),
                        }
                    }
                    processed += 1;
                    if tx.blocking_send(VisionMessage::View(view, templates, jpeg)).is_err() {
                        break;
                    }
                }
                Err(e) => tracing::warn!("vision: {e}"),
            }
        }
        front
    })?;
    Ok(vision)
}

enum DvlMessage {
    Report(DvlReport),
    BadLine(String),
    /// Said once per session (the DVL speaks an old protocol).
    Warning(&'static str),
}

async fn run_async(params: &ProgramParams, options: RunOptions) -> Result<RunSummary> {
    let clock = Clock::new();
    let started = clock.now_us();
    let mut link = Link::open(&options.link, clock).await.with_context(|| format!("opening {}", options.link))?;
    match link.local_addr {
        Some(a) => tracing::info!("link {} open on {a}", options.link),
        None => tracing::info!("link {} opening", options.link),
    }
    let mut companion =
        Companion::new(params.slam.clone(), params.inputs.clone(), params.companion.clone(), options.companion.clone())
            .context("parameters")?;
    let MapSession { mut front, earlier_dives, report: mut map_report } =
        open_maps(&options.maps, params, options.camera.is_some(), &mut companion)?;
    let (dvl_tx, mut dvl_rx) = mpsc::channel::<(u64, DvlMessage)>(64);
    if let Some(addr) = options.wl_dvl.clone() {
        tokio::spawn(wl_dvl_task(addr, dvl_tx, clock));
    } else {
        drop(dvl_tx);
    }
    let (vision_tx, mut vision_rx) = mpsc::channel::<VisionMessage>(16);
    let vision_odometry = Arc::new(VisionOdometry::new());
    let stop_threads = Arc::new(AtomicBool::new(false));
    let counters = Arc::new(CameraCounters::default());
    let mut vision_open = options.camera.is_some();
    let mut log =
        DiveLog::open(options.mcap.as_deref(), options.foxglove.as_deref(), &params.log).with_context(|| {
            format!("the dive log ({})", options.mcap.as_ref().map_or("live".into(), |p| p.display().to_string()))
        })?;
    if let Some(addr) = log.as_ref().and_then(DiveLog::live_addr) {
        eprintln!("foxglove: serving on ws://{addr}");
    }
    let mut vision_thread = None;
    if let Some(source) = options.camera.clone() {
        let log_images = log.as_ref().map(|_| params.log.clone());
        let front = front.take().context("vision front end")?;
        vision_thread = Some(spawn_vision(
            source,
            front,
            log_images,
            clock,
            vision_odometry.clone(),
            stop_threads.clone(),
            vision_tx,
            counters.clone(),
        )?);
    } else {
        drop(vision_tx);
    }
    let mut splitters = Splitters { signing: options.signing.clone(), ..Splitters::default() };
    let mut summary = RunSummary::default();
    let mut ticker = tokio::time::interval(Duration::from_millis(5));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let deadline = options.duration_s.map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s));
    let stop = shutdown_signal();
    tokio::pin!(stop);
    let mut dvl_open = options.wl_dvl.is_some();
    loop {
        tokio::select! {
            event = link.events.recv() => match event {
                Some((t_us, LinkEvent::Bytes { bytes, from })) => {
                    for (header, message) in splitters.push(from, &bytes) {
                        companion.tick(t_us);
                        companion.on_mavlink(t_us, &header, &message);
                        if let Some(log) = &mut log {
                            log_or_warn(log.mavlink_in(t_us, &header, &message));
                        }
                        pin_autopilot(&companion, &link, from, &header, &message);
                    }
                }
                Some((t_us, LinkEvent::Up(what))) => {
                    splitters.clear();
                    companion.note(t_us, Level::Info, format!("link up: {what}"));
                }
                Some((t_us, LinkEvent::Down(why))) => {
                    summary.link_downs += 1;
                    companion.note(t_us, Level::Info, format!("link down: {why} (reconnecting)"));
                }
                None => anyhow::bail!("the link task ended"),
            },
            message = dvl_rx.recv(), if dvl_open => match message {
                Some((t_us, DvlMessage::Report(DvlReport::Velocity { delta_m, dt_s, .. }))) => {
                    summary.dvl_reports += 1;
                    companion.tick(t_us);
                    companion.on_dvl(t_us, delta_m, dt_s);
                }
                Some((t_us, DvlMessage::Report(DvlReport::Invalid))) => {
                    summary.dvl_reports += 1;
                    companion.on_dvl_invalid(t_us);
                }
                Some((_, DvlMessage::BadLine(why))) => {
                    summary.dvl_bad_lines += 1;
                    tracing::debug!("{why}");
                }
                Some((t_us, DvlMessage::Warning(text))) => companion.note(t_us, Level::Warning, text.to_string()),
                None => dvl_open = false,
            },
            message = vision_rx.recv(), if vision_open => match message {
                Some(VisionMessage::View(view, templates, jpeg)) => {
                    summary.views += 1;
                    summary.templates = templates;
                    summary.views_recognised += usize::from(!view.new);
                    if let Some(m) = view.camera_motion {
                        companion.on_camera_motion(m.from_us, m.to_us, m.heading_change_rad, m.offset_m);
                    }
                    companion.on_view(view.view_input());
                    if let Some(log) = &mut log {
                        log_or_warn(log.view(&jpeg, &view));
                    }
                }
                Some(VisionMessage::Motion(m)) => {
                    companion.on_camera_motion(m.from_us, m.to_us, m.heading_change_rad, m.offset_m);
                }
                Some(VisionMessage::CameraDown(name)) => {
                    companion.note(clock.now_us(), Level::Warning, format!("camera {name} lost: running on odometry, reopening"));
                }
                Some(VisionMessage::CameraUp(name)) => {
                    companion.note(clock.now_us(), Level::Info, format!("camera {name} back"));
                }
                None => vision_open = false,
            },
            _ = ticker.tick() => {
                let now_us = clock.now_us();
                companion.tick(now_us);
                vision_odometry.store(&companion, now_us);
            }
            _ = &mut stop => break,
            _ = sleep_until(deadline) => break,
        }
        flush(&mut companion, &link, log.as_mut(), options.signing.as_ref(), clock.now_us());
    }
    let t_us = clock.now_us();
    stop_threads.store(true, Ordering::Relaxed);
    drop(vision_rx); // a vision thread waiting to send gives up, and hands its front end (the templates) back
    if let Some(thread) = vision_thread {
        front = Some(thread.join().map_err(|_| anyhow::anyhow!("the vision thread panicked"))?);
    }
    companion.shutdown(t_us);
    flush(&mut companion, &link, log.as_mut(), options.signing.as_ref(), t_us);
    if let Some(log) = log.take() {
        log.finish(t_us, companion.slam()).context("finishing the dive log")?;
    }
    let record = DiveRecord {
        source: options.link.to_string(),
        start_us: started,
        end_us: t_us,
        experiences: companion.slam().experience_map().map_or(0, |m| m.experiences().len()),
        templates: front.as_ref().map_or(0, |f| f.templates()),
    };
    save_map(&options.maps, &companion, front.as_ref(), &earlier_dives, record, &mut map_report)?;
    if options.maps.any() {
        summary.map = Some(map_report);
    }
    link.flush(Duration::from_millis(500)).await;
    summary.duration_s = (t_us - started) as f64 * 1e-6;
    summary.bad_frames = splitters.bad_frames();
    (summary.unsigned_refused, summary.bad_signatures) = splitters.refused();
    summary.send_drops = link.dropped();
    summary.receive_drops = crate::io::link::receive_drops();
    summary.rejected_inputs = companion.fuser().rejected.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    summary.experiences = companion.slam().experience_map().map_or(0, |m| m.experiences().len());
    summary.companion = companion.stats.clone();
    summary.camera_frames = counters.frames.load(Ordering::Relaxed);
    summary.camera_frames_dropped = counters.dropped.load(Ordering::Relaxed);
    summary.camera_frames_bad = counters.bad.load(Ordering::Relaxed);
    Ok(summary)
}

/// One frame splitter per datagram source (a UDP link may carry several senders, whose partial frames must not be
/// joined), or one for a stream.
#[derive(Default)]
struct Splitters {
    by_source: std::collections::HashMap<Option<std::net::SocketAddr>, FrameSplitter>,
    signing: Option<Signing>,
    retired: [usize; 3],
}

/// More sources than this (a scan, a spoofer changing ports) and the splitters start afresh.
const MAX_SOURCES: usize = 32;

impl Splitters {
    fn push(&mut self, from: Option<std::net::SocketAddr>, bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
        if !self.by_source.contains_key(&from) && self.by_source.len() >= MAX_SOURCES {
            self.clear();
        }
        let signing = &self.signing;
        self.by_source.entry(from).or_insert_with(|| FrameSplitter::with_signing(signing.clone())).push(bytes)
    }

    fn counts(&self) -> [usize; 3] {
        let mut counts = self.retired;
        for s in self.by_source.values() {
            counts[0] += s.bad_frames;
            counts[1] += s.unsigned_refused;
            counts[2] += s.bad_signatures;
        }
        counts
    }

    fn clear(&mut self) {
        self.retired = self.counts();
        self.by_source.clear();
    }

    fn bad_frames(&self) -> usize {
        self.counts()[0]
    }

    /// Frames refused by signing: unsigned, badly signed.
    fn refused(&self) -> (usize, usize) {
        let c = self.counts();
        (c[1], c[2])
    }
}

/// On UDP, the estimates go to the address the autopilot's HEARTBEAT came from (not to whoever sent last).
fn pin_autopilot(
    companion: &Companion,
    link: &Link,
    from: Option<std::net::SocketAddr>,
    header: &MavHeader,
    message: &MavMessage,
) {
    let Some(from) = from else { return };
    let is_heartbeat = matches!(message, MavMessage::HEARTBEAT(_));
    if is_heartbeat
        && companion.autopilot_id() == Some((header.system_id as u8, header.component_id))
        && link.peer() != Some(from)
    {
        tracing::info!("link: sending to the autopilot at {from}");
        link.set_peer(from);
    }
}

async fn sleep_until(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

/// Sends what the companion produced, and logs it.
fn flush(companion: &mut Companion, link: &Link, log: Option<&mut DiveLog>, signing: Option<&Signing>, t_us: u64) {
    let drained = companion.drain();
    for (header, message) in &drained.messages {
        link.send(encode_v2_signed(*header, message, signing));
    }
    if let Some(log) = log {
        log_or_warn(log.companion(t_us, &crate::replay::produced(&drained), companion.slam()));
    }
}

/// The dive log failing (a full disk) must not stop the vehicle's navigation: warn, once a second at most.
fn log_or_warn(result: Result<(), crate::io::dive_log::LogError>) {
    static LAST: std::sync::Mutex<Option<std::time::Instant>> = std::sync::Mutex::new(None);
    if let Err(e) = result {
        let mut last = LAST.lock().unwrap_or_else(|p| p.into_inner());
        if last.is_none_or(|t| t.elapsed() > Duration::from_secs(1)) {
            *last = Some(std::time::Instant::now());
            tracing::warn!("dive log: {e}");
        }
    }
}

/// Resolves on SIGINT or SIGTERM (Ctrl-C elsewhere).
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match (signal(SignalKind::interrupt()), signal(SignalKind::terminate())) {
            (Ok(mut int), Ok(mut term)) => {
                tokio::select! {
                    _ = int.recv() => {},
                    _ = term.recv() => {},
                }
            }
            _ => std::future::pending().await,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Reads a Water Linked DVL's JSON lines over TCP, reconnecting with back-off; each report is stamped on arrival.
async fn wl_dvl_task(addr: String, tx: mpsc::Sender<(u64, DvlMessage)>, clock: Clock) {
    let mut backoff = Duration::from_millis(250);
    let mut reader = DvlReader::new();
    loop {
        match tokio::net::TcpStream::connect(addr.as_str()).await {
            Ok(stream) => {
                tracing::info!("DVL connected at {addr}");
                backoff = Duration::from_millis(250);
                let mut lines = tokio::io::BufReader::new(stream).lines();
                loop {
                    match lines.next_line().await {
                        Ok(Some(line)) => {
                            let parsed = reader.line(&line);
                            if let Some(text) = reader.take_warning() {
                                let _ = tx.try_send((clock.now_us(), DvlMessage::Warning(text)));
                            }
                            let message = match parsed {
                                Ok(Some(report)) => DvlMessage::Report(report),
                                Ok(None) => continue,
                                Err(why) => DvlMessage::BadLine(why.to_string()),
                            };
                            if tx.try_send((clock.now_us(), message)).is_err() && tx.is_closed() {
                                return;
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            tracing::warn!("DVL {addr}: {e}");
                            break;
                        }
                    }
                }
                tracing::warn!("DVL at {addr} disconnected: reconnecting");
            }
            Err(e) => tracing::debug!("DVL connect {addr}: {e}"),
        }
        if tx.is_closed() {
            return;
        }
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(Duration::from_secs(5));
    }
}

impl RunSummary {
    /// The end-of-session summary as one line of text.
    pub fn text(&self) -> String {
        let c = &self.companion;
        format!(
            "{:.0} s: {} estimates sent, {} odometry steps, {} experiences, {} loop closures, {} resets, autopilot lost {} / regained {} / rebooted {}, {} bad frames",
            self.duration_s,
            c.estimates,
            c.steps,
            self.experiences,
            c.loop_closures,
            c.resets,
            c.autopilot_lost,
            c.autopilot_regained,
            c.autopilot_reboots,
            self.bad_frames
        )
    }
}
