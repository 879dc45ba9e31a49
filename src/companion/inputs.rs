//! From autopilot messages to core inputs: attitude, depth and DVL deltas fused into odometry samples, every
//! refused input counted with its reason. Time is the caller's clock (log time in replay, the monotonic clock live).

use std::collections::BTreeMap;

use mavlink::dialects::ardupilotmega::{MavMessage, MavSensorOrientation};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::core::{BodyMotion, OdometryInput};

/// Input settings (`[inputs]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InputParams {
    /// Pressure at the surface, hectopascals.
    pub surface_pressure_hpa: f64,
    /// Water density, kg/m³ (1025 sea, 997 fresh).
    pub water_density_kgpm3: f64,
    /// An attitude older than this when a DVL delta arrives is stale, seconds.
    pub max_attitude_age_s: f64,
    /// A depth older than this is not used, seconds.
    pub max_depth_age_s: f64,
    /// An altitude (DISTANCE_SENSOR looking down) older than this is not used, seconds.
    pub max_altitude_age_s: f64,
    /// DVL deltas with a confidence below this are refused, percent.
    pub min_dvl_confidence: f64,
    /// Speeds above this are refused as absurd, metres per second.
    pub max_speed_mps: f64,
    /// A DVL gap (bottom lock lost, or deltas refused: no usable message) is bridged by holding the last body velocity
    /// for up to this long; the motion of the rest of a longer gap is lost (and the core's σ grows by it), seconds.
    pub max_dvl_gap_bridge_s: f64,
    /// The camera's motion between two images is refused when its velocity differs from the last measured one (the
    /// DVL's, or the camera's last accepted pair while the DVL is silent), in the level body frame, by more than
    /// `camera_velocity_slack_mps` + this × the time since that one: an ROV does not accelerate faster, and a
    /// registration that does (look-alike ripples, few features in a turn) is wrong. m/s².
    pub camera_max_accel_mps2: f64,
    /// See `camera_max_accel_mps2`: what the two measures may differ by at once, m/s.
    pub camera_velocity_slack_mps: f64,
    /// Which barometer is the water-pressure (depth) sensor.
    pub depth_source: DepthSource,
    /// `auto` takes an instance as the depth sensor once its pressure has spanned this much (a diving vehicle) while
    /// every other instance spanned less than a third of it, or once it reads `auto_depth_deep_hpa` above the
    /// surface; hectopascals (100 hPa ≈ 1 m of sea water).
    pub auto_depth_span_hpa: f64,
    /// See `auto_depth_span_hpa`: a pressure this far above the surface is water (no hull reaches it), hectopascals.
    pub auto_depth_deep_hpa: f64,
}

/// Which of the autopilot's barometers measures the water pressure. ArduPilot sends barometer instance 0, 1 and 2 as
/// SCALED_PRESSURE, SCALED_PRESSURE2 and SCALED_PRESSURE3, and which one is the external (Bar30-type) sensor depends
/// on the board: on many BlueROV2s it is SCALED_PRESSURE2, on others SCALED_PRESSURE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthSource {
    /// The instance whose pressure behaves like water depth (until one does, the one that varies most).
    Auto,
    /// SCALED_PRESSURE (barometer instance 0).
    ScaledPressure,
    /// SCALED_PRESSURE2 (instance 1).
    ScaledPressure2,
    /// SCALED_PRESSURE3 (instance 2).
    ScaledPressure3,
}

/// The SCALED_PRESSURE messages, by barometer instance.
const PRESSURE_MESSAGES: [(&str, u32); 3] =
    [("scaled_pressure", 29), ("scaled_pressure2", 137), ("scaled_pressure3", 143)];

impl DepthSource {
    /// The barometer instance (0, 1, 2) of a fixed source.
    fn instance(self) -> Option<usize> {
        match self {
            Self::Auto => None,
            Self::ScaledPressure => Some(0),
            Self::ScaledPressure2 => Some(1),
            Self::ScaledPressure3 => Some(2),
        }
    }
}

/// What one barometer instance has read so far, hectopascals.
#[derive(Debug, Clone, Copy)]
struct PressureSeen {
    min_hpa: f64,
    max_hpa: f64,
}

impl Default for InputParams {
    fn default() -> Self {
        Self {
            surface_pressure_hpa: 1013.25,
            water_density_kgpm3: 1025.0,
            max_attitude_age_s: 0.5,
            max_depth_age_s: 1.0,
            max_altitude_age_s: 2.0,
            min_dvl_confidence: 0.0,
            max_speed_mps: 5.0,
            max_dvl_gap_bridge_s: 5.0,
            camera_max_accel_mps2: 0.5,
            camera_velocity_slack_mps: 0.3,
            depth_source: DepthSource::Auto,
            auto_depth_span_hpa: 50.0,
            auto_depth_deep_hpa: 200.0,
        }
    }
}

impl InputParams {
    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), crate::core::ParamsError> {
        use crate::core::params::{check, positive};
        positive("inputs.surface_pressure_hpa", self.surface_pressure_hpa)?;
        positive("inputs.water_density_kgpm3", self.water_density_kgpm3)?;
        positive("inputs.max_attitude_age_s", self.max_attitude_age_s)?;
        positive("inputs.max_depth_age_s", self.max_depth_age_s)?;
        positive("inputs.max_altitude_age_s", self.max_altitude_age_s)?;
        positive("inputs.max_speed_mps", self.max_speed_mps)?;
        positive("inputs.max_dvl_gap_bridge_s", self.max_dvl_gap_bridge_s)?;
        positive("inputs.camera_max_accel_mps2", self.camera_max_accel_mps2)?;
        positive("inputs.camera_velocity_slack_mps", self.camera_velocity_slack_mps)?;
        positive("inputs.auto_depth_span_hpa", self.auto_depth_span_hpa)?;
        positive("inputs.auto_depth_deep_hpa", self.auto_depth_deep_hpa)?;
        let c = self.min_dvl_confidence;
        check("inputs.min_dvl_confidence", c, (0.0..=100.0).contains(&c), "must be in [0, 100] percent")
    }
}

/// Fuses the latest attitude and depth with each DVL delta.
#[derive(Debug, Clone)]
pub struct InputFuser {
    params: InputParams,
    attitude: Option<(u64, UnitQuaternion<f64>)>,
    depth: Option<(u64, f64)>,
    /// The last altitude above the seabed (a downward DISTANCE_SENSOR), metres.
    altitude: Option<(u64, f64)>,
    last_odometry_us: Option<u64>,
    /// The attitude of the last odometry sample.
    last_odometry_attitude: Option<UnitQuaternion<f64>>,
    /// The last DVL body velocity, m/s.
    last_velocity_body: Option<Vector3<f64>>,
    /// The camera's last accepted image pair: when it ended (µs) and its velocity in the level body frame
    /// (forward, starboard), m/s.
    last_camera_velocity: Option<(u64, [f64; 2])>,
    /// Per barometer instance, what it has read.
    pressures: [Option<PressureSeen>; 3],
    /// The instance used for depth, and whether `auto` has settled on it.
    depth_instance: Option<usize>,
    depth_settled: bool,
    /// DVL gaps bridged, and the time bridged, seconds.
    pub gaps_bridged: usize,
    /// See `gaps_bridged`.
    pub bridged_s: f64,
    /// The camera's motion between successive images, as registered on the seabed, that a DVL gap may still
    /// need ([`Self::on_camera_motion`]).
    camera_motion: Vec<CameraSegment>,
    /// Of `bridged_s`'s gaps, the time whose motion the camera measured instead, seconds.
    pub camera_s: f64,
    /// Refused inputs by reason.
    pub rejected: BTreeMap<&'static str, usize>,
}

/// The camera's horizontal motion from one image to the next, north and east, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CameraSegment {
    from_us: u64,
    to_us: u64,
    ned_m: [f64; 2],
}

/// The camera's measure of a DVL gap still open ([`InputFuser::camera_motion_since`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFill {
    /// The motion it measured, north and east, metres.
    pub ned_m: [f64; 2],
    /// The seconds of the gap it covered.
    pub covered_s: f64,
    /// The end of the newest image pair it measured, µs.
    pub until_us: u64,
}

/// Most camera segments kept for a gap (a gap longer than this many images is mostly lost anyway).
const MAX_CAMERA_SEGMENTS: usize = 512;

impl InputFuser {
    /// A fuser with its settings.
    pub fn new(params: InputParams) -> Self {
        Self {
            depth_instance: params.depth_source.instance(),
            depth_settled: params.depth_source != DepthSource::Auto,
            params,
            attitude: None,
            depth: None,
            altitude: None,
            last_odometry_us: None,
            last_odometry_attitude: None,
            last_velocity_body: None,
            last_camera_velocity: None,
            pressures: [None; 3],
            gaps_bridged: 0,
            bridged_s: 0.0,
            camera_motion: Vec::new(),
            camera_s: 0.0,
            rejected: BTreeMap::new(),
        }
    }

    fn reject(&mut self, reason: &'static str) -> Option<OdometryInput> {
        *self.rejected.entry(reason).or_default() += 1;
        None
    }

    /// When the DVL's last accepted delta arrived, µs; `None` before any.
    pub fn last_dvl_us(&self) -> Option<u64> {
        self.last_odometry_us
    }

    /// How long the DVL has been silent at `t_us` (since its last accepted delta), seconds; `None` before any.
    pub fn dvl_silent_s(&self, t_us: u64) -> Option<f64> {
        self.last_odometry_us.map(|t| t_us.saturating_sub(t) as f64 * 1e-6)
    }

    /// Takes the camera's motion from an image at `from_us` to one at `to_us` (received now, at `to_us`), as the
    /// two images registered on the seabed: the heading change between them (radians) and where the camera is
    /// now from where it was, in the level body frame then (forward, starboard), metres. It goes into the odometry
    /// only for a DVL gap it overlaps ([`Self::on_dvl_delta`]). Refused without a fresh attitude (the frame then
    /// is the heading now less the change), or at an absurd speed.
    pub fn on_camera_motion(&mut self, from_us: u64, to_us: u64, heading_change_rad: f64, offset_m: [f64; 2]) {
        if !(heading_change_rad.is_finite() && offset_m.iter().all(|v| v.is_finite())) || to_us <= from_us {
            *self.rejected.entry("camera motion not finite").or_default() += 1;
            return;
        }
        let fresh =
            |(t, _): &(u64, UnitQuaternion<f64>)| to_us.abs_diff(*t) as f64 * 1e-6 <= self.params.max_attitude_age_s;
        let Some((_, attitude)) = self.attitude.filter(fresh) else {
            *self.rejected.entry("camera motion without a fresh attitude").or_default() += 1;
            return;
        };
        let dt_s = (to_us - from_us) as f64 * 1e-6;
        if offset_m[0].hypot(offset_m[1]) / dt_s > self.params.max_speed_mps {
            *self.rejected.entry("camera speed absurd").or_default() += 1;
            return;
        }
        let velocity = [offset_m[0] / dt_s, offset_m[1] / dt_s];
        if let Some((t_ref_us, reference)) = self.measured_velocity() {
            let elapsed_s = to_us.saturating_sub(t_ref_us) as f64 * 1e-6;
            let allowed = self.params.camera_velocity_slack_mps + self.params.camera_max_accel_mps2 * elapsed_s;
            if (velocity[0] - reference[0]).hypot(velocity[1] - reference[1]) > allowed {
                *self.rejected.entry("camera motion faster than the vehicle accelerates").or_default() += 1;
                return;
            }
        }
        self.last_camera_velocity = Some((to_us, velocity));
        let (s, c) = (attitude.euler_angles().2 - heading_change_rad).sin_cos();
        let [forward, starboard] = offset_m;
        let ned_m = [c * forward - s * starboard, s * forward + c * starboard];
        let needed_after_us = self.last_odometry_us.unwrap_or(0);
        self.camera_motion.retain(|m| m.to_us > needed_after_us);
        if self.camera_motion.len() >= MAX_CAMERA_SEGMENTS {
            self.camera_motion.remove(0);
        }
        self.camera_motion.push(CameraSegment { from_us, to_us, ned_m });
    }

    /// The newest measured velocity in the level body frame (forward, starboard, m/s) and when it was measured (µs):
    /// the DVL's last, or the camera's last accepted image pair when that is newer (while the DVL is silent).
    fn measured_velocity(&self) -> Option<(u64, [f64; 2])> {
        let dvl = match (self.last_odometry_us, self.last_velocity_body, self.last_odometry_attitude) {
            (Some(t_us), Some(v_body), Some(attitude)) => {
                let ned = attitude * v_body;
                let (s, c) = attitude.euler_angles().2.sin_cos();
                Some((t_us, [c * ned.x + s * ned.y, -s * ned.x + c * ned.y]))
            }
            _ => None,
        };
        match (dvl, self.last_camera_velocity) {
            (Some(d), Some(c)) => Some(if c.0 > d.0 { c } else { d }),
            (d, c) => d.or(c),
        }
    }

    /// The camera's motion over `from_us..to_us` (north, east, metres) and the seconds of it the camera covered:
    /// each segment's motion in proportion to its overlap with the interval (its speed held over it).
    fn camera_motion_over(&self, from_us: u64, to_us: u64) -> ([f64; 2], f64) {
        self.camera_motion.iter().fold(([0.0; 2], 0.0), |(ned, covered_s), m| {
            let overlap_us = m.to_us.min(to_us).saturating_sub(m.from_us.max(from_us));
            let share = overlap_us as f64 / (m.to_us - m.from_us) as f64;
            ([ned[0] + share * m.ned_m[0], ned[1] + share * m.ned_m[1]], covered_s + overlap_us as f64 * 1e-6)
        })
    }

    /// What the camera has measured of the motion after `from_us` (the last odometry sample, while the DVL is
    /// silent), up to `to_us`: the motion (north, east, metres), the seconds it covered, and the end of the newest
    /// image pair it measured (µs); `None` when no image pair overlaps that interval.
    pub fn camera_motion_since(&self, from_us: u64, to_us: u64) -> Option<CameraFill> {
        let until_us =
            self.camera_motion.iter().filter(|m| m.to_us > from_us && m.from_us < to_us).map(|m| m.to_us).max()?;
        let (ned_m, covered_s) = self.camera_motion_over(from_us, to_us);
        Some(CameraFill { ned_m, covered_s, until_us: until_us.min(to_us) })
    }

    /// The altitude above the seabed at `t_us` (the last downward DISTANCE_SENSOR reading within its range, at
    /// most `max_altitude_age_s` old), metres.
    pub fn altitude_m(&self, t_us: u64) -> Option<f64> {
        self.altitude.filter(|(t, _)| t_us.abs_diff(*t) as f64 * 1e-6 <= self.params.max_altitude_age_s).map(|(_, a)| a)
    }

    /// Takes one message received at `t_us`; returns an odometry sample when a DVL delta completes one.
    pub fn on_message(&mut self, t_us: u64, message: &MavMessage) -> Option<OdometryInput> {
        match message {
            MavMessage::ATTITUDE(a) => {
                let v = [a.roll, a.pitch, a.yaw];
                if !v.iter().all(|x| x.is_finite()) {
                    return self.reject("attitude not finite");
                }
                let q = UnitQuaternion::from_euler_angles(a.roll as f64, a.pitch as f64, a.yaw as f64);
                self.attitude = Some((t_us, q));
                None
            }
            MavMessage::ATTITUDE_QUATERNION(a) => {
                let v = [a.q1, a.q2, a.q3, a.q4];
                let norm = v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
                if !v.iter().all(|x| x.is_finite()) || !(0.9..1.1).contains(&norm) {
                    return self.reject("attitude quaternion not a unit quaternion");
                }
                let q = nalgebra::Quaternion::new(a.q1 as f64, a.q2 as f64, a.q3 as f64, a.q4 as f64);
                self.attitude = Some((t_us, UnitQuaternion::from_quaternion(q)));
                None
            }
            MavMessage::DISTANCE_SENSOR(d) => {
                // A downward rangefinder (an altimeter, or the DVL's own range) reading within its range.
                let down = d.orientation == MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270;
                if down && d.current_distance >= d.min_distance && d.current_distance <= d.max_distance {
                    self.altitude = Some((t_us, f64::from(d.current_distance) / 100.0));
                }
                None
            }
            MavMessage::SCALED_PRESSURE(p) => self.on_pressure(t_us, 0, p.press_abs),
            MavMessage::SCALED_PRESSURE2(p) => self.on_pressure(t_us, 1, p.press_abs),
            MavMessage::SCALED_PRESSURE3(p) => self.on_pressure(t_us, 2, p.press_abs),
            MavMessage::VISION_POSITION_DELTA(d) => {
                let delta =
                    Vector3::new(d.position_delta[0] as f64, d.position_delta[1] as f64, d.position_delta[2] as f64);
                if !d.confidence.is_finite() {
                    return self.reject("dvl delta not finite");
                }
                if (d.confidence as f64) < self.params.min_dvl_confidence {
                    return self.reject("dvl confidence low");
                }
                self.on_dvl_delta(t_us, delta, d.time_delta_usec as f64 * 1e-6)
            }
            _ => None,
        }
    }

    /// One barometer reading (instance 0, 1 or 2), hectopascals.
    fn on_pressure(&mut self, t_us: u64, instance: usize, press_abs_hpa: f32) -> Option<OdometryInput> {
        let hpa = press_abs_hpa as f64;
        if !hpa.is_finite() || !(500.0..=40_000.0).contains(&hpa) {
            return self.reject("pressure absurd");
        }
        let seen = self.pressures[instance].get_or_insert(PressureSeen { min_hpa: hpa, max_hpa: hpa });
        seen.min_hpa = seen.min_hpa.min(hpa);
        seen.max_hpa = seen.max_hpa.max(hpa);
        if !self.depth_settled {
            self.choose_depth_instance();
        }
        if self.depth_instance == Some(instance) {
            let depth = (hpa - self.params.surface_pressure_hpa) * 100.0 / (self.params.water_density_kgpm3 * 9.80665);
            self.depth = Some((t_us, depth));
        }
        None
    }

    /// `auto`: the instance that behaves like water depth settles the choice; until one does, the instance that has
    /// varied most is used (ties: SCALED_PRESSURE2, the usual BlueROV2 set-up, then the lower instance).
    fn choose_depth_instance(&mut self) {
        let span = |p: &Option<PressureSeen>| p.map_or(-1.0, |p| p.max_hpa - p.min_hpa);
        let water_like = |i: usize| {
            let Some(p) = self.pressures[i] else { return false };
            let deep = p.max_hpa - self.params.surface_pressure_hpa >= self.params.auto_depth_deep_hpa;
            let others_flat =
                (0..3).filter(|j| *j != i).all(|j| span(&self.pressures[j]) * 3.0 < span(&self.pressures[i]));
            deep || (span(&self.pressures[i]) >= self.params.auto_depth_span_hpa && others_flat)
        };
        if let Some(i) = (0..3).find(|i| water_like(*i)) {
            self.depth_instance = Some(i);
            self.depth_settled = true;
            return;
        }
        let best = [1usize, 0, 2].into_iter().filter(|i| self.pressures[*i].is_some()).fold(
            None::<usize>,
            |best, i| match best {
                Some(b) if span(&self.pressures[b]) >= span(&self.pressures[i]) => Some(b),
                _ => Some(i),
            },
        );
        if best != self.depth_instance {
            self.depth = None; // another sensor's depth is not this one's
        }
        self.depth_instance = best;
    }

    /// The barometer used for depth: its message name (`scaled_pressure`, `scaled_pressure2`, `scaled_pressure3`)
    /// and whether it is settled (fixed in the parameters, or recognised by `auto`); `None` before any pressure.
    pub fn depth_source(&self) -> Option<(&'static str, bool)> {
        let i = self.depth_instance?;
        self.pressures[i].is_some().then_some((PRESSURE_MESSAGES[i].0, self.depth_settled))
    }

    /// The MAVLink message id whose rate to request for depth: the chosen instance's, SCALED_PRESSURE2 before any.
    pub fn depth_message_id(&self) -> u32 {
        PRESSURE_MESSAGES[self.depth_instance.unwrap_or(1)].1
    }

    /// The range of pressure the depth sensor has read, hectopascals.
    pub fn depth_range_hpa(&self) -> Option<(f64, f64)> {
        self.pressures[self.depth_instance?].map(|p| (p.min_hpa, p.max_hpa))
    }

    /// Takes one DVL measurement received at `t_us`: the body-frame (FRD) translation `delta` (m) over the
    /// DVL's last `dt_s` seconds (from VISION_POSITION_DELTA, or a direct DVL's velocity × its interval).
    pub fn on_dvl_delta(&mut self, t_us: u64, delta: Vector3<f64>, dt_s: f64) -> Option<OdometryInput> {
        if !delta.iter().all(|x| x.is_finite()) || !dt_s.is_finite() {
            return self.reject("dvl delta not finite");
        }
        if !(dt_s > 0.0 && dt_s <= 2.0) {
            return self.reject("dvl time delta absurd");
        }
        if delta.norm() / dt_s > self.params.max_speed_mps {
            return self.reject("dvl speed absurd");
        }
        if self.last_odometry_us.is_some_and(|prev| t_us <= prev) {
            return self.reject("dvl out of order");
        }
        let Some((t_att, attitude)) = self.attitude else {
            return self.reject("dvl before any attitude");
        };
        if t_us.abs_diff(t_att) as f64 * 1e-6 > self.params.max_attitude_age_s {
            return self.reject("attitude stale");
        }
        let depth_m =
            self.depth.filter(|(t, _)| t_us.abs_diff(*t) as f64 * 1e-6 <= self.params.max_depth_age_s).map(|(_, d)| d);
        // After a loss of bottom lock (or refused deltas) the first delta covers only the DVL's last ping: the
        // motion during the gap is in no message. What the camera measured of it (successive images registered on
        // the seabed) fills it; the rest is bridged with the last body velocity, up to `max_dvl_gap_bridge_s`,
        // rather than assume a stop, and the rest of a longer gap is lost. The core grows its uncertainty by each.
        let mut bridged = delta;
        let (mut bridged_s, mut lost_s, mut camera_s) = (0.0, 0.0, 0.0);
        if let Some(prev) = self.last_odometry_us {
            let gap_s = (t_us - prev) as f64 * 1e-6 - dt_s;
            if gap_s > 0.5 * dt_s {
                let gap_end_us = t_us.saturating_sub((dt_s * 1e6) as u64);
                let (ned_m, covered_s) = self.camera_motion_over(prev, gap_end_us);
                camera_s = covered_s.min(gap_s);
                // The core turns a sample's delta by the attitude halfway through its interval.
                let mid = self.last_odometry_attitude.map_or(attitude, |before| before.slerp(&attitude, 0.5));
                bridged += mid.inverse() * Vector3::new(ned_m[0], ned_m[1], 0.0);
                let v = self.last_velocity_body.unwrap_or_else(Vector3::zeros);
                bridged_s = (gap_s - camera_s).min(self.params.max_dvl_gap_bridge_s);
                lost_s = gap_s - camera_s - bridged_s;
                bridged += v * bridged_s;
                self.gaps_bridged += 1;
                self.bridged_s += bridged_s + camera_s;
                self.camera_s += camera_s;
                if lost_s > 0.0 {
                    *self.rejected.entry("dvl gap too long to bridge").or_default() += 1;
                }
            }
        }
        self.last_velocity_body = Some(delta / dt_s);
        self.last_odometry_us = Some(t_us);
        self.last_odometry_attitude = Some(attitude);
        Some(OdometryInput {
            t_us,
            motion: BodyMotion::Delta(bridged),
            ned_from_body: attitude,
            depth_m,
            bridged_s,
            lost_s,
            camera_s,
        })
    }

    /// The settings.
    pub fn params(&self) -> &InputParams {
        &self.params
    }

    /// The last DVL body velocity (FRD, m/s), for propagating the pose between odometry samples.
    pub fn last_velocity_body(&self) -> Option<Vector3<f64>> {
        self.last_velocity_body
    }

    /// The latest attitude and its time, µs.
    pub fn latest_attitude(&self) -> Option<(u64, UnitQuaternion<f64>)> {
        self.attitude
    }
}

/// The vehicle's own dead reckoning, as its autopilot integrates it: the DVL's deltas (a gap bridged by the held
/// velocity up to `max_dvl_gap_bridge_s`, the rest lost) turned by the attitude, depth from the pressure sensor,
/// and nothing from the camera. It is what Hippo 3D is compared with; the core's odometry also has the camera's
/// motion through DVL gaps.
#[derive(Debug, Clone)]
pub struct DvlDeadReckoning {
    fuser: InputFuser,
    position_ned: Vector3<f64>,
    /// The last sample's time (µs), attitude and depth (metres).
    last: Option<(u64, UnitQuaternion<f64>, Option<f64>)>,
    /// Poses since the last [`Self::take`]: µs and `odom_from_body`.
    track: Vec<(u64, nalgebra::Isometry3<f64>)>,
}

impl DvlDeadReckoning {
    /// Dead reckoning with these input settings, from the origin.
    pub fn new(params: InputParams) -> Self {
        Self { fuser: InputFuser::new(params), position_ned: Vector3::zeros(), last: None, track: Vec::new() }
    }

    /// Takes one message received at `t_us` (the companion's fuser takes the same).
    pub fn on_message(&mut self, t_us: u64, message: &MavMessage) {
        let Some(odometry) = self.fuser.on_message(t_us, message) else { return };
        let q = odometry.ned_from_body;
        if let Some((last_us, last_q, last_depth_m)) = self.last {
            // As the core integrates its odometry: the delta turned by the attitude halfway through the interval,
            // the depth's change from the pressure sensor.
            let dt_s = t_us.saturating_sub(last_us) as f64 * 1e-6;
            let delta = match odometry.motion {
                BodyMotion::Delta(d) => d,
                BodyMotion::Velocity(v) => v * dt_s,
            };
            let step = last_q.slerp(&q, 0.5) * delta;
            let down = match (last_depth_m, odometry.depth_m) {
                (Some(a), Some(b)) => b - a,
                _ => step.z,
            };
            self.position_ned += Vector3::new(step.x, step.y, down);
        }
        self.last = Some((t_us, q, odometry.depth_m));
        let pose = nalgebra::Isometry3::from_parts(self.position_ned.into(), q);
        self.track.push((t_us, pose));
    }

    /// The poses since the last call: µs and `odom_from_body`.
    pub fn take(&mut self) -> Vec<(u64, nalgebra::Isometry3<f64>)> {
        std::mem::take(&mut self.track)
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::{MavDistanceSensor, ATTITUDE_DATA, DISTANCE_SENSOR_DATA};

    use super::*;

    fn rangefinder(cm: u16, orientation: MavSensorOrientation) -> MavMessage {
        MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
            time_boot_ms: 0,
            min_distance: 20,
            max_distance: 5000,
            current_distance: cm,
            mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_ULTRASOUND,
            id: 0,
            orientation,
            covariance: 0,
            horizontal_fov: 0.0,
            vertical_fov: 0.0,
            quaternion: [0.0; 4],
            signal_quality: 0,
        })
    }

    #[test]
    fn the_altitude_is_a_fresh_downward_rangefinder_reading_within_its_range() {
        let mut fuser = InputFuser::new(InputParams::default());
        assert_eq!(fuser.altitude_m(0), None);
        let down = MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270;
        assert_eq!(fuser.on_message(1_000_000, &rangefinder(250, down)), None);
        assert_eq!(fuser.altitude_m(1_500_000), Some(2.5));
        // A sonar looking ahead, and a reading outside the sensor's range (no echo), are not the altitude.
        fuser.on_message(1_600_000, &rangefinder(120, MavSensorOrientation::MAV_SENSOR_ROTATION_NONE));
        fuser.on_message(1_700_000, &rangefinder(5, down));
        fuser.on_message(1_800_000, &rangefinder(6000, down));
        assert_eq!(fuser.altitude_m(1_900_000), Some(2.5));
        // Past max_altitude_age_s it is not used.
        let stale_us = 1_000_000 + (InputParams::default().max_altitude_age_s * 1e6) as u64 + 1;
        assert_eq!(fuser.altitude_m(stale_us), None);
    }

    fn heading(yaw_rad: f32) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA { yaw: yaw_rad, ..Default::default() })
    }

    #[test]
    fn a_dvl_gap_takes_the_motion_the_camera_measured_and_bridges_only_the_rest() {
        let mut fuser = InputFuser::new(InputParams::default());
        let east = std::f32::consts::FRAC_PI_2;
        fuser.on_message(900_000, &heading(east));
        // Heading east at 0.4 m/s; then the DVL is silent from 1 s to 9 s (its next delta measures 9.0–9.2 s).
        assert!(fuser.on_dvl_delta(1_000_000, Vector3::new(0.08, 0.0, 0.0), 0.2).is_some());
        // Meanwhile the camera, one image a second from 0.5 s to 7.5 s, measures 0.3 m forward between each.
        for k in 0..7u64 {
            let to_us = 1_500_000 + k * 1_000_000;
            fuser.on_message(to_us, &heading(east));
            fuser.on_camera_motion(to_us - 1_000_000, to_us, 0.0, [0.3, 0.0]);
        }
        fuser.on_message(9_150_000, &heading(east));
        let odometry = fuser.on_dvl_delta(9_200_000, Vector3::new(0.08, 0.0, 0.0), 0.2).expect("a sample");
        // The camera covered 1.0–7.5 s of the gap (half of its first segment): 0.15 + 6 × 0.3 m; the 1.5 s after
        // its last image are bridged at the last velocity; nothing is lost.
        assert!((odometry.camera_s - 6.5).abs() < 1e-9, "{odometry:?}");
        assert!((odometry.bridged_s - 1.5).abs() < 1e-9 && odometry.lost_s == 0.0, "{odometry:?}");
        let BodyMotion::Delta(d) = odometry.motion else { panic!("a delta") };
        let ned = odometry.ned_from_body * d;
        assert!((ned - Vector3::new(0.0, 0.08 + 1.95 + 0.6, 0.0)).norm() < 1e-5, "moved {ned:?} (NED)");
        assert!((fuser.camera_s - 6.5).abs() < 1e-9 && (fuser.bridged_s - 8.0).abs() < 1e-9);
        // A camera speed beyond max_speed_mps is refused; the next gap, without the camera, is bridged and lost.
        fuser.on_camera_motion(9_300_000, 9_400_000, 0.0, [2.0, 0.0]);
        assert_eq!(fuser.rejected.get("camera speed absurd"), Some(&1));
        fuser.on_message(17_150_000, &heading(east));
        let odometry = fuser.on_dvl_delta(17_200_000, Vector3::new(0.08, 0.0, 0.0), 0.2).expect("a sample");
        assert_eq!((odometry.camera_s, odometry.bridged_s), (0.0, 5.0));
        assert!((odometry.lost_s - 2.8).abs() < 1e-9);
    }

    #[test]
    fn camera_motion_faster_than_the_vehicle_accelerates_is_refused() {
        let params = InputParams::default();
        let (accel, slack) = (params.camera_max_accel_mps2, params.camera_velocity_slack_mps);
        let mut fuser = InputFuser::new(params);
        let east = std::f32::consts::FRAC_PI_2;
        fuser.on_message(900_000, &heading(east));
        // Heading east at 0.4 m/s; the DVL is silent from 1 s.
        assert!(fuser.on_dvl_delta(1_000_000, Vector3::new(0.08, 0.0, 0.0), 0.2).is_some());
        let camera = |fuser: &mut InputFuser, to_us: u64, offset_m: [f64; 2]| {
            fuser.on_message(to_us, &heading(east));
            fuser.on_camera_motion(to_us - 1_000_000, to_us, 0.0, offset_m);
        };
        // The camera sees the vehicle speed up by 0.1 m/s each second, as an ROV can: all taken.
        camera(&mut fuser, 2_000_000, [0.5, 0.0]);
        camera(&mut fuser, 3_000_000, [0.6, 0.0]);
        // Then a registration 1.9 m to starboard in one second (look-alike ripples): refused, against the pair
        // before it; the next right one is taken.
        camera(&mut fuser, 4_000_000, [0.6, 1.9]);
        camera(&mut fuser, 5_000_000, [0.7, 0.0]);
        let refused = "camera motion faster than the vehicle accelerates";
        assert_eq!(fuser.rejected.get(refused), Some(&1));
        // What is allowed grows with the time since the last measure: after two seconds without one, a change
        // of slack + 2 × accel less a little is taken (a vehicle that did speed up is not refused for ever).
        camera(&mut fuser, 7_000_000, [0.7 + slack + 2.0 * accel - 0.05, 0.0]);
        assert_eq!(fuser.rejected.get(refused), Some(&1));
        fuser.on_message(7_950_000, &heading(east));
        let odometry = fuser.on_dvl_delta(8_000_000, Vector3::new(0.08, 0.0, 0.0), 0.2).expect("a sample");
        // The camera measured 1–3, 4–5 and 6–7 s of the gap (1.0–7.8 s); the refused second (3–4 s), the one
        // without an image (5–6 s) and the 0.8 s after the last image are bridged.
        assert!((odometry.camera_s - 4.0).abs() < 1e-9, "{odometry:?}");
        assert!((odometry.bridged_s - 2.8).abs() < 1e-9 && odometry.lost_s == 0.0, "{odometry:?}");
        let BodyMotion::Delta(d) = odometry.motion else { panic!("a delta") };
        let ned = odometry.ned_from_body * d;
        assert!(ned.x.abs() < 1e-5, "nothing to starboard (south): {ned:?}");
    }
}
