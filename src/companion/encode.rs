//! VISION_POSITION_ESTIMATE (102) as the autopilots read it (`../shared/MAVLINK.md`).
//!
//! The covariance is the 21-float upper triangle, row-major; the diagonal is at indices 0, 6, 11 (x, y, z) and
//! 15, 18, 20 (roll, pitch, yaw). ArduPilot takes posErr = cbrt(c0² + c6² + c11²) (and the same for the angles),
//! so a one-sigma error e is sent as sqrt(e³/3) on each of the three; PX4 reads the diagonal as variances σ².

use mavlink::dialects::ardupilotmega::{MavMessage, VISION_POSITION_ESTIMATE_DATA};
use nalgebra::Isometry3;
use thiserror::Error;

/// Which autopilot reads the covariance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Autopilot {
    /// ArduPilot (ArduSub): the cube-root rule.
    ArduPilot,
    /// PX4: variances.
    Px4,
}

/// An estimate that must not be sent.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EncodeError {
    /// A NaN or infinite value (never sent to an autopilot).
    #[error("{0} is not finite")]
    NonFinite(&'static str),
    /// A negative uncertainty.
    #[error("{0} is negative")]
    Negative(&'static str),
}

/// Diagonal indices of the position (x, y, z) and angle (roll, pitch, yaw) entries.
pub const POSITION_DIAGONAL: [usize; 3] = [0, 6, 11];
/// See [`POSITION_DIAGONAL`].
pub const ANGLE_DIAGONAL: [usize; 3] = [15, 18, 20];

/// The covariance for a one-sigma position error (m) and angle error (rad), encoded for `autopilot`.
pub fn covariance(autopilot: Autopilot, position_sigma_m: f64, angle_sigma_rad: f64) -> Result<[f32; 21], EncodeError> {
    for (name, v) in [("position σ", position_sigma_m), ("angle σ", angle_sigma_rad)] {
        if !v.is_finite() {
            return Err(EncodeError::NonFinite(name));
        }
        if v < 0.0 {
            return Err(EncodeError::Negative(name));
        }
    }
    let encode = |sigma: f64| match autopilot {
        Autopilot::ArduPilot => (sigma.powi(3) / 3.0).sqrt(),
        Autopilot::Px4 => sigma * sigma,
    };
    let mut c = [0.0f32; 21];
    for i in POSITION_DIAGONAL {
        c[i] = encode(position_sigma_m) as f32;
    }
    for i in ANGLE_DIAGONAL {
        c[i] = encode(angle_sigma_rad) as f32;
    }
    Ok(c)
}

/// The one-sigma errors an autopilot reads back from a covariance: (position m, angle rad).
pub fn decoded_sigmas(autopilot: Autopilot, c: &[f32; 21]) -> (f64, f64) {
    let read = |idx: [usize; 3]| match autopilot {
        Autopilot::ArduPilot => idx.iter().map(|&i| (c[i] as f64).powi(2)).sum::<f64>().cbrt(),
        Autopilot::Px4 => (idx.iter().map(|&i| c[i] as f64).sum::<f64>() / 3.0).sqrt(),
    };
    (read(POSITION_DIAGONAL), read(ANGLE_DIAGONAL))
}

/// VISION_POSITION_ESTIMATE for the body pose `ned_from_body` (the map's NED frame) at `usec` (µs, on the
/// companion's monotonic clock), refusing any non-finite value.
pub fn vision_position_estimate(
    usec: u64,
    ned_from_body: &Isometry3<f64>,
    position_sigma_m: f64,
    angle_sigma_rad: f64,
    autopilot: Autopilot,
    reset_counter: u8,
) -> Result<MavMessage, EncodeError> {
    let t = ned_from_body.translation.vector;
    if !t.iter().all(|v| v.is_finite()) {
        return Err(EncodeError::NonFinite("position"));
    }
    let (roll, pitch, yaw) = ned_from_body.rotation.euler_angles();
    if ![roll, pitch, yaw].iter().all(|v| v.is_finite()) {
        return Err(EncodeError::NonFinite("attitude"));
    }
    if usec == 0 {
        return Err(EncodeError::NonFinite("usec (0 means unknown)"));
    }
    Ok(MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
        usec,
        x: t.x as f32,
        y: t.y as f32,
        z: t.z as f32,
        roll: roll as f32,
        pitch: pitch as f32,
        yaw: yaw as f32,
        covariance: covariance(autopilot, position_sigma_m, angle_sigma_rad)?,
        reset_counter,
    }))
}
