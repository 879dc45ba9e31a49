//! The companion's parameters (`[companion]`) and a session's options: which autopilot, the origin, where the DVL
//! comes from. Plain data; the core's range checks.

use serde::{Deserialize, Serialize};

use crate::core::ParamsError;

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
    /// Requested rate of the depth sensor's SCALED_PRESSURE message (`inputs.depth_source`), hertz.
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
    /// VISION_POSITION_DELTA is taken from these components of the vehicle's system only; empty: from any of its
    /// components (attitude, depth and COMMAND_ACK always come from the autopilot's own component).
    pub dvl_components: Vec<u8>,
    /// A stream needed for navigation (attitude, depth, DVL) that has not arrived this long after the autopilot was
    /// found is reported missing, in the events and the summary, seconds.
    pub missing_input_after_s: f64,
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
            max_propagation_s: 5.0,
            max_position_sigma_m: 50.0,
            propagation_sigma_mps: 0.1,
            reset_jump_m: 0.5,
            reset_jump_sigmas: 2.0,
            reset_min_interval_s: 2.0,
            send_odometry: false,
            dvl_components: Vec::new(),
            missing_input_after_s: 10.0,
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
        positive("companion.missing_input_after_s", self.missing_input_after_s)?;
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

/// What to send before the vehicle is found on a map loaded from an earlier dive (`[map]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PublishBeforeFix {
    /// Nothing: the autopilot gets positions only in the map's frame.
    Nothing,
    /// The estimate in a provisional frame (this dive's odometry from where it started), so that position hold
    /// works from the start; the fix then moves it onto the map with `reset_counter` + 1.
    #[default]
    Provisional,
}

/// Maps from earlier dives (`[map]`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapParams {
    /// What to send until the vehicle is found on a loaded map.
    pub publish_before_fix: PublishBeforeFix,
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
