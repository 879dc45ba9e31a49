//! The companion's protocol logic (`../shared/MAVLINK.md`), deterministic and free of IO: messages in, messages
//! out, with the caller's clock as data. `run` drives it from sockets and the monotonic clock; `replay` drives it
//! from a .tlog with log time, so both publish the same estimates from the same inputs.
//!
//! What it does:
//! - HEARTBEAT at 1 Hz as the vehicle's system, component 197 (visual-inertial odometry), ONBOARD_CONTROLLER;
//! - finds the autopilot by its HEARTBEAT (ArduPilot or PX4), notices it going silent, coming back and rebooting
//!   (time_boot_ms going backwards), and redoes the start-up each time;
//! - requests the input rates with MAV_CMD_SET_MESSAGE_INTERVAL, one command in flight at a time (a COMMAND_ACK
//!   does not say which message a 511 was for), retried, and re-asserted periodically;
//! - answers TIMESYNC; sets the global origin only when told to (request it first, then the command, then the
//!   message);
//! - fuses the inputs, steps the SLAM, and publishes VISION_POSITION_ESTIMATE at a fixed rate, propagated between
//!   SLAM updates with the last DVL velocity and the latest attitude, `usec` strictly increasing, the covariance
//!   encoded for the autopilot, `reset_counter` incremented (rate-limited) when the estimate jumps, and nothing at
//!   all while the estimate is stale or too uncertain.

use std::collections::{BTreeMap, VecDeque};

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavEstimatorType, MavFrame, MavMessage, MavModeFlag, MavResult, MavSeverity, MavState,
    MavType, COMMAND_INT_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, ODOMETRY_DATA, STATUSTEXT_DATA, TIMESYNC_DATA,
};
use mavlink::MavHeader;
use nalgebra::{Isometry3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use super::inputs::{InputFuser, InputParams};
use crate::core::{Hippo3d, MapEvent, Params, ParamsError, StepOutput, ViewInput};
use crate::mavlink::encode::{self, Autopilot};

/// Our component id: MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY (BlueOS already uses 191).
pub const COMPONENT_ID: u8 = 197;

/// Companion settings (`[companion]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompanionParams {
    /// VISION_POSITION_ESTIMATE rate, hertz (15–30 for ArduPilot; PX4 gets at least `px4_min_output_rate_hz`).
    pub output_rate_hz: f64,
    /// The least output rate sent to PX4, hertz.
    pub px4_min_output_rate_hz: f64,
    /// Own HEARTBEAT period, seconds.
    pub heartbeat_period_s: f64,
    /// The autopilot is lost when its HEARTBEAT is older than this, seconds.
    pub autopilot_timeout_s: f64,
    /// Requested message rates are re-asserted this often (a GCS's REQUEST_DATA_STREAM overwrites them), seconds.
    pub interval_reassert_s: f64,
    /// A command without COMMAND_ACK is resent after this long, seconds …
    pub command_timeout_s: f64,
    /// … this many times in all before it is given up.
    pub command_attempts: u32,
    /// Requested ATTITUDE rate, hertz.
    pub attitude_rate_hz: f64,
    /// Requested SCALED_PRESSURE2 (depth) rate, hertz.
    pub pressure_rate_hz: f64,
    /// Requested DISTANCE_SENSOR (altitude) rate, hertz.
    pub distance_sensor_rate_hz: f64,
    /// The estimate is stale, and not sent, when the last SLAM update is older than this, seconds.
    pub max_propagation_s: f64,
    /// The estimate is not sent while its position σ is above this, metres.
    pub max_position_sigma_m: f64,
    /// Position σ added per second of propagation since the last SLAM update, metres per second.
    pub propagation_sigma_mps: f64,
    /// A jump of the estimate larger than both this (metres) …
    pub reset_jump_m: f64,
    /// … and this many position σ is announced with `reset_counter` + 1.
    pub reset_jump_sigmas: f64,
    /// At most one reset this often, seconds.
    pub reset_min_interval_s: f64,
    /// Also send ODOMETRY (331), frame LOCAL_FRD (20) → BODY_FRD (12).
    pub send_odometry: bool,
}

impl Default for CompanionParams {
    fn default() -> Self {
        Self {
            output_rate_hz: 20.0,
            px4_min_output_rate_hz: 30.0,
            heartbeat_period_s: 1.0,
            autopilot_timeout_s: 3.0,
            interval_reassert_s: 10.0,
            command_timeout_s: 1.0,
            command_attempts: 3,
            attitude_rate_hz: 50.0,
            pressure_rate_hz: 10.0,
            distance_sensor_rate_hz: 10.0,
            max_propagation_s: 1.0,
            max_position_sigma_m: 10.0,
            propagation_sigma_mps: 0.05,
            reset_jump_m: 0.5,
            reset_jump_sigmas: 2.0,
            reset_min_interval_s: 2.0,
            send_odometry: false,
        }
    }
}

impl CompanionParams {
    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), ParamsError> {
        use crate::core::params::{check, non_negative, positive};
        for (key, hz) in [
            ("companion.output_rate_hz", self.output_rate_hz),
            ("companion.px4_min_output_rate_hz", self.px4_min_output_rate_hz),
        ] {
            positive(key, hz)?;
            check(key, hz, hz <= 50.0, "must be ≤ 50 Hz (estimates must be at least 20 ms apart)")?;
        }
        positive("companion.heartbeat_period_s", self.heartbeat_period_s)?;
        positive("companion.autopilot_timeout_s", self.autopilot_timeout_s)?;
        positive("companion.interval_reassert_s", self.interval_reassert_s)?;
        positive("companion.command_timeout_s", self.command_timeout_s)?;
        positive("companion.attitude_rate_hz", self.attitude_rate_hz)?;
        positive("companion.pressure_rate_hz", self.pressure_rate_hz)?;
        positive("companion.distance_sensor_rate_hz", self.distance_sensor_rate_hz)?;
        positive("companion.max_propagation_s", self.max_propagation_s)?;
        positive("companion.max_position_sigma_m", self.max_position_sigma_m)?;
        positive("companion.reset_jump_m", self.reset_jump_m)?;
        positive("companion.reset_min_interval_s", self.reset_min_interval_s)?;
        non_negative("companion.propagation_sigma_mps", self.propagation_sigma_mps)?;
        non_negative("companion.reset_jump_sigmas", self.reset_jump_sigmas)?;
        let attempts = self.command_attempts;
        check("companion.command_attempts", attempts as f64, attempts >= 1, "must be at least 1")
    }
}

/// Which autopilot to talk to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AutopilotChoice {
    /// From the autopilot's HEARTBEAT (ArduPilot until one is seen).
    #[default]
    Auto,
    /// ArduPilot (ArduSub), whatever the HEARTBEAT says.
    ArduPilot,
    /// PX4, whatever the HEARTBEAT says.
    Px4,
}

/// Where the EKF's origin should be, when the user gives one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoOrigin {
    /// Latitude, degrees.
    pub latitude_deg: f64,
    /// Longitude, degrees.
    pub longitude_deg: f64,
    /// Altitude (AMSL), metres.
    pub altitude_m: f64,
}

impl GeoOrigin {
    /// Parses `LAT,LON,ALT` (degrees, degrees, metres).
    pub fn parse(text: &str) -> Result<Self, String> {
        let v: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>().map_err(|_| format!("origin `{text}`: `{s}` is not a number")))
            .collect::<Result<_, _>>()?;
        let [latitude_deg, longitude_deg, altitude_m] = v[..] else {
            return Err(format!("origin `{text}`: expected LAT,LON,ALT"));
        };
        if !(-90.0..=90.0).contains(&latitude_deg)
            || !(-180.0..=180.0).contains(&longitude_deg)
            || !(-1.0e4..=1.0e5).contains(&altitude_m)
        {
            return Err(format!(
                "origin `{text}`: latitude must be in [-90, 90], longitude in [-180, 180], altitude in metres"
            ));
        }
        Ok(Self { latitude_deg, longitude_deg, altitude_m })
    }
}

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
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Command {
    SetInterval { message_id: u32, interval_us: f32 },
    RequestOrigin,
    SetOrigin,
}

impl Command {
    fn id(&self) -> MavCmd {
        match self {
            Command::SetInterval { .. } => MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            Command::RequestOrigin => MavCmd::MAV_CMD_REQUEST_MESSAGE,
            Command::SetOrigin => MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct InFlight {
    command: Command,
    sent_us: u64,
    attempts: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OriginState {
    /// Not asked for, or done.
    Idle,
    /// Waiting for GPS_GLOBAL_ORIGIN after requesting it, until this time.
    Requested { until_us: u64 },
    /// Setting it.
    Setting,
    /// The autopilot has an origin.
    Known,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct AutopilotLink {
    system_id: u8,
    component_id: u8,
    kind: Autopilot,
    last_heartbeat_us: u64,
    last_boot_ms: Option<u32>,
    lost: bool,
}

/// What the last SLAM update said, for propagation.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LastUpdate {
    t_us: u64,
    map_from_odom: Isometry3<f64>,
    odom_from_body: Isometry3<f64>,
    position_sigma_m: f64,
    yaw_sigma_rad: f64,
}

/// Where inputs come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DvlSource {
    /// VISION_POSITION_DELTA on the MAVLink link (a DVL driver such as BlueOS's).
    #[default]
    Mavlink,
    /// A DVL read directly (Water Linked TCP JSON): VISION_POSITION_DELTA on the link is ignored.
    Direct,
}

/// Options of a companion session.
#[derive(Debug, Clone, Default)]
pub struct CompanionOptions {
    /// Which autopilot.
    pub autopilot: AutopilotChoice,
    /// Set the EKF origin here (only when given).
    pub origin: Option<GeoOrigin>,
    /// Where DVL velocities come from.
    pub dvl: DvlSource,
    /// Replaying a log: nothing can answer, so no command is sent (heartbeats and estimates are still produced).
    pub passive: bool,
}

/// The companion: protocol state, input fusion, the SLAM and the output.
pub struct Companion {
    params: CompanionParams,
    options: CompanionOptions,
    slam: Hippo3d,
    fuser: InputFuser,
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
}

const US: f64 = 1e6;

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
            fuser: InputFuser::new(inputs),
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
            outgoing: Vec::new(),
            events: Vec::new(),
            published: Vec::new(),
            steps: Vec::new(),
            stats: CompanionStats::default(),
        })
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
            MavMessage::GPS_GLOBAL_ORIGIN(_) if self.is_autopilot(from) => {
                if self.options.origin.is_some() && self.origin != OriginState::Known {
                    self.event(t_us, Level::Info, "the autopilot has a global origin".into());
                }
                self.origin = OriginState::Known;
            }
            MavMessage::VISION_POSITION_DELTA(_) if self.options.dvl == DvlSource::Direct => {}
            MavMessage::ATTITUDE(_)
            | MavMessage::ATTITUDE_QUATERNION(_)
            | MavMessage::SCALED_PRESSURE2(_)
            | MavMessage::VISION_POSITION_DELTA(_) => {
                if self.autopilot.is_some_and(|a| a.system_id != from.0) {
                    return; // another vehicle's
                }
                if let MavMessage::ATTITUDE(a) = message {
                    self.on_boot_time(t_us, from, a.time_boot_ms);
                }
                let odometry = self.fuser.on_message(t_us, message);
                self.log_rejections(t_us);
                if let Some(odometry) = odometry {
                    self.step(odometry);
                }
            }
            _ => {}
        }
    }

    /// A body-frame (FRD) DVL translation `delta_m` over `dt_s` from a directly connected DVL, received at `t_us`.
    pub fn on_dvl(&mut self, t_us: u64, delta_m: Vector3<f64>, dt_s: f64) {
        let odometry = self.fuser.on_dvl_delta(t_us, delta_m, dt_s);
        self.log_rejections(t_us);
        if let Some(odometry) = odometry {
            self.step(odometry);
        }
    }

    /// A report from a direct DVL that it has no bottom lock (counted; nothing is integrated).
    pub fn on_dvl_invalid(&mut self, t_us: u64) {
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

    fn is_autopilot(&self, from: (u8, u8)) -> bool {
        self.autopilot.is_some_and(|a| (a.system_id, a.component_id) == from)
    }

    fn on_heartbeat(&mut self, t_us: u64, from: (u8, u8), h: &HEARTBEAT_DATA) {
        let kind = match h.autopilot {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Autopilot::ArduPilot,
            MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
            _ => return, // a GCS, a camera, ourselves: not an autopilot
        };
        if matches!(h.mavtype, MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER) {
            return;
        }
        match &mut self.autopilot {
            Some(a) if (a.system_id, a.component_id) == from => {
                a.last_heartbeat_us = t_us;
                if a.lost {
                    a.lost = false;
                    self.stats.autopilot_regained += 1;
                    self.event(t_us, Level::Info, "autopilot link regained: redoing start-up".into());
                    self.start_up(t_us);
                }
            }
            Some(_) => {} // another autopilot on the same link: stay with the first
            None => {
                self.autopilot = Some(AutopilotLink {
                    system_id: from.0,
                    component_id: from.1,
                    kind,
                    last_heartbeat_us: t_us,
                    last_boot_ms: None,
                    lost: false,
                });
                let name = match kind {
                    Autopilot::ArduPilot => "ArduPilot",
                    Autopilot::Px4 => "PX4",
                };
                self.event(
                    t_us,
                    Level::Info,
                    format!("autopilot found: {name}, system {} component {}", from.0, from.1),
                );
                self.start_up(t_us);
                if !self.started {
                    self.started = true;
                    self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Hippo3D started");
                }
            }
        }
    }

    fn on_boot_time(&mut self, t_us: u64, from: (u8, u8), time_boot_ms: u32) {
        let Some(a) = self.autopilot.as_mut().filter(|a| (a.system_id, a.component_id) == from) else {
            return;
        };
        let rebooted = a.last_boot_ms.is_some_and(|prev| time_boot_ms.saturating_add(1000) < prev);
        a.last_boot_ms = Some(time_boot_ms);
        if rebooted {
            self.stats.autopilot_reboots += 1;
            self.event(t_us, Level::Warning, "autopilot rebooted: redoing start-up, resetting its position".into());
            self.reset_wanted = true; // the EKF restarted: let it take our position at once
            self.start_up(t_us);
        }
    }

    /// Start-up steps 3–5: rates, then the origin (when given); TIMESYNC is answered throughout.
    fn start_up(&mut self, t_us: u64) {
        self.queue.clear();
        self.in_flight = None;
        if self.options.passive {
            return;
        }
        self.queue_intervals();
        self.next_reassert_us = t_us + us(self.params.interval_reassert_s);
        if self.options.origin.is_some() {
            self.origin = OriginState::Idle;
            self.queue.push_back(Command::RequestOrigin);
        }
        self.pump_commands(t_us);
    }

    fn queue_intervals(&mut self) {
        for (message_id, hz) in [
            (30, self.params.attitude_rate_hz),
            (137, self.params.pressure_rate_hz),
            (132, self.params.distance_sensor_rate_hz),
        ] {
            let command = Command::SetInterval { message_id, interval_us: (1e6 / hz) as f32 };
            if !self.queue.contains(&command) && self.in_flight.map(|f| f.command) != Some(command) {
                self.queue.push_back(command);
            }
        }
    }

    fn on_ack(&mut self, t_us: u64, command: MavCmd, result: MavResult) {
        let Some(flight) = self.in_flight.filter(|f| f.command.id() == command) else {
            return;
        };
        self.in_flight = None;
        let accepted = result == MavResult::MAV_RESULT_ACCEPTED;
        match flight.command {
            Command::SetInterval { message_id, interval_us } => {
                if accepted {
                    self.stats.intervals_accepted += 1;
                } else {
                    self.stats.intervals_refused += 1;
                    self.event(
                        t_us,
                        Level::Warning,
                        format!("the autopilot refused message {message_id} every {interval_us:.0} µs: {result:?}"),
                    );
                }
            }
            Command::RequestOrigin => {
                if accepted && self.origin != OriginState::Known {
                    self.origin = OriginState::Requested { until_us: t_us + us(2.0) };
                } else if !accepted {
                    self.set_origin(t_us);
                }
            }
            Command::SetOrigin => match result {
                MavResult::MAV_RESULT_ACCEPTED => {
                    self.stats.origin_sets += 1;
                    self.origin = OriginState::Known;
                    self.event(t_us, Level::Info, "global origin set".into());
                }
                MavResult::MAV_RESULT_DENIED => {
                    // ArduPilot refuses once the origin is set this boot.
                    self.origin = OriginState::Known;
                    self.event(t_us, Level::Info, "global origin already set on the autopilot".into());
                }
                _ => self.set_origin_by_message(t_us),
            },
        }
        self.pump_commands(t_us);
    }

    fn set_origin(&mut self, _t_us: u64) {
        if self.origin != OriginState::Known {
            self.origin = OriginState::Setting;
            self.queue.push_front(Command::SetOrigin);
        }
    }

    #[allow(deprecated)] // SET_GPS_GLOBAL_ORIGIN is deprecated in favour of the command, which some firmware lacks
    fn set_origin_by_message(&mut self, t_us: u64) {
        let Some(o) = self.options.origin else { return };
        let (target_system, _) = self.target();
        self.send(MavMessage::SET_GPS_GLOBAL_ORIGIN(mavlink::dialects::ardupilotmega::SET_GPS_GLOBAL_ORIGIN_DATA {
            latitude: (o.latitude_deg * 1e7).round() as i32,
            longitude: (o.longitude_deg * 1e7).round() as i32,
            altitude: (o.altitude_m * 1000.0).round() as i32,
            target_system,
            time_usec: t_us,
        }));
        self.stats.origin_sets += 1;
        self.origin = OriginState::Known;
        self.event(
            t_us,
            Level::Info,
            "global origin sent with SET_GPS_GLOBAL_ORIGIN (the command is unsupported)".into(),
        );
    }

    /// Sends the next queued command when none is in flight; resends or gives up a command without an ACK.
    fn pump_commands(&mut self, t_us: u64) {
        if let Some(f) = self.in_flight {
            if t_us < f.sent_us + us(self.params.command_timeout_s) {
                return;
            }
            if f.attempts < self.params.command_attempts {
                self.in_flight = Some(InFlight { sent_us: t_us, attempts: f.attempts + 1, ..f });
                self.send_command(f.command, f.attempts);
                return;
            }
            self.in_flight = None;
            self.stats.commands_unacknowledged += 1;
            self.event(t_us, Level::Warning, format!("no COMMAND_ACK for {:?}", f.command));
            match f.command {
                Command::RequestOrigin => self.set_origin(t_us),
                Command::SetOrigin => self.set_origin_by_message(t_us),
                Command::SetInterval { .. } => {}
            }
        }
        if let Some(command) = self.queue.pop_front() {
            self.in_flight = Some(InFlight { command, sent_us: t_us, attempts: 1 });
            self.send_command(command, 0);
        }
    }

    fn send_command(&mut self, command: Command, confirmation: u32) {
        let (target_system, target_component) = self.target();
        let long = |command, param1, param2| {
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1,
                param2,
                param3: 0.0,
                param4: 0.0,
                param5: 0.0,
                param6: 0.0,
                param7: 0.0,
                command,
                target_system,
                target_component,
                confirmation: confirmation.min(255) as u8,
            })
        };
        let message = match command {
            Command::SetInterval { message_id, interval_us } => {
                long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, message_id as f32, interval_us)
            }
            Command::RequestOrigin => long(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0),
            Command::SetOrigin => {
                let Some(o) = self.options.origin else { return };
                MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                    param1: 0.0,
                    param2: 0.0,
                    param3: 0.0,
                    param4: 0.0,
                    x: (o.latitude_deg * 1e7).round() as i32,
                    y: (o.longitude_deg * 1e7).round() as i32,
                    z: o.altitude_m as f32,
                    command: MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
                    target_system,
                    target_component,
                    frame: MavFrame::MAV_FRAME_GLOBAL,
                    current: 0,
                    autocontinue: 0,
                })
            }
        };
        self.send(message);
    }

    fn step(&mut self, odometry: crate::core::OdometryInput) {
        let out = match self.slam.step(&odometry) {
            Ok(out) => out,
            Err(e) => {
                self.stats.core_rejections += 1;
                tracing::debug!("core refused an input: {e}");
                return;
            }
        };
        self.stats.steps += 1;
        if let Some(prev) = self.last_update {
            self.distance_m += (out.odom_from_body.translation.vector - prev.odom_from_body.translation.vector).norm();
        }
        let map_from_odom = out.map_from_body * out.odom_from_body.inverse();
        // How far the estimate of this pose moved compared with the previous correction: a jump to announce.
        if let Some(prev) = self.last_update {
            let before = (prev.map_from_odom * out.odom_from_body).translation.vector;
            let jump = out.map_from_body.translation.vector - before;
            if jump.norm() < 1e-3 {
                self.pending_jump = Vector3::zeros();
            } else {
                self.pending_jump += jump;
            }
            let threshold = self.params.reset_jump_m.max(self.params.reset_jump_sigmas * prev.position_sigma_m);
            if self.pending_jump.norm() > threshold {
                self.reset_wanted = true;
                self.pending_jump = Vector3::zeros();
            }
        }
        for e in &out.events {
            if let MapEvent::LoopClosure { from, to, jump_m } = e {
                self.stats.loop_closures += 1;
                let text = format!("loop closure: experience {from} recognised as {to}, correction {jump_m:.2} m");
                self.event(out.t_us, Level::Info, text);
            }
        }
        self.last_update = Some(LastUpdate {
            t_us: out.t_us,
            map_from_odom,
            odom_from_body: out.odom_from_body,
            position_sigma_m: out.position_sigma_m,
            yaw_sigma_rad: out.yaw_sigma_rad,
        });
        self.steps.push(out);
    }

    /// The estimate at `t_us`, propagated from the last SLAM update with the last DVL velocity and the latest
    /// attitude; `Err` says why there is none.
    pub fn estimate(&self, t_us: u64) -> Result<(Isometry3<f64>, f64, f64), &'static str> {
        let Some(u) = self.last_update else { return Err("no SLAM update yet") };
        let dt_s = t_us.saturating_sub(u.t_us) as f64 / US;
        if dt_s > self.params.max_propagation_s {
            return Err("stale: no odometry");
        }
        let attitude = self
            .fuser
            .latest_attitude()
            .filter(|(t, _)| t.abs_diff(t_us) as f64 / US <= self.params.max_propagation_s)
            .map_or(u.odom_from_body.rotation, |(_, q)| q);
        let v_body = self.fuser.last_velocity_body().unwrap_or_else(Vector3::zeros);
        let position = u.odom_from_body.translation.vector + attitude * v_body * dt_s;
        let odom_from_body = Isometry3::from_parts(Translation3::from(position), attitude);
        let pose = u.map_from_odom * odom_from_body;
        let sigma = u.position_sigma_m + self.params.propagation_sigma_mps * dt_s;
        if sigma.is_nan() || sigma > self.params.max_position_sigma_m {
            return Err("too uncertain");
        }
        Ok((pose, sigma, u.yaw_sigma_rad))
    }

    fn output_period_us(&self) -> u64 {
        let hz = match self.autopilot_kind() {
            Autopilot::Px4 => self.params.output_rate_hz.max(self.params.px4_min_output_rate_hz),
            Autopilot::ArduPilot => self.params.output_rate_hz,
        };
        us(1.0 / hz)
    }

    /// Advances the clock to `t_us`: heartbeats, command retries, rate re-assertion, link-loss detection and the
    /// estimates due. Call it often (live: every few milliseconds; replay: before every record).
    pub fn tick(&mut self, t_us: u64) {
        if t_us >= self.next_heartbeat_us {
            self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
            self.next_heartbeat_us = t_us + us(self.params.heartbeat_period_s);
        }
        if let Some(a) = self.autopilot.filter(|a| !a.lost) {
            if t_us.saturating_sub(a.last_heartbeat_us) as f64 / US > self.params.autopilot_timeout_s {
                self.autopilot.as_mut().expect("checked").lost = true;
                self.stats.autopilot_lost += 1;
                self.queue.clear();
                self.in_flight = None;
                self.event(t_us, Level::Warning, "autopilot silent: link lost (SLAM and logging continue)".into());
            } else {
                if t_us >= self.next_reassert_us && !self.options.passive {
                    self.queue_intervals();
                    self.next_reassert_us = t_us + us(self.params.interval_reassert_s);
                }
                if let OriginState::Requested { until_us } = self.origin {
                    if t_us >= until_us {
                        self.set_origin(t_us); // accepted but no GPS_GLOBAL_ORIGIN came: none is set
                    }
                }
                self.pump_commands(t_us);
            }
        }
        if t_us >= self.next_output_us {
            let period = self.output_period_us();
            self.next_output_us = if self.next_output_us == 0 || t_us >= self.next_output_us + period {
                t_us + period
            } else {
                self.next_output_us + period
            };
            self.publish(t_us);
        }
    }

    fn publish(&mut self, t_us: u64) {
        let (pose, sigma, yaw_sigma) = match self.estimate(t_us) {
            Ok(e) => e,
            Err(reason) => {
                if self.sending {
                    self.sending = false;
                    self.stats.output_stops += 1;
                    self.event(t_us, Level::Warning, format!("estimate {reason}: stopped sending"));
                    self.status_text(MavSeverity::MAV_SEVERITY_WARNING, "Hippo3D lost: not sending");
                }
                return;
            }
        };
        if t_us <= self.last_usec {
            return;
        }
        if !self.sending {
            self.sending = true;
            if self.ever_sent {
                self.reset_wanted = true; // resume with reset_counter + 1
                self.event(t_us, Level::Info, "estimate valid again: sending".into());
                self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Hippo3D relocalised");
            }
            self.ever_sent = true;
        }
        let min_interval = us(self.params.reset_min_interval_s);
        if self.reset_wanted && self.last_reset_us.is_none_or(|last| t_us >= last + min_interval) {
            self.reset_wanted = false;
            self.reset_counter = self.reset_counter.wrapping_add(1);
            self.last_reset_us = Some(t_us);
            self.stats.resets += 1;
            let text = format!("estimate jump: reset_counter {}", self.reset_counter);
            self.event(t_us, Level::Info, text);
        }
        let kind = self.autopilot_kind();
        match encode::vision_position_estimate(t_us, &pose, sigma, yaw_sigma, kind, self.reset_counter) {
            Ok(message) => self.send(message),
            Err(e) => {
                self.event(t_us, Level::Warning, format!("estimate not sent: {e}"));
                return;
            }
        }
        if self.params.send_odometry {
            if let Some(message) = self.odometry_message(t_us, &pose, sigma, yaw_sigma, kind) {
                self.send(message);
            }
        }
        self.last_usec = t_us;
        self.stats.estimates += 1;
        self.published.push(Published {
            t_us,
            map_from_body: pose,
            position_sigma_m: sigma,
            reset_counter: self.reset_counter,
        });
    }

    fn odometry_message(
        &self,
        t_us: u64,
        pose: &Isometry3<f64>,
        sigma: f64,
        yaw_sigma: f64,
        kind: Autopilot,
    ) -> Option<MavMessage> {
        let covariance = encode::covariance(kind, sigma, yaw_sigma).ok()?;
        let v = self.fuser.last_velocity_body().unwrap_or_else(Vector3::zeros);
        let velocity_covariance = encode::covariance(kind, self.params.propagation_sigma_mps.max(0.01), 0.05).ok()?;
        let (t, q) = (pose.translation.vector, pose.rotation);
        let fields = [t.x, t.y, t.z, q.w, q.i, q.j, q.k, v.x, v.y, v.z];
        if !fields.iter().all(|f| f.is_finite()) {
            return None;
        }
        let quality = (100.0 * (1.0 - sigma / self.params.max_position_sigma_m)).clamp(1.0, 100.0) as i8;
        Some(MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: t_us,
            x: t.x as f32,
            y: t.y as f32,
            z: t.z as f32,
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            vx: v.x as f32,
            vy: v.y as f32,
            vz: v.z as f32,
            // Not estimated; the autopilots take body rates from their own gyros (and nothing non-finite is sent).
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
            pose_covariance: covariance,
            velocity_covariance,
            frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            reset_counter: self.reset_counter,
            estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
            quality,
        }))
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

    /// The current reset counter.
    pub fn reset_counter(&self) -> u8 {
        self.reset_counter
    }
}
