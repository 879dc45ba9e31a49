//! Vision (OpenCV): camera images → local-view observations for the core (the paper's §III-B.1). It may use the
//! core's types and OpenCV; it knows nothing of the link, the companion or where images come from (`io::camera`).
//!
//! - [`features`]: keypoints and descriptors (SIFT by default, ORB as the fast option), with optional underwater
//!   preprocessing (grey, CLAHE).
//! - [`vocabulary`]: k-means visual words with their inverse document frequencies, trained, saved and loaded.
//! - [`bow`]: tf-idf histograms and the inverted-index template store (pure Rust).
//! - [`frontend`]: gating, histogram, matching: a view cell's template id and score, or a new template.

pub mod bow;
pub mod features;
pub mod frontend;
pub mod seabed;
pub mod structure;
pub mod vocabulary;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::core::ParamsError;

/// Something vision could not do.
#[derive(Debug, Error)]
pub enum VisionError {
    /// OpenCV refused.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// An image that does not decode.
    #[error("image {0} does not decode")]
    Decode(String),
    /// A file that cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A vocabulary that does not fit.
    #[error("vocabulary {path}: {why}")]
    Vocabulary {
        /// The file.
        path: String,
        /// What is wrong.
        why: String,
    },
    /// A camera source that cannot be used.
    #[error("camera {0}: {1}")]
    Camera(String, String),
}

/// The feature detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Detector {
    /// SIFT: 128 floats per keypoint.
    Sift,
    /// ORB: 256 bits per keypoint (unpacked to 0/1 floats, so squared L2 distance is the Hamming distance).
    Orb,
}

impl Detector {
    /// Its name in files.
    pub fn name(self) -> &'static str {
        match self {
            Detector::Sift => "sift",
            Detector::Orb => "orb",
        }
    }

    /// Descriptor length in floats.
    pub fn descriptor_len(self) -> usize {
        match self {
            Detector::Sift => 128,
            Detector::Orb => 256,
        }
    }
}

/// Vision settings (`[vision]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionParams {
    /// `sift` or `orb`.
    pub detector: Detector,
    /// Keypoints kept per image (the strongest).
    pub max_features: u32,
    /// SIFT's contrast threshold (lower: more keypoints in low-contrast water).
    pub sift_contrast_threshold: f64,
    /// ORB's FAST threshold (lower: more keypoints).
    pub orb_fast_threshold: u32,
    /// Images wider than this are resized to it before detection, pixels (0: never).
    pub resize_width_px: u32,
    /// Contrast-limited adaptive histogram equalisation before detection (helps in turbid, unevenly lit water).
    pub clahe: bool,
    /// CLAHE clip limit.
    pub clahe_clip_limit: f64,
    /// CLAHE tiles per side.
    pub clahe_tiles: u32,
    /// The vocabulary file; empty: `params/vocabulary-<detector>.json`.
    pub vocabulary: String,
    /// A template whose cosine similarity with the image is at least this is recognised, in [0, 1]; otherwise
    /// the image becomes a new template.
    pub match_threshold: f64,
    /// Candidates kept for logging and checked by geometric verification.
    pub candidates: usize,
    /// Check candidates geometrically: descriptor matches (ratio test) that agree on one 2-D similarity transform
    /// (OpenCV RANSAC). With it a candidate is recognised when its similarity is at least `candidate_threshold`
    /// and it has at least `min_inliers` inliers (the most inliers wins); without it, `match_threshold` decides.
    pub verify: bool,
    /// Least similarity of a candidate worth verifying, [0, 1].
    pub candidate_threshold: f64,
    /// Least RANSAC inliers for a verified match.
    pub min_inliers: u32,
    /// Lowe's ratio test for descriptor matches.
    pub ratio_test: f64,
    /// RANSAC reprojection threshold, pixels.
    pub ransac_px: f64,
    /// Keypoints kept per template for verification (the strongest).
    pub verify_keypoints: usize,
    /// SIFT only: the kept descriptors' values are rounded to a multiple of this, in OpenCV's 0–255 units (1: as
    /// extracted, the default). Query and template are rounded alike, so a loaded map matches as the map in memory
    /// did. A step of 4 adds about 1.1 rms per component and makes a map file about a quarter smaller (development
    /// pipeline dive: 2.32 → 1.79 MB per 100 experiences). It costs the sparse scenes some of their few matches
    /// (sand seed 1: 18 verified recognitions instead of 22, ratio 0.542 → 0.699), so it is a choice for long
    /// dives whose map size matters, not the default.
    pub verify_descriptor_step: u8,
    /// Horizontal field of view of the camera's images, degrees.
    pub camera_hfov_deg: f64,
    /// The camera's mounting pitch below the body's forward axis, degrees (90: straight down).
    pub camera_pitch_down_deg: f64,
    /// Measure the change of heading between a recognised view and its template on the seabed plane
    /// ([`seabed::SeabedCamera`]): the map then fuses the heading a recognition measures, not the assumption that
    /// a place is passed at the heading it was learned at.
    pub heading_from_seabed: bool,
    /// … only when the camera is pitched down at least this much (less sees walls and water ahead), degrees.
    pub seabed_min_pitch_deg: f64,
    /// … and when one rotation carries the matched points onto the template's on the plane within this RMS
    /// residual, relative to their RMS spread (matches that agree on no turn).
    pub seabed_max_residual: f64,
    /// Measure the camera's motion while the DVL is silent (bottom lock lost): it fills the gap in the odometry
    /// instead of a held velocity (`uncertainty.camera_mps`). Each image is located on the scene's points that the
    /// images before it triangulated, from the DVL's motion before the gap ([`structure`]); without such points,
    /// on the seabed plane with the altitude ([`seabed`]). The points also give templates what registers a
    /// revisit in metres.
    pub motion_from_camera: bool,
    /// … a frame is registered on the last one at most this often (while the DVL reports too: that gives the
    /// scene's points), and a frame taken after the DVL has been silent this long is in the gap (its motion
    /// measured, its position not the DVL's), seconds.
    pub track_interval_s: f64,
    /// … and located when at least this many of its matches agree (two successive images: fewer than a
    /// recognition needs).
    pub track_min_inliers: u32,
    /// … a point is triangulated from two images whose rays meet at this angle at least, degrees …
    pub track_min_parallax_deg: f64,
    /// … within this reprojection error in both, pixels (also the error within which a point agrees on where an
    /// image is) …
    pub track_max_error_px: f64,
    /// … and at most this far from the camera, metres.
    pub track_max_range_m: f64,
    /// The attitude's error in the turn between two images, degrees: the images refine the turn within it
    /// ([`structure::MountedCamera::refine_turn`]).
    pub track_attitude_sigma_deg: f64,
    /// A view is processed when the vehicle has moved this far since the last one (odometry), metres …
    pub gate_distance_m: f64,
    /// … or this long has passed, seconds.
    pub gate_interval_s: f64,
}

impl Default for VisionParams {
    fn default() -> Self {
        Self {
            detector: Detector::Sift,
            max_features: 800,
            sift_contrast_threshold: 0.02,
            orb_fast_threshold: 20,
            resize_width_px: 640,
            clahe: true,
            clahe_clip_limit: 2.0,
            clahe_tiles: 8,
            vocabulary: String::new(),
            match_threshold: 0.3,
            candidates: 5,
            verify: true,
            candidate_threshold: 0.1,
            min_inliers: 20,
            ratio_test: 0.75,
            ransac_px: 5.0,
            verify_keypoints: 500,
            verify_descriptor_step: 1,
            camera_hfov_deg: 80.0,
            camera_pitch_down_deg: 35.0,
            heading_from_seabed: true,
            seabed_min_pitch_deg: 30.0,
            seabed_max_residual: 0.1,
            motion_from_camera: true,
            track_interval_s: 0.5,
            track_min_inliers: 10,
            track_min_parallax_deg: 2.0,
            track_max_error_px: 3.0,
            track_max_range_m: 20.0,
            track_attitude_sigma_deg: 0.15,
            gate_distance_m: 0.75,
            gate_interval_s: 5.0,
        }
    }
}

impl VisionParams {
    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), ParamsError> {
        use crate::core::params::{check, non_negative, positive};
        let at_least_one = |key, n: usize| check(key, n as f64, n >= 1, "must be at least 1");
        at_least_one("vision.max_features", self.max_features as usize)?;
        at_least_one("vision.clahe_tiles", self.clahe_tiles as usize)?;
        at_least_one("vision.candidates", self.candidates)?;
        let k = self.verify_keypoints;
        check("vision.verify_keypoints", k as f64, k >= 3, "must be at least 3 (a similarity needs 2 points)")?;
        let step = self.verify_descriptor_step;
        check("vision.verify_descriptor_step", step as f64, (1..=64).contains(&step), "must be in 1 ..= 64")?;
        positive("vision.clahe_clip_limit", self.clahe_clip_limit)?;
        positive("vision.ransac_px", self.ransac_px)?;
        let hfov = self.camera_hfov_deg;
        check("vision.camera_hfov_deg", hfov, hfov > 1.0 && hfov < 179.0, "must be between 1° and 179°")?;
        for (key, v) in [
            ("vision.camera_pitch_down_deg", self.camera_pitch_down_deg),
            ("vision.seabed_min_pitch_deg", self.seabed_min_pitch_deg),
        ] {
            check(key, v, (-90.0..=90.0).contains(&v), "must be in [-90, 90] degrees")?;
        }
        positive("vision.seabed_max_residual", self.seabed_max_residual)?;
        positive("vision.track_interval_s", self.track_interval_s)?;
        let n = self.track_min_inliers;
        check("vision.track_min_inliers", n as f64, n >= 3, "must be at least 3 (a similarity needs 2 points)")?;
        let parallax = self.track_min_parallax_deg;
        check(
            "vision.track_min_parallax_deg",
            parallax,
            parallax > 0.0 && parallax < 90.0,
            "must be in (0, 90) degrees",
        )?;
        positive("vision.track_max_error_px", self.track_max_error_px)?;
        positive("vision.track_max_range_m", self.track_max_range_m)?;
        positive("vision.track_attitude_sigma_deg", self.track_attitude_sigma_deg)?;
        for (key, v) in [
            ("vision.match_threshold", self.match_threshold),
            ("vision.candidate_threshold", self.candidate_threshold),
            ("vision.ratio_test", self.ratio_test),
        ] {
            check(key, v, (0.0..=1.0).contains(&v), "must be in [0, 1]")?;
        }
        non_negative("vision.gate_distance_m", self.gate_distance_m)?;
        non_negative("vision.gate_interval_s", self.gate_interval_s)
    }

    /// The vocabulary file to use.
    pub fn vocabulary_path(&self) -> std::path::PathBuf {
        if self.vocabulary.is_empty() {
            let name = format!("params/vocabulary-{}.json", self.detector.name());
            let local = std::path::PathBuf::from(&name);
            if local.exists() {
                return local;
            }
            // Run from elsewhere than the repository: the shipped one.
            return std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(name);
        }
        self.vocabulary.clone().into()
    }
}
