//! The change of heading between two views of one place of the seabed, from the keypoints that verification
//! matched: each keypoint is projected through the camera onto a level seabed plane under the vehicle, and the
//! rotation that carries the query's points onto the template's is the turn of the body between the two images.
//!
//! The image's own similarity transform is no heading: a camera pitched forward sees a turn mostly as a sideways
//! shift, as it sees a sideways offset. On the seabed plane the two separate: a turn rotates the points about the
//! vehicle, an offset translates them. The plane is taken one unit below the camera (the rotation does not depend
//! on the height) and level (a vehicle that holds its roll and pitch near zero).

use super::VisionParams;

/// The camera as it looks at the seabed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeabedCamera {
    /// tan(half the horizontal field of view).
    tan_half_hfov: f64,
    /// Mounting pitch below the body's forward axis, radians.
    pitch_down_rad: f64,
    /// Largest RMS residual of the fitted rotation, relative to the RMS spread of the points.
    max_residual: f64,
}

/// What a registration on the seabed measured ([`SeabedCamera::register`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeabedRegistration {
    /// The body's heading at the query minus at the template, radians.
    pub heading_change_rad: f64,
    /// Where the query's camera is from the template's, in the template's level body frame (forward, starboard),
    /// metres; `None` without the query's altitude.
    pub offset_m: Option<[f64; 2]>,
}

/// A similarity fitted between points on the plane (units of the camera's height).
struct PlaneFit {
    heading_change_rad: f64,
    /// Template over query (the query's height over the template's).
    scale: f64,
    query_mean: [f64; 2],
    template_mean: [f64; 2],
}

/// Fewest matched points for a heading.
const MIN_POINTS: usize = 8;

/// Farthest a point on the plane is used for an offset at a known turn, in heights of the camera.
const NEAR: f64 = 4.0;

/// The median of `values` (not empty), reordering them.
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}

impl SeabedCamera {
    /// The camera of `vision.camera_*`, when `vision.heading_from_seabed` is on and the camera is pitched down at
    /// least `vision.seabed_min_pitch_deg` (one that looks ahead sees walls and water, not the seabed).
    pub fn from_params(params: &VisionParams) -> Option<Self> {
        (params.heading_from_seabed && params.camera_pitch_down_deg >= params.seabed_min_pitch_deg).then(|| Self {
            tan_half_hfov: (params.camera_hfov_deg.to_radians() / 2.0).tan(),
            pitch_down_rad: params.camera_pitch_down_deg.to_radians(),
            max_residual: params.seabed_max_residual,
        })
    }

    /// Where pixel `p` of an image of `size_px` (width, height) meets the level plane one unit below the camera,
    /// in the body's level frame (forward, starboard), in units of the camera's height; `None` at or above the
    /// horizon.
    pub fn ground(&self, p: [f32; 2], size_px: [u32; 2]) -> Option<[f64; 2]> {
        self.ground_tilted(p, size_px, [0.0, 0.0])
    }

    /// [`Self::ground`] for a body rolled and pitched by `tilt_rad` (roll, pitch: the attitude's ZYX angles), in
    /// the level frame of its heading (forward, starboard).
    pub fn ground_tilted(&self, p: [f32; 2], size_px: [u32; 2], tilt_rad: [f64; 2]) -> Option<[f64; 2]> {
        let (w, h) = (f64::from(size_px[0]), f64::from(size_px[1]));
        let focal_px = w / 2.0 / self.tan_half_hfov;
        let right = (f64::from(p[0]) - w / 2.0) / focal_px;
        let down = (f64::from(p[1]) - h / 2.0) / focal_px;
        let (s, c) = self.pitch_down_rad.sin_cos();
        // The ray in the body frame (forward, starboard, down): optical axis (c, 0, s), image right (0, 1, 0),
        // image down (−s, 0, c).
        let body = [c - down * s, right, s + down * c];
        // Level from body: R_y(pitch) · R_x(roll).
        let ((sr, cr), (sp, cp)) = (tilt_rad[0].sin_cos(), tilt_rad[1].sin_cos());
        let (y, z) = (cr * body[1] - sr * body[2], sr * body[1] + cr * body[2]);
        let (x, z) = (cp * body[0] + sp * z, -sp * body[0] + cp * z);
        if z <= 1e-3 {
            return None;
        }
        Some([x / z, y / z])
    }

    /// The registration of matched keypoint pairs (query, template) of images of `size_px` on the seabed: the turn
    /// ([`Self::heading_change`]) and, with the query's altitude above the seabed (metres), where the query's
    /// camera is from the template's, in the template's level body frame (forward, starboard), metres. The
    /// template's altitude is the query's times the ratio of the two views' scales on the plane.
    pub fn register(
        &self,
        pairs: &[([f32; 2], [f32; 2])],
        size_px: [u32; 2],
        altitude_m: Option<f64>,
    ) -> Option<SeabedRegistration> {
        let fit = self.fit(pairs, size_px)?;
        let offset_m = altitude_m.filter(|a| a.is_finite() && *a > 0.0).map(|h_q| {
            // h_t·t̄ = R(θ)·h_q·q̄ + offset, and the fit's scale is h_q / h_t.
            let h_t = h_q / fit.scale;
            let (s, c) = fit.heading_change_rad.sin_cos();
            let rq = [c * fit.query_mean[0] - s * fit.query_mean[1], s * fit.query_mean[0] + c * fit.query_mean[1]];
            [h_t * fit.template_mean[0] - h_q * rq[0], h_t * fit.template_mean[1] - h_q * rq[1]]
        });
        Some(SeabedRegistration { heading_change_rad: fit.heading_change_rad, offset_m })
    }

    /// Where the query's camera is from the template's, in the template's level body frame (forward, starboard),
    /// metres, for matched keypoint pairs (query, template) of images of `size_px` taken `heights_m` (query,
    /// template) above the seabed, the body rolled and pitched by `tilts_rad` (query, template: roll, pitch) and
    /// turned by `turn_rad` between them (the attitude's own, which a gyro measures better over a second than the
    /// images do): each pair puts the query's camera somewhere, and the median of the pairs within `NEAR` heights
    /// of the camera is the offset (a far point's place on the plane moves most with the pitch). `None` with fewer
    /// than eight such pairs.
    pub fn offset_at_turn(
        &self,
        pairs: &[([f32; 2], [f32; 2])],
        size_px: [u32; 2],
        turn_rad: f64,
        heights_m: [f64; 2],
        tilts_rad: [[f64; 2]; 2],
    ) -> Option<[f64; 2]> {
        let [h_q, h_t] = heights_m;
        let finite = turn_rad.is_finite() && tilts_rad.iter().flatten().all(|a| a.is_finite());
        if !(finite && heights_m.iter().all(|h| h.is_finite() && *h > 0.0)) {
            return None;
        }
        let (s, c) = turn_rad.sin_cos();
        let near = |p: &[f64; 2]| p[0].hypot(p[1]) <= NEAR;
        let (mut forward, mut starboard): (Vec<f64>, Vec<f64>) = pairs
            .iter()
            .filter_map(|&(q, t)| {
                Some((self.ground_tilted(q, size_px, tilts_rad[0])?, self.ground_tilted(t, size_px, tilts_rad[1])?))
            })
            .filter(|(q, t)| near(q) && near(t))
            .map(|(q, t)| {
                let rq = [c * q[0] - s * q[1], s * q[0] + c * q[1]];
                (h_t * t[0] - h_q * rq[0], h_t * t[1] - h_q * rq[1])
            })
            .unzip();
        if forward.len() < MIN_POINTS {
            return None;
        }
        Some([median(&mut forward), median(&mut starboard)])
    }

    /// The body's heading when the query was taken minus its heading when the template was, radians, from matched
    /// keypoint pairs (query, template) of images of `size_px`; `None` with fewer than eight points on the seabed,
    /// or when one rotation does not carry the query's points onto the template's within the residual (matches
    /// that agree on no turn). Relief costs little (it adds the parallax of the offset between the two views);
    /// a scene that is not the seabed, as a wall seen by a camera that looks ahead, is the camera's configuration
    /// (`vision.seabed_min_pitch_deg`), not something the residual tells.
    pub fn heading_change(&self, pairs: &[([f32; 2], [f32; 2])], size_px: [u32; 2]) -> Option<f64> {
        self.fit(pairs, size_px).map(|f| f.heading_change_rad)
    }

    /// The similarity between the pairs' points on the plane (template ≈ scale · R(θ) · query + b).
    fn fit(&self, pairs: &[([f32; 2], [f32; 2])], size_px: [u32; 2]) -> Option<PlaneFit> {
        let ground: Vec<([f64; 2], [f64; 2])> =
            pairs.iter().filter_map(|&(q, t)| Some((self.ground(q, size_px)?, self.ground(t, size_px)?))).collect();
        if ground.len() < MIN_POINTS {
            return None;
        }
        let n = ground.len() as f64;
        let sum = ground.iter().fold([0.0; 4], |a, (q, t)| [a[0] + q[0], a[1] + q[1], a[2] + t[0], a[3] + t[1]]);
        let (mq, mt) = ([sum[0] / n, sum[1] / n], [sum[2] / n, sum[3] / n]);
        let centred: Vec<([f64; 2], [f64; 2])> =
            ground.iter().map(|(q, t)| ([q[0] - mq[0], q[1] - mq[1]], [t[0] - mt[0], t[1] - mt[1]])).collect();
        // The similarity t ≈ s R(θ) q that fits best in least squares (the scale is the ratio of the heights).
        let (mut dot, mut cross, mut qq, mut tt) = (0.0, 0.0, 0.0, 0.0);
        for (q, t) in &centred {
            dot += q[0] * t[0] + q[1] * t[1];
            cross += q[0] * t[1] - q[1] * t[0];
            qq += q[0] * q[0] + q[1] * q[1];
            tt += t[0] * t[0] + t[1] * t[1];
        }
        if qq <= 0.0 || tt <= 0.0 {
            return None;
        }
        let theta = cross.atan2(dot);
        let scale = dot.hypot(cross) / qq;
        // Σ |t − s R q|² = tt − 2 s (dot cos θ + cross sin θ) + s² qq = tt − s² qq at the optimum.
        let residual = ((tt - scale * scale * qq).max(0.0) / tt).sqrt();
        (residual <= self.max_residual).then_some(PlaneFit {
            heading_change_rad: theta,
            scale,
            query_mean: mq,
            template_mean: mt,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIZE: [u32; 2] = [640, 480];

    fn camera() -> SeabedCamera {
        SeabedCamera::from_params(&VisionParams::default()).expect("the default camera sees the seabed")
    }

    /// The pixel that sees the seabed point (north, east) from a camera `height_m` above it, the body at
    /// (north, east) with heading `yaw_rad`: the inverse of [`SeabedCamera::ground`].
    fn pixel(c: &SeabedCamera, point: [f64; 2], body: [f64; 3], height_m: f64) -> Option<[f32; 2]> {
        let (dn, de) = (point[0] - body[0], point[1] - body[1]);
        let (s, co) = body[2].sin_cos();
        let (forward, right) = (co * dn + s * de, -s * dn + co * de);
        let ray = [forward / height_m, right / height_m, 1.0];
        let (ps, pc) = c.pitch_down_rad.sin_cos();
        let z = ray[0] * pc + ray[2] * ps;
        let (x, y) = (ray[1], -ray[0] * ps + ray[2] * pc);
        let focal = f64::from(SIZE[0]) / 2.0 / c.tan_half_hfov;
        let (u, v) = (f64::from(SIZE[0]) / 2.0 + focal * x / z, f64::from(SIZE[1]) / 2.0 + focal * y / z);
        (z > 0.0 && (0.0..f64::from(SIZE[0])).contains(&u) && (0.0..f64::from(SIZE[1])).contains(&v))
            .then_some([u as f32, v as f32])
    }

    /// Seabed points around (3, 0.5) m, seen from the query's and the template's poses.
    fn pairs(
        query: [f64; 3],
        template: [f64; 3],
        height: [f64; 2],
        lift: impl Fn([f64; 2]) -> f64,
    ) -> Vec<([f32; 2], [f32; 2])> {
        let c = camera();
        let mut out = Vec::new();
        for i in 0..12 {
            for j in 0..12 {
                let p = [1.5 + 0.3 * i as f64, -1.5 + 0.3 * j as f64];
                // A point `lift` above the plane is seen, by each camera, where its ray meets the plane.
                let h = lift(p);
                let seen = |body: [f64; 3], height_m: f64| {
                    let k = height_m / (height_m - h);
                    let q = [body[0] + (p[0] - body[0]) * k, body[1] + (p[1] - body[1]) * k];
                    pixel(&c, q, body, height_m)
                };
                if let (Some(a), Some(b)) = (seen(query, height[0]), seen(template, height[1])) {
                    out.push((a, b));
                }
            }
        }
        out
    }

    #[test]
    fn the_turn_and_the_offset_between_two_views_of_the_seabed_are_measured_whatever_the_height() {
        let c = camera();
        for (turn_deg, offset, heights) in
            [(0.0, [0.0, 0.0], [2.0, 2.0]), (12.0, [0.4, -0.3], [2.0, 2.3]), (-25.0, [-0.5, 0.6], [2.5, 1.8])]
        {
            let template = [0.0, 0.0, 0.1];
            let query = [offset[0], offset[1], 0.1 + f64::to_radians(turn_deg)];
            let p = pairs(query, template, heights, |_| 0.0);
            assert!(p.len() > 30, "{} points in view", p.len());
            let measured = c.heading_change(&p, SIZE).expect("a level seabed is measured").to_degrees();
            assert!((measured - turn_deg).abs() < 0.01, "turn {turn_deg}°: measured {measured:.3}°");
            // With the query's altitude, where it is from the template, in the template's level frame.
            let r = c.register(&p, SIZE, Some(heights[0])).expect("registered");
            let (s, co) = template[2].sin_cos();
            let expected = [co * offset[0] + s * offset[1], -s * offset[0] + co * offset[1]];
            let got = r.offset_m.expect("an offset with the altitude");
            let miss = (got[0] - expected[0]).hypot(got[1] - expected[1]);
            assert!(miss < 1e-3, "turn {turn_deg}°: offset {got:?} m, expected {expected:?} m");
            assert_eq!(c.register(&p, SIZE, None).map(|r| r.offset_m), Some(None), "no altitude, no offset");
            // Given the turn and both heights, each near pair places the query alike.
            let level = [[0.0; 2]; 2];
            let at_turn = c.offset_at_turn(&p, SIZE, turn_deg.to_radians(), heights, level).expect("near points");
            let miss = (at_turn[0] - expected[0]).hypot(at_turn[1] - expected[1]);
            assert!(miss < 1e-3, "turn {turn_deg}°: offset {at_turn:?} m at the known turn, expected {expected:?} m");
        }
    }

    #[test]
    fn relief_costs_little_and_disagreeing_or_too_few_matches_give_no_heading() {
        let c = camera();
        let (query, template) = ([0.3, 0.2, 0.2], [0.0, 0.0, 0.0]);
        // Rough relief, up to 0.9 m above and below the plane under a camera 2 m up, costs little: the turn is
        // what rotates the points about the vehicle, and relief only adds parallax of the small offset.
        let relief = pairs(query, template, [2.0, 2.0], |p| 0.9 * (7.0 * p[0]).sin() * (5.0 * p[1]).cos());
        assert!(relief.len() > 30);
        let measured = c.heading_change(&relief, SIZE).expect("relief is measured").to_degrees();
        assert!((measured - 0.2f64.to_degrees()).abs() < 1.5, "relief: {measured:.2}° for 11.46°");
        // Matches that agree on no rotation (a wrong template's, or a scene not on the seabed).
        let mut scrambled = pairs(query, template, [2.0, 2.0], |_| 0.0);
        let n = scrambled.len();
        for i in 0..n {
            let j = (i * 7 + 3) % n;
            let t = scrambled[j].1;
            scrambled[j].1 = scrambled[i].1;
            scrambled[i].1 = t;
        }
        assert_eq!(c.heading_change(&scrambled, SIZE), None, "matches that disagree give no heading");
        let few = pairs(query, template, [2.0, 2.0], |_| 0.0);
        assert_eq!(c.heading_change(&few[..7], SIZE), None, "seven points are too few");
        assert!(c.heading_change(&few[..8], SIZE).is_some());
        // Above the horizon nothing meets the seabed: the top row of a camera pitched 30° down (32° half of the
        // vertical field of view) looks 2° up.
        let shallow = VisionParams { camera_pitch_down_deg: 30.0, ..Default::default() };
        let shallow = SeabedCamera::from_params(&shallow).expect("pitched down enough");
        assert_eq!(shallow.ground([320.0, 0.0], SIZE), None);
        assert!(shallow.ground([320.0, 60.0], SIZE).is_some_and(|g| g[0] > 10.0), "just below the horizon: far");
    }

    #[test]
    fn a_camera_that_looks_ahead_or_is_switched_off_measures_nothing() {
        let ahead = VisionParams { camera_pitch_down_deg: 20.0, ..Default::default() };
        assert_eq!(SeabedCamera::from_params(&ahead), None);
        let off = VisionParams { heading_from_seabed: false, ..Default::default() };
        assert_eq!(SeabedCamera::from_params(&off), None);
    }
}
