//! The companion: the product's second pure component (`../shared/MAVLINK.md`). Deterministic and free of IO:
//! MAVLink messages, DVL reports and views in, messages and plain records out, with the caller's clock as data. It
//! may use the core and the `mavlink` crate's message types; never sockets, files, clocks or the edges. `run`
//! drives it from sockets and the monotonic clock; `replay` drives it from a .tlog with log time, so both publish
//! the same estimates from the same inputs.
//!
//! - [`params`]: `[companion]` and a session's options.
//! - [`startup`]: HEARTBEAT at 1 Hz as the vehicle's system, component 197, ONBOARD_CONTROLLER; the input rates
//!   requested with MAV_CMD_SET_MESSAGE_INTERVAL, one command in flight at a time (a COMMAND_ACK does not say which
//!   message a 511 was for), retried and re-asserted; the global origin only when told to (requested first, then
//!   the command, then the message).
//! - [`health`]: the autopilot found by its HEARTBEAT (ArduPilot or PX4), noticed going silent, coming back and
//!   rebooting (time_boot_ms going backwards), the start-up redone each time.
//! - [`inputs`]: attitude, depth and DVL deltas fused into odometry samples.
//! - [`publisher`]: the SLAM stepped, VISION_POSITION_ESTIMATE at a fixed rate, propagated between SLAM updates,
//!   `usec` strictly increasing, the covariance encoded for the autopilot ([`encode`]), `reset_counter`
//!   incremented (rate-limited) when the estimate jumps, nothing while the estimate is stale or too uncertain.
//! - This file: the state, the dispatch of incoming messages, TIMESYNC answers, events and counters.

pub mod encode;
mod health;
pub mod inputs;
pub mod params;
mod publisher;
mod startup;

use std::collections::{BTreeMap, VecDeque};

use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity, STATUSTEXT_DATA, TIMESYNC_DATA};
use mavlink::MavHeader;
use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use self::encode::Autopilot;
use self::health::AutopilotLink;
use self::inputs::{DvlDeadReckoning, InputFuser, InputParams};
use self::publisher::LastUpdate;
use self::startup::{Command, InFlight, OriginState};
use crate::core::{Hippo3d, Params, ParamsError, StepOutput, ViewInput};

pub use self::params::{
    AutopilotChoice, CompanionOptions, CompanionParams, DvlSource, GeoOrigin, MapParams, PublishBeforeFix, COMPONENT_ID,
};

/// How important an event is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Level {
    /// Routine.
    Info,
    /// Something is wrong or degraded.
    Warning,
}

/// Something notable, for the log and the MCAP file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    /// When, µs on the companion's clock.
    pub t_us: u64,
    /// How important.
    pub level: Level,
    /// What happened.
    pub text: String,
}

/// A published estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Published {
    /// The `usec` sent (µs on the companion's clock).
    pub t_us: u64,
    /// The pose sent: map (NED) from body (FRD).
    pub map_from_body: Isometry3<f64>,
    /// One-sigma position error sent, metres.
    pub position_sigma_m: f64,
    /// The reset counter sent.
    pub reset_counter: u8,
}

/// Counters over the session.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CompanionStats {
    /// Messages received, by name.
    pub messages_in: BTreeMap<String, usize>,
    /// Messages sent, by name.
    pub messages_out: BTreeMap<String, usize>,
    /// Odometry steps of the SLAM.
    pub steps: usize,
    /// Inputs the core refused.
    pub core_rejections: usize,
    /// View observations given to the SLAM.
    pub views: usize,
    /// Loop closures.
    pub loop_closures: usize,
    /// Times the vehicle was found on a loaded map (0 or 1 a dive).
    pub relocalisations: usize,
    /// Estimates published.
    pub estimates: usize,
    /// Resets announced (reset_counter increments).
    pub resets: usize,
    /// Message-rate requests acknowledged as accepted, refused, and never acknowledged.
    pub intervals_accepted: usize,
    /// See `intervals_accepted`.
    pub intervals_refused: usize,
    /// See `intervals_accepted`.
    pub commands_unacknowledged: usize,
    /// TIMESYNC requests answered.
    pub timesyncs_answered: usize,
    /// The autopilot went silent, came back, rebooted.
    pub autopilot_lost: usize,
    /// See `autopilot_lost`.
    pub autopilot_regained: usize,
    /// See `autopilot_lost`.
    pub autopilot_reboots: usize,
    /// Times sending stopped because the estimate was stale or too uncertain.
    pub output_stops: usize,
    /// Origin set by us (command or message).
    pub origin_sets: usize,
    /// Messages ignored because of who sent them, by message and source (`ATTITUDE from 1/154`): attitude, depth and
    /// COMMAND_ACK from anyone but the autopilot's component, DVL deltas from outside `dvl_components`, anything
    /// from another system, and inputs heard before the autopilot's HEARTBEAT.
    pub ignored: BTreeMap<String, usize>,
    /// The barometer used for depth (`scaled_pressure`, `scaled_pressure2` or `scaled_pressure3`), if any.
    pub depth_source: Option<String>,
    /// Streams needed for navigation that never arrived (filled by [`Companion::missing_inputs`]).
    pub missing_inputs: Vec<String>,
}

/// At most this many distinct sources are counted in `ignored`; the rest are counted together.
const MAX_IGNORED_SOURCES: usize = 64;

/// The companion: protocol state, input fusion, the SLAM and the output.
pub struct Companion {
    params: CompanionParams,
    options: CompanionOptions,
    slam: Hippo3d,
    /// With a map loaded from an earlier dive: what to send before the fix.
    map: Option<MapParams>,
    fuser: InputFuser,
    /// The DVL's own dead reckoning beside the SLAM, when kept ([`Self::keep_dvl_dead_reckoning`]).
    dead_reckoning: Option<DvlDeadReckoning>,
    autopilot: Option<AutopilotLink>,
    started: bool,
    sequence: u8,
    next_heartbeat_us: u64,
    next_reassert_us: u64,
    queue: VecDeque<Command>,
    in_flight: Option<InFlight>,
    origin: OriginState,
    last_update: Option<LastUpdate>,
    next_output_us: u64,
    last_usec: u64,
    sending: bool,
    ever_sent: bool,
    reset_counter: u8,
    last_reset_us: Option<u64>,
    reset_wanted: bool,
    pending_jump: Vector3<f64>,
    rejections_logged: BTreeMap<&'static str, usize>,
    distance_m: f64,
    first_tick_us: Option<u64>,
    autopilot_found_us: Option<u64>,
    attitude_heard: bool,
    dvl_heard: bool,
    missing_reported: bool,
    depth_reported: Option<(&'static str, bool)>,
    outgoing: Vec<(MavHeader, MavMessage)>,
    events: Vec<Event>,
    published: Vec<Published>,
    steps: Vec<StepOutput>,
    /// Counters.
    pub stats: CompanionStats,
}

/// What a companion produced since it was last drained.
#[derive(Debug, Default)]
pub struct Drained {
    /// Frames to send, headers built (system id = the vehicle's, component 197, MAVLink 2).
    pub messages: Vec<(MavHeader, MavMessage)>,
    /// Notable events.
    pub events: Vec<Event>,
    /// Estimates published (also among `messages`).
    pub published: Vec<Published>,
    /// SLAM step outputs.
    pub steps: Vec<StepOutput>,
    /// The DVL's own dead reckoning, when kept ([`Companion::keep_dvl_dead_reckoning`]): µs and `odom_from_body`.
    pub dead_reckoning: Vec<(u64, Isometry3<f64>)>,
}

const US: f64 = 1e6;

/// µs from seconds.
fn us(seconds: f64) -> u64 {
    (seconds * US).round() as u64
}

impl Companion {
    /// A companion with its settings; fails on invalid parameters.
    pub fn new(
        slam: Params,
        inputs: InputParams,
        params: CompanionParams,
        options: CompanionOptions,
    ) -> Result<Self, ParamsError> {
        params.validate()?;
        inputs.validate()?;
        Ok(Self {
            slam: Hippo3d::new(slam)?,
            map: None,
            fuser: InputFuser::new(inputs),
            dead_reckoning: None,
            params,
            options,
            autopilot: None,
            started: false,
            sequence: 0,
            next_heartbeat_us: 0,
            next_reassert_us: u64::MAX,
            queue: VecDeque::new(),
            in_flight: None,
            origin: OriginState::Idle,
            last_update: None,
            next_output_us: 0,
            last_usec: 0,
            sending: false,
            ever_sent: false,
            reset_counter: 1,
            last_reset_us: None,
            reset_wanted: false,
            pending_jump: Vector3::zeros(),
            rejections_logged: BTreeMap::new(),
            distance_m: 0.0,
            first_tick_us: None,
            autopilot_found_us: None,
            attitude_heard: false,
            dvl_heard: false,
            missing_reported: false,
            depth_reported: None,
            outgoing: Vec::new(),
            events: Vec::new(),
            published: Vec::new(),
            steps: Vec::new(),
            stats: CompanionStats::default(),
        })
    }

    /// Navigates on a map from an earlier dive (its SLAM state, after `begin_dive`), before the first input.
    pub fn load_map(&mut self, slam: Hippo3d, params: MapParams) {
        self.slam = slam;
        self.map = Some(params);
    }

    /// The SLAM.
    pub fn slam(&self) -> &Hippo3d {
        &self.slam
    }

    /// The input fuser (its counters: rejections, bridged DVL gaps).
    pub fn fuser(&self) -> &InputFuser {
        &self.fuser
    }

    /// The autopilot kind the covariance is encoded for.
    pub fn autopilot_kind(&self) -> Autopilot {
        match self.options.autopilot {
            AutopilotChoice::ArduPilot => Autopilot::ArduPilot,
            AutopilotChoice::Px4 => Autopilot::Px4,
            AutopilotChoice::Auto => self.autopilot.map_or(Autopilot::ArduPilot, |a| a.kind),
        }
    }

    /// The autopilot's (system, component), once its HEARTBEAT has been heard.
    pub fn autopilot_id(&self) -> Option<(u8, u8)> {
        self.autopilot.map(|a| (a.system_id, a.component_id))
    }

    /// The vehicle's system id (1 until the autopilot is heard).
    pub fn system_id(&self) -> u8 {
        self.autopilot.map_or(1, |a| a.system_id)
    }

    /// Takes everything produced since the last call.
    pub fn drain(&mut self) -> Drained {
        Drained {
            messages: std::mem::take(&mut self.outgoing),
            events: std::mem::take(&mut self.events),
            published: std::mem::take(&mut self.published),
            steps: std::mem::take(&mut self.steps),
            dead_reckoning: self.dead_reckoning.as_mut().map_or_else(Vec::new, DvlDeadReckoning::take),
        }
    }

    /// Records an event from outside the companion (the link going down, a camera failing).
    pub fn note(&mut self, t_us: u64, level: Level, text: String) {
        self.event(t_us, level, text);
    }

    fn event(&mut self, t_us: u64, level: Level, text: String) {
        match level {
            Level::Info => tracing::info!("{text}"),
            Level::Warning => tracing::warn!("{text}"),
        }
        self.events.push(Event { t_us, level, text });
    }

    fn send(&mut self, message: MavMessage) {
        use mavlink::Message;
        *self.stats.messages_out.entry(message.message_name().to_string()).or_default() += 1;
        let header =
            MavHeader { system_id: self.system_id() as u32, component_id: COMPONENT_ID, sequence: self.sequence };
        self.sequence = self.sequence.wrapping_add(1);
        self.outgoing.push((header, message));
    }

    fn status_text(&mut self, severity: MavSeverity, text: &str) {
        self.send(MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: text.into(), id: 0, chunk_seq: 0 }));
    }

    fn target(&self) -> (u8, u8) {
        self.autopilot.map_or((1, 1), |a| (a.system_id, a.component_id))
    }

    /// One MAVLink message received at `t_us`.
    pub fn on_mavlink(&mut self, t_us: u64, header: &MavHeader, message: &MavMessage) {
        use mavlink::Message;
        *self.stats.messages_in.entry(message.message_name().to_string()).or_default() += 1;
        let from = (header.system_id as u8, header.component_id);
        match message {
            MavMessage::HEARTBEAT(h) => self.on_heartbeat(t_us, from, h),
            MavMessage::TIMESYNC(ts) if ts.tc1 == 0 => {
                self.stats.timesyncs_answered += 1;
                self.send(MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: (t_us as i64).saturating_mul(1000),
                    ts1: ts.ts1,
                    target_system: from.0,
                    target_component: from.1,
                }));
            }
            MavMessage::COMMAND_ACK(ack) if self.is_autopilot(from) => self.on_ack(t_us, ack.command, ack.result),
            MavMessage::COMMAND_ACK(_) => self.ignore(message, from),
            MavMessage::GPS_GLOBAL_ORIGIN(_) if self.is_autopilot(from) => {
                if self.options.origin.is_some() && self.origin != OriginState::Known {
                    self.event(t_us, Level::Info, "the autopilot has a global origin".into());
                }
                self.origin = OriginState::Known;
            }
            MavMessage::VISION_POSITION_DELTA(_) if self.options.dvl == DvlSource::Direct => {}
            MavMessage::ATTITUDE(_)
            | MavMessage::ATTITUDE_QUATERNION(_)
            | MavMessage::SCALED_PRESSURE(_)
            | MavMessage::SCALED_PRESSURE2(_)
            | MavMessage::SCALED_PRESSURE3(_) => {
                if !self.is_autopilot(from) {
                    self.ignore(message, from);
                    return;
                }
                if let MavMessage::ATTITUDE(a) = message {
                    self.on_boot_time(t_us, from, a.time_boot_ms);
                }
                self.attitude_heard |= matches!(message, MavMessage::ATTITUDE(_) | MavMessage::ATTITUDE_QUATERNION(_));
                self.fuse(t_us, message);
                self.watch_depth_source(t_us);
            }
            MavMessage::VISION_POSITION_DELTA(_) => {
                if !self.is_dvl(from) {
                    self.ignore(message, from);
                    return;
                }
                self.dvl_heard = true;
                self.fuse(t_us, message);
            }
            // The altitude, from the autopilot's rangefinder (its DVL driver's, or an altimeter's).
            MavMessage::DISTANCE_SENSOR(_) if self.is_autopilot(from) => self.fuse(t_us, message),
            MavMessage::DISTANCE_SENSOR(_) => self.ignore(message, from),
            _ => {}
        }
    }

    fn fuse(&mut self, t_us: u64, message: &MavMessage) {
        if let Some(dead_reckoning) = &mut self.dead_reckoning {
            dead_reckoning.on_message(t_us, message);
        }
        let odometry = self.fuser.on_message(t_us, message);
        self.log_rejections(t_us);
        if let Some(odometry) = odometry {
            self.step(odometry);
        }
    }

    /// Whether `from` may send DVL deltas: the vehicle's system, and a configured component if any are configured.
    fn is_dvl(&self, from: (u8, u8)) -> bool {
        let components = &self.params.dvl_components;
        self.autopilot.is_some_and(|a| a.system_id == from.0) && (components.is_empty() || components.contains(&from.1))
    }

    /// Counts a message ignored because of its sender.
    fn ignore(&mut self, message: &MavMessage, from: (u8, u8)) {
        use mavlink::Message;
        let name = message.message_name();
        let key = if self.autopilot.is_none() {
            format!("{name} before the autopilot's HEARTBEAT")
        } else {
            format!("{name} from {}/{}", from.0, from.1)
        };
        if self.stats.ignored.len() < MAX_IGNORED_SOURCES || self.stats.ignored.contains_key(&key) {
            *self.stats.ignored.entry(key).or_default() += 1;
        } else {
            *self.stats.ignored.entry("other sources".into()).or_default() += 1;
        }
    }

    /// Tells when the depth sensor is chosen (or `auto` changes its mind), and asks for its rate.
    fn watch_depth_source(&mut self, t_us: u64) {
        let source = self.fuser.depth_source();
        if source == self.depth_reported {
            return;
        }
        let requested_before = self.depth_reported.map(|(name, _)| name);
        self.depth_reported = source;
        let Some((name, settled)) = source else { return };
        self.stats.depth_source = Some(name.to_string());
        if settled && self.params_depth_auto() {
            let span = self.fuser.depth_range_hpa().map_or(String::new(), |(lo, hi)| format!(": {lo:.0}–{hi:.0} hPa"));
            self.event(
                t_us,
                Level::Info,
                format!("depth from {} (auto: its pressure behaves like water depth{span})", name.to_uppercase()),
            );
        }
        if requested_before != Some(name) && self.autopilot_connected() {
            self.queue_intervals();
        }
    }

    fn params_depth_auto(&self) -> bool {
        self.fuser.params().depth_source == self::inputs::DepthSource::Auto
    }

    /// The streams needed for navigation that have not been heard (all of them are needed but depth, without which
    /// the SLAM navigates on DVL and attitude alone). Also recorded in `stats.missing_inputs`.
    pub fn missing_inputs(&mut self) -> Vec<String> {
        let mut missing = Vec::new();
        if self.autopilot.is_none() {
            missing.push("no autopilot HEARTBEAT (ArduPilot or PX4) in this session: nothing was sent".to_string());
        } else {
            if !self.attitude_heard {
                missing.push("no attitude (ATTITUDE) from the autopilot: nothing to navigate on".to_string());
            }
            if self.fuser.depth_source().is_none() {
                missing.push(
                    "no depth sensor found (no SCALED_PRESSURE, SCALED_PRESSURE2 or SCALED_PRESSURE3 from the autopilot): depth from DVL alone"
                        .to_string(),
                );
            }
        }
        if !self.dvl_heard {
            missing.push(match self.options.dvl {
                DvlSource::Direct => "no DVL velocity from the Water Linked DVL: nothing to navigate on".to_string(),
                _ => "no DVL velocity (VISION_POSITION_DELTA) in this session: nothing to navigate on".to_string(),
            });
        }
        self.stats.missing_inputs = missing.clone();
        missing
    }

    /// Live: once, `missing_input_after_s` after start (or after the autopilot was found), says what is missing.
    fn report_missing(&mut self, t_us: u64) {
        if self.missing_reported {
            return;
        }
        let since = self.autopilot_found_us.or(self.first_tick_us).unwrap_or(t_us);
        if t_us.saturating_sub(since) < us(self.params.missing_input_after_s) {
            return;
        }
        self.missing_reported = true;
        for text in self.missing_inputs() {
            self.event(t_us, Level::Warning, text);
        }
    }

    /// A body-frame (FRD) DVL translation `delta_m` over `dt_s` from a directly connected DVL, received at `t_us`.
    pub fn on_dvl(&mut self, t_us: u64, delta_m: Vector3<f64>, dt_s: f64) {
        self.dvl_heard = true;
        let odometry = self.fuser.on_dvl_delta(t_us, delta_m, dt_s);
        self.log_rejections(t_us);
        if let Some(odometry) = odometry {
            self.step(odometry);
        }
    }

    /// A report from a direct DVL that it has no bottom lock (counted; nothing is integrated).
    pub fn on_dvl_invalid(&mut self, t_us: u64) {
        self.dvl_heard = true;
        *self.fuser_rejected("dvl velocity invalid") += 1;
        self.log_rejections(t_us);
    }

    fn fuser_rejected(&mut self, reason: &'static str) -> &mut usize {
        self.fuser.rejected.entry(reason).or_default()
    }

    /// A view observation (from the vision front end) at `t_us`.
    pub fn on_view(&mut self, view: ViewInput) {
        match self.slam.add_view(view) {
            Ok(()) => self.stats.views += 1,
            Err(e) => {
                self.stats.core_rejections += 1;
                tracing::debug!("core refused a view: {e}");
            }
        }
    }

    /// Logs the first rejection of each reason and then every power of ten.
    fn log_rejections(&mut self, t_us: u64) {
        // Called after every input: look closer only when a rejection was added.
        let total: usize = self.fuser.rejected.values().sum();
        if total == self.rejections_logged.values().sum::<usize>() {
            return;
        }
        let fresh: Vec<(&'static str, usize)> = self
            .fuser
            .rejected
            .iter()
            .filter(|(reason, n)| self.rejections_logged.get(*reason) != Some(n))
            .map(|(r, n)| (*r, *n))
            .collect();
        for (reason, n) in fresh {
            self.rejections_logged.insert(reason, n);
            if n == 1 || (n % 10 == 0 && (n as f64).log10().fract() == 0.0) {
                self.event(t_us, Level::Warning, format!("input rejected: {reason} ({n} so far)"));
            }
        }
    }

    /// Advances the clock to `t_us`: heartbeats, command retries, rate re-assertion, link-loss detection and the
    /// estimates due. Call it often (live: every few milliseconds; replay: before every record).
    pub fn tick(&mut self, t_us: u64) {
        self.first_tick_us.get_or_insert(t_us);
        self.report_missing(t_us);
        self.heartbeat_due(t_us);
        self.watch_autopilot(t_us);
        self.publish_due(t_us);
    }

    /// Shutting down at `t_us`: no more estimates, a STATUSTEXT saying so.
    pub fn shutdown(&mut self, t_us: u64) {
        self.sending = false;
        self.next_output_us = u64::MAX;
        self.event(t_us, Level::Warning, "Hippo3D stopped".into());
        self.status_text(MavSeverity::MAV_SEVERITY_WARNING, "Hippo3D stopped");
    }

    /// A one-line, pose-free state for logs: whether the estimate is being sent, the autopilot's state.
    pub fn is_sending(&self) -> bool {
        self.sending
    }

    /// Whether the autopilot is heard now.
    pub fn autopilot_connected(&self) -> bool {
        self.autopilot.is_some_and(|a| !a.lost)
    }

    /// Distance travelled by dead reckoning since the start, metres (for view gating).
    pub fn distance_m(&self) -> f64 {
        self.distance_m
    }

    /// The altitude above the seabed at `t_us`, when a downward rangefinder gives a fresh one, metres.
    pub fn altitude_m(&self, t_us: u64) -> Option<f64> {
        self.fuser.altitude_m(t_us)
    }

    /// Keeps the vehicle's own dead reckoning (DVL and attitude, no camera) beside the SLAM, from now on, for
    /// comparison ([`Drained::dead_reckoning`]).
    pub fn keep_dvl_dead_reckoning(&mut self) {
        self.dead_reckoning = Some(DvlDeadReckoning::new(self.fuser.params().clone()));
    }

    /// The latest attitude as roll, pitch and yaw (ZYX Euler angles), radians; `None` before any.
    pub fn attitude_rpy_rad(&self) -> Option<[f64; 3]> {
        self.fuser.latest_attitude().map(|(_, q)| {
            let (roll, pitch, yaw) = q.euler_angles();
            [roll, pitch, yaw]
        })
    }

    /// How long the DVL has been silent at `t_us` (since its last accepted delta), seconds; 0 before any.
    pub fn dvl_silent_s(&self, t_us: u64) -> f64 {
        self.fuser.dvl_silent_s(t_us).unwrap_or(0.0)
    }

    /// Takes the camera's motion from an image at `from_us` to one at `to_us`, as the two registered on the
    /// seabed (heading change, radians; offset forward and starboard in the level body frame then, metres): it
    /// fills the DVL gap it overlaps ([`InputFuser::on_camera_motion`]).
    pub fn on_camera_motion(&mut self, from_us: u64, to_us: u64, heading_change_rad: f64, offset_m: [f64; 2]) {
        self.fuser.on_camera_motion(from_us, to_us, heading_change_rad, offset_m);
    }

    /// The current reset counter.
    pub fn reset_counter(&self) -> u8 {
        self.reset_counter
    }
}
