//! Sensor models: what a BlueROV2's autopilot link carries, generated from the truth.
//!
//! Every stream is sampled on its own clock (multiples of its period from the dive start, or from when its rate was
//! last set) from the nearest truth sample, with its documented noise; random numbers come from one seeded
//! generator per stream, so a stream does not change when another is reconfigured. [`Streams`] serves both the
//! recorded dive and the live vehicle.

use mavlink::dialects::ardupilotmega::{
    EkfStatusFlags, MavAutopilot, MavDistanceSensor, MavMessage, MavModeFlag, MavSensorOrientation, MavState, MavType,
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, DISTANCE_SENSOR_DATA, EKF_STATUS_REPORT_DATA, HEARTBEAT_DATA,
    SCALED_PRESSURE2_DATA, SCALED_PRESSURE3_DATA, SCALED_PRESSURE_DATA, SYSTEM_TIME_DATA, VISION_POSITION_DELTA_DATA,
};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::scenario::Scenario;
use crate::vehicle::{wrap_pi, TruthSample};

/// The autopilot's component id.
pub const AUTOPILOT_COMPONENT: u8 = 1;
/// The component id the DVL driver (on BlueOS) sends VISION_POSITION_DELTA with.
pub const DVL_COMPONENT: u8 = 191;
/// The vehicle's system id.
pub const SYSTEM_ID: u8 = 1;
/// A ground control station's system id (QGroundControl's default).
pub const GCS_SYSTEM_ID: u8 = 255;
/// A GCS's component id (MAV_COMP_ID_MISSIONPLANNER, as QGroundControl sends).
pub const GCS_COMPONENT: u8 = 190;
/// The camera manager's component id (MAV_COMP_ID_CAMERA).
pub const CAMERA_COMPONENT: u8 = 100;
/// BlueOS's own component id (MAV_COMP_ID_ONBOARD_COMPUTER2; the DVL driver has 191).
pub const BLUEOS_COMPONENT: u8 = 194;

// Random streams of their own, beside the message streams (1 ..= 12), so that none shifts another.
/// The path's lap-to-lap wander.
pub(crate) const PATH_STREAM: u64 = 101;
/// The path's speed variation.
pub(crate) const SPEED_STREAM: u64 = 102;
/// The random DVL lock losses.
pub(crate) const DROPOUT_STREAM: u64 = 103;
/// The per-seed sensor biases.
pub(crate) const BIAS_STREAM: u64 = 104;
/// Which frames get a bad checksum.
pub(crate) const LINK_STREAM: u64 = 105;
/// The bytes of the malformed frames (`vehicle --malformed-burst`).
pub(crate) const MALFORMED_STREAM: u64 = 106;
/// Standard gravity, m/s².
const G: f64 = 9.80665;

/// One message at a time on the dive's clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Timed {
    /// Time since the dive's start, seconds.
    pub t_s: f64,
    /// Sending system.
    pub system: u8,
    /// Sending component.
    pub component: u8,
    /// The message.
    pub message: MavMessage,
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// The seeded generator of one random stream of a scenario.
pub(crate) fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    rng(seed, stream)
}

fn normal(sigma: f64) -> Normal<f64> {
    Normal::new(0.0, sigma.max(0.0)).unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("σ = 0 is valid"))
}

/// The message streams, each on its own clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum StreamKind {
    /// HEARTBEAT (0), 1 Hz, fixed.
    Heartbeat,
    /// SYSTEM_TIME (2).
    SystemTime,
    /// EKF_STATUS_REPORT (193).
    EkfStatus,
    /// ATTITUDE (30).
    Attitude,
    /// ATTITUDE_QUATERNION (31).
    AttitudeQuaternion,
    /// VISION_POSITION_DELTA (11011) from the DVL driver: its rate is the DVL's, not the autopilot's to change.
    Dvl,
    /// The depth sensor: SCALED_PRESSURE2 (137), or SCALED_PRESSURE (29) or SCALED_PRESSURE3 (143).
    Pressure,
    /// DISTANCE_SENSOR (132).
    Distance,
    /// The enclosure's barometer on another SCALED_PRESSURE instance.
    EnclosurePressure,
    /// HEARTBEAT from a GCS (system 255, component 190), 1 Hz.
    GcsHeartbeat,
    /// HEARTBEAT from the camera manager (component 100), 1 Hz.
    CameraHeartbeat,
    /// HEARTBEAT from BlueOS (component 194), 1 Hz.
    BlueosHeartbeat,
}

/// The message id of SCALED_PRESSURE instance 1, 2 or 3.
pub fn pressure_message_id(instance: u8) -> u32 {
    match instance {
        1 => 29,
        3 => 143,
        _ => 137,
    }
}

impl StreamKind {
    /// The MAVLink message id (the pressure streams' depend on their instance: see [`pressure_message_id`]).
    pub fn message_id(self) -> u32 {
        match self {
            Self::Heartbeat | Self::GcsHeartbeat | Self::CameraHeartbeat | Self::BlueosHeartbeat => 0,
            Self::SystemTime => 2,
            Self::EkfStatus => 193,
            Self::Attitude => 30,
            Self::AttitudeQuaternion => 31,
            Self::Dvl => 11011,
            Self::Pressure => 137,
            Self::Distance => 132,
            Self::EnclosurePressure => 29,
        }
    }

    /// (system, component) of the sender.
    pub fn sender(self) -> (u8, u8) {
        match self {
            Self::Dvl => (SYSTEM_ID, DVL_COMPONENT),
            Self::GcsHeartbeat => (GCS_SYSTEM_ID, GCS_COMPONENT),
            Self::CameraHeartbeat => (SYSTEM_ID, CAMERA_COMPONENT),
            Self::BlueosHeartbeat => (SYSTEM_ID, BLUEOS_COMPONENT),
            _ => (SYSTEM_ID, AUTOPILOT_COMPONENT),
        }
    }

    /// Whether the autopilot streams it (and so takes MAV_CMD_SET_MESSAGE_INTERVAL for it).
    fn autopilot_stream(self) -> bool {
        !matches!(self, Self::Heartbeat | Self::Dvl) && !self.foreign()
    }

    /// Another system's or component's heartbeat (unaffected by the autopilot).
    fn foreign(self) -> bool {
        matches!(self, Self::GcsHeartbeat | Self::CameraHeartbeat | Self::BlueosHeartbeat)
    }
}

struct Stream {
    kind: StreamKind,
    message_id: u32,
    /// Seconds between messages; `None` when off.
    period_s: Option<f64>,
    default_period_s: Option<f64>,
    next_t_s: f64,
    rng: ChaCha8Rng,
}

/// Every sensor stream of a dive, advanced in time. The same scenario and the same calls give the same messages.
pub struct Streams<'a> {
    scenario: &'a Scenario,
    truth: &'a [TruthSample],
    streams: Vec<Stream>,
    yaw_drift_rad: f64,
    last_dvl_index: Option<usize>,
    /// Every DVL lock loss of the dive (explicit and random), [start, end] seconds.
    dvl_dropouts: Vec<[f64; 2]>,
    /// The heading drift rate and DVL scale error with their per-seed parts.
    yaw_rate_bias_radps: f64,
    dvl_scale_error: f64,
    /// Dive time at which the autopilot last booted (time_boot_ms counts from there).
    boot_t_s: f64,
    /// The DVL is switched off (a fault).
    pub dvl_off: bool,
}

impl<'a> Streams<'a> {
    /// The streams at their scenario rates, starting at dive time 0.
    pub fn new(scenario: &'a Scenario, truth: &'a [TruthSample]) -> Self {
        let sensors = &scenario.sensors;
        let period = |hz: f64| Some(1.0 / hz);
        let mut kinds = vec![
            (StreamKind::Heartbeat, period(1.0)),
            (StreamKind::SystemTime, period(1.0)),
            (StreamKind::EkfStatus, period(1.0)),
            (StreamKind::Attitude, period(sensors.attitude.rate_hz)),
            (StreamKind::AttitudeQuaternion, sensors.attitude.quaternion.then(|| 1.0 / sensors.attitude.rate_hz)),
            (StreamKind::Dvl, period(sensors.dvl.rate_hz)),
            (StreamKind::Pressure, period(sensors.depth.rate_hz)),
            (StreamKind::Distance, period(sensors.altitude.rate_hz)),
        ];
        // The optional streams come after the fixed ones, so that those keep their generators.
        let noise = &scenario.link_noise;
        for (on, kind, p) in [
            (sensors.depth.enclosure_instance.is_some(), StreamKind::EnclosurePressure, period(sensors.depth.rate_hz)),
            (noise.gcs_heartbeat, StreamKind::GcsHeartbeat, period(1.0)),
            (noise.camera_heartbeat, StreamKind::CameraHeartbeat, period(1.0)),
            (noise.blueos_heartbeat, StreamKind::BlueosHeartbeat, period(1.0)),
        ] {
            if on {
                kinds.push((kind, p));
            }
        }
        let streams = kinds
            .into_iter()
            .enumerate()
            .map(|(i, (kind, p))| {
                let mut rng = rng(scenario.seed, i as u64 + 1);
                let message_id = match kind {
                    StreamKind::Pressure => pressure_message_id(sensors.depth.instance),
                    StreamKind::EnclosurePressure => pressure_message_id(sensors.depth.enclosure_instance.unwrap_or(1)),
                    other => other.message_id(),
                };
                // Other components' heartbeats keep their own phase.
                let start = if kind.foreign() { rng.gen::<f64>() } else { 0.0 };
                Stream { kind, message_id, period_s: p, default_period_s: p, next_t_s: start, rng }
            })
            .collect();
        let end = truth.last().map_or(0.0, |t| t.t_s);
        let mut bias_rng = rng(scenario.seed, BIAS_STREAM);
        let mut drawn = |sigma: f64| if sigma > 0.0 { normal(sigma).sample(&mut bias_rng) } else { 0.0 };
        let (a, d) = (&sensors.attitude, &sensors.dvl);
        let yaw_extra = drawn(a.yaw_rate_bias_sigma_radps);
        let scale_extra = drawn(d.scale_error_sigma);
        Self {
            scenario,
            truth,
            streams,
            yaw_drift_rad: 0.0,
            last_dvl_index: None,
            dvl_dropouts: dvl_lock_losses(scenario, end),
            yaw_rate_bias_radps: if a.yaw_rate_bias_sigma_radps > 0.0 {
                a.yaw_rate_bias_radps + yaw_extra
            } else {
                a.yaw_rate_bias_radps
            },
            dvl_scale_error: if d.scale_error_sigma > 0.0 { d.scale_error + scale_extra } else { d.scale_error },
            boot_t_s: -scenario.vehicle.boot_offset_s,
            dvl_off: false,
        }
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: `interval_us` > 0 sets the period, 0 restores the default, −1 stops the
    /// stream. Returns false for a message this autopilot does not stream (it then answers MAV_RESULT_FAILED).
    pub fn set_interval(&mut self, message_id: u32, interval_us: f64, now_s: f64) -> bool {
        let Some(stream) = self.streams.iter_mut().find(|s| s.message_id == message_id && s.kind.autopilot_stream())
        else {
            return false;
        };
        stream.period_s = if interval_us < 0.0 {
            None
        } else if interval_us == 0.0 {
            stream.default_period_s
        } else {
            Some((interval_us * 1e-6).max(1.0 / self.scenario.vehicle.truth_rate_hz))
        };
        stream.next_t_s = now_s;
        true
    }

    /// The period of a message's stream, seconds (`None` when off or unknown).
    pub fn period_s(&self, message_id: u32) -> Option<f64> {
        self.streams.iter().find(|s| s.message_id == message_id && s.kind.autopilot_stream()).and_then(|s| s.period_s)
    }

    /// The autopilot reboots at `now_s`: time_boot_ms restarts from 0 and the requested rates are forgotten.
    pub fn reboot(&mut self, now_s: f64) {
        self.boot_t_s = now_s;
        for s in self.streams.iter_mut().filter(|s| !s.kind.foreign()) {
            s.period_s = s.default_period_s;
            s.next_t_s = s.next_t_s.max(now_s);
        }
    }

    /// time_boot_ms at dive time `t_s`.
    pub fn time_boot_ms(&self, t_s: f64) -> u32 {
        ((t_s - self.boot_t_s).max(0.0) * 1000.0).round() as u32
    }

    /// Every message due at or before `t_s`, in time order (equal times in stream order).
    pub fn emit_until(&mut self, t_s: f64) -> Vec<Timed> {
        let end = self.truth.last().map_or(0.0, |t| t.t_s);
        let mut out = Vec::new();
        for k in 0..self.streams.len() {
            while let Some(period) = self.streams[k].period_s {
                let t = self.streams[k].next_t_s;
                if t > t_s + 1e-9 || t > end + 1e-9 {
                    break;
                }
                self.streams[k].next_t_s = t + period;
                let kind = self.streams[k].kind;
                if let Some(message) = self.sample(k, kind, t, period) {
                    let (system, component) = kind.sender();
                    out.push((t, k, Timed { t_s: t, system, component, message }));
                }
            }
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out.into_iter().map(|(_, _, m)| m).collect()
    }

    /// Dive time of the end of the truth, seconds.
    pub fn end_s(&self) -> f64 {
        self.truth.last().map_or(0.0, |t| t.t_s)
    }

    /// Every DVL lock loss of the dive, explicit and random, [start, end] seconds from its start, in time order.
    pub fn dvl_dropouts(&self) -> &[[f64; 2]] {
        &self.dvl_dropouts
    }

    /// Whether the DVL holds bottom lock at time `t_s` and altitude `altitude_m`.
    pub fn dvl_locked(&self, t_s: f64, altitude_m: f64) -> bool {
        let d = &self.scenario.sensors.dvl;
        let in_dropout = self.dvl_dropouts.iter().any(|w| t_s >= w[0] && t_s < w[1]);
        !in_dropout && altitude_m >= d.min_altitude_m && altitude_m <= d.max_altitude_m
    }

    fn index_at(&self, t: f64) -> usize {
        ((t * self.scenario.vehicle.truth_rate_hz).round() as usize).min(self.truth.len() - 1)
    }

    fn sample(&mut self, k: usize, kind: StreamKind, t: f64, period: f64) -> Option<MavMessage> {
        let s = self.scenario;
        let i = self.index_at(t);
        let boot_ms = self.time_boot_ms(t);
        let truth = &self.truth[i];
        let other_heartbeat = |mavtype: MavType| {
            Some(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }))
        };
        match kind {
            StreamKind::GcsHeartbeat => other_heartbeat(MavType::MAV_TYPE_GCS),
            StreamKind::CameraHeartbeat => other_heartbeat(MavType::MAV_TYPE_CAMERA),
            StreamKind::BlueosHeartbeat => other_heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER),
            StreamKind::EnclosurePressure => {
                let d = &s.sensors.depth;
                let pressure_hpa =
                    d.enclosure_pressure_hpa + normal(d.enclosure_noise_hpa).sample(&mut self.streams[k].rng);
                Some(scaled_pressure(
                    d.enclosure_instance.unwrap_or(1),
                    boot_ms,
                    pressure_hpa,
                    (d.enclosure_temperature_c * 100.0).round() as i16,
                ))
            }
            StreamKind::Heartbeat => Some(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 19, // ArduSub MANUAL
                mavtype: MavType::MAV_TYPE_SUBMARINE,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            })),
            StreamKind::SystemTime => Some(MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: ((s.vehicle.start_unix_s + t) * 1e6).round() as u64,
                time_boot_ms: boot_ms,
            })),
            StreamKind::EkfStatus => Some(MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                velocity_variance: 0.0,
                pos_horiz_variance: 0.0,
                pos_vert_variance: 0.02,
                compass_variance: 0.05,
                terrain_alt_variance: 0.0,
                flags: EkfStatusFlags::EKF_ATTITUDE | EkfStatusFlags::EKF_POS_VERT_ABS,
                airspeed_variance: 0.0,
            })),
            StreamKind::Attitude | StreamKind::AttitudeQuaternion => {
                let a = &s.sensors.attitude;
                let noise = normal(a.noise_rad);
                let rng = &mut self.streams[k].rng;
                // The yaw drift is the compass's: one random walk, advanced by the ATTITUDE stream.
                if kind == StreamKind::Attitude {
                    self.yaw_drift_rad += normal(a.yaw_drift_rad_per_sqrt_s * period.sqrt()).sample(rng)
                        + self.yaw_rate_bias_radps * period;
                }
                let (roll, pitch, yaw) = truth.euler();
                let roll = roll + noise.sample(rng);
                let pitch = pitch + noise.sample(rng);
                let yaw = wrap_pi(yaw + self.yaw_drift_rad + noise.sample(rng));
                let r = truth.rates_body;
                Some(if kind == StreamKind::Attitude {
                    MavMessage::ATTITUDE(ATTITUDE_DATA {
                        time_boot_ms: boot_ms,
                        roll: roll as f32,
                        pitch: pitch as f32,
                        yaw: yaw as f32,
                        rollspeed: r.x as f32,
                        pitchspeed: r.y as f32,
                        yawspeed: r.z as f32,
                    })
                } else {
                    let q = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, yaw);
                    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                        time_boot_ms: boot_ms,
                        q1: q.w as f32,
                        q2: q.i as f32,
                        q3: q.j as f32,
                        q4: q.k as f32,
                        rollspeed: r.x as f32,
                        pitchspeed: r.y as f32,
                        yawspeed: r.z as f32,
                        repr_offset_q: [0.0; 4],
                    })
                })
            }
            StreamKind::Dvl => self.dvl_sample(k, t, i, period),
            StreamKind::Pressure => {
                let d = &s.sensors.depth;
                let pressure_hpa = d.surface_pressure_hpa
                    + d.water_density_kgpm3 * G * truth.position_ned.z / 100.0
                    + normal(d.noise_hpa).sample(&mut self.streams[k].rng);
                Some(scaled_pressure(d.instance, boot_ms, pressure_hpa, (d.temperature_c * 100.0).round() as i16))
            }
            StreamKind::Distance => {
                let a = &s.sensors.altitude;
                let altitude_m =
                    s.seabed_depth_m - truth.position_ned.z + normal(a.noise_m).sample(&mut self.streams[k].rng);
                let max_cm = (a.max_range_m * 100.0).min(65_000.0) as u16;
                Some(MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                    time_boot_ms: boot_ms,
                    min_distance: 20,
                    max_distance: max_cm,
                    current_distance: (altitude_m * 100.0).round().clamp(0.0, max_cm as f64) as u16,
                    mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_ULTRASOUND,
                    id: 0,
                    orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                    covariance: ((a.noise_m * 100.0).powi(2)).min(254.0) as u8,
                    horizontal_fov: 0.0,
                    vertical_fov: 0.0,
                    quaternion: [0.0; 4],
                    signal_quality: 0,
                }))
            }
        }
    }

    fn dvl_sample(&mut self, k: usize, t: f64, i: usize, period: f64) -> Option<MavMessage> {
        let s = self.scenario;
        let d = &s.sensors.dvl;
        let altitude = s.seabed_depth_m - self.truth[i].position_ned.z;
        if self.dvl_off || !self.dvl_locked(t, altitude) {
            self.last_dvl_index = None; // no message at all without bottom lock
            return None;
        }
        let rate = s.vehicle.truth_rate_hz;
        // After a gap the driver's first delta covers only its last ping interval.
        let from = self.last_dvl_index.unwrap_or_else(|| i.saturating_sub((period * rate).round() as usize));
        self.last_dvl_index = Some(i);
        if from >= i {
            return None;
        }
        let dt_truth = 1.0 / rate;
        let true_delta: Vector3<f64> = self.truth[from + 1..=i].iter().map(|x| x.velocity_body * dt_truth).sum();
        let interval = (i - from) as f64 * dt_truth;
        let noise = normal(d.noise_mps);
        let rng = &mut self.streams[k].rng;
        let measured = true_delta / interval * (1.0 + self.dvl_scale_error)
            + Vector3::from(d.bias_mps)
            + Vector3::new(noise.sample(rng), noise.sample(rng), noise.sample(rng));
        let delta = measured * interval;
        let (r0, p0, y0) = self.truth[from].euler();
        let (r1, p1, y1) = self.truth[i].euler();
        Some(MavMessage::VISION_POSITION_DELTA(VISION_POSITION_DELTA_DATA {
            time_usec: 0,
            time_delta_usec: (interval * 1e6).round() as u64,
            angle_delta: [wrap_pi(r1 - r0) as f32, wrap_pi(p1 - p0) as f32, wrap_pi(y1 - y0) as f32],
            position_delta: [delta.x as f32, delta.y as f32, delta.z as f32],
            confidence: d.confidence as f32,
        }))
    }
}

/// Every message of a whole recorded dive at the scenario's rates, in time order.
pub fn messages(s: &Scenario, truth: &[TruthSample]) -> Vec<Timed> {
    if truth.is_empty() {
        return Vec::new();
    }
    let mut streams = Streams::new(s, truth);
    let end = streams.end_s();
    streams.emit_until(end)
}

/// Whether the DVL holds bottom lock at time `t` and altitude `altitude_m`.
pub fn dvl_locked(s: &Scenario, t_s: f64, altitude_m: f64) -> bool {
    let d = &s.sensors.dvl;
    let in_dropout = dvl_lock_losses(s, t_s).iter().any(|w| t_s >= w[0] && t_s < w[1]);
    !in_dropout && altitude_m >= d.min_altitude_m && altitude_m <= d.max_altitude_m
}

/// The random DVL lock losses (`sensors.dvl.random_dropouts`) starting up to `until_s`, [start, end] seconds: the
/// same seed gives the same losses, whatever `until_s` (a longer horizon only adds later ones).
pub fn random_dvl_dropouts(s: &Scenario, until_s: f64) -> Vec<[f64; 2]> {
    let Some(r) = &s.sensors.dvl.random_dropouts else {
        return Vec::new();
    };
    let mut rng = rng(s.seed, DROPOUT_STREAM);
    let mut out = Vec::new();
    let mut start = r.after_s + r.every_s * rng.gen::<f64>();
    while start <= until_s && out.len() < 100_000 {
        let length = r.min_s + (r.max_s - r.min_s) * rng.gen::<f64>();
        out.push([start, start + length]);
        start += r.every_s * (0.5 + rng.gen::<f64>());
    }
    out
}

/// Every DVL lock loss starting up to `until_s`, explicit (`dropouts_s`) and random, in time order.
pub fn dvl_lock_losses(s: &Scenario, until_s: f64) -> Vec<[f64; 2]> {
    let mut all = s.sensors.dvl.dropouts_s.clone();
    all.extend(random_dvl_dropouts(s, until_s));
    all.sort_by(|a, b| a[0].total_cmp(&b[0]));
    all
}

/// SCALED_PRESSURE, SCALED_PRESSURE2 or SCALED_PRESSURE3 (instance 1, 2 or 3).
fn scaled_pressure(instance: u8, time_boot_ms: u32, press_abs_hpa: f64, temperature_cdeg: i16) -> MavMessage {
    let press_abs = press_abs_hpa as f32;
    match instance {
        1 => MavMessage::SCALED_PRESSURE(SCALED_PRESSURE_DATA {
            time_boot_ms,
            press_abs,
            press_diff: 0.0,
            temperature: temperature_cdeg,
            temperature_press_diff: 0,
        }),
        3 => MavMessage::SCALED_PRESSURE3(SCALED_PRESSURE3_DATA {
            time_boot_ms,
            press_abs,
            press_diff: 0.0,
            temperature: temperature_cdeg,
            temperature_press_diff: 0,
        }),
        _ => MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA {
            time_boot_ms,
            press_abs,
            press_diff: 0.0,
            temperature: temperature_cdeg,
            temperature_press_diff: 0,
        }),
    }
}
