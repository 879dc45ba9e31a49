//! A kinematic ROV flying the scenario's waypoints: turn-rate and vertical-speed limits, slower in sharp turns, and
//! a slow roll/pitch sway; optionally holding one heading and strafing, wandering off the waypoints from lap to lap
//! and varying its speed (both drawn from the seed). Truth is sampled at `vehicle.truth_rate_hz`.

use nalgebra::{UnitQuaternion, Vector3};
use rand_distr::{Distribution, Normal, StandardNormal};

use crate::scenario::Scenario;
use crate::sensors::{stream_rng, PATH_STREAM, SPEED_STREAM};

/// The vehicle's true state at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Time since the dive's start, seconds.
    pub t_s: f64,
    /// Position in NED, metres, relative to the surface point above the first waypoint (z = depth).
    pub position_ned: Vector3<f64>,
    /// Attitude: body (FRD) to NED.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Velocity in the body frame (FRD), metres per second.
    pub velocity_body: Vector3<f64>,
    /// Angular rates about the body axes (roll, pitch, yaw rates), radians per second.
    pub rates_body: Vector3<f64>,
}

impl TruthSample {
    /// Roll, pitch and yaw (ZYX Euler angles), radians.
    pub fn euler(&self) -> (f64, f64, f64) {
        self.ned_from_body.euler_angles()
    }
}

/// An angle wrapped to [−π, π), radians.
pub(crate) fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Flies the whole scenario and returns the truth at the truth rate.
pub fn fly(s: &Scenario) -> Vec<TruthSample> {
    let dt = 1.0 / s.vehicle.truth_rate_hz;
    let p = &s.path;
    let first = Vector3::from(p.waypoints[0]);
    let mut targets = Vec::new();
    for lap in 0..p.laps {
        for (i, w) in p.waypoints.iter().enumerate() {
            if lap == 0 && i == 0 {
                continue;
            }
            targets.push(Vector3::from(*w));
        }
        if p.laps > 1 && lap + 1 < p.laps {
            targets.push(first);
        }
    }
    if p.wander_m > 0.0 {
        // Each target moves by its own offset along and across the leg that reaches it.
        let mut rng = stream_rng(s.seed, PATH_STREAM);
        let offset = Normal::new(0.0, p.wander_m).unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("σ 0"));
        let mut previous = first;
        for target in &mut targets {
            let leg = (*target - previous).xy();
            let along = if leg.norm() > 1e-9 { leg / leg.norm() } else { nalgebra::Vector2::new(1.0, 0.0) };
            let across = nalgebra::Vector2::new(-along.y, along.x);
            previous = *target;
            let shift = along * offset.sample(&mut rng) + across * offset.sample(&mut rng);
            target.x += shift.x;
            target.y += shift.y;
        }
    }
    // The slow speed variation: an Ornstein–Uhlenbeck process of σ 1.
    let mut speed_rng = stream_rng(s.seed, SPEED_STREAM);
    let decay = (-dt / p.speed_variation_period_s).exp();
    let mut speed_noise: f64 = if p.speed_variation > 0.0 { StandardNormal.sample(&mut speed_rng) } else { 0.0 };
    let hold = p.heading_deg.map(f64::to_radians);
    let mut position = first;
    let mut yaw = s.vehicle.start_yaw_rad;
    let mut t = 0.0;
    let mut out = Vec::new();
    let amplitude = s.vehicle.sway_amplitude_rad;
    let omega = std::f64::consts::TAU / s.vehicle.sway_period_s;
    let attitude_at = |t: f64, yaw: f64| {
        let roll = amplitude * (omega * t).sin();
        let pitch = 0.7 * amplitude * (omega * 0.73 * t + 1.0).sin();
        UnitQuaternion::from_euler_angles(roll, pitch, yaw)
    };
    let q_start = attitude_at(0.0, yaw);
    out.push(TruthSample {
        t_s: 0.0,
        position_ned: position,
        ned_from_body: q_start,
        velocity_body: Vector3::zeros(),
        rates_body: Vector3::zeros(),
    });
    let limit_steps = (12.0 * 3600.0 / dt) as usize; // a path that never ends: stop after 12 h of dive
    for target in targets {
        loop {
            let to = target - position;
            let horizontal = to.xy().norm();
            if horizontal < p.acceptance_radius_m && to.z.abs() < 0.05 || out.len() > limit_steps {
                break;
            }
            let speed = if p.speed_variation > 0.0 {
                let z: f64 = StandardNormal.sample(&mut speed_rng);
                speed_noise = speed_noise * decay + (1.0 - decay * decay).sqrt() * z;
                p.speed_mps * (1.0 + p.speed_variation * speed_noise).clamp(0.5, 1.5)
            } else {
                p.speed_mps
            };
            let (mut yaw_rate, mut forward) = (0.0, 0.0);
            let mut course = None;
            if let Some(heading) = hold {
                // Hold the heading; move straight to the target whatever the heading (slowly while still turning).
                let err = wrap_pi(heading - yaw);
                yaw_rate = (err / dt).clamp(-p.max_yaw_rate_radps, p.max_yaw_rate_radps);
                if horizontal >= p.acceptance_radius_m {
                    forward = (speed * err.cos().max(0.1)).min(horizontal / dt);
                    course = Some(to.y.atan2(to.x));
                }
            } else if horizontal >= p.acceptance_radius_m {
                let err = wrap_pi(to.y.atan2(to.x) - yaw);
                yaw_rate = (err / dt).clamp(-p.max_yaw_rate_radps, p.max_yaw_rate_radps);
                forward = (speed * err.cos().max(0.1)).min(horizontal / dt);
            }
            let down = (to.z / dt).clamp(-p.max_vertical_speed_mps, p.max_vertical_speed_mps);
            let q0 = attitude_at(t, yaw);
            let new_yaw = wrap_pi(yaw + yaw_rate * dt);
            let yaw_mid = yaw + 0.5 * yaw_rate * dt;
            let direction = course.unwrap_or(yaw_mid);
            let velocity_ned = Vector3::new(forward * direction.cos(), forward * direction.sin(), down);
            position += velocity_ned * dt;
            t += dt;
            yaw = new_yaw;
            let q1 = attitude_at(t, yaw);
            // Body rates from the attitude change over the step.
            let dq = q0.inverse() * q1;
            let rates_body = dq.scaled_axis() / dt;
            out.push(TruthSample {
                t_s: t,
                position_ned: position,
                ned_from_body: q1,
                velocity_body: q1.inverse() * velocity_ned,
                rates_body,
            });
        }
    }
    out
}
