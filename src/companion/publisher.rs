//! The estimate publisher (MAVLINK.md "Steady state" and "Loop closure"): each SLAM update is kept for
//! propagation; VISION_POSITION_ESTIMATE goes out at a fixed rate, propagated with the last DVL body velocity and
//! the latest attitude, `usec` strictly increasing, the covariance encoded for the autopilot, `reset_counter`
//! incremented (rate-limited) when the estimate jumps, and nothing at all while it is stale or too uncertain.

use mavlink::dialects::ardupilotmega::{MavEstimatorType, MavFrame, MavMessage, MavSeverity, ODOMETRY_DATA};
use nalgebra::{Isometry3, Translation3, Vector3};

use super::encode::{self, Autopilot};
use super::{us, Companion, Level, Published, US};
use crate::core::MapEvent;

/// The latest attitude propagates the estimate while it is at most this old, seconds (else the last SLAM update's).
const MAX_ATTITUDE_AGE_S: f64 = 1.0;

/// A DVL gap at least this long is announced in the dive log's events when the DVL is back, seconds.
const MIN_ANNOUNCED_GAP_S: f64 = 1.0;

/// The DVL silent this long is a gap that the camera's measured motion fills in the published estimate, seconds (a
/// DVL reports at 4–8 Hz; while it reports, its own velocity propagates the estimate between deltas).
const MIN_CAMERA_FILL_S: f64 = 1.0;

/// The odometry's position is moved by the last velocity to a time at most this far from its update, seconds.
const MAX_POSITION_EXTRAPOLATION_S: f64 = 1.0;

/// What the last SLAM update said, for propagation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct LastUpdate {
    t_us: u64,
    map_from_odom: Isometry3<f64>,
    odom_from_body: Isometry3<f64>,
    position_sigma_m: f64,
    yaw_sigma_rad: f64,
    /// The pose is in the map's frame (false before the fix on a loaded map).
    on_map: bool,
}

impl Companion {
    pub(super) fn step(&mut self, odometry: crate::core::OdometryInput) {
        let gap_s = odometry.camera_s + odometry.bridged_s + odometry.lost_s;
        if gap_s >= MIN_ANNOUNCED_GAP_S && gap_s.is_finite() {
            // The DVL is back after a gap: what filled it, for the dive log and the pilot's review.
            let (camera_s, bridged_s, lost_s) = (odometry.camera_s, odometry.bridged_s, odometry.lost_s);
            let level = if lost_s > 0.0 { Level::Warning } else { Level::Info };
            let text = format!(
                "DVL back after {gap_s:.1} s: {camera_s:.1} s measured by the camera, {bridged_s:.1} s bridged with the \
                 held velocity, {lost_s:.1} s lost"
            );
            self.event(odometry.t_us, level, text);
        }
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
            if let MapEvent::Relocalised { experience, recognitions, jump_m } = e {
                self.stats.relocalisations += 1;
                let text = format!(
                    "relocalised on the map: experience {experience}, {recognitions} recognitions agreed, moved \
                     {jump_m:.1} m from the provisional frame"
                );
                self.event(out.t_us, Level::Info, text);
                self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Hippo3D relocalised on the map");
                self.reset_wanted = true; // the frame changed: the EKF takes the new position at once
                self.pending_jump = Vector3::zeros();
            }
            if let MapEvent::LoopClosure { from, to, jump_m } = e {
                self.stats.loop_closures += 1;
                let text = format!("loop closure: experience {from} recognised as {to}, correction {jump_m:.2} m");
                self.event(out.t_us, Level::Info, text);
                if *jump_m >= self.params.reset_jump_m {
                    // Only a closure that moved the estimate is a relocalisation worth telling the pilot.
                    let text = format!("Hippo3D relocalised ({jump_m:.1} m)");
                    self.status_text(MavSeverity::MAV_SEVERITY_INFO, &text);
                }
            }
        }
        self.last_update = Some(LastUpdate {
            t_us: out.t_us,
            map_from_odom,
            odom_from_body: out.odom_from_body,
            position_sigma_m: out.position_sigma_m,
            yaw_sigma_rad: out.yaw_sigma_rad,
            on_map: out.on_map,
        });
        self.steps.push(out);
    }

    /// The estimate at `t_us`, propagated from the last SLAM update with the last DVL velocity and the latest
    /// attitude; `Err` says why there is none. Once the DVL has been silent for `MIN_CAMERA_FILL_S`, what the
    /// camera measured of the gap so far moves it instead, as it will fill the gap when the DVL is back
    /// (`vision.motion_from_camera`), σ growing by `uncertainty.camera_mps` there: the estimate goes stale only
    /// `max_propagation_s` after the last motion anything measured, not after the last DVL delta.
    pub fn estimate(&self, t_us: u64) -> Result<(Isometry3<f64>, f64, f64), &'static str> {
        let Some(u) = self.last_update else { return Err("no SLAM update yet") };
        if !u.on_map && self.map.as_ref().is_some_and(|m| m.publish_before_fix == super::PublishBeforeFix::Nothing) {
            return Err("not yet found on the map");
        }
        let dt_s = t_us.saturating_sub(u.t_us) as f64 / US;
        let camera = self.fuser.camera_motion_since(u.t_us, t_us).filter(|_| dt_s >= MIN_CAMERA_FILL_S);
        let measured_until_us = camera.map_or(u.t_us, |c| c.until_us.max(u.t_us));
        if t_us.saturating_sub(measured_until_us) as f64 / US > self.params.max_propagation_s {
            return Err("stale: no odometry");
        }
        let attitude = self
            .fuser
            .latest_attitude()
            .filter(|(t, _)| t.abs_diff(t_us) as f64 / US <= MAX_ATTITUDE_AGE_S)
            .map_or(u.odom_from_body.rotation, |(_, q)| q);
        let v_body = self.fuser.last_velocity_body().unwrap_or_else(Vector3::zeros);
        let velocity = attitude * v_body;
        let (camera_m, camera_s) = camera.map_or(([0.0; 2], 0.0), |c| (c.ned_m, c.covered_s.min(dt_s)));
        // The held velocity moves the time the camera did not cover, and the depth throughout.
        let held_s = dt_s - camera_s;
        let moved =
            Vector3::new(camera_m[0] + velocity.x * held_s, camera_m[1] + velocity.y * held_s, velocity.z * dt_s);
        let position = u.odom_from_body.translation.vector + moved;
        let odom_from_body = Isometry3::from_parts(Translation3::from(position), attitude);
        let pose = u.map_from_odom * odom_from_body;
        let camera_mps = self.slam.params().uncertainty.camera_mps;
        let sigma = u.position_sigma_m + self.params.propagation_sigma_mps * held_s + camera_mps * camera_s;
        if sigma.is_nan() || sigma > self.params.max_position_sigma_m {
            return Err("too uncertain");
        }
        Ok((pose, sigma, u.yaw_sigma_rad))
    }

    /// The body's position in the odometry frame (NED, metres) at `t_us`: the last SLAM update's, moved by the
    /// last DVL velocity to `t_us` (before or after it, at most `MAX_POSITION_EXTRAPOLATION_S`); `None` before any, or when
    /// the last update is older. (Whether the DVL measured it is the caller's to judge: a gap's is not.)
    pub fn odometry_position_m(&self, t_us: u64) -> Option<[f64; 3]> {
        let u = self.last_update?;
        let dt_s = (t_us as f64 - u.t_us as f64) / US;
        if dt_s.abs() > MAX_POSITION_EXTRAPOLATION_S {
            return None;
        }
        let position = u.odom_from_body.translation.vector + Vector3::from(self.odometry_velocity_mps()?) * dt_s;
        position.iter().all(|v| v.is_finite()).then(|| position.into())
    }

    /// The last DVL velocity in the odometry frame (NED, m/s), at the last SLAM update's attitude.
    pub fn odometry_velocity_mps(&self) -> Option<[f64; 3]> {
        let u = self.last_update?;
        Some((u.odom_from_body.rotation * self.fuser.last_velocity_body()?).into())
    }

    fn output_period_us(&self) -> u64 {
        let hz = match self.autopilot_kind() {
            Autopilot::Px4 => self.params.output_rate_hz.max(self.params.px4_min_output_rate_hz),
            Autopilot::ArduPilot => self.params.output_rate_hz,
        };
        us(1.0 / hz)
    }

    /// Publishes the estimate when one is due.
    pub(super) fn publish_due(&mut self, t_us: u64) {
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
                self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Hippo3D sending again");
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
}
