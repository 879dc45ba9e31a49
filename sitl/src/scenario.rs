//! Scenario files (`sitl/scenarios/*.toml`): the path, the vehicle and its sensors. Every scenario is fully
//! deterministic from its `seed`. Parsing is strict: an unknown key is an error naming it.

use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::camera::{CameraSpec, WaterSpec};
use crate::world::WorldSpec;

/// A scenario that cannot be used.
#[derive(Debug, Error)]
pub enum ScenarioError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Invalid TOML, an unknown key, or a wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What is wrong (names the key).
        message: String,
    },
    /// A value out of range.
    #[error("scenario key `{key}`: {reason}")]
    Invalid {
        /// Dotted key.
        key: &'static str,
        /// What is allowed.
        reason: String,
    },
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name, for reports.
    pub name: String,
    /// Seed of every random process (sensor noise, faults, the path's wander and speed, the random DVL lock losses).
    /// `hippo3d-sitl generate --seed N` replaces it (and `world.seed`, unless `--world-seed` is given).
    pub seed: u64,
    /// The path the vehicle follows.
    pub path: PathSpec,
    /// Vehicle kinematics and timing.
    #[serde(default)]
    pub vehicle: VehicleSpec,
    /// Flat seabed depth below the surface, metres (the rendered world will refine it).
    pub seabed_depth_m: f64,
    /// Sensor models.
    #[serde(default)]
    pub sensors: SensorSpec,
    /// The seabed world the camera sees.
    #[serde(default)]
    pub world: WorldSpec,
    /// The camera.
    #[serde(default)]
    pub camera: CameraSpec,
    /// Water and lights.
    #[serde(default)]
    pub water: WaterSpec,
    /// Other traffic on a real vehicle's link and the quirks of a GCS's log (all off by default).
    #[serde(default)]
    pub link_noise: LinkNoiseSpec,
}

/// The path: waypoints flown in order, `laps` times.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathSpec {
    /// Waypoints [north, east, depth] in metres, in the NED frame whose origin is the start position's
    /// surface point (depth is positive down).
    pub waypoints: Vec<[f64; 3]>,
    /// Times the waypoint list is flown (the vehicle returns to the first waypoint between laps).
    #[serde(default = "one")]
    pub laps: usize,
    /// Cruise speed, metres per second.
    pub speed_mps: f64,
    /// Largest turn rate, radians per second.
    #[serde(default = "default_yaw_rate")]
    pub max_yaw_rate_radps: f64,
    /// Largest vertical speed, metres per second.
    #[serde(default = "default_vertical_speed")]
    pub max_vertical_speed_mps: f64,
    /// A waypoint is reached within this horizontal distance, metres.
    #[serde(default = "default_acceptance")]
    pub acceptance_radius_m: f64,
    /// Lap-to-lap wander: every waypoint after the start is moved, on every lap independently, by a random
    /// horizontal offset with this σ on each of the along-track and cross-track axes, metres (0: exact waypoints).
    #[serde(default)]
    pub wander_m: f64,
    /// Speed variation: the cruise speed is multiplied by 1 + `speed_variation` · n(t), n a slowly varying random
    /// process of σ 1 (clamped so the factor stays in [0.5, 1.5]); a fraction (0: constant speed).
    #[serde(default)]
    pub speed_variation: f64,
    /// Correlation time of that variation, seconds.
    #[serde(default = "default_speed_variation_period")]
    pub speed_variation_period_s: f64,
    /// Hold this heading, degrees from north, for the whole dive and move sideways or backwards as needed (an ROV
    /// facing a wall and strafing along it). Unset: the vehicle turns to face the next waypoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
}

fn default_speed_variation_period() -> f64 {
    60.0
}

fn one() -> usize {
    1
}
fn default_yaw_rate() -> f64 {
    0.25
}
fn default_vertical_speed() -> f64 {
    0.2
}
fn default_acceptance() -> f64 {
    0.5
}

/// Vehicle kinematics and clocks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleSpec {
    /// Truth sampling rate, hertz (≥ 50).
    pub truth_rate_hz: f64,
    /// Amplitude of the slow roll and pitch motion (waves, tether), radians.
    pub sway_amplitude_rad: f64,
    /// Period of that motion, seconds.
    pub sway_period_s: f64,
    /// Autopilot uptime when the dive starts, seconds (time_boot_ms starts there).
    pub boot_offset_s: f64,
    /// UNIX time of the dive's start, seconds (the tlog's record stamps and SYSTEM_TIME).
    pub start_unix_s: f64,
    /// Heading at the start, radians from north.
    pub start_yaw_rad: f64,
}

impl Default for VehicleSpec {
    fn default() -> Self {
        Self {
            truth_rate_hz: 50.0,
            sway_amplitude_rad: 0.03,
            sway_period_s: 7.0,
            boot_offset_s: 30.0,
            start_unix_s: 1_780_000_000.0,
            start_yaw_rad: 0.0,
        }
    }
}

/// Sensor models, each with its rate and noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSpec {
    /// AHRS attitude.
    pub attitude: AttitudeSpec,
    /// The DVL as VISION_POSITION_DELTA.
    pub dvl: DvlSpec,
    /// The pressure sensor as SCALED_PRESSURE2 (or another instance).
    pub depth: DepthSpec,
    /// The altimeter as DISTANCE_SENSOR.
    pub altitude: AltitudeSpec,
}

/// ATTITUDE (and optionally ATTITUDE_QUATERNION).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttitudeSpec {
    /// Hertz.
    pub rate_hz: f64,
    /// σ of white noise on roll, pitch and yaw, radians.
    pub noise_rad: f64,
    /// σ of the yaw random walk, radians per √second (slow compass drift).
    pub yaw_drift_rad_per_sqrt_s: f64,
    /// A constant drift of the heading, radians per second (a gyro-integrated heading without a usable compass).
    pub yaw_rate_bias_radps: f64,
    /// σ of a further constant heading drift drawn once from the seed, radians per second (0: none), so that
    /// dives of other seeds drift differently.
    pub yaw_rate_bias_sigma_radps: f64,
    /// Also send ATTITUDE_QUATERNION.
    pub quaternion: bool,
}

impl Default for AttitudeSpec {
    fn default() -> Self {
        Self {
            rate_hz: 50.0,
            noise_rad: 0.002,
            yaw_drift_rad_per_sqrt_s: 0.0005,
            yaw_rate_bias_radps: 0.0,
            yaw_rate_bias_sigma_radps: 0.0,
            quaternion: false,
        }
    }
}

/// The DVL (Doppler velocity log), sent as the BlueOS DVL drivers do: VISION_POSITION_DELTA with `time_usec` 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DvlSpec {
    /// Hertz.
    pub rate_hz: f64,
    /// σ of white noise on each body velocity component, metres per second.
    pub noise_mps: f64,
    /// Scale error (measured = (1 + scale) · true).
    pub scale_error: f64,
    /// σ of a further scale error drawn once from the seed (0: none).
    pub scale_error_sigma: f64,
    /// Constant body-frame bias, metres per second [forward, right, down].
    pub bias_mps: [f64; 3],
    /// Bottom lock is held between these altitudes, metres.
    pub min_altitude_m: f64,
    /// See `min_altitude_m`.
    pub max_altitude_m: f64,
    /// Intervals [start, end] in seconds from the dive start with no DVL output (lost lock).
    pub dropouts_s: Vec<[f64; 2]>,
    /// Bottom-lock losses at random times drawn from the seed, besides `dropouts_s` (unset: none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub random_dropouts: Option<RandomDropouts>,
    /// Reported confidence while locked, percent.
    pub confidence: f64,
}

impl Default for DvlSpec {
    fn default() -> Self {
        Self {
            rate_hz: 5.0,
            noise_mps: 0.01,
            scale_error: 0.005,
            scale_error_sigma: 0.0,
            bias_mps: [0.002, -0.001, 0.0],
            min_altitude_m: 0.3,
            max_altitude_m: 50.0,
            dropouts_s: Vec::new(),
            random_dropouts: None,
            confidence: 95.0,
        }
    }
}

/// Random bottom-lock losses (`sensors.dvl.random_dropouts`): the first starts at a uniform time in
/// [`after_s`, `after_s` + `every_s`], each next one `every_s` · U(0.5, 1.5) after the previous one's start; each
/// lasts U(`min_s`, `max_s`). While lock is lost the DVL sends nothing, and its first delta after the loss covers
/// only its last ping interval (the motion during the loss is never reported), as the Water Linked driver does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomDropouts {
    /// Mean time between the starts of two losses, seconds (at least 2 · `max_s`).
    pub every_s: f64,
    /// Shortest loss, seconds.
    pub min_s: f64,
    /// Longest loss, seconds.
    pub max_s: f64,
    /// No loss starts before this time from the dive start, seconds.
    #[serde(default = "default_dropouts_after")]
    pub after_s: f64,
}

fn default_dropouts_after() -> f64 {
    30.0
}

/// A Bar30-like pressure sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthSpec {
    /// Hertz.
    pub rate_hz: f64,
    /// Which SCALED_PRESSURE message carries it: 1 (SCALED_PRESSURE, the autopilot's first barometer, as on a
    /// BlueROV2 whose external sensor is the first), 2 (SCALED_PRESSURE2, the usual BlueROV2 set-up) or 3
    /// (SCALED_PRESSURE3).
    pub instance: u8,
    /// Also send the enclosure's own barometer (the autopilot board's, inside the dry hull: about constant) on this
    /// instance (1, 2 or 3; not `instance`). Unset: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enclosure_instance: Option<u8>,
    /// The enclosure's pressure, hectopascals.
    pub enclosure_pressure_hpa: f64,
    /// σ of its noise, hectopascals.
    pub enclosure_noise_hpa: f64,
    /// Its temperature (the electronics warm it), °C.
    pub enclosure_temperature_c: f64,
    /// σ of white noise, hectopascals.
    pub noise_hpa: f64,
    /// Pressure at the surface, hectopascals.
    pub surface_pressure_hpa: f64,
    /// Water density, kilograms per cubic metre (1025 sea, 997 fresh).
    pub water_density_kgpm3: f64,
    /// Water temperature, °C.
    pub temperature_c: f64,
}

impl Default for DepthSpec {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            instance: 2,
            enclosure_instance: None,
            enclosure_pressure_hpa: 1000.0,
            enclosure_noise_hpa: 0.05,
            enclosure_temperature_c: 31.0,
            noise_hpa: 0.2,
            surface_pressure_hpa: 1013.25,
            water_density_kgpm3: 1025.0,
            temperature_c: 12.0,
        }
    }
}

/// A downward altimeter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AltitudeSpec {
    /// Hertz.
    pub rate_hz: f64,
    /// σ of white noise, metres.
    pub noise_m: f64,
    /// Range, metres.
    pub max_range_m: f64,
}

impl Default for AltitudeSpec {
    fn default() -> Self {
        Self { rate_hz: 10.0, noise_m: 0.02, max_range_m: 50.0 }
    }
}

/// What else a real vehicle's link carries, and how a GCS records it (`[link_noise]`). All off by default.
/// The ids: a GCS is system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER, as QGroundControl); the camera manager
/// on BlueOS is system 1, component 100 (MAV_COMP_ID_CAMERA); BlueOS itself is system 1, component 194
/// (MAV_COMP_ID_ONBOARD_COMPUTER2; 191 is the DVL driver's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct LinkNoiseSpec {
    /// HEARTBEAT from the GCS (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID) at 1 Hz.
    pub gcs_heartbeat: bool,
    /// HEARTBEAT from the camera (MAV_TYPE_CAMERA) at 1 Hz.
    pub camera_heartbeat: bool,
    /// HEARTBEAT from BlueOS (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz.
    pub blueos_heartbeat: bool,
    /// Fraction of frames written (or sent, live) with a wrong checksum, drawn from the seed; 0 ..= 0.5.
    pub bad_crc_fraction: f64,
    /// Record stamps as QGroundControl writes them: UNIX time truncated to the millisecond (µs field, ms resolution).
    pub qgc_stamps: bool,
}

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ScenarioError::Read { path: path.display().to_string(), source })?;
        Self::from_toml(&text).map_err(|e| match e {
            ScenarioError::Parse { message, .. } => ScenarioError::Parse { path: path.display().to_string(), message },
            other => other,
        })
    }

    /// Parses and validates scenario text.
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let scenario: Scenario = toml::from_str(text)
            .map_err(|e| ScenarioError::Parse { path: "scenario".into(), message: e.to_string() })?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Parses scenario text and applies seed overrides: `seed` replaces the scenario's `seed` and, unless
    /// `world_seed` is given, `world.seed` too; `world_seed` replaces only `world.seed`. Returns the scenario and
    /// its text with the seeds actually used written in (the text unchanged without overrides), so that the text
    /// regenerates the same dive.
    pub fn with_seeds(text: &str, seed: Option<u64>, world_seed: Option<u64>) -> Result<(Self, String), ScenarioError> {
        let mut scenario = Self::from_toml(text)?;
        if seed.is_none() && world_seed.is_none() {
            return Ok((scenario, text.to_string()));
        }
        let file_seeds = (scenario.seed, scenario.world.seed);
        scenario.seed = seed.unwrap_or(scenario.seed);
        scenario.world.seed = world_seed.or(seed).unwrap_or(scenario.world.seed);
        let edited = edit_seeds(text, scenario.seed, scenario.world.seed, file_seeds);
        if Self::from_toml(&edited).is_ok_and(|s| s == scenario) {
            return Ok((scenario, edited));
        }
        // A layout the line editor does not know (inline tables, dotted keys): write the whole scenario out.
        let whole = toml::to_string(&scenario)
            .map_err(|e| ScenarioError::Parse { path: "scenario".into(), message: e.to_string() })?;
        let whole = format!(
            "# `{}` with seed {} and world seed {} (written by hippo3d-sitl)\n{whole}",
            scenario.name, scenario.seed, scenario.world.seed
        );
        match Self::from_toml(&whole) {
            Ok(s) if s == scenario => Ok((scenario, whole)),
            _ => Err(ScenarioError::Parse {
                path: "scenario".into(),
                message: "cannot write the overridden seeds into the scenario's copy".into(),
            }),
        }
    }

    /// The same site and path, flown from waypoint `k` (a second dive of the site that starts elsewhere): a closed
    /// path (last waypoint = first) is flown round from `k` back to `k`; an open one from `k` to its end. The
    /// waypoints stay in the site's frame, so the truths of both dives are in one frame (`truth-site.tum`).
    pub fn start_at_waypoint(&mut self, k: usize) -> Result<(), ScenarioError> {
        let w = &self.path.waypoints;
        let bad = |reason: String| Err(ScenarioError::Invalid { key: "start waypoint", reason });
        if k + 1 >= w.len() {
            return bad(format!("{k} is not a waypoint before the last of {}", w.len()));
        }
        let closed = w.first() == w.last();
        self.path.waypoints = if closed {
            let ring = &w[..w.len() - 1];
            (0..=ring.len()).map(|i| ring[(k + i) % ring.len()]).collect()
        } else {
            w[k..].to_vec()
        };
        self.validate()
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |key: &'static str, reason: &str| Err(ScenarioError::Invalid { key, reason: reason.to_string() });
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if self.path.waypoints.len() < 2 {
            return bad("path.waypoints", "needs at least two waypoints");
        }
        if self.path.waypoints.iter().flatten().any(|v| !v.is_finite()) {
            return bad("path.waypoints", "must be finite numbers");
        }
        if self.path.waypoints.iter().any(|w| w[2] < 0.0 || w[2] >= self.seabed_depth_m) {
            return bad("path.waypoints", "depths must be between the surface and the seabed");
        }
        if self.path.laps == 0 || self.path.laps > 1000 {
            return bad("path.laps", "must be 1 ..= 1000");
        }
        for (key, v) in [
            ("path.speed_mps", self.path.speed_mps),
            ("path.max_yaw_rate_radps", self.path.max_yaw_rate_radps),
            ("path.max_vertical_speed_mps", self.path.max_vertical_speed_mps),
            ("path.acceptance_radius_m", self.path.acceptance_radius_m),
            ("seabed_depth_m", self.seabed_depth_m),
            ("vehicle.sway_period_s", self.vehicle.sway_period_s),
            ("sensors.attitude.rate_hz", self.sensors.attitude.rate_hz),
            ("sensors.dvl.rate_hz", self.sensors.dvl.rate_hz),
            ("sensors.depth.rate_hz", self.sensors.depth.rate_hz),
            ("sensors.depth.water_density_kgpm3", self.sensors.depth.water_density_kgpm3),
            ("sensors.altitude.rate_hz", self.sensors.altitude.rate_hz),
        ] {
            if !positive(v) {
                return bad(key, "must be a finite number > 0");
            }
        }
        if self.path.speed_mps > 3.0 {
            return bad("path.speed_mps", "an ROV survey is below 3 m/s");
        }
        if !(self.vehicle.truth_rate_hz >= 50.0 && self.vehicle.truth_rate_hz <= 1000.0) {
            return bad("vehicle.truth_rate_hz", "must be 50 ..= 1000 Hz");
        }
        for (key, rate) in [
            ("sensors.attitude.rate_hz", self.sensors.attitude.rate_hz),
            ("sensors.dvl.rate_hz", self.sensors.dvl.rate_hz),
            ("sensors.depth.rate_hz", self.sensors.depth.rate_hz),
            ("sensors.altitude.rate_hz", self.sensors.altitude.rate_hz),
        ] {
            if rate > self.vehicle.truth_rate_hz {
                return bad(key, "cannot exceed vehicle.truth_rate_hz");
            }
        }
        let c = &self.camera;
        if !(c.width >= 16 && c.width <= 4096 && c.height >= 16 && c.height <= 4096) {
            return bad("camera.width", "width and height must be 16 ..= 4096 pixels");
        }
        if !(c.hfov_deg > 10.0 && c.hfov_deg < 170.0) {
            return bad("camera.hfov_deg", "must be between 10° and 170°");
        }
        if !(c.rate_hz > 0.0 && c.rate_hz <= 60.0) {
            return bad("camera.rate_hz", "must be in (0, 60] Hz");
        }
        if !(1..=100).contains(&c.jpeg_quality) {
            return bad("camera.jpeg_quality", "must be 1 ..= 100");
        }
        let w = &self.water;
        if w.attenuation_per_m
            .iter()
            .chain(&w.backscatter_colour)
            .chain([&w.turbidity_per_m, &w.light_power, &w.daylight, &w.noise_levels])
            .any(|v| !(v.is_finite() && *v >= 0.0))
        {
            return bad("water", "every value must be a finite number ≥ 0");
        }
        if !(self.world.pipe_radius_m > 0.0 && self.world.pipe_radius_m < 2.0) {
            return bad("world.pipe_radius_m", "must be in (0, 2) m");
        }
        if self.world.pipelines.iter().any(|l| l.len() < 2) {
            return bad("world.pipelines", "each pipeline needs at least two points");
        }
        if self.sensors.dvl.dropouts_s.iter().any(|d| !(d[0].is_finite() && d[1].is_finite() && d[0] < d[1])) {
            return bad("sensors.dvl.dropouts_s", "each interval must be [start, end] with start < end");
        }
        if let Some(r) = &self.sensors.dvl.random_dropouts {
            if !(positive(r.min_s) && positive(r.max_s) && r.min_s <= r.max_s) {
                return bad("sensors.dvl.random_dropouts", "needs 0 < min_s <= max_s");
            }
            if !(r.every_s.is_finite() && r.every_s >= 2.0 * r.max_s) {
                return bad("sensors.dvl.random_dropouts", "every_s must be at least 2 · max_s");
            }
            if !(r.after_s.is_finite() && r.after_s >= 0.0) {
                return bad("sensors.dvl.random_dropouts", "after_s must be ≥ 0");
            }
        }
        for (key, v) in [
            ("path.wander_m", self.path.wander_m),
            ("path.speed_variation", self.path.speed_variation),
            ("sensors.attitude.yaw_rate_bias_sigma_radps", self.sensors.attitude.yaw_rate_bias_sigma_radps),
            ("sensors.dvl.scale_error_sigma", self.sensors.dvl.scale_error_sigma),
            ("sensors.depth.enclosure_noise_hpa", self.sensors.depth.enclosure_noise_hpa),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, "must be a finite number ≥ 0");
            }
        }
        if self.path.wander_m > 5.0 {
            return bad("path.wander_m", "must be at most 5 m");
        }
        if self.path.speed_variation > 0.5 {
            return bad("path.speed_variation", "must be at most 0.5");
        }
        if !positive(self.path.speed_variation_period_s) {
            return bad("path.speed_variation_period_s", "must be a finite number > 0");
        }
        if self.path.heading_deg.is_some_and(|h| !h.is_finite()) {
            return bad("path.heading_deg", "must be a finite number");
        }
        let d = &self.sensors.depth;
        if !(1..=3).contains(&d.instance) {
            return bad("sensors.depth.instance", "must be 1, 2 or 3");
        }
        if let Some(e) = d.enclosure_instance {
            if !(1..=3).contains(&e) || e == d.instance {
                return bad(
                    "sensors.depth.enclosure_instance",
                    "must be 1, 2 or 3 and differ from sensors.depth.instance",
                );
            }
        }
        if !(self.link_noise.bad_crc_fraction >= 0.0 && self.link_noise.bad_crc_fraction <= 0.5) {
            return bad("link_noise.bad_crc_fraction", "must be in [0, 0.5]");
        }
        self.world.validate().map_err(|(key, reason)| ScenarioError::Invalid { key, reason: reason.to_string() })?;
        Ok(())
    }
}

/// The scenario text with its top-level `seed` and `[world]`'s `seed` lines replaced (or added), keeping the rest.
fn edit_seeds(text: &str, seed: u64, world_seed: u64, file_seeds: (u64, u64)) -> String {
    let mut lines: Vec<String> = Vec::new();
    let mut table = String::new();
    let (mut top_done, mut world_done, mut world_header) = (false, false, None);
    let mut first_header = None;
    for line in text.lines() {
        let trimmed = line.trim_start();
        if trimmed.starts_with('[') {
            table = trimmed.trim_start_matches('[').split(']').next().unwrap_or("").trim().to_string();
            first_header.get_or_insert(lines.len());
            if table == "world" && !trimmed.starts_with("[[") {
                world_header = Some(lines.len());
            }
        }
        let is_seed = trimmed.strip_prefix("seed").is_some_and(|rest| rest.trim_start().starts_with('='));
        if is_seed && table.is_empty() && !top_done {
            top_done = true;
            lines.push(format!("seed = {seed}  # set by --seed (the scenario file says {})", file_seeds.0));
            continue;
        }
        if is_seed && table == "world" && !world_done {
            world_done = true;
            lines.push(format!(
                "seed = {world_seed}  # set by --seed/--world-seed (the scenario file says {})",
                file_seeds.1
            ));
            continue;
        }
        lines.push(line.to_string());
    }
    if !top_done {
        lines.insert(first_header.unwrap_or(lines.len()), format!("seed = {seed}"));
        world_header = world_header.map(|w| w + 1);
    }
    if !world_done {
        match world_header {
            Some(at) => lines.insert(at + 1, format!("seed = {world_seed}  # set by --seed/--world-seed")),
            None => lines.extend([
                String::new(),
                "[world]".to_string(),
                format!("seed = {world_seed}  # set by --seed/--world-seed"),
            ]),
        }
    }
    let mut out = lines.join("\n");
    out.push('\n');
    out
}
