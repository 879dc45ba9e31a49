//! Trajectories in the TUM format (`t x y z qx qy qz qw`, t in seconds, one pose per line), which standard SLAM
//! evaluation tools (e.g. `evo`) read: the published trajectory, dead reckoning and the simulator's truth.

use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

/// A timed pose (seconds, world_from_body).
pub type TimedPose = (f64, Isometry3<f64>);

/// Reads a TUM trajectory (`t x y z qx qy qz qw`; `#` comments).
pub fn read_tum(path: &Path) -> Result<Vec<TimedPose>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line.split_whitespace().map(str::parse).collect::<Result<_, _>>().unwrap_or_default();
        if v.len() != 8 || !v.iter().all(|x| x.is_finite()) {
            bail!("{}:{}: expected 8 numbers `t x y z qx qy qz qw`", path.display(), i + 1);
        }
        let q = UnitQuaternion::from_quaternion(Quaternion::new(v[7], v[4], v[5], v[6]));
        poses.push((v[0], Isometry3::from_parts(Translation3::new(v[1], v[2], v[3]), q)));
    }
    if poses.is_empty() {
        bail!("{}: no poses", path.display());
    }
    if poses.windows(2).any(|w| w[1].0 < w[0].0) {
        poses.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(poses)
}

/// A pose stamped with data time (µs, world_from_body).
pub type Stamped = (u64, Isometry3<f64>);

/// Writes a trajectory in TUM format (`t x y z qx qy qz qw`, t in seconds).
pub fn write_tum(path: &Path, poses: &[Stamped]) -> Result<()> {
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
