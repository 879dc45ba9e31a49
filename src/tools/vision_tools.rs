//! `hippo3d vocab train` and `hippo3d bench place-recognition`: training a vocabulary on recorded frames, and
//! measuring place recognition against a dive's truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Vector3;
use serde::Serialize;

use crate::io::camera::list_frames;
use crate::vision::features::{read_image, FeatureExtractor};
use crate::vision::frontend::ViewFeatures;
use crate::vision::frontend::ViewFrontEnd;
use crate::vision::vocabulary::{TrainOptions, Vocabulary};
use crate::vision::VisionParams;

fn bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// Trains a vocabulary on the frames of `dirs` (every `step`-th image so that at most `max_images` are used).
pub fn train(
    params: &VisionParams,
    dirs: &[PathBuf],
    options: &TrainOptions,
    max_images: usize,
    out: &Path,
) -> Result<Vocabulary> {
    let mut frames = Vec::new();
    for dir in dirs {
        frames.extend(list_frames(dir).with_context(|| format!("listing {}", dir.display()))?);
    }
    if frames.is_empty() {
        bail!("no frames (images named <UNIX µs>.jpg) in {dirs:?}");
    }
    let step = frames.len().div_ceil(max_images.max(1));
    let chosen: Vec<_> = frames.iter().step_by(step).collect();
    let mut extractor = FeatureExtractor::new(params)?;
    let progress = bar(chosen.len() as u64, "features");
    let mut descriptors = Vec::new();
    let mut skipped = 0;
    for (_, path) in &chosen {
        match read_image(path) {
            Ok(image) => descriptors.push(extractor.descriptors(&image)?),
            Err(e) => {
                skipped += 1;
                tracing::warn!("{e}: skipped");
            }
        }
        progress.inc(1);
    }
    progress.finish_and_clear();
    if skipped > 0 {
        eprintln!("{skipped} images did not decode and were skipped");
    }
    let spinner = ProgressBar::new_spinner();
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let vocabulary = Vocabulary::train(params.detector, &descriptors, options, |m| spinner.set_message(m.to_string()))?;
    spinner.finish_and_clear();
    vocabulary.save(out).with_context(|| format!("writing {}", out.display()))?;
    Ok(vocabulary)
}

/// A truth pose: position NED (m) and yaw (rad).
#[derive(Debug, Clone, Copy)]
struct TruthPose {
    t_us: u64,
    position: Vector3<f64>,
    yaw: f64,
}

fn load_truth(path: &Path) -> Result<Vec<TruthPose>> {
    Ok(crate::io::tum::read_tum(path)?
        .into_iter()
        .map(|(t_s, pose)| TruthPose {
            t_us: (t_s * 1e6).round() as u64,
            position: pose.translation.vector,
            yaw: pose.rotation.euler_angles().2,
        })
        .collect())
}

fn truth_at(truth: &[TruthPose], t_us: u64) -> TruthPose {
    let i = truth.partition_point(|p| p.t_us < t_us).min(truth.len() - 1);
    truth[i]
}

/// How far apart two poses are: metres, and degrees of heading (wrapped to ±180°).
fn offset(a: &TruthPose, b: &TruthPose) -> (f64, f64) {
    let dyaw = (a.yaw - b.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    ((a.position - b.position).norm(), dyaw.to_degrees())
}

fn same_place(a: &TruthPose, b: &TruthPose, metres: f64, degrees: f64) -> bool {
    let (d, dyaw) = offset(a, b);
    d <= metres && dyaw.abs() <= degrees
}

/// Place recognition at one threshold.
#[derive(Debug, Clone, Serialize)]
pub struct PrPoint {
    /// The decision threshold: least inliers with verification, least similarity without.
    pub threshold: f64,
    /// Matches to an earlier template of the same place / all matches to an earlier template.
    pub precision: f64,
    /// Revisit views matched to an earlier template of the same place / all revisit views.
    pub recall: f64,
    /// Matches to an earlier template, right and wrong.
    pub true_matches: usize,
    /// See `true_matches`.
    pub false_matches: usize,
    /// Views that were revisits.
    pub revisits: usize,
    /// Templates made.
    pub templates: usize,
    /// How far (metres, degrees) the wrongly matched templates' places were.
    pub false_match_offsets: Vec<(f64, f64)>,
    /// Median distance from a right match's view to where its template was learned, metres (what a recognition
    /// says about where the vehicle is: templates learned far apart are recognised far from where they were
    /// learned); `None` without right matches.
    pub right_match_offset_m: Option<f64>,
    /// Along its template's first stretch (the path, horizontal, from where the template was learned to where the
    /// next one was, over which it stayed the newest), where a right match's view is, metres from the learning
    /// place (positive ahead): the mean (a bias), the median of its size, and the median size of its offset from
    /// the stretch's middle. Which place a recognition stands for: these show that a template is recognised around
    /// where it was learned, not anywhere along the stretch it was kept over. `None` without right matches on
    /// stretches of at least `MIN_STRETCH_M`.
    pub along_mean_m: Option<f64>,
    /// See `along_mean_m`.
    pub along_abs_m: Option<f64>,
    /// See `along_mean_m`.
    pub along_from_middle_m: Option<f64>,
}

/// The shortest stretch (metres) whose direction is taken for the along-stretch offsets.
const MIN_STRETCH_M: f64 = 0.3;

fn median(values: Vec<f64>) -> Option<f64> {
    (!values.is_empty()).then(|| crate::tools::bench_dives::median_and_worst(values).0)
}

/// What `bench place-recognition` measured.
#[derive(Debug, Clone, Serialize)]
pub struct PlaceRecognition {
    /// The detector.
    pub detector: String,
    /// Frames in the dive, and views processed after gating.
    pub frames: usize,
    /// See `frames`.
    pub views: usize,
    /// Mean features per view.
    pub mean_features: f64,
    /// Mean time per view for features + histogram, milliseconds (one core).
    pub features_ms: f64,
    /// At the shipped threshold, and a sweep.
    pub at_threshold: PrPoint,
    /// See `at_threshold`.
    pub sweep: Vec<PrPoint>,
}

/// Evaluates place recognition on a recorded dive (`frames/` and `truth.tum`): each gated view (by distance along
/// the true path) is matched; a revisit is a view within `metres` and `degrees` of a view at least `min_age_s`
/// earlier; a match to an earlier template (made at least `min_age_s` before) is right when the template's place is
/// within the same bounds.
pub fn place_recognition(
    params: &VisionParams,
    dive: &Path,
    metres: f64,
    degrees: f64,
    min_age_s: f64,
) -> Result<PlaceRecognition> {
    let truth = load_truth(&dive.join("truth.tum"))?;
    if truth.is_empty() {
        bail!("{}: empty truth", dive.display());
    }
    let frames = list_frames(&dive.join("frames"))?;
    let mut front = ViewFrontEnd::from_params(params).context("vision front end")?;
    // Features once per view; matching is replayed for each threshold.
    let mut views: Vec<(TruthPose, ViewFeatures)> = Vec::new();
    let progress = bar(frames.len() as u64, "views");
    let (mut distance, mut last_position) = (0.0, None::<Vector3<f64>>);
    let (mut features, mut busy_s) = (0usize, 0.0);
    for (t_us, path) in &frames {
        progress.inc(1);
        let pose = truth_at(&truth, *t_us);
        if let Some(p) = last_position {
            distance += (pose.position - p).norm();
        }
        last_position = Some(pose.position);
        if !front.due(*t_us, distance) {
            continue;
        }
        let Ok(image) = read_image(path) else { continue };
        let started = Instant::now();
        let view = front.features(&image)?;
        busy_s += started.elapsed().as_secs_f64();
        features += view.features;
        front.mark_processed(*t_us, distance);
        views.push((pose, view));
    }
    progress.finish_and_clear();
    // The sweep: min_inliers with verification, the similarity threshold without.
    let evaluate = |threshold: f64| -> Result<PrPoint> {
        let mut p = params.clone();
        if p.verify {
            p.min_inliers = threshold as u32;
        } else {
            p.match_threshold = threshold;
        }
        let mut front = ViewFrontEnd::new(&p, Vocabulary::load(&params.vocabulary_path())?)?;
        let mut made_at: Vec<usize> = Vec::new(); // template id → view index
        let (mut right, mut wrong, mut revisits, mut found) = (0, 0, 0, 0);
        let mut offsets = Vec::new();
        let mut right_offsets_m = Vec::new();
        // Along-stretch offsets from the learning place, and stretch lengths.
        let mut along_m: Vec<(f64, f64)> = Vec::new();
        // Per template, the true positions of the views that matched it while it was the newest template.
        let mut stretches: Vec<Vec<Vector3<f64>>> = Vec::new();
        for (i, (pose, view)) in views.iter().enumerate() {
            let old = |j: usize| (pose.t_us - views[j].0.t_us) as f64 * 1e-6 >= min_age_s;
            let revisit = (0..i).any(|j| old(j) && same_place(pose, &views[j].0, metres, degrees));
            let obs = front.match_view(pose.t_us, view.clone())?;
            if obs.new {
                made_at.push(i);
                stretches.push(Vec::new());
            }
            if obs.template as usize + 1 == made_at.len() {
                stretches[obs.template as usize].push(pose.position);
            }
            revisits += usize::from(revisit);
            let j = made_at[obs.template as usize];
            if !obs.new && old(j) {
                if same_place(pose, &views[j].0, metres, degrees) {
                    right += 1;
                    right_offsets_m.push((pose.position - views[j].0.position).norm());
                    let stretch = &stretches[obs.template as usize];
                    if let (Some(first), Some(last)) = (stretch.first(), stretch.last()) {
                        let ahead = (last - first).xy();
                        let length_m = ahead.norm();
                        if length_m >= MIN_STRETCH_M {
                            along_m.push(((pose.position - first).xy().dot(&ahead) / length_m, length_m));
                        }
                    }
                    found += usize::from(revisit);
                } else {
                    wrong += 1;
                    let (a, b) = (pose, &views[j].0);
                    let dyaw =
                        (a.yaw - b.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
                    offsets.push(((a.position - b.position).norm(), dyaw.to_degrees()));
                }
            }
        }
        Ok(PrPoint {
            threshold,
            precision: if right + wrong > 0 { right as f64 / (right + wrong) as f64 } else { 1.0 },
            recall: if revisits > 0 { found as f64 / revisits as f64 } else { 0.0 },
            true_matches: right,
            false_matches: wrong,
            revisits,
            templates: made_at.len(),
            false_match_offsets: offsets,
            right_match_offset_m: median(right_offsets_m),
            along_mean_m: (!along_m.is_empty())
                .then(|| along_m.iter().map(|(a, _)| a).sum::<f64>() / along_m.len() as f64),
            along_abs_m: median(along_m.iter().map(|(a, _)| a.abs()).collect()),
            along_from_middle_m: median(along_m.iter().map(|(a, l)| (a - l / 2.0).abs()).collect()),
        })
    };
    let (at, sweep): (f64, &[f64]) = if params.verify {
        (params.min_inliers as f64, &[6.0, 8.0, 10.0, 12.0, 15.0, 20.0, 25.0, 30.0, 40.0, 60.0, 80.0])
    } else {
        (params.match_threshold, &[0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6])
    };
    let at_threshold = evaluate(at)?;
    let sweep = sweep.iter().map(|&t| evaluate(t)).collect::<Result<Vec<_>>>()?;
    let n = views.len().max(1) as f64;
    Ok(PlaceRecognition {
        detector: params.detector.name().into(),
        frames: frames.len(),
        views: views.len(),
        mean_features: features as f64 / n,
        features_ms: busy_s * 1e3 / n,
        at_threshold,
        sweep,
    })
}

impl PlaceRecognition {
    /// The result as a table: the operating point, then the threshold sweep.
    pub fn text(&self) -> String {
        let mut lines = vec![
            format!(
                "{}: {} frames, {} views, {:.0} features/view, {:.1} ms/view for features + histogram",
                self.detector, self.frames, self.views, self.mean_features, self.features_ms
            ),
            format!(
                "{:>9} {:>9} {:>7} {:>6} {:>6} {:>8} {:>9} {:>10} {:>12} {:>13} {:>13}",
                "threshold",
                "precision",
                "recall",
                "right",
                "wrong",
                "revisits",
                "templates",
                "right at m",
                "along mean m",
                "|along| med m",
                "from middle m"
            ),
        ];
        for p in std::iter::once(&self.at_threshold).chain(&self.sweep) {
            let metres = |m: Option<f64>| m.map_or("-".to_string(), |m| format!("{m:.2}"));
            lines.push(format!(
                "{:>9.2} {:>9.3} {:>7.3} {:>6} {:>6} {:>8} {:>9} {:>10} {:>12} {:>13} {:>13}",
                p.threshold,
                p.precision,
                p.recall,
                p.true_matches,
                p.false_matches,
                p.revisits,
                p.templates,
                metres(p.right_match_offset_m),
                metres(p.along_mean_m),
                metres(p.along_abs_m),
                metres(p.along_from_middle_m)
            ));
        }
        lines.join("\n")
    }
}
