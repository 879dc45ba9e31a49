//! `hippo3d-sitl generate`: a recorded dive — `dive.tlog`, `truth.tum` and a copy of the scenario.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use crate::camera::Camera;
use crate::world::World;

use crate::scenario::Scenario;
use crate::sensors;
use crate::tlog::{BadCrc, TlogWriter};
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
    /// Of those, frames written with a wrong checksum (`link_noise.bad_crc_fraction`).
    pub bad_crc_frames: usize,
    /// The DVL's lock losses, explicit and random, [start, end] seconds from the dive's start.
    pub dvl_dropouts: Vec<[f64; 2]>,
    /// Dive duration, seconds.
    pub duration_s: f64,
    /// Camera frames written.
    pub frames: usize,
    /// Mean render time per frame, milliseconds (0 without frames).
    pub render_ms_per_frame: f64,
}

/// Options of [`generate`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Options {
    /// Render camera frames (when the scenario's camera is enabled).
    pub frames: bool,
    /// Show a progress bar.
    pub progress: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self { frames: true, progress: false }
    }
}

/// Generates the dive of `scenario` (its text `scenario_text` is copied) into `out`: `dive.tlog`, `truth.tum`,
/// `scenario.toml` and, with frames, `frames/<unix µs>.jpg` at the camera's rate.
pub fn generate(scenario: &Scenario, scenario_text: &str, out: &Path, options: Options) -> Result<Generated> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let truth = vehicle::fly(scenario);
    let messages = sensors::messages(scenario, &truth);
    let tlog_path = out.join("dive.tlog");
    let file = File::create(&tlog_path).with_context(|| format!("creating {}", tlog_path.display()))?;
    let mut tlog = TlogWriter::new(BufWriter::new(file));
    let mut bad_crc = BadCrc::new(scenario);
    let mut bad_crc_frames = 0;
    for m in &messages {
        let mut stamp = unix_us(scenario, m.t_s);
        if scenario.link_noise.qgc_stamps {
            stamp -= stamp % 1000; // QGroundControl stamps records with its millisecond clock
        }
        tlog.write_with(stamp, m.system, m.component, &m.message, |frame| {
            bad_crc_frames += usize::from(bad_crc.corrupt(frame));
        })
        .with_context(|| format!("writing {}", tlog_path.display()))?;
    }
    tlog.finish().with_context(|| format!("writing {}", tlog_path.display()))?;
    let truth_path = out.join("truth.tum");
    write_tum(scenario, &truth, &truth_path, true)?;
    write_tum(scenario, &truth, &out.join("truth-site.tum"), false)?;
    let copy = out.join("scenario.toml");
    std::fs::write(&copy, scenario_text).with_context(|| format!("writing {}", copy.display()))?;
    let (frames, render_ms_per_frame) = if options.frames && scenario.camera.enabled {
        render_frames(scenario, &truth, &out.join("frames"), options.progress)?
    } else {
        (0, 0.0)
    };
    Ok(Generated {
        tlog: tlog_path,
        truth: truth_path,
        messages: messages.len(),
        bad_crc_frames,
        dvl_dropouts: sensors::dvl_lock_losses(scenario, truth.last().map_or(0.0, |t| t.t_s)),
        duration_s: truth.last().map_or(0.0, |t| t.t_s),
        frames,
        render_ms_per_frame,
    })
}

/// The area the camera can see: the waypoints' bounding box widened by 35 m.
pub fn world_area(scenario: &Scenario) -> [[f64; 2]; 2] {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for w in &scenario.path.waypoints {
        for k in 0..2 {
            lo[k] = lo[k].min(w[k]);
            hi[k] = hi[k].max(w[k]);
        }
    }
    [[lo[0] - 35.0, lo[1] - 35.0], [hi[0] + 35.0, hi[1] + 35.0]]
}

/// Renders the camera's frames along the truth; returns their number and the mean render time, ms.
fn render_frames(scenario: &Scenario, truth: &[TruthSample], dir: &Path, progress: bool) -> Result<(usize, f64)> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let world = World::new(&scenario.world, scenario.seabed_depth_m, world_area(scenario));
    let camera = Camera::new(&scenario.camera, &scenario.water, scenario.seed);
    let end = truth.last().map_or(0.0, |t| t.t_s);
    let count = (end * scenario.camera.rate_hz).floor() as u64 + 1;
    let bar = if progress { ProgressBar::new(count) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("rendering {bar:40} {pos}/{len} frames, {eta} left")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut render_s = 0.0;
    for k in 0..count {
        let t = k as f64 / scenario.camera.rate_hz;
        let i = ((t * scenario.vehicle.truth_rate_hz).round() as usize).min(truth.len() - 1);
        let sample = &truth[i];
        let started = std::time::Instant::now();
        let image = camera.render(&world, sample.position_ned, &sample.ned_from_body, k);
        render_s += started.elapsed().as_secs_f64();
        let path = dir.join(format!("{}.jpg", unix_us(scenario, t)));
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut encoder =
            image::codecs::jpeg::JpegEncoder::new_with_quality(BufWriter::new(file), scenario.camera.jpeg_quality);
        encoder.encode_image(&image).with_context(|| format!("writing {}", path.display()))?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok((count as usize, 1000.0 * render_s / count.max(1) as f64))
}

/// The UNIX time of a dive time, µs.
pub fn unix_us(scenario: &Scenario, t_s: f64) -> u64 {
    ((scenario.vehicle.start_unix_s + t_s) * 1e6).round() as u64
}

/// Writes the truth as TUM (`t x y z qx qy qz qw`): t in UNIX seconds (the tlog's clock), the body's position in
/// NED relative to the start position (`from_start`; else in the site's frame, the waypoints'), and its attitude
/// (body FRD to NED).
fn write_tum(scenario: &Scenario, truth: &[TruthSample], path: &Path, from_start: bool) -> Result<()> {
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = BufWriter::new(file);
    let origin =
        if from_start { truth.first().map(|t| t.position_ned).unwrap_or_default() } else { Default::default() };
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
