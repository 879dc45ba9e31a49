//! The scene's structure in metres, and the camera's motion through a DVL gap from it.
//!
//! While the DVL measures the motion between two images, the keypoints they share are triangulated: the DVL's
//! baseline gives the points metres. While it is silent, the next image is located on those points at the rotation
//! the attitude gives, and its own keypoints are triangulated from there. No flat seabed is assumed: a quay wall,
//! relief and rock are points like any other, so this works for a camera that looks ahead as for one that looks
//! down.
//!
//! Frames: the body is FRD (forward, starboard, down); the odometry frame is NED; the camera looks along its
//! optical axis, pitched `pitch_down` below the body's forward axis, image right is starboard. The camera's centre
//! is taken at the body's origin (a lever arm of a few tens of centimetres moves it by the arm times the turn).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// A pinhole camera on the vehicle (principal point at the image's centre).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MountedCamera {
    /// tan(half the horizontal field of view).
    tan_half_hfov: f64,
    /// body_from_camera: columns image right, image down, optical axis.
    body_from_camera: Rotation3<f64>,
}

/// Where an image was taken, in the odometry frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// The camera's centre, metres (NED).
    pub centre_m: Vector3<f64>,
    /// odom_from_body: the attitude.
    pub odom_from_body: UnitQuaternion<f64>,
}

/// A keypoint seen in two images: its index in each, and its pixel in each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// Index in the later image's keypoints.
    pub later: usize,
    /// Index in the earlier image's keypoints.
    pub earlier: usize,
    /// Pixel in the later image.
    pub later_px: [f32; 2],
    /// Pixel in the earlier image.
    pub earlier_px: [f32; 2],
}

/// Where a view was taken from where a template was ([`MountedCamera::registration`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// The body's heading at the view minus at the template, radians.
    pub heading_change_rad: f64,
    /// Where the view's camera is from the template's, in the template's level body frame (forward, starboard),
    /// metres.
    pub offset_m: [f64; 2],
}

/// How triangulation and location judge a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StructureLimits {
    /// Least angle between the two rays of a triangulated point, radians (less: its depth is noise).
    pub min_parallax_rad: f64,
    /// Largest reprojection error of a point in either image, pixels.
    pub max_error_px: f64,
    /// Farthest a point is kept from the camera, metres (beyond: the sky of the water column, or noise).
    pub max_range_m: f64,
}

impl MountedCamera {
    /// A camera of `hfov_deg` horizontal field of view, pitched `pitch_down_deg` below the body's forward axis
    /// (90: looking down).
    pub fn new(hfov_deg: f64, pitch_down_deg: f64) -> Self {
        let (s, c) = pitch_down_deg.to_radians().sin_cos();
        let right = Vector3::new(0.0, 1.0, 0.0);
        let down = Vector3::new(-s, 0.0, c);
        let axis = Vector3::new(c, 0.0, s);
        Self {
            tan_half_hfov: (hfov_deg.to_radians() / 2.0).tan(),
            body_from_camera: Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, axis])),
        }
    }

    /// A point of the body frame in the camera's (image right, image down, optical axis).
    pub fn camera_from_body(&self, body_m: &Vector3<f64>) -> Vector3<f64> {
        self.body_from_camera.inverse() * body_m
    }

    /// A view's pose from a template's, as a camera pose solver gives it (`rotation_vector`, `translation_m`: the
    /// template's camera frame into the view's, x_view = R·x_template + t), as a turn and an offset in the level
    /// frame of the template's body, rolled and pitched by `template_tilt_rad` (roll, pitch) when it was taken.
    pub fn registration(
        &self,
        rotation_vector: Vector3<f64>,
        translation_m: Vector3<f64>,
        template_tilt_rad: [f64; 2],
    ) -> Registration {
        let view_from_template = Rotation3::from_scaled_axis(rotation_vector);
        // The view's camera centre, in the template's camera frame, then body frame, then level frame.
        let centre = self.body_from_camera * (view_from_template.inverse() * -translation_m);
        let level = Rotation3::from_euler_angles(template_tilt_rad[0], template_tilt_rad[1], 0.0);
        let offset = level * centre;
        let template_body_from_view_body =
            self.body_from_camera * view_from_template.inverse() * self.body_from_camera.inverse();
        let heading_change_rad = (level * template_body_from_view_body).euler_angles().2;
        Registration { heading_change_rad, offset_m: [offset.x, offset.y] }
    }

    /// The focal length for an image `width_px` wide, pixels.
    pub fn focal_px(&self, width_px: u32) -> f64 {
        f64::from(width_px) / 2.0 / self.tan_half_hfov
    }

    /// The unit ray through pixel `p` of an image of `size_px` (width, height), in the body frame.
    pub fn ray_body(&self, p: [f32; 2], size_px: [u32; 2]) -> Vector3<f64> {
        let f = self.focal_px(size_px[0]);
        let x = (f64::from(p[0]) - f64::from(size_px[0]) / 2.0) / f;
        let y = (f64::from(p[1]) - f64::from(size_px[1]) / 2.0) / f;
        (self.body_from_camera * Vector3::new(x, y, 1.0)).normalize()
    }

    /// Where a point at `body_m` (body frame, from the camera's centre, metres) is seen in an image of `size_px`;
    /// `None` behind the camera.
    pub fn pixel(&self, body_m: &Vector3<f64>, size_px: [u32; 2]) -> Option<[f32; 2]> {
        let c = self.body_from_camera.inverse() * body_m;
        if c.z <= 1e-6 {
            return None;
        }
        let f = self.focal_px(size_px[0]);
        Some([
            (f * c.x / c.z + f64::from(size_px[0]) / 2.0) as f32,
            (f * c.y / c.z + f64::from(size_px[1]) / 2.0) as f32,
        ])
    }

    /// The points seen in both images, triangulated from their placements: for each correspondence whose rays
    /// meet in front of both cameras within `limits`, the index in the later image and the point in the later
    /// image's body frame (from its camera's centre), metres.
    pub fn triangulate(
        &self,
        earlier: &Placement,
        later: &Placement,
        pairs: &[Correspondence],
        size_px: [u32; 2],
        limits: &StructureLimits,
    ) -> Vec<(usize, Vector3<f64>)> {
        let f = self.focal_px(size_px[0]);
        let baseline = later.centre_m - earlier.centre_m;
        pairs
            .iter()
            .filter_map(|p| {
                let da = earlier.odom_from_body * self.ray_body(p.earlier_px, size_px);
                let db = later.odom_from_body * self.ray_body(p.later_px, size_px);
                if da.dot(&db) > limits.min_parallax_rad.cos() {
                    return None;
                }
                // Closest points of the rays c_a + s·d_a and c_b + t·d_b.
                let (ab, wa, wb) = (da.dot(&db), da.dot(&baseline), db.dot(&baseline));
                let det = 1.0 - ab * ab;
                if det < 1e-9 {
                    return None;
                }
                let s = (wa - ab * wb) / det;
                let t = (ab * wa - wb) / det;
                if s <= 0.0 || t <= 0.0 {
                    return None;
                }
                let point = (earlier.centre_m + da * s + later.centre_m + db * t) / 2.0;
                let from_b = point - later.centre_m;
                let error_px = |d: &Vector3<f64>, v: Vector3<f64>| f * d.angle(&v);
                let fits = error_px(&da, point - earlier.centre_m) <= limits.max_error_px
                    && error_px(&db, from_b) <= limits.max_error_px;
                (fits && from_b.norm() <= limits.max_range_m)
                    .then(|| (p.later, later.odom_from_body.inverse() * from_b))
            })
            .collect()
    }

    /// Where the camera is, from points of the scene seen in its image at a known attitude: each is `(point,
    /// pixel)`, the point from the earlier camera's centre in the odometry frame's axes, metres. The centre
    /// (from the earlier camera's, metres) that the most points see within `limits.max_error_px`, refined on
    /// them, with their number; `None` with fewer than `min_points` agreeing. Deterministic: the hypotheses are
    /// the pairs of points, in order (at most `MAX_HYPOTHESES`).
    pub fn locate(
        &self,
        odom_from_body: &UnitQuaternion<f64>,
        seen: &[(Vector3<f64>, [f32; 2])],
        size_px: [u32; 2],
        limits: &StructureLimits,
        min_points: usize,
    ) -> Option<(Vector3<f64>, usize)> {
        if seen.len() < min_points.max(2) {
            return None;
        }
        let f = self.focal_px(size_px[0]);
        let rays: Vec<Vector3<f64>> = seen.iter().map(|(_, px)| odom_from_body * self.ray_body(*px, size_px)).collect();
        let inliers = |c: &Vector3<f64>| -> Vec<usize> {
            (0..seen.len())
                .filter(|&i| {
                    let v = seen[i].0 - c;
                    v.dot(&rays[i]) > 0.0 && f * v.angle(&rays[i]) <= limits.max_error_px
                })
                .collect()
        };
        let n = seen.len();
        // Pairs far apart in the list first: a stride through all pairs, deterministic.
        let total = n * (n - 1) / 2;
        let stride = (total / MAX_HYPOTHESES).max(1);
        let mut best: Option<(Vector3<f64>, Vec<usize>)> = None;
        for k in (0..total).step_by(stride) {
            let (i, j) = pair_of(k, n);
            let Some(c) = closest_to_rays(&[i, j], seen, &rays) else { continue };
            let agree = inliers(&c);
            if best.as_ref().is_none_or(|(_, b)| agree.len() > b.len()) {
                best = Some((c, agree));
            }
        }
        let (_, agree) = best?;
        if agree.len() < min_points {
            return None;
        }
        // Refine on the inliers, then once more on those of the refined centre.
        let c = closest_to_rays(&agree, seen, &rays)?;
        let agree = inliers(&c);
        if agree.len() < min_points {
            return None;
        }
        let c = closest_to_rays(&agree, seen, &rays)?;
        Some((c, agree.len()))
    }
}

impl MountedCamera {
    /// The later image's attitude, refined on the images: the attitude's own turn between two images is off by its
    /// noise (a few milliradians, pixels at the focal length), and a turn that is off biases the depth of the far
    /// points triangulated from them, and so the scale of the motion measured on them. With the baseline known
    /// (the DVL's), each correspondence's rays must lie in one plane with it; the turn correction that best puts
    /// them there (Gauss–Newton on the pixel distance to the epipolar plane, the attitude a prior of
    /// `attitude_sigma_rad`) is applied. Correspondences off their plane by more than three `limits.max_error_px`
    /// (wrong matches) take no part; without a baseline of at least a centimetre, the attitude stays.
    pub fn refine_turn(
        &self,
        earlier: &Placement,
        later: &Placement,
        pairs: &[Correspondence],
        size_px: [u32; 2],
        (limits, attitude_sigma_rad): (&StructureLimits, f64),
    ) -> UnitQuaternion<f64> {
        let baseline = later.centre_m - earlier.centre_m;
        if baseline.norm() < 0.01 {
            return later.odom_from_body;
        }
        let t = baseline.normalize();
        let f = self.focal_px(size_px[0]);
        let normals: Vec<(Vector3<f64>, Vector3<f64>)> = pairs
            .iter()
            .filter_map(|p| {
                let n = t.cross(&(earlier.odom_from_body * self.ray_body(p.earlier_px, size_px)));
                (n.norm() > 1e-3).then(|| (n.normalize(), self.ray_body(p.later_px, size_px)))
            })
            .collect();
        let residual = |q: &UnitQuaternion<f64>, (n, ray): &(Vector3<f64>, Vector3<f64>)| f * n.dot(&(q * ray)).asin();
        let cut = 3.0 * limits.max_error_px;
        let used: Vec<_> = normals.iter().filter(|c| residual(&later.odom_from_body, c).abs() <= cut).collect();
        if used.len() < 8 {
            return later.odom_from_body;
        }
        let prior = 1.0 / attitude_sigma_rad;
        let mut delta = Vector3::zeros();
        let turned = |d: &Vector3<f64>| later.odom_from_body * UnitQuaternion::from_scaled_axis(*d);
        for _ in 0..5 {
            // Normal equations of the pixel residuals (σ one pixel) and the prior on the correction.
            let (mut a, mut b) = (Matrix3::identity() * prior * prior, -delta * prior * prior);
            let q = turned(&delta);
            for c in &used {
                let r = residual(&q, c);
                let mut j = Vector3::zeros();
                for k in 0..3 {
                    let mut step = delta;
                    step[k] += 1e-6;
                    j[k] = (residual(&turned(&step), c) - r) / 1e-6;
                }
                // Huber: a residual beyond the limit counts as far as the limit.
                let w = if r.abs() <= limits.max_error_px { 1.0 } else { limits.max_error_px / r.abs() };
                a += j * j.transpose() * w;
                b -= j * r * w;
            }
            let Some(step) = a.try_inverse().map(|inv| inv * b) else { break };
            delta += step;
            if step.norm() < 1e-7 {
                break;
            }
        }
        if delta.iter().all(|v| v.is_finite()) {
            turned(&delta)
        } else {
            later.odom_from_body
        }
    }
}

/// Most pairs of points tried as hypotheses by [`MountedCamera::locate`].
const MAX_HYPOTHESES: usize = 2000;

/// The `k`-th pair (i < j) of `n` items, in the order (0,1), (0,2) … (0,n−1), (1,2) ….
fn pair_of(mut k: usize, n: usize) -> (usize, usize) {
    let mut i = 0;
    while k >= n - 1 - i {
        k -= n - 1 - i;
        i += 1;
    }
    (i, i + 1 + k)
}

/// The centre closest (in least squares, each ray weighted by the inverse square of its point's distance, so
/// that the error is an angle) to the lines through the points `which` of `seen` along their `rays`.
fn closest_to_rays(which: &[usize], seen: &[(Vector3<f64>, [f32; 2])], rays: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for &i in which {
        let (x, d) = (seen[i].0, rays[i]);
        let w = 1.0 / x.norm_squared().max(1e-6);
        let p = (Matrix3::identity() - d * d.transpose()) * w;
        a += p;
        b += p * x;
    }
    let c = a.try_inverse()? * b;
    c.iter().all(|v| v.is_finite()).then_some(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIZE: [u32; 2] = [640, 480];

    fn limits() -> StructureLimits {
        StructureLimits { min_parallax_rad: 1f64.to_radians(), max_error_px: 2.0, max_range_m: 30.0 }
    }

    /// Points of a scene (odometry frame), seen from two placements: the correspondences of those both see.
    fn views(camera: &MountedCamera, scene: &[Vector3<f64>], a: &Placement, b: &Placement) -> Vec<Correspondence> {
        let seen = |p: &Placement, x: &Vector3<f64>| {
            camera
                .pixel(&(p.odom_from_body.inverse() * (x - p.centre_m)), SIZE)
                .filter(|px| px[0] >= 0.0 && px[1] >= 0.0 && px[0] < SIZE[0] as f32 && px[1] < SIZE[1] as f32)
        };
        scene
            .iter()
            .enumerate()
            .filter_map(|(i, x)| {
                Some(Correspondence { later: i, earlier: i, later_px: seen(b, x)?, earlier_px: seen(a, x)? })
            })
            .collect()
    }

    /// A rough wall 3.5 m east of the vehicle's path, from 2 m above to 3 m below it.
    fn wall() -> Vec<Vector3<f64>> {
        let mut points = Vec::new();
        for i in 0..40 {
            for j in 0..12 {
                let bump = ((i * 7 + j * 13) % 11) as f64 * 0.03;
                points.push(Vector3::new(-4.0 + i as f64 * 0.2, 3.5 - bump, -2.0 + j as f64 * 0.4));
            }
        }
        points
    }

    /// Rocks and floor under the vehicle: 1.5 m of relief, 3–4.5 m below the camera.
    fn reef() -> Vec<Vector3<f64>> {
        let mut points = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                let (x, y) = (-3.0 + i as f64 * 0.3, -4.5 + j as f64 * 0.3);
                let relief = 1.5 * ((x * 1.3).sin() * (y * 0.9).cos()).abs();
                points.push(Vector3::new(x, y, 4.5 - relief));
            }
        }
        points
    }

    fn placed(centre: [f64; 3], rpy: [f64; 3]) -> Placement {
        Placement {
            centre_m: Vector3::from(centre),
            odom_from_body: UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        }
    }

    #[test]
    fn a_pixel_and_its_ray_are_the_same_direction() {
        let camera = MountedCamera::new(80.0, 35.0);
        for px in [[320.0, 240.0], [10.0, 400.0], [600.0, 30.0]] {
            let ray = camera.ray_body(px, SIZE);
            let back = camera.pixel(&(ray * 3.0), SIZE).unwrap();
            assert!((back[0] - px[0]).abs() < 1e-3 && (back[1] - px[1]).abs() < 1e-3, "{px:?} → {back:?}");
        }
        // The optical axis is pitched down by the mount: 35° below forward.
        let axis = camera.ray_body([320.0, 240.0], SIZE);
        assert!((axis.z.atan2(axis.x).to_degrees() - 35.0).abs() < 1e-9);
    }

    /// Triangulates from a DVL-measured step, then locates two later images on the points, each triangulating
    /// its own from there: the centres found are the true ones.
    fn chain(camera: &MountedCamera, scene: &[Vector3<f64>], path: &[Placement]) -> Vec<Vector3<f64>> {
        let mut found = vec![path[0].centre_m, path[1].centre_m];
        let mut points =
            camera.triangulate(&path[0], &path[1], &views(camera, scene, &path[0], &path[1]), SIZE, &limits());
        assert!(points.len() > 30, "{} points", points.len());
        for k in 2..path.len() {
            let (then, truth) = (&path[k - 1], &path[k]);
            let pairs = views(camera, scene, then, truth);
            let by_index: std::collections::HashMap<usize, Vector3<f64>> = points.iter().copied().collect();
            let seen: Vec<_> = pairs
                .iter()
                .filter_map(|p| Some((then.odom_from_body * by_index.get(&p.earlier)?, p.later_px)))
                .collect();
            let (offset, inliers) = camera.locate(&truth.odom_from_body, &seen, SIZE, &limits(), 8).unwrap();
            assert!(inliers > 20);
            let placed = Placement { centre_m: then.centre_m + offset, odom_from_body: truth.odom_from_body };
            found.push(placed.centre_m);
            points = camera.triangulate(then, &placed, &pairs, SIZE, &limits());
        }
        found
    }

    #[test]
    fn a_wall_ahead_gives_the_camera_its_motion_along_it() {
        // A quay: the camera looks east, 20° down, at a wall 3.5 m away; the vehicle strafes north 0.3 m a step,
        // rolling and pitching a little, and turning.
        let camera = MountedCamera::new(80.0, 20.0);
        let path: Vec<_> = (0..5)
            .map(|k| {
                placed(
                    [0.3 * k as f64, 0.02 * k as f64, 0.0],
                    [0.02, -0.03 * k as f64, std::f64::consts::FRAC_PI_2 + 0.02 * k as f64],
                )
            })
            .collect();
        for (found, truth) in chain(&camera, &wall(), &path).iter().zip(&path) {
            assert!((found - truth.centre_m).norm() < 0.01, "{found} vs {}", truth.centre_m);
        }
    }

    #[test]
    fn relief_under_the_vehicle_costs_nothing() {
        let camera = MountedCamera::new(80.0, 60.0);
        let path: Vec<_> = (0..5)
            .map(|k| placed([0.4 * k as f64, -0.1 * k as f64, 0.05 * k as f64], [0.0, 0.02, 0.1 * k as f64]))
            .collect();
        for (found, truth) in chain(&camera, &reef(), &path).iter().zip(&path) {
            assert!((found - truth.centre_m).norm() < 0.01, "{found} vs {}", truth.centre_m);
        }
    }

    #[test]
    fn outliers_are_outvoted_and_too_few_points_locate_nothing() {
        let camera = MountedCamera::new(80.0, 60.0);
        let (a, b) = (placed([0.0; 3], [0.0; 3]), placed([0.5, 0.2, 0.0], [0.0, 0.0, 0.2]));
        let scene = reef();
        let pairs = views(&camera, &scene, &a, &b);
        let mut seen: Vec<_> = pairs.iter().map(|p| (scene[p.earlier] - a.centre_m, p.later_px)).collect();
        // A third of the matches are wrong: another keypoint's pixel.
        let n = seen.len();
        for i in (0..n).step_by(3) {
            seen[i].1 = seen[(i * 7 + 5) % n].1;
        }
        let (offset, inliers) = camera.locate(&b.odom_from_body, &seen, SIZE, &limits(), 8).unwrap();
        assert!((offset - (b.centre_m - a.centre_m)).norm() < 0.01, "{offset}");
        assert!(inliers < n && inliers >= n / 2, "{inliers} of {n}");
        assert_eq!(camera.locate(&b.odom_from_body, &seen[..5], SIZE, &limits(), 8), None);
        // Rays that meet nowhere near: nothing triangulates.
        let mut wrong = pairs.clone();
        for p in &mut wrong {
            p.later_px = [639.0 - p.later_px[0], p.later_px[1]];
        }
        let good = camera.triangulate(&a, &b, &pairs, SIZE, &limits()).len();
        let bad = camera.triangulate(&a, &b, &wrong, SIZE, &limits()).len();
        assert!(good > 100 && bad < good / 10, "{good} good, {bad} of the mirrored");
    }

    #[test]
    fn a_pose_between_two_cameras_is_the_turn_and_offset_between_their_bodies() {
        let camera = MountedCamera::new(80.0, 20.0);
        let template = placed([2.0, 1.0, 5.0], [0.03, -0.02, 1.2]);
        let view = placed([2.3, 1.5, 5.2], [-0.01, 0.04, 1.3]);
        // x_view = R·x_template + t, in the cameras' frames.
        let b = camera.body_from_camera;
        let to_view = view.odom_from_body.inverse().to_rotation_matrix();
        let r = b.inverse() * to_view * template.odom_from_body.to_rotation_matrix() * b;
        let t = b.inverse() * (to_view * (template.centre_m - view.centre_m));
        let found = camera.registration(r.scaled_axis(), t, [0.03, -0.02]);
        // The offset in the template's level frame: the odometry frame turned by the template's heading.
        let level = UnitQuaternion::from_euler_angles(0.0, 0.0, -1.2) * (view.centre_m - template.centre_m);
        assert!((found.heading_change_rad - 0.1).abs() < 1e-9, "{found:?}");
        assert!((found.offset_m[0] - level.x).abs() < 1e-9 && (found.offset_m[1] - level.y).abs() < 1e-9, "{found:?}");
    }

    #[test]
    fn the_pairs_are_enumerated_in_order() {
        let n = 5;
        let all: Vec<_> = (0..n * (n - 1) / 2).map(|k| pair_of(k, n)).collect();
        assert_eq!(all[0], (0, 1));
        assert_eq!(all[3], (0, 4));
        assert_eq!(all[4], (1, 2));
        assert_eq!(*all.last().unwrap(), (3, 4));
    }
}
