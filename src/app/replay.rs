//! `hippo3d replay`: a recorded dive through the pipeline, with log time as the clock, as fast as possible.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use mavlink::Message;
use serde::Serialize;

use super::inputs::{InputFuser, InputParams};
use crate::core::{Hippo3d, MapEvent, Params};
use crate::mavlink::tlog::TlogReader;

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReplaySummary {
    /// Records read, by message name.
    pub messages: BTreeMap<String, usize>,
    /// Corrupt or truncated records skipped.
    pub corrupt_records: usize,
    /// Refused inputs by reason.
    pub rejected_inputs: BTreeMap<String, usize>,
    /// Inputs the core refused.
    pub core_rejections: usize,
    /// DVL gaps bridged by holding the last velocity, and the time bridged, seconds.
    pub dvl_gaps_bridged: usize,
    /// See `dvl_gaps_bridged`.
    pub dvl_bridged_s: f64,
    /// Odometry steps.
    pub steps: usize,
    /// Experiences at the end.
    pub experiences: usize,
    /// Loop closures.
    pub loop_closures: usize,
    /// Log time covered, seconds.
    pub duration_s: f64,
    /// Log time / wall time.
    pub real_time_factor: f64,
}

/// A published pose: (UNIX µs, map_from_body).
pub type Published = (u64, nalgebra::Isometry3<f64>);

/// Replays `tlog` through the SLAM (odometry only until the vision front end lands); returns the summary and the
/// published trajectory.
pub fn replay(tlog: &Path, params: &Params, inputs: &InputParams) -> Result<(ReplaySummary, Vec<Published>)> {
    let bytes = std::fs::read(tlog).with_context(|| format!("reading {}", tlog.display()))?;
    let started = Instant::now();
    let mut slam = Hippo3d::new(params.clone())?;
    let mut fuser = InputFuser::new(inputs.clone());
    let mut summary = ReplaySummary::default();
    let mut reader = TlogReader::new(&bytes);
    let mut published = Vec::new();
    let (mut first, mut last) = (None, None);
    for record in reader.by_ref() {
        first.get_or_insert(record.unix_us);
        last = Some(record.unix_us);
        *summary.messages.entry(record.message.message_name().to_string()).or_default() += 1;
        if let Some(odometry) = fuser.on_message(record.unix_us, &record.message) {
            match slam.step(&odometry) {
                Ok(out) => {
                    summary.steps += 1;
                    summary.loop_closures +=
                        out.events.iter().filter(|e| matches!(e, MapEvent::LoopClosure { .. })).count();
                    published.push((out.t_us, out.map_from_body));
                }
                Err(e) => {
                    summary.core_rejections += 1;
                    tracing::debug!("core refused an input: {e}");
                }
            }
        }
    }
    summary.corrupt_records = reader.corrupt_records;
    summary.dvl_gaps_bridged = fuser.gaps_bridged;
    summary.dvl_bridged_s = fuser.bridged_s;
    summary.rejected_inputs = fuser.rejected.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    summary.experiences = slam.experience_map().map_or(0, |m| m.experiences().len());
    summary.duration_s = match (first, last) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-6,
        _ => 0.0,
    };
    summary.real_time_factor = summary.duration_s / started.elapsed().as_secs_f64().max(1e-9);
    Ok((summary, published))
}

/// Writes a trajectory in TUM format (`t x y z qx qy qz qw`, t in seconds).
pub fn write_tum(path: &Path, poses: &[Published]) -> Result<()> {
    let mut w =
        std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?);
    for (t_us, pose) in poses {
        let (p, q) = (pose.translation.vector, pose.rotation);
        writeln!(
            w,
            "{:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}",
            *t_us as f64 * 1e-6,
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
    w.flush().with_context(|| format!("writing {}", path.display()))
}
