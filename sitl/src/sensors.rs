//! Sensor models: what a BlueROV2's autopilot link carries, generated from the truth.
//!
//! Every stream is sampled on its own clock (multiples of its period from the dive start, or from when its rate was
//! last set) from the nearest truth sample, with its documented noise; random numbers come from one seeded
//! generator per stream, so a stream does not change when another is reconfigured. [`Streams`] serves both the
//! recorded dive and the live vehicle.

use mavlink::dialects::ardupilotmega::{
    EkfStatusFlags, MavAutopilot, MavDistanceSensor, MavMessage, MavModeFlag, MavSensorOrientation, MavState, MavType,
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, DISTANCE_SENSOR_DATA, EKF_STATUS_REPORT_DATA, HEARTBEAT_DATA,
    SCALED_PRESSURE2_DATA, SYSTEM_TIME_DATA, VISION_POSITION_DELTA_DATA,
};
use nalgebra::Vector3;
use rand::SeedableRng;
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
/// Standard gravity, m/s².
const G: f64 = 9.80665;

/// One message at a time on the dive's clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Timed {
    /// Time since the dive's start, seconds.
    pub t_s: f64,
    /// Sending component.
    pub component: u8,
    /// The message.
    pub message: MavMessage,
}

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15))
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
    /// SCALED_PRESSURE2 (137).
    Pressure,
    /// DISTANCE_SENSOR (132).
    Distance,
}

impl StreamKind {
    /// The MAVLink message id.
    pub fn message_id(self) -> u32 {
        match self {
            Self::Heartbeat => 0,
            Self::SystemTime => 2,
            Self::EkfStatus => 193,
            Self::Attitude => 30,
            Self::AttitudeQuaternion => 31,
            Self::Dvl => 11011,
            Self::Pressure => 137,
            Self::Distance => 132,
        }
    }
}

struct Stream {
    kind: StreamKind,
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
        let kinds = [
            (StreamKind::Heartbeat, period(1.0)),
            (StreamKind::SystemTime, period(1.0)),
            (StreamKind::EkfStatus, period(1.0)),
            (StreamKind::Attitude, period(sensors.attitude.rate_hz)),
            (StreamKind::AttitudeQuaternion, sensors.attitude.quaternion.then(|| 1.0 / sensors.attitude.rate_hz)),
            (StreamKind::Dvl, period(sensors.dvl.rate_hz)),
            (StreamKind::Pressure, period(sensors.depth.rate_hz)),
            (StreamKind::Distance, period(sensors.altitude.rate_hz)),
        ];
        let streams = kinds
            .into_iter()
            .enumerate()
            .map(|(i, (kind, p))| Stream {
                kind,
                period_s: p,
                default_period_s: p,
                next_t_s: 0.0,
                rng: rng(scenario.seed, i as u64 + 1),
            })
            .collect();
        Self {
            scenario,
            truth,
            streams,
            yaw_drift_rad: 0.0,
            last_dvl_index: None,
            boot_t_s: -scenario.vehicle.boot_offset_s,
            dvl_off: false,
        }
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: `interval_us` > 0 sets the period, 0 restores the default, −1 stops the
    /// stream. Returns false for a message this autopilot does not stream (it then answers MAV_RESULT_FAILED).
    pub fn set_interval(&mut self, message_id: u32, interval_us: f64, now_s: f64) -> bool {
        let Some(stream) = self.streams.iter_mut().find(|s| s.kind.message_id() == message_id) else {
            return false;
        };
        if matches!(stream.kind, StreamKind::Heartbeat | StreamKind::Dvl) {
            return false;
        }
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
        self.streams.iter().find(|s| s.kind.message_id() == message_id).and_then(|s| s.period_s)
    }

    /// The autopilot reboots at `now_s`: time_boot_ms restarts from 0 and the requested rates are forgotten.
    pub fn reboot(&mut self, now_s: f64) {
        self.boot_t_s = now_s;
        for s in &mut self.streams {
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
                    let component = if kind == StreamKind::Dvl { DVL_COMPONENT } else { AUTOPILOT_COMPONENT };
                    out.push((t, k, Timed { t_s: t, component, message }));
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

    fn index_at(&self, t: f64) -> usize {
        ((t * self.scenario.vehicle.truth_rate_hz).round() as usize).min(self.truth.len() - 1)
    }

    fn sample(&mut self, k: usize, kind: StreamKind, t: f64, period: f64) -> Option<MavMessage> {
        let s = self.scenario;
        let i = self.index_at(t);
        let boot_ms = self.time_boot_ms(t);
        let truth = &self.truth[i];
        match kind {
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
                    self.yaw_drift_rad +=
                        normal(a.yaw_drift_rad_per_sqrt_s * period.sqrt()).sample(rng) + a.yaw_rate_bias_radps * period;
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
                Some(MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA {
                    time_boot_ms: boot_ms,
                    press_abs: pressure_hpa as f32,
                    press_diff: 0.0,
                    temperature: (d.temperature_c * 100.0).round() as i16,
                    temperature_press_diff: 0,
                }))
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
        if self.dvl_off || !dvl_locked(s, t, altitude) {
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
        let measured = true_delta / interval * (1.0 + d.scale_error)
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
    let in_dropout = d.dropouts_s.iter().any(|w| t_s >= w[0] && t_s < w[1]);
    !in_dropout && altitude_m >= d.min_altitude_m && altitude_m <= d.max_altitude_m
}
