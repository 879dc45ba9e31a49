//! The view front end: decides which images to look at (gating), turns an image into a histogram, finds the
//! best-matching templates through the inverted index, checks them geometrically, and either recognises one or
//! makes the image a new template. Its output is what the core's `add_view` takes.

use std::f64::consts::PI;

use nalgebra::{UnitQuaternion, Vector3};

use opencv::core::{DMatch, Mat, Point2f, Vector, CV_32F, CV_8U};
use opencv::features2d::BFMatcher;
use opencv::prelude::*;
use serde::Serialize;

use super::bow::{BowVector, TemplateStore};
use super::features::{Descriptors, FeatureExtractor};
use super::seabed::{SeabedCamera, SeabedRegistration};
use super::structure::{Correspondence, MountedCamera, Placement, StructureLimits};
use super::vocabulary::Vocabulary;
use super::{Detector, VisionError, VisionParams};
use crate::core::ViewInput;

/// What one processed image gave.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViewObservation {
    /// The image's time, µs.
    pub t_us: u64,
    /// The template seen: a stored one, or the new one made of this image.
    pub template: u64,
    /// Similarity to it in [0, 1] (1 for a new template).
    pub score: f64,
    /// Whether the image became a new template.
    pub new: bool,
    /// The best candidates (template, similarity, verified inliers), best similarity first.
    pub candidates: Vec<(u64, f32, u32)>,
    /// Features found.
    pub features: usize,
    /// For a recognised template: the body's heading now minus when the template was taken, measured on the
    /// seabed plane from the verified matches ([`SeabedCamera`]), radians; `None` when not measured.
    pub heading_change_rad: Option<f64>,
    /// … and, with the altitude, where the camera is from where the template was taken, in the level body frame
    /// then (forward, starboard), metres.
    pub offset_from_template_m: Option<[f64; 2]>,
    /// While the DVL is silent: the camera's motion from the last image looked at or tracked
    /// ([`ViewFrontEnd::track`]).
    pub camera_motion: Option<CameraMotion>,
}

/// The camera's motion from one image to the next: the later located on the scene's points that the earlier saw
/// (triangulated from the DVL's motion before the gap), or the two registered on the seabed with the altitude.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CameraMotion {
    /// The earlier image's time, µs.
    pub from_us: u64,
    /// The later image's time, µs.
    pub to_us: u64,
    /// The body's heading at the later image minus at the earlier, radians.
    pub heading_change_rad: f64,
    /// Where the camera is at the later image from where it was at the earlier, in the level body frame then
    /// (forward, starboard), metres.
    pub offset_m: [f64; 2],
}

/// What the odometry says when a frame is taken: what the front end needs to decide what to do with it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameOdometry {
    /// Distance along the path (odometry), metres: the view gate.
    pub distance_m: f64,
    /// Altitude above the seabed, metres, if known: registrations on the seabed in metres.
    pub altitude_m: Option<f64>,
    /// How long the DVL has been silent (since its last delta), seconds: 0 while it reports.
    pub dvl_silent_s: f64,
    /// The attitude (roll, pitch, yaw: ZYX Euler angles, radians), if known: the turn between two tracked images,
    /// and the tilt each was seen at.
    pub attitude_rpy_rad: Option<[f64; 3]>,
    /// The body's position in the odometry frame (NED, metres) at the frame's time, while the DVL measures the
    /// motion: the baseline that gives the scene's points their metres.
    pub position_m: Option<[f64; 3]>,
}

impl FrameOdometry {
    /// `distance_m` along the path, without altitude, the DVL reporting.
    pub fn at(distance_m: f64) -> Self {
        Self { distance_m, ..Self::default() }
    }
}

/// What to do with a frame ([`ViewFrontEnd::frame_use`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameUse {
    /// Look at it: match it to the templates, or make it one ([`ViewFrontEnd::process`]).
    View,
    /// Only register it on the last image, for the camera's motion through a DVL gap ([`ViewFrontEnd::track`]).
    Track,
    /// Nothing.
    Skip,
}

/// An angle in [−π, π), radians.
fn wrapped(angle_rad: f64) -> f64 {
    (angle_rad + PI).rem_euclid(std::f64::consts::TAU) - PI
}

/// odom_from_body of an attitude (roll, pitch, yaw: ZYX Euler angles, radians).
fn rotation(rpy: [f64; 3]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2])
}

/// The last image looked at or tracked: what the next one registers on.
#[derive(Debug, Clone)]
struct TrackedFrame {
    t_us: u64,
    geometry: Geometry,
    image_size_px: [u32; 2],
    altitude_m: Option<f64>,
    attitude_rpy_rad: Option<[f64; 3]>,
    /// Where it was taken, and what placed it there.
    placement: Option<(Placement, PlacedBy)>,
    /// Its keypoints' points of the scene, in its body frame from the camera's centre, metres (by keypoint index;
    /// empty without any).
    points: Vec<Option<Vector3<f64>>>,
}

/// What placed an image in the odometry frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PlacedBy {
    /// The DVL's dead reckoning.
    Dvl,
    /// The camera's motion from the image before it (through a DVL gap): a chain of its own, not the DVL's
    /// (which lost the gap's motion), so no point is triangulated between the two.
    Camera,
}

impl TrackedFrame {
    /// The placement when it was placed by `by`.
    fn placed_by(&self, by: PlacedBy) -> Option<Placement> {
        self.placement.filter(|(_, b)| *b == by).map(|(p, _)| p)
    }

    /// Its point of keypoint `i`, in the odometry frame's axes from its camera's centre.
    fn point(&self, i: usize) -> Option<Vector3<f64>> {
        let (placement, _) = self.placement?;
        Some(placement.odom_from_body * self.points.get(i).copied().flatten()?)
    }
}

impl ViewObservation {
    /// The core's input.
    pub fn view_input(&self) -> ViewInput {
        ViewInput {
            t_us: self.t_us,
            template: self.template,
            score: self.score,
            heading_change_rad: self.heading_change_rad,
            offset_from_template_m: self.offset_from_template_m,
        }
    }
}

/// Keypoints and compact descriptors kept for geometric verification (the strongest ones).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Geometry {
    points: Vec<[f32; 2]>,
    /// As one byte string (a map file reads it in one copy, not byte by byte).
    #[serde(with = "serde_bytes")]
    compact: Vec<u8>,
    bytes_per: usize,
}

impl Geometry {
    /// The `keep` strongest keypoints, their positions rounded to 1/16 pixel (far below a keypoint's own
    /// precision; a map file compresses the zero low bits) and their descriptor bytes to a multiple of `step`
    /// (1: as they are).
    fn of(descriptors: &Descriptors, keep: usize, step: u8) -> Self {
        let n = descriptors.keypoints.len();
        if n == 0 || descriptors.compact.len() % n != 0 {
            return Self::default();
        }
        let bytes_per = descriptors.compact.len() / n;
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| descriptors.keypoints[b].1.total_cmp(&descriptors.keypoints[a].1).then(a.cmp(&b)));
        order.truncate(keep);
        let points = order.iter().map(|&i| descriptors.keypoints[i].0.map(|v| (v * 16.0).round() / 16.0)).collect();
        let step = u16::from(step.max(1));
        let round = |v: u8| {
            let nearest = (u16::from(v) + step / 2) / step * step;
            (if nearest > 255 { nearest - step } else { nearest }) as u8
        };
        let compact = order
            .iter()
            .flat_map(|&i| &descriptors.compact[i * bytes_per..(i + 1) * bytes_per])
            .map(|&v| round(v))
            .collect();
        Self { points, compact, bytes_per }
    }

    /// Keypoint positions (pixels) and their compact descriptors, `bytes_per` bytes each (a saved template).
    pub fn from_parts(points: Vec<[f32; 2]>, compact: Vec<u8>, bytes_per: usize) -> Self {
        Self { points, compact, bytes_per }
    }

    fn len(&self) -> usize {
        self.points.len()
    }

    /// The compact descriptors, `bytes_per` bytes each, in the order of the keypoints.
    pub fn descriptor_bytes(&self) -> &[u8] {
        &self.compact
    }

    /// Bytes held: keypoint positions and compact descriptors.
    fn bytes(&self) -> usize {
        self.points.len() * std::mem::size_of::<[f32; 2]>() + self.compact.len()
    }
}

/// A template as a map file keeps it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavedTemplate {
    /// When it was made, µs.
    pub t_us: u64,
    /// Its histogram.
    pub histogram: BowVector,
    /// Its keypoints and compact descriptors, for verification.
    pub geometry: Geometry,
    /// Its points of the scene, if it has any.
    pub structure: Option<TemplateStructure>,
}

/// An image ready to be matched.
#[derive(Debug, Clone)]
pub struct ViewFeatures {
    /// The tf-idf histogram.
    pub histogram: BowVector,
    /// For verification.
    pub geometry: Geometry,
    /// Features found.
    pub features: usize,
    /// Width and height of the preprocessed image, pixels.
    pub image_size_px: [u32; 2],
    /// The altitude above the seabed when the image was taken, metres, if known.
    pub altitude_m: Option<f64>,
}

/// Gating, features, histogram, matching and verification.
pub struct ViewFrontEnd {
    params: VisionParams,
    extractor: FeatureExtractor,
    vocabulary: Vocabulary,
    store: TemplateStore,
    geometry: Vec<Geometry>,
    matcher: BFMatcher,
    seabed: Option<SeabedCamera>,
    camera: MountedCamera,
    /// The scene's points of each template, by template id.
    structure: Vec<Option<TemplateStructure>>,
    last_view: Option<(u64, f64)>,
    last_frame: Option<TrackedFrame>,
}

/// The transform verification fits between the matched keypoints of two images.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ImageModel {
    /// A 2-D similarity: a revisit, seen from about where the template was taken.
    Similarity,
    /// A homography: two successive images of the (planar) seabed, which a camera pitched forward sees move in
    /// perspective.
    Homography,
}

/// What verification found between a query and a template: RANSAC inliers of one 2-D similarity, and the
/// inlier pairs (query point, template point), pixels.
struct Verified {
    inliers: u32,
    pairs: Vec<([f32; 2], [f32; 2])>,
    /// The inliers with their keypoints' indices.
    matches: Vec<Correspondence>,
}

/// The scene's points of a template, when its image had them ([`TrackedFrame::points`]): what registers a revisit
/// in metres where the seabed plane cannot. Kept in single precision, as a map file keeps them (a loaded map
/// continues exactly as the one that was saved).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TemplateStructure {
    /// (keypoint index, point in the body frame from the camera's centre, metres), by increasing index.
    points: Vec<(u16, [f32; 3])>,
    /// The body's roll and pitch when it was taken, radians.
    tilt_rad: [f32; 2],
}

impl TemplateStructure {
    /// The points of an image's keypoints (by index) and its roll and pitch; `None` without any point.
    fn of(points: &[Option<Vector3<f64>>], tilt_rad: [f64; 2]) -> Option<Self> {
        let points: Vec<_> = points
            .iter()
            .enumerate()
            .filter_map(|(i, p)| Some((u16::try_from(i).ok()?, p.as_ref()?.map(|v| v as f32).into())))
            .collect();
        (!points.is_empty()).then_some(Self { points, tilt_rad: tilt_rad.map(|a| a as f32) })
    }

    /// The point of keypoint `i`.
    fn point(&self, i: usize) -> Option<Vector3<f64>> {
        let i = u16::try_from(i).ok()?;
        let at = self.points.binary_search_by_key(&i, |p| p.0).ok()?;
        Some(Vector3::from(self.points[at].1).map(f64::from))
    }

    /// Whether it fits a template of `keypoints` keypoints: indices increasing and in range, values finite.
    fn fits(&self, keypoints: usize) -> bool {
        self.points.windows(2).all(|w| w[0].0 < w[1].0)
            && self.points.last().is_none_or(|p| usize::from(p.0) < keypoints)
            && self.points.iter().flat_map(|p| p.1).chain(self.tilt_rad).all(f32::is_finite)
    }
}

impl ViewFrontEnd {
    /// A front end with its vocabulary (which must be for the configured detector).
    pub fn new(params: &VisionParams, vocabulary: Vocabulary) -> Result<Self, VisionError> {
        if vocabulary.detector() != params.detector {
            return Err(VisionError::Vocabulary {
                path: params.vocabulary_path().display().to_string(),
                why: format!(
                    "trained for {}, but vision.detector is {}",
                    vocabulary.detector().name(),
                    params.detector.name()
                ),
            });
        }
        let norm = match params.detector {
            Detector::Sift => opencv::core::NORM_L2,
            Detector::Orb => opencv::core::NORM_HAMMING,
        };
        Ok(Self {
            extractor: FeatureExtractor::new(params)?,
            store: TemplateStore::new(vocabulary.len()),
            geometry: Vec::new(),
            matcher: BFMatcher::new(norm, false)?,
            seabed: SeabedCamera::from_params(params),
            camera: MountedCamera::new(params.camera_hfov_deg, params.camera_pitch_down_deg),
            structure: Vec::new(),
            vocabulary,
            params: params.clone(),
            last_view: None,
            last_frame: None,
        })
    }

    /// Loads the configured vocabulary and builds the front end.
    pub fn from_params(params: &VisionParams) -> Result<Self, VisionError> {
        let vocabulary = Vocabulary::load(&params.vocabulary_path())?;
        Self::new(params, vocabulary)
    }

    /// Whether an image at `t_us`, with the vehicle `distance_m` along its path (odometry), should be looked at:
    /// the first, then one every `gate_distance_m` or `gate_interval_s`, whichever comes first.
    pub fn due(&self, t_us: u64, distance_m: f64) -> bool {
        match self.last_view {
            None => true,
            Some((t, d)) => {
                distance_m - d >= self.params.gate_distance_m
                    || t_us.saturating_sub(t) as f64 * 1e-6 >= self.params.gate_interval_s
            }
        }
    }

    /// What to do with a frame taken at `t_us`: look at it when the view gate lets it through ([`Self::due`]);
    /// else, when the last image looked at or tracked is at least `vision.track_interval_s` old, track it (with
    /// `vision.motion_from_camera`): register it on the last one, for the scene's points while the DVL reports and
    /// for the camera's motion while it is silent.
    pub fn frame_use(&self, t_us: u64, odometry: &FrameOdometry) -> FrameUse {
        if self.due(t_us, odometry.distance_m) {
            return FrameUse::View;
        }
        let interval_s = self.params.track_interval_s;
        let last_old = self.last_frame.as_ref().is_none_or(|f| t_us.saturating_sub(f.t_us) as f64 * 1e-6 >= interval_s);
        if self.params.motion_from_camera && last_old {
            FrameUse::Track
        } else {
            FrameUse::Skip
        }
    }

    /// Registers an image taken at `t_us` on the last image looked at or tracked: while the DVL is silent, the
    /// camera's motion between them ([`Self::motion_since_last`]). This image becomes the last.
    pub fn track(
        &mut self,
        t_us: u64,
        odometry: &FrameOdometry,
        image: &Mat,
    ) -> Result<Option<CameraMotion>, VisionError> {
        let descriptors = self.extractor.descriptors(image)?;
        let geometry = Geometry::of(&descriptors, self.params.verify_keypoints, self.descriptor_step());
        self.motion_since_last(t_us, geometry, descriptors.image_size_px, odometry)
    }

    /// The camera's motion from the last image to this one (`geometry`, of an image of `image_size_px`, at
    /// `t_us`), measured while the DVL is silent; this one becomes the last. While the DVL reports, the keypoints
    /// the two share are triangulated from its motion; while it is silent, this image is located on the last
    /// one's points at the attitude's rotation, and triangulates its own from there; without such points, the two
    /// are registered on the seabed plane with the altitude.
    fn motion_since_last(
        &mut self,
        t_us: u64,
        geometry: Geometry,
        image_size_px: [u32; 2],
        odometry: &FrameOdometry,
    ) -> Result<Option<CameraMotion>, VisionError> {
        if !self.params.motion_from_camera {
            return Ok(None);
        }
        let silent = odometry.dvl_silent_s >= self.params.track_interval_s;
        let (altitude_m, attitude_rpy_rad) = (odometry.altitude_m, odometry.attitude_rpy_rad);
        let measured = match (silent, odometry.position_m, attitude_rpy_rad) {
            (false, Some(p), Some(rpy)) => {
                Some((Placement { centre_m: p.into(), odom_from_body: rotation(rpy) }, PlacedBy::Dvl))
            }
            _ => None,
        };
        let mut now = TrackedFrame {
            t_us,
            geometry,
            image_size_px,
            altitude_m,
            attitude_rpy_rad,
            placement: measured,
            points: Vec::new(),
        };
        let motion = match self.last_frame.take() {
            Some(last) if last.t_us < t_us && last.image_size_px == image_size_px => {
                self.register_on(&last, &mut now, silent)?
            }
            _ => None,
        };
        self.last_frame = Some(now);
        Ok(motion)
    }

    /// How triangulation and location judge a point (`vision.track_*`).
    fn structure_limits(&self) -> StructureLimits {
        StructureLimits {
            min_parallax_rad: self.params.track_min_parallax_deg.to_radians(),
            max_error_px: self.params.track_max_error_px,
            max_range_m: self.params.track_max_range_m,
        }
    }

    /// [`Self::motion_since_last`] of `now` on `last`: places `now` and gives it its points.
    fn register_on(
        &self,
        last: &TrackedFrame,
        now: &mut TrackedFrame,
        silent: bool,
    ) -> Result<Option<CameraMotion>, VisionError> {
        let pairs = self.correspondences(&now.geometry, &last.geometry)?;
        let size = (now.image_size_px, now.geometry.len());
        let limits = self.structure_limits();
        let attitude_sigma_rad = self.params.track_attitude_sigma_deg.to_radians();
        if let (Some(then), Some(measured)) = (last.placed_by(PlacedBy::Dvl), now.placed_by(PlacedBy::Dvl)) {
            let turned = self.camera.refine_turn(&then, &measured, &pairs, size.0, (&limits, attitude_sigma_rad));
            let here = Placement { odom_from_body: turned, ..measured };
            now.placement = Some((here, PlacedBy::Dvl));
            now.points = self.points_from(last, (&then, &here), &pairs, size, false);
            return Ok(None);
        }
        if !silent {
            return Ok(None);
        }
        let Some(then) = last.placement.map(|(p, _)| p) else { return self.on_seabed(last, now, &pairs) };
        let Some(rpy) = now.attitude_rpy_rad else { return Ok(None) };
        let here_rotation = rotation(rpy);
        let seen: Vec<_> = pairs.iter().filter_map(|p| Some((last.point(p.earlier)?, p.later_px))).collect();
        let min_points = self.params.track_min_inliers as usize;
        let locate = |rotation: &UnitQuaternion<f64>| self.camera.locate(rotation, &seen, size.0, &limits, min_points);
        // Located at the attitude's turn, the turn refined on the images from there, and located again at it.
        let located = locate(&here_rotation).and_then(|(offset, _)| {
            let guess = Placement { centre_m: then.centre_m + offset, odom_from_body: here_rotation };
            let turned = self.camera.refine_turn(&then, &guess, &pairs, size.0, (&limits, attitude_sigma_rad));
            locate(&turned).map(|(offset, n)| (offset, n, turned))
        });
        tracing::trace!("locate {} µs: {:?}", now.t_us, located.map(|(c, n, _)| (c.as_slice().to_vec(), n)));
        let Some((offset, _, turned)) = located else { return self.on_seabed(last, now, &pairs) };
        let here = Placement { centre_m: then.centre_m + offset, odom_from_body: turned };
        now.placement = Some((here, PlacedBy::Camera));
        now.points = self.points_from(last, (&then, &here), &pairs, size, true);
        let motion = self.motion_between(last, now, &then, &here);
        tracing::debug!(
            "located {} µs on {} of {} points (from {} µs): {:?} m, {} points now",
            now.t_us,
            seen.len(),
            last.points.iter().flatten().count(),
            last.t_us,
            motion.offset_m,
            now.points.iter().flatten().count()
        );
        Ok(Some(motion))
    }

    /// The camera's motion from `last` (placed at `then`) to `now` (placed at `here`).
    fn motion_between(
        &self,
        last: &TrackedFrame,
        now: &TrackedFrame,
        then: &Placement,
        here: &Placement,
    ) -> CameraMotion {
        let yaw_then = then.odom_from_body.euler_angles().2;
        let turn = here.odom_from_body.euler_angles().2 - yaw_then;
        let level = UnitQuaternion::from_euler_angles(0.0, 0.0, -yaw_then) * (here.centre_m - then.centre_m);
        CameraMotion {
            from_us: last.t_us,
            to_us: now.t_us,
            heading_change_rad: wrapped(turn),
            offset_m: [level.x, level.y],
        }
    }

    /// The points of `now` (placed at `here`) from `last` (placed at `then`): those the two images triangulate,
    /// and `last`'s own that `now` sees where they should be. Placed by the DVL, a fresh triangulation wins (its
    /// baseline is measured); placed by the camera, `last`'s point wins: it keeps the metres the DVL gave it
    /// before the gap, where a point triangulated on a located baseline inherits that baseline's error, and
    /// errors so inherited, image after image, add up.
    fn points_from(
        &self,
        last: &TrackedFrame,
        (then, here): (&Placement, &Placement),
        pairs: &[Correspondence],
        (size, keypoints): ([u32; 2], usize),
        kept_first: bool,
    ) -> Vec<Option<Vector3<f64>>> {
        let limits = self.structure_limits();
        let triangulated = self.camera.triangulate(then, here, pairs, size, &limits);
        let from_here = here.odom_from_body.inverse();
        let moved = here.centre_m - then.centre_m;
        let kept = pairs.iter().filter_map(|p| {
            let x = from_here * (last.point(p.earlier)? - moved);
            let px = self.camera.pixel(&x, size)?;
            let error_px = f64::from(px[0] - p.later_px[0]).hypot(f64::from(px[1] - p.later_px[1]));
            (error_px <= limits.max_error_px).then_some((p.later, x))
        });
        let mut points = vec![None; keypoints];
        let mut fill = |(i, x): (usize, Vector3<f64>)| {
            if let Some(slot) = points.get_mut(i).filter(|s| s.is_none()) {
                *slot = Some(x);
            }
        };
        if kept_first {
            kept.for_each(&mut fill);
            triangulated.into_iter().for_each(fill);
        } else {
            triangulated.into_iter().for_each(&mut fill);
            kept.for_each(fill);
        }
        points
    }

    /// The seabed plane's registration of `now` on `last` (without points to locate it on), while the DVL is
    /// silent: the turn from the attitude, the offset from the matches at both altitudes. `now` is placed from
    /// `last` by it (when `last` was placed), so that the images after it can triangulate.
    fn on_seabed(
        &self,
        last: &TrackedFrame,
        now: &mut TrackedFrame,
        pairs: &[Correspondence],
    ) -> Result<Option<CameraMotion>, VisionError> {
        let known = (self.seabed, now.attitude_rpy_rad, last.attitude_rpy_rad, now.altitude_m, last.altitude_m);
        let (Some(seabed), Some(now_rpy), Some(then_rpy), Some(h_now), Some(h_then)) = known else { return Ok(None) };
        let verified = self.inliers_under(pairs.to_vec(), ImageModel::Homography)?;
        if verified.inliers < self.params.track_min_inliers {
            return Ok(None);
        }
        let turn = wrapped(now_rpy[2] - then_rpy[2]);
        let tilts = [[now_rpy[0], now_rpy[1]], [then_rpy[0], then_rpy[1]]];
        let Some(offset_m) = seabed.offset_at_turn(&verified.pairs, now.image_size_px, turn, [h_now, h_then], tilts)
        else {
            return Ok(None);
        };
        if let Some((then, _)) = last.placement {
            let level = Vector3::new(offset_m[0], offset_m[1], h_then - h_now);
            let here = Placement {
                centre_m: then.centre_m + UnitQuaternion::from_euler_angles(0.0, 0.0, then_rpy[2]) * level,
                odom_from_body: rotation(now_rpy),
            };
            now.placement = Some((here, PlacedBy::Camera));
            now.points = self.points_from(last, (&then, &here), pairs, (now.image_size_px, now.geometry.len()), true);
        }
        tracing::debug!("on the seabed {} µs (from {} µs): {offset_m:?} m", now.t_us, last.t_us);
        Ok(Some(CameraMotion { from_us: last.t_us, to_us: now.t_us, heading_change_rad: turn, offset_m }))
    }

    /// Restarts the gate at a view looked at `t_us`, `distance_m` along the path.
    pub fn mark_processed(&mut self, t_us: u64, distance_m: f64) {
        self.last_view = Some((t_us, distance_m));
    }

    /// The rounding of the kept descriptors: `vision.verify_descriptor_step` for SIFT; ORB's bits stay as they are.
    fn descriptor_step(&self) -> u8 {
        match self.params.detector {
            Detector::Sift => self.params.verify_descriptor_step,
            Detector::Orb => 1,
        }
    }

    /// Features, histogram and verification data of an image.
    pub fn features(&mut self, image: &Mat) -> Result<ViewFeatures, VisionError> {
        let descriptors = self.extractor.descriptors(image)?;
        Ok(ViewFeatures {
            histogram: self.vocabulary.histogram(&descriptors)?,
            geometry: Geometry::of(&descriptors, self.params.verify_keypoints, self.descriptor_step()),
            features: descriptors.rows(),
            image_size_px: descriptors.image_size_px,
            altitude_m: None,
        })
    }

    /// Looks at an image taken at `t_us`: a recognised template, or a new one; while the DVL is silent, with the
    /// camera's motion from the last image ([`Self::track`]).
    pub fn process(
        &mut self,
        t_us: u64,
        odometry: &FrameOdometry,
        image: &Mat,
    ) -> Result<ViewObservation, VisionError> {
        let features = ViewFeatures { altitude_m: odometry.altitude_m, ..self.features(image)? };
        self.mark_processed(t_us, odometry.distance_m);
        let camera_motion =
            self.motion_since_last(t_us, features.geometry.clone(), features.image_size_px, odometry)?;
        Ok(ViewObservation { camera_motion, ..self.match_view(t_us, features)? })
    }

    fn descriptor_mat(&self, g: &Geometry) -> Result<Mat, VisionError> {
        let rows = g.len() as i32;
        let (cols, kind) = (g.bytes_per as i32, CV_8U);
        let mut mat = Mat::new_rows_cols_with_default(rows, cols, kind, opencv::core::Scalar::all(0.0))?;
        mat.data_typed_mut::<u8>()?.copy_from_slice(&g.compact);
        if self.params.detector == Detector::Sift {
            let mut f = Mat::default();
            mat.convert_to(&mut f, CV_32F, 1.0, 0.0)?;
            return Ok(f);
        }
        Ok(mat)
    }

    /// RANSAC inliers of the ratio-tested matches between two images under one 2-D similarity transform, with the
    /// inlier pairs.
    fn verify(&self, query: &Geometry, template: &Geometry) -> Result<Verified, VisionError> {
        self.verify_under(query, template, ImageModel::Similarity)
    }

    /// RANSAC inliers of the ratio-tested matches between two images under one transform of `model`, with the
    /// inlier pairs.
    fn verify_under(&self, query: &Geometry, template: &Geometry, model: ImageModel) -> Result<Verified, VisionError> {
        let pairs = self.correspondences(query, template)?;
        self.inliers_under(pairs, model)
    }

    /// The ratio-tested matches of the query's keypoints (`later`) among the template's (`earlier`).
    fn correspondences(&self, query: &Geometry, template: &Geometry) -> Result<Vec<Correspondence>, VisionError> {
        if query.len() < 3 || template.len() < 3 {
            return Ok(Vec::new());
        }
        let (q, t) = (self.descriptor_mat(query)?, self.descriptor_mat(template)?);
        let mut knn = Vector::<Vector<DMatch>>::new();
        self.matcher.knn_train_match(&q, &t, &mut knn, 2, &opencv::core::no_array(), false)?;
        let mut pairs = Vec::new();
        for pair in knn.iter() {
            if pair.len() < 2 {
                continue;
            }
            let (a, b) = (pair.get(0)?, pair.get(1)?);
            if (a.distance as f64) < self.params.ratio_test * b.distance as f64 {
                let (later, earlier) = (a.query_idx as usize, a.train_idx as usize);
                let (Some(later_px), Some(earlier_px)) = (query.points.get(later), template.points.get(earlier)) else {
                    continue;
                };
                pairs.push(Correspondence { later, earlier, later_px: *later_px, earlier_px: *earlier_px });
            }
        }
        Ok(pairs)
    }

    /// RANSAC inliers of matched pixel pairs (query, template) under one transform of `model`, with the inlier
    /// pairs.
    fn inliers_under(&self, matches: Vec<Correspondence>, model: ImageModel) -> Result<Verified, VisionError> {
        let none = Verified { inliers: 0, pairs: Vec::new(), matches: Vec::new() };
        if matches.len() < 3 {
            return Ok(none);
        }
        let from: Vector<Point2f> = matches.iter().map(|m| Point2f::new(m.later_px[0], m.later_px[1])).collect();
        let to: Vector<Point2f> = matches.iter().map(|m| Point2f::new(m.earlier_px[0], m.earlier_px[1])).collect();
        let mut mask = Mat::default();
        let fitted = match model {
            ImageModel::Similarity => opencv::calib3d::estimate_affine_partial_2d(
                &from,
                &to,
                &mut mask,
                opencv::calib3d::RANSAC,
                self.params.ransac_px,
                2000,
                0.99,
                10,
            )?,
            ImageModel::Homography if matches.len() >= 4 => {
                opencv::calib3d::find_homography(&from, &to, &mut mask, opencv::calib3d::RANSAC, self.params.ransac_px)?
            }
            ImageModel::Homography => return Ok(none),
        };
        if fitted.empty() {
            return Ok(none);
        }
        let keep = mask.data_typed::<u8>()?;
        let matches: Vec<_> = matches.into_iter().zip(keep).filter(|(_, &k)| k != 0).map(|(m, _)| m).collect();
        let pairs = matches.iter().map(|m| (m.later_px, m.earlier_px)).collect();
        Ok(Verified { inliers: matches.len() as u32, pairs, matches })
    }

    /// Where the view is from where template `id` was taken, from the template's points of the scene (what the
    /// images around it triangulated from the DVL's motion) and the view's pixels of them: the camera's pose in
    /// six degrees of freedom (OpenCV's RANSAC PnP on the verified matches that have a point), as a turn and an
    /// offset in the template's level frame. It measures a wall's revisit, which the seabed plane cannot, and
    /// measures the seabed's better than the plane (development dives, seed 1, the same views: offset median
    /// 0.05 / 0.02 / 0.04 m against 0.20 / 0.12 / 0.17 m on the reef, pipeline and sand, turn 0.14–0.33° against
    /// 1.1–1.3°), so it is tried first. `None` with fewer than `vision.min_inliers` / 2
    /// points agreeing within `track_max_error_px`, or an offset beyond `track_max_range_m` / 4 (a view that
    /// verified sees the template's scene from about where it was taken).
    fn register_on_structure(
        &self,
        (id, view_t_us): (usize, u64),
        matches: &[Correspondence],
        view: &ViewFeatures,
    ) -> Result<Option<SeabedRegistration>, VisionError> {
        let Some(Some(structure)) = self.structure.get(id) else { return Ok(None) };
        let mut object = Vector::<opencv::core::Point3f>::new();
        let mut image = Vector::<Point2f>::new();
        for m in matches {
            let Some(x) = structure.point(m.earlier) else { continue };
            let c = self.camera.camera_from_body(&x);
            object.push(opencv::core::Point3f::new(c.x as f32, c.y as f32, c.z as f32));
            image.push(Point2f::new(m.later_px[0], m.later_px[1]));
        }
        let least = (self.params.min_inliers as usize / 2).max(6);
        if object.len() < least {
            return Ok(None);
        }
        let f = self.camera.focal_px(view.image_size_px[0]);
        let (cx, cy) = (f64::from(view.image_size_px[0]) / 2.0, f64::from(view.image_size_px[1]) / 2.0);
        let k = Mat::from_slice_2d(&[[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])?;
        let (mut rvec, mut tvec, mut inliers) = (Mat::default(), Mat::default(), Mat::default());
        let error_px = self.params.track_max_error_px as f32;
        let found = opencv::calib3d::solve_pnp_ransac(
            &object,
            &image,
            &k,
            &opencv::core::no_array(),
            &mut rvec,
            &mut tvec,
            false,
            200,
            error_px,
            0.99,
            &mut inliers,
            opencv::calib3d::SOLVEPNP_SQPNP,
        )?;
        if !found || (inliers.rows().max(inliers.cols()) as usize) < least {
            return Ok(None);
        }
        let (r, t) = (rvec.data_typed::<f64>()?, tvec.data_typed::<f64>()?);
        let (Ok(r), Ok(t)) = (<[f64; 3]>::try_from(r), <[f64; 3]>::try_from(t)) else { return Ok(None) };
        let tilt_rad = structure.tilt_rad.map(f64::from);
        let registration = self.camera.registration(Vector3::from(r), Vector3::from(t), tilt_rad);
        let far = registration.offset_m[0].hypot(registration.offset_m[1]) > self.params.track_max_range_m / 4.0;
        if far || !registration.heading_change_rad.is_finite() {
            return Ok(None);
        }
        tracing::debug!(
            "registered {} µs on template {id} ({} µs) by {} of {} points: turn {:.4} rad, offset {:?} m",
            view_t_us,
            self.store.get(id as u32).map_or(0, |t| t.t_us),
            inliers.rows().max(inliers.cols()),
            object.len(),
            registration.heading_change_rad,
            registration.offset_m
        );
        Ok(Some(SeabedRegistration {
            heading_change_rad: registration.heading_change_rad,
            offset_m: Some(registration.offset_m),
        }))
    }

    /// Matching alone, for features already made: candidates by similarity through the inverted index, then (with
    /// `verify`) the verified candidate with the most inliers; otherwise a new template.
    pub fn match_view(&mut self, t_us: u64, view: ViewFeatures) -> Result<ViewObservation, VisionError> {
        let found = self.store.query(&view.histogram, self.params.candidates);
        let mut candidates = Vec::with_capacity(found.len());
        let mut best: Option<(u32, f32, Verified)> = None;
        for (id, similarity) in found {
            let mut inliers = 0;
            if self.params.verify && similarity as f64 >= self.params.candidate_threshold {
                let verified = self.verify(&view.geometry, &self.geometry[id as usize])?;
                inliers = verified.inliers;
                if inliers >= self.params.min_inliers && best.as_ref().is_none_or(|(_, _, v)| inliers > v.inliers) {
                    best = Some((id, similarity, verified));
                }
            } else if !self.params.verify && similarity as f64 >= self.params.match_threshold && best.is_none() {
                best = Some((id, similarity, Verified { inliers: 0, pairs: Vec::new(), matches: Vec::new() }));
            }
            candidates.push((id as u64, similarity, inliers));
        }
        let features = view.features;
        Ok(match best {
            Some((id, score, verified)) => {
                // On the template's points of the scene first (what the DVL's motion triangulated: relief and walls
                // included); else on the seabed plane (with the altitude, in metres).
                let on_points = self.register_on_structure((id as usize, t_us), &verified.matches, &view)?;
                let registration = on_points.or_else(|| {
                    self.seabed.as_ref().and_then(|c| c.register(&verified.pairs, view.image_size_px, view.altitude_m))
                });
                let heading_change_rad = registration.map(|r| r.heading_change_rad);
                let offset_from_template_m = registration.and_then(|r| r.offset_m);
                let template = id as u64;
                ViewObservation {
                    t_us,
                    template,
                    score: score as f64,
                    new: false,
                    candidates,
                    features,
                    heading_change_rad,
                    offset_from_template_m,
                    camera_motion: None,
                }
            }
            None => {
                let id = self.store.insert(t_us, view.histogram);
                self.geometry.push(view.geometry);
                // The scene's points of this image, when it was also registered on the one before it.
                // (Its roll and pitch are the placement's: the attitude's turn as the images refined it.)
                let structure = self.last_frame.as_ref().filter(|f| f.t_us == t_us).and_then(|f| {
                    let (roll, pitch, _) = f.placement?.0.odom_from_body.euler_angles();
                    TemplateStructure::of(&f.points, [roll, pitch])
                });
                self.structure.push(structure);
                let template = id as u64;
                ViewObservation {
                    t_us,
                    template,
                    score: 1.0,
                    new: true,
                    candidates,
                    features,
                    heading_change_rad: None,
                    offset_from_template_m: None,
                    camera_motion: None,
                }
            }
        })
    }

    /// Stores an image as a template without matching it (to build a map ahead, and for benchmarks).
    pub fn add_template(&mut self, t_us: u64, view: ViewFeatures) -> u64 {
        self.geometry.push(view.geometry);
        self.store.insert(t_us, view.histogram) as u64
    }

    /// Templates stored.
    pub fn templates(&self) -> usize {
        self.store.len()
    }

    /// Bytes the stored templates hold: histograms, the inverted index, the keypoints and compact descriptors kept
    /// for verification (`vision.verify_keypoints` per template at most), and their points of the scene.
    pub fn template_bytes(&self) -> usize {
        let points = self.structure.iter().flatten().map(|s| s.points.len() * std::mem::size_of::<(u16, [f32; 3])>());
        self.store.template_bytes() + self.geometry.iter().map(Geometry::bytes).sum::<usize>() + points.sum::<usize>()
    }

    /// The store (for its templates' times).
    pub fn store(&self) -> &TemplateStore {
        &self.store
    }

    /// The vocabulary in use.
    pub fn vocabulary(&self) -> &Vocabulary {
        &self.vocabulary
    }

    /// Every template with what recognising it again takes (histogram, keypoints and descriptors), by id.
    pub fn saved_templates(&self) -> Vec<SavedTemplate> {
        (0..self.store.len())
            .filter_map(|id| self.store.get(id as u32).map(|t| (id, t)))
            .map(|(id, t)| SavedTemplate {
                t_us: t.t_us,
                histogram: t.histogram.clone(),
                geometry: self.geometry[id].clone(),
                structure: self.structure.get(id).cloned().flatten(),
            })
            .collect()
    }

    /// Takes templates saved by [`Self::saved_templates`] (with this front end's vocabulary), before any image:
    /// they keep their ids, and new ones follow.
    pub fn restore_templates(&mut self, templates: Vec<SavedTemplate>) -> Result<(), VisionError> {
        let words = self.vocabulary.len() as u32;
        let bytes_per = templates.iter().map(|t| t.geometry.bytes_per).find(|&b| b > 0).unwrap_or(0);
        let path = self.params.vocabulary_path().display().to_string();
        if !self.store.is_empty() {
            return Err(VisionError::Vocabulary { path, why: "templates are restored before any image".into() });
        }
        for (id, t) in templates.iter().enumerate() {
            let g = &t.geometry;
            let fits = t.histogram.0.iter().all(|&(w, v)| w < words && v.is_finite())
                && t.histogram.0.windows(2).all(|p| p[0].0 < p[1].0)
                && (g.points.is_empty() || g.bytes_per == bytes_per)
                && bytes_per <= 512
                && g.compact.len() == g.points.len() * g.bytes_per
                && g.points.iter().flatten().all(|v| v.is_finite())
                && t.structure.as_ref().is_none_or(|s| s.fits(g.points.len()));
            if !fits {
                return Err(VisionError::Vocabulary { path, why: format!("saved template {id} does not fit it") });
            }
        }
        for t in templates {
            self.store.insert(t.t_us, t.histogram);
            self.geometry.push(t.geometry);
            self.structure.push(t.structure);
        }
        Ok(())
    }
}
