//! A kinematic ROV flying the scenario's waypoints: turn-rate and vertical-speed limits, slower in sharp turns, and
//! a slow roll/pitch sway. Truth is sampled at `vehicle.truth_rate_hz`.

use nalgebra::{UnitQuaternion, Vector3};

use crate::scenario::Scenario;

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
    let limit_steps = (3.0 * 3600.0 / dt) as usize;
    for target in targets {
        loop {
            let to = target - position;
            let horizontal = to.xy().norm();
            if horizontal < p.acceptance_radius_m && to.z.abs() < 0.05 || out.len() > limit_steps {
                break;
            }
            let (mut yaw_rate, mut forward) = (0.0, 0.0);
            if horizontal >= p.acceptance_radius_m {
                let err = wrap_pi(to.y.atan2(to.x) - yaw);
                yaw_rate = (err / dt).clamp(-p.max_yaw_rate_radps, p.max_yaw_rate_radps);
                forward = (p.speed_mps * err.cos().max(0.1)).min(horizontal / dt);
            }
            let down = (to.z / dt).clamp(-p.max_vertical_speed_mps, p.max_vertical_speed_mps);
            let q0 = attitude_at(t, yaw);
            let new_yaw = wrap_pi(yaw + yaw_rate * dt);
            let yaw_mid = yaw + 0.5 * yaw_rate * dt;
            let velocity_ned = Vector3::new(forward * yaw_mid.cos(), forward * yaw_mid.sin(), down);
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
