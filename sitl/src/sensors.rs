//! Sensor models: what a BlueROV2's autopilot link carries, generated from the truth.
//!
//! Every stream is sampled on its own clock (multiples of its period from the dive start) from the nearest truth
//! sample, with its documented noise; random numbers come from one seeded generator per stream, so a stream does
//! not change when another is reconfigured.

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
use crate::vehicle::TruthSample;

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

/// Sample times of a stream at `rate_hz` over `[0, end_s]`, with the index of the nearest truth sample.
fn schedule(truth: &[TruthSample], truth_rate_hz: f64, rate_hz: f64) -> impl Iterator<Item = (f64, usize)> + '_ {
    let end = truth.last().map_or(0.0, |t| t.t_s);
    let n = (end * rate_hz).floor() as usize;
    (0..=n).map(move |k| {
        let t = k as f64 / rate_hz;
        let i = ((t * truth_rate_hz).round() as usize).min(truth.len() - 1);
        (t, i)
    })
}

fn time_boot_ms(s: &Scenario, t_s: f64) -> u32 {
    ((s.vehicle.boot_offset_s + t_s) * 1000.0).round() as u32
}

/// Every message of the dive, in time order (stable: equal times keep the order of the streams below).
pub fn messages(s: &Scenario, truth: &[TruthSample]) -> Vec<Timed> {
    let mut out = Vec::new();
    if truth.is_empty() {
        return out;
    }
    let rate = s.vehicle.truth_rate_hz;
    heartbeat_and_status(s, truth, &mut out);
    attitude(s, truth, rate, &mut out);
    dvl(s, truth, rate, &mut out);
    depth(s, truth, rate, &mut out);
    altitude(s, truth, rate, &mut out);
    out.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    out
}

fn heartbeat_and_status(s: &Scenario, truth: &[TruthSample], out: &mut Vec<Timed>) {
    for (t, _) in schedule(truth, s.vehicle.truth_rate_hz, 1.0) {
        out.push(Timed {
            t_s: t,
            component: AUTOPILOT_COMPONENT,
            message: MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 19, // ArduSub MANUAL
                mavtype: MavType::MAV_TYPE_SUBMARINE,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }),
        });
        out.push(Timed {
            t_s: t,
            component: AUTOPILOT_COMPONENT,
            message: MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: ((s.vehicle.start_unix_s + t) * 1e6).round() as u64,
                time_boot_ms: time_boot_ms(s, t),
            }),
        });
        out.push(Timed {
            t_s: t,
            component: AUTOPILOT_COMPONENT,
            message: MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                velocity_variance: 0.0,
                pos_horiz_variance: 0.0,
                pos_vert_variance: 0.02,
                compass_variance: 0.05,
                terrain_alt_variance: 0.0,
                flags: EkfStatusFlags::EKF_ATTITUDE | EkfStatusFlags::EKF_POS_VERT_ABS,
                airspeed_variance: 0.0,
            }),
        });
    }
}

fn attitude(s: &Scenario, truth: &[TruthSample], rate: f64, out: &mut Vec<Timed>) {
    let a = &s.sensors.attitude;
    let mut r = rng(s.seed, 1);
    let noise = normal(a.noise_rad);
    let drift_step = normal(a.yaw_drift_rad_per_sqrt_s * (1.0 / a.rate_hz).sqrt());
    let mut drift = 0.0;
    for (t, i) in schedule(truth, rate, a.rate_hz) {
        let sample = &truth[i];
        let (roll, pitch, yaw) = sample.euler();
        drift += drift_step.sample(&mut r);
        let roll = roll + noise.sample(&mut r);
        let pitch = pitch + noise.sample(&mut r);
        let yaw = wrap_pi(yaw + drift + noise.sample(&mut r));
        let rates = sample.rates_body;
        out.push(Timed {
            t_s: t,
            component: AUTOPILOT_COMPONENT,
            message: MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: time_boot_ms(s, t),
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: rates.x as f32,
                pitchspeed: rates.y as f32,
                yawspeed: rates.z as f32,
            }),
        });
        if a.quaternion {
            let q = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, yaw);
            out.push(Timed {
                t_s: t,
                component: AUTOPILOT_COMPONENT,
                message: MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: time_boot_ms(s, t),
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: rates.x as f32,
                    pitchspeed: rates.y as f32,
                    yawspeed: rates.z as f32,
                    repr_offset_q: [0.0; 4],
                }),
            });
        }
    }
}

fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

/// Whether the DVL holds bottom lock at time `t` and altitude `altitude_m`.
pub fn dvl_locked(s: &Scenario, t_s: f64, altitude_m: f64) -> bool {
    let d = &s.sensors.dvl;
    let in_dropout = d.dropouts_s.iter().any(|w| t_s >= w[0] && t_s < w[1]);
    !in_dropout && altitude_m >= d.min_altitude_m && altitude_m <= d.max_altitude_m
}

fn dvl(s: &Scenario, truth: &[TruthSample], rate: f64, out: &mut Vec<Timed>) {
    let d = &s.sensors.dvl;
    let mut r = rng(s.seed, 2);
    let noise = normal(d.noise_mps);
    let bias = Vector3::from(d.bias_mps);
    let period = 1.0 / d.rate_hz;
    let mut previous: Option<usize> = None;
    for (t, i) in schedule(truth, rate, d.rate_hz) {
        let sample = &truth[i];
        let altitude = s.seabed_depth_m - sample.position_ned.z;
        if !dvl_locked(s, t, altitude) {
            previous = None; // no message at all without bottom lock
            continue;
        }
        // After a gap the driver's first delta covers only its last ping interval.
        let from = previous.unwrap_or_else(|| i.saturating_sub((period * rate).round() as usize));
        previous = Some(i);
        if from >= i {
            continue;
        }
        let dt_truth = 1.0 / rate;
        let true_delta: Vector3<f64> = truth[from + 1..=i].iter().map(|x| x.velocity_body * dt_truth).sum();
        let interval = (i - from) as f64 * dt_truth;
        let measured_velocity = true_delta / interval * (1.0 + d.scale_error)
            + bias
            + Vector3::new(noise.sample(&mut r), noise.sample(&mut r), noise.sample(&mut r));
        let delta = measured_velocity * interval;
        let (r0, p0, y0) = truth[from].euler();
        let (r1, p1, y1) = sample.euler();
        out.push(Timed {
            t_s: t,
            component: DVL_COMPONENT,
            message: MavMessage::VISION_POSITION_DELTA(VISION_POSITION_DELTA_DATA {
                time_usec: 0,
                time_delta_usec: (interval * 1e6).round() as u64,
                angle_delta: [wrap_pi(r1 - r0) as f32, wrap_pi(p1 - p0) as f32, wrap_pi(y1 - y0) as f32],
                position_delta: [delta.x as f32, delta.y as f32, delta.z as f32],
                confidence: d.confidence as f32,
            }),
        });
    }
}

fn depth(s: &Scenario, truth: &[TruthSample], rate: f64, out: &mut Vec<Timed>) {
    let d = &s.sensors.depth;
    let mut r = rng(s.seed, 3);
    let noise = normal(d.noise_hpa);
    for (t, i) in schedule(truth, rate, d.rate_hz) {
        let depth_m = truth[i].position_ned.z;
        let pressure_hpa = d.surface_pressure_hpa + d.water_density_kgpm3 * G * depth_m / 100.0 + noise.sample(&mut r);
        out.push(Timed {
            t_s: t,
            component: AUTOPILOT_COMPONENT,
            message: MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA {
                time_boot_ms: time_boot_ms(s, t),
                press_abs: pressure_hpa as f32,
                press_diff: 0.0,
                temperature: (d.temperature_c * 100.0).round() as i16,
                temperature_press_diff: 0,
            }),
        });
    }
}

fn altitude(s: &Scenario, truth: &[TruthSample], rate: f64, out: &mut Vec<Timed>) {
    let a = &s.sensors.altitude;
    let mut r = rng(s.seed, 4);
    let noise = normal(a.noise_m);
    for (t, i) in schedule(truth, rate, a.rate_hz) {
        let altitude_m = s.seabed_depth_m - truth[i].position_ned.z + noise.sample(&mut r);
        let max_cm = (a.max_range_m * 100.0).min(65_000.0) as u16;
        let cm = (altitude_m * 100.0).round().clamp(0.0, max_cm as f64) as u16;
        out.push(Timed {
            t_s: t,
            component: AUTOPILOT_COMPONENT,
            message: MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                time_boot_ms: time_boot_ms(s, t),
                min_distance: 20,
                max_distance: max_cm,
                current_distance: cm,
                mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_ULTRASOUND,
                id: 0,
                orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                covariance: ((a.noise_m * 100.0).powi(2)).min(254.0) as u8,
                horizontal_fov: 0.0,
                vertical_fov: 0.0,
                quaternion: [0.0; 4],
                signal_quality: 0,
            }),
        });
    }
}
