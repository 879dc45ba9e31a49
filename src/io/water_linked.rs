//! A Water Linked DVL (A50/A125) read directly: its TCP JSON protocol (one JSON object per line, port 16171).
//!
//! `velocity` reports carry the body-frame velocity (vx, vy, vz in m/s), the figure of merit `fom` (m/s), the
//! validity of the velocity, and `time`: milliseconds since the previous velocity report. Other report types
//! (dead reckoning, and the replies to commands) are ignored.

use nalgebra::Vector3;
use serde::Deserialize;

/// One decoded `velocity` report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DvlReport {
    /// A valid velocity: the body-frame (FRD) translation over the report's interval, metres, and the interval, s.
    Velocity {
        /// Body-frame translation since the previous report, metres.
        delta_m: Vector3<f64>,
        /// The interval, seconds.
        dt_s: f64,
        /// Figure of merit, metres per second.
        fom_mps: f64,
    },
    /// No bottom lock.
    Invalid,
}

#[derive(Deserialize)]
struct Velocity {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default)]
    time: f64,
    #[serde(default)]
    vx: f64,
    #[serde(default)]
    vy: f64,
    #[serde(default)]
    vz: f64,
    #[serde(default)]
    fom: f64,
    #[serde(default)]
    velocity_valid: bool,
}

/// Parses one line; `Ok(None)` for a report that is not a velocity, `Err` for a line that is not a report.
pub fn parse_line(line: &str) -> Result<Option<DvlReport>, String> {
    let v: Velocity = serde_json::from_str(line.trim()).map_err(|e| format!("DVL line is not a report: {e}"))?;
    if v.kind != "velocity" {
        return Ok(None);
    }
    if !v.velocity_valid {
        return Ok(Some(DvlReport::Invalid));
    }
    let velocity = Vector3::new(v.vx, v.vy, v.vz);
    let dt_s = v.time * 1e-3;
    if !velocity.iter().all(|x| x.is_finite()) || !dt_s.is_finite() || dt_s <= 0.0 {
        return Err(format!("DVL velocity report with absurd values: v = {velocity:?}, time = {} ms", v.time));
    }
    Ok(Some(DvlReport::Velocity { delta_m: velocity * dt_s, dt_s, fom_mps: v.fom }))
}
