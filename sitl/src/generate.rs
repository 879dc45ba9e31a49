//! `hippo3d-sitl generate`: a recorded dive — `dive.tlog`, `truth.tum` and a copy of the scenario.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::scenario::Scenario;
use crate::sensors::{self, SYSTEM_ID};
use crate::tlog::TlogWriter;
use crate::vehicle::{self, TruthSample};

/// What `generate` wrote.
#[derive(Debug, Clone)]
pub struct Generated {
    /// The MAVLink log.
    pub tlog: PathBuf,
    /// The true trajectory.
    pub truth: PathBuf,
    /// Messages written.
    pub messages: usize,
    /// Dive duration, seconds.
    pub duration_s: f64,
}

/// Generates the dive of `scenario` (its text `scenario_text` is copied) into `out`.
pub fn generate(scenario: &Scenario, scenario_text: &str, out: &Path) -> Result<Generated> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let truth = vehicle::fly(scenario);
    let messages = sensors::messages(scenario, &truth);
    let tlog_path = out.join("dive.tlog");
    let file = File::create(&tlog_path).with_context(|| format!("creating {}", tlog_path.display()))?;
    let mut tlog = TlogWriter::new(BufWriter::new(file));
    for m in &messages {
        tlog.write(unix_us(scenario, m.t_s), SYSTEM_ID, m.component, &m.message)
            .with_context(|| format!("writing {}", tlog_path.display()))?;
    }
    tlog.finish().with_context(|| format!("writing {}", tlog_path.display()))?;
    let truth_path = out.join("truth.tum");
    write_tum(scenario, &truth, &truth_path)?;
    let copy = out.join("scenario.toml");
    std::fs::write(&copy, scenario_text).with_context(|| format!("writing {}", copy.display()))?;
    Ok(Generated {
        tlog: tlog_path,
        truth: truth_path,
        messages: messages.len(),
        duration_s: truth.last().map_or(0.0, |t| t.t_s),
    })
}

/// The UNIX time of a dive time, µs.
pub fn unix_us(scenario: &Scenario, t_s: f64) -> u64 {
    ((scenario.vehicle.start_unix_s + t_s) * 1e6).round() as u64
}

/// Writes the truth as TUM (`t x y z qx qy qz qw`): t in UNIX seconds (the tlog's clock), the body's position in
/// NED relative to the start position, and its attitude (body FRD to NED).
fn write_tum(scenario: &Scenario, truth: &[TruthSample], path: &Path) -> Result<()> {
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = BufWriter::new(file);
    let origin = truth.first().map(|t| t.position_ned).unwrap_or_default();
    for t in truth {
        let p = t.position_ned - origin;
        let q = t.ned_from_body;
        writeln!(
            w,
            "{:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}",
            unix_us(scenario, t.t_s) as f64 * 1e-6,
            p.x,
            p.y,
            p.z,
            q.i,
            q.j,
            q.k,
            q.w
        )
        .with_context(|| format!("writing {}", path.display()))?;
    }
    w.flush().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
