//! A Water Linked DVL (A50/A125) read directly: its TCP JSON protocol (one JSON object per line, port 16171).
//!
//! The current protocol (`json_v3`, and `json_v2` before it) tags every report with `"type"`. `velocity` reports carry
//! the body-frame velocity (vx, vy, vz in m/s), the figure of merit `fom` (m/s), the validity of the velocity, and
//! `time`: milliseconds since the previous velocity report. Other report types (dead reckoning, and the replies to
//! commands) are ignored. The older `json_v1` protocol has no `"type"`: its velocity reports carry the same fields,
//! so they are read too, with a one-time warning naming the setting to change.

use nalgebra::Vector3;
use serde::Deserialize;
use thiserror::Error;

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

/// A line that is not a usable report.
#[derive(Debug, Error, PartialEq)]
pub enum DvlLineError {
    /// Not JSON, or not an object of the protocol.
    #[error("DVL line is not a report: {0}")]
    NotAReport(String),
    /// A velocity report whose numbers cannot be a velocity.
    #[error("DVL velocity report with absurd values: v = ({vx}, {vy}, {vz}) m/s, time = {time_ms} ms")]
    Absurd {
        /// See the report.
        vx: f64,
        /// See the report.
        vy: f64,
        /// See the report.
        vz: f64,
        /// See the report.
        time_ms: f64,
    },
}

/// The warning given once when the DVL speaks `json_v1`.
pub const JSON_V1_WARNING: &str =
    "the DVL speaks the old json_v1 protocol: its velocities are read, but set the DVL's \
     TCP JSON protocol to the current version (json_v3: the DVL web interface, Configuration, or a firmware update) to \
     get typed reports with the covariance and time of validity";

#[derive(Deserialize)]
struct Report {
    #[serde(rename = "type")]
    kind: Option<String>,
    format: Option<String>,
    time: Option<f64>,
    vx: Option<f64>,
    vy: Option<f64>,
    vz: Option<f64>,
    #[serde(default)]
    fom: f64,
    velocity_valid: Option<bool>,
}

/// Reads a DVL's lines, remembering which protocol it speaks.
#[derive(Debug, Default)]
pub struct DvlReader {
    legacy_warned: bool,
    warning: Option<&'static str>,
    /// Lines in the `json_v1` protocol.
    pub legacy_lines: usize,
}

impl DvlReader {
    /// A reader that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Parses one line; `Ok(None)` for a report that is not a velocity.
    pub fn line(&mut self, line: &str) -> Result<Option<DvlReport>, DvlLineError> {
        let r: Report = serde_json::from_str(line.trim()).map_err(|e| DvlLineError::NotAReport(e.to_string()))?;
        match r.kind.as_deref() {
            Some("velocity") => {}
            Some(_) => return Ok(None),
            None => {
                // json_v1: no type; a velocity report is the one with a velocity.
                let v1 = r.format.as_deref() == Some("json_v1")
                    || (r.vx.is_some() && r.vy.is_some() && r.vz.is_some() && r.velocity_valid.is_some());
                if !v1 {
                    return Err(DvlLineError::NotAReport("no `type`, and not a json_v1 velocity report".into()));
                }
                self.legacy_lines += 1;
                if !self.legacy_warned {
                    self.legacy_warned = true;
                    self.warning = Some(JSON_V1_WARNING);
                }
                if r.vx.is_none() {
                    return Ok(None); // a json_v1 line without a velocity (a reply)
                }
            }
        }
        if !r.velocity_valid.unwrap_or(false) {
            return Ok(Some(DvlReport::Invalid));
        }
        let (vx, vy, vz) = (r.vx.unwrap_or(f64::NAN), r.vy.unwrap_or(f64::NAN), r.vz.unwrap_or(f64::NAN));
        let time_ms = r.time.unwrap_or(f64::NAN);
        let velocity = Vector3::new(vx, vy, vz);
        let dt_s = time_ms * 1e-3;
        if !velocity.iter().all(|x| x.is_finite()) || !dt_s.is_finite() || dt_s <= 0.0 {
            return Err(DvlLineError::Absurd { vx, vy, vz, time_ms });
        }
        Ok(Some(DvlReport::Velocity { delta_m: velocity * dt_s, dt_s, fom_mps: r.fom }))
    }

    /// A warning to give once (the old protocol), taken by the caller.
    pub fn take_warning(&mut self) -> Option<&'static str> {
        self.warning.take()
    }
}

/// Parses one line with a fresh reader (no memory of the protocol).
pub fn parse_line(line: &str) -> Result<Option<DvlReport>, DvlLineError> {
    DvlReader::new().line(line)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_current_protocol() {
        let line = r#"{"time":100.0,"vx":0.5,"vy":0.0,"vz":-0.1,"fom":0.01,"velocity_valid":true,"status":0,"format":"json_v3.1","type":"velocity"}"#;
        let mut reader = DvlReader::new();
        let Some(DvlReport::Velocity { delta_m, dt_s, .. }) = reader.line(line).unwrap() else { panic!() };
        assert!((dt_s - 0.1).abs() < 1e-12 && (delta_m.x - 0.05).abs() < 1e-12);
        assert_eq!(reader.take_warning(), None);
        let dead_reckoning = r#"{"ts":1.0,"x":1.0,"y":2.0,"z":0.0,"type":"position_local"}"#;
        assert_eq!(reader.line(dead_reckoning), Ok(None));
    }

    #[test]
    fn recognises_json_v1_and_warns_once() {
        let line = r#"{"time":106.3,"vx":0.2,"vy":0.1,"vz":0.0,"fom":0.002,"altitude":3.1,"velocity_valid":true,"status":0,"format":"json_v1"}"#;
        let mut reader = DvlReader::new();
        assert!(matches!(reader.line(line), Ok(Some(DvlReport::Velocity { .. }))));
        let warning = reader.take_warning().expect("a warning");
        assert!(warning.contains("json_v1") && warning.contains("json_v3"), "{warning}");
        assert!(matches!(reader.line(line), Ok(Some(DvlReport::Velocity { .. }))));
        assert_eq!(reader.take_warning(), None, "once");
        assert_eq!(reader.legacy_lines, 2);
        let no_lock = r#"{"time":106.3,"vx":0,"vy":0,"vz":0,"fom":2.6,"velocity_valid":false,"format":"json_v1"}"#;
        assert_eq!(reader.line(no_lock), Ok(Some(DvlReport::Invalid)));
    }

    #[test]
    fn refuses_what_is_not_a_report() {
        for line in ["", "nonsense", "[1,2]", r#"{"a":1}"#, r#"{"type":"velocity","velocity_valid":true,"time":0}"#] {
            assert!(parse_line(line).is_err(), "{line}");
        }
    }
}
