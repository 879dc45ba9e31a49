//! The seabed world: a height-mapped floor with multi-scale texture (sand ripples, gravel, rocks, patches of
//! growth), pipelines (cylinders with field joints, anodes and marine growth) and structures (a manifold, a
//! wellhead). Everything is a pure function of the world seed and the scenario's layout.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Layout of the world (`[world]` in a scenario).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldSpec {
    /// Seed of the texture, rocks and growth.
    pub seed: u64,
    /// Pipelines: polylines of [north, east] points, metres; each lies on the seabed.
    pub pipelines: Vec<Vec<[f64; 2]>>,
    /// Pipe radius, metres.
    pub pipe_radius_m: f64,
    /// Structures on the seabed.
    pub structures: Vec<StructureSpec>,
    /// Rocks per 100 m² of seabed.
    pub rocks_per_100m2: f64,
    /// Height of the seabed's large undulations, metres.
    pub relief_m: f64,
}

impl Default for WorldSpec {
    fn default() -> Self {
        Self {
            seed: 1,
            pipelines: Vec::new(),
            pipe_radius_m: 0.25,
            structures: Vec::new(),
            rocks_per_100m2: 4.0,
            relief_m: 0.3,
        }
    }
}

/// A structure on the seabed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StructureSpec {
    /// `manifold` (a box) or `wellhead` (an upright cylinder).
    pub kind: StructureKind,
    /// Position [north, east], metres.
    pub at: [f64; 2],
    /// Heading of a manifold's long side, degrees from north.
    #[serde(default)]
    pub heading_deg: f64,
}

/// Kinds of structure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StructureKind {
    /// A 3 m × 2 m × 1.5 m yellow frame.
    Manifold,
    /// A 0.5 m-radius, 2 m-high column with a wider top.
    Wellhead,
}

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the ray, metres.
    pub range_m: f64,
    /// Surface normal (NED, unit).
    pub normal: Vector3<f64>,
    /// Surface colour, linear RGB in [0, 1].
    pub albedo: [f64; 3],
    /// What was hit.
    pub object: Object,
}

/// Kinds of surface.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Object {
    /// The seabed.
    Seabed,
    /// A rock.
    Rock,
    /// A pipeline.
    Pipeline,
    /// A structure.
    Structure,
}

struct Segment {
    a: Vector2<f64>,
    b: Vector2<f64>,
    /// Distance along the pipeline at `a`, metres.
    start_m: f64,
}

struct Rock {
    centre: Vector2<f64>,
    radius: f64,
    height: f64,
    shade: f64,
}

/// The large-scale relief, sampled on a grid (bilinear between samples).
struct Relief {
    origin: Vector2<f64>,
    step_m: f64,
    nx: usize,
    ny: usize,
    depth: Vec<f32>,
}

impl Relief {
    fn sample(&self, x: f64, y: f64) -> f64 {
        let gx = ((x - self.origin.x) / self.step_m).clamp(0.0, (self.nx - 2) as f64);
        let gy = ((y - self.origin.y) / self.step_m).clamp(0.0, (self.ny - 2) as f64);
        let (ix, iy) = (gx.floor() as usize, gy.floor() as usize);
        let (fx, fy) = (gx - ix as f64, gy - iy as f64);
        let at = |i: usize, j: usize| self.depth[j * self.nx + i] as f64;
        let top = at(ix, iy) * (1.0 - fx) + at(ix + 1, iy) * fx;
        let bottom = at(ix, iy + 1) * (1.0 - fx) + at(ix + 1, iy + 1) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

/// The world, ready for ray queries.
pub struct World {
    relief: Relief,
    seed: u64,
    seabed_depth_m: f64,
    pipe_radius: f64,
    segments: Vec<Segment>,
    structures: Vec<StructureSpec>,
    rocks: Vec<Rock>,
    /// Rocks bucketed on a 4 m grid over the area, for lookup.
    rock_grid: Vec<Vec<usize>>,
    rock_grid_origin: (i64, i64),
    rock_grid_size: (i64, i64),
}

const ROCK_CELL_M: f64 = 4.0;

/// A hash of integer coordinates and a seed to [0, 1).
fn hash(seed: u64, x: i64, y: i64) -> f64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for v in [x as u64, y as u64] {
        h ^= v.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h = (h ^ (h >> 31)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 29;
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1) at a point (cell size 1).
fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (xi as i64, yi as i64);
    let a = hash(seed, xi, yi);
    let b = hash(seed, xi + 1, yi);
    let c = hash(seed, xi, yi + 1);
    let d = hash(seed, xi + 1, yi + 1);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Fractal noise: `octaves` of value noise from `scale_m`, in [0, 1).
fn fbm(seed: u64, x: f64, y: f64, scale_m: f64, octaves: u32) -> f64 {
    let (mut sum, mut amplitude, mut total, mut f) = (0.0, 1.0, 0.0, 1.0 / scale_m);
    for o in 0..octaves {
        sum += amplitude * value_noise(seed.wrapping_add(o as u64 * 7919), x * f, y * f);
        total += amplitude;
        amplitude *= 0.5;
        f *= 2.0;
    }
    sum / total
}

impl World {
    /// Builds the world over the seabed at mean depth `seabed_depth_m`, detailed over `area` ([min, max] corners in
    /// [north, east], metres; outside it the relief is held at its edge).
    pub fn new(spec: &WorldSpec, seabed_depth_m: f64, area: [[f64; 2]; 2]) -> Self {
        let step_m = 0.25;
        let origin = Vector2::new(area[0][0], area[0][1]);
        let nx = (((area[1][0] - area[0][0]) / step_m).ceil() as usize + 2).max(2);
        let ny = (((area[1][1] - area[0][1]) / step_m).ceil() as usize + 2).max(2);
        let mut depth = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (origin.x + i as f64 * step_m, origin.y + j as f64 * step_m);
                let large = (fbm(spec.seed, x, y, 12.0, 3) - 0.5) * 2.0 * spec.relief_m;
                depth.push((seabed_depth_m + large) as f32);
            }
        }
        let relief = Relief { origin, step_m, nx, ny, depth };
        let mut segments = Vec::new();
        for line in &spec.pipelines {
            let mut along = 0.0;
            for w in line.windows(2) {
                let (a, b) = (Vector2::from(w[0]), Vector2::from(w[1]));
                segments.push(Segment { a, b, start_m: along });
                along += (b - a).norm();
            }
        }
        // Rocks: a jittered grid thinned to the density, kept off pipelines and structures.
        let mut rocks = Vec::new();
        let cell_range = |lo: f64, hi: f64| ((lo / ROCK_CELL_M).floor() as i64, (hi / ROCK_CELL_M).ceil() as i64);
        let (gx0, gx1) = cell_range(area[0][0], area[1][0]);
        let (gy0, gy1) = cell_range(area[0][1], area[1][1]);
        let size = (gx1 - gx0 + 1, gy1 - gy0 + 1);
        let mut rock_grid: Vec<Vec<usize>> = vec![Vec::new(); (size.0 * size.1) as usize];
        let per_cell = spec.rocks_per_100m2 * ROCK_CELL_M * ROCK_CELL_M / 100.0;
        let cells = |lo: f64, hi: f64| (lo / ROCK_CELL_M).floor() as i64..(hi / ROCK_CELL_M).ceil() as i64;
        for gx in cells(area[0][0], area[1][0]) {
            for gy in cells(area[0][1], area[1][1]) {
                let n = (per_cell + hash(spec.seed ^ 0xA5, gx, gy)).floor() as i64;
                for k in 0..n {
                    let centre = Vector2::new(
                        (gx as f64 + hash(spec.seed ^ 0xB1, gx * 31 + k, gy)) * ROCK_CELL_M,
                        (gy as f64 + hash(spec.seed ^ 0xC3, gx, gy * 31 + k)) * ROCK_CELL_M,
                    );
                    let radius = 0.15 + 0.45 * hash(spec.seed ^ 0xD7, gx + k, gy - k).powi(2);
                    let clear =
                        segments.iter().all(|s| distance_to_segment(centre, s) > radius + spec.pipe_radius_m + 0.3)
                            && spec.structures.iter().all(|st| (Vector2::from(st.at) - centre).norm() > 3.0);
                    if !clear {
                        continue;
                    }
                    let id = rocks.len();
                    rocks.push(Rock {
                        centre,
                        radius,
                        height: radius * (0.4 + 0.4 * hash(spec.seed ^ 0xE9, gx, gy + k)),
                        shade: 0.35 + 0.3 * hash(spec.seed ^ 0xF1, gx - k, gy),
                    });
                    let (cx, cy) = ((centre.x / ROCK_CELL_M).floor() as i64, (centre.y / ROCK_CELL_M).floor() as i64);
                    for dx in -1..=1 {
                        for dy in -1..=1 {
                            let (i, j) = (cx + dx - gx0, cy + dy - gy0);
                            if (0..size.0).contains(&i) && (0..size.1).contains(&j) {
                                rock_grid[(j * size.0 + i) as usize].push(id);
                            }
                        }
                    }
                }
            }
        }
        Self {
            relief,
            seed: spec.seed,
            seabed_depth_m,
            pipe_radius: spec.pipe_radius_m,
            segments,
            structures: spec.structures.clone(),
            rocks,
            rock_grid,
            rock_grid_origin: (gx0, gy0),
            rock_grid_size: size,
        }
    }

    /// Depth of the bare seabed at (north, east), metres (down positive).
    pub fn seabed_depth(&self, x: f64, y: f64) -> f64 {
        self.relief.sample(x, y) + self.ripple(x, y).0
    }

    /// Sand ripples: crests about 0.35 m apart across the north axis, bending slowly with east. Returns the height
    /// (down positive) and its derivative along north.
    fn ripple(&self, x: f64, y: f64) -> (f64, f64) {
        let k = std::f64::consts::TAU / 0.35;
        let phase = k * x + 1.3 * (y / 3.1).sin() + 0.7 * (y / 1.7 + x / 5.0).sin();
        let amplitude = 0.006 * (1.0 + 0.8 * (y / 2.3).sin() * (x / 3.7 + 0.5).sin());
        (amplitude * phase.sin(), amplitude * k * phase.cos())
    }

    fn seabed_normal(&self, x: f64, y: f64) -> Vector3<f64> {
        let e = self.relief.step_m;
        let here = self.relief.sample(x, y);
        let dzdx = (self.relief.sample(x + e, y) - here) / e + self.ripple(x, y).1;
        let dzdy = (self.relief.sample(x, y + e) - here) / e;
        // Surface z = depth(x, y) in NED; the normal points up (−z).
        Vector3::new(dzdx, dzdy, -1.0).normalize()
    }

    fn seabed_albedo(&self, x: f64, y: f64) -> [f64; 3] {
        let sand = [0.80, 0.70, 0.50];
        let tone = 0.55 + 0.9 * fbm(self.seed ^ 0x11, x, y, 1.6, 3);
        let mut c = sand.map(|v| v * tone);
        // Gravel: fine speckle in patches.
        let patch = fbm(self.seed ^ 0x22, x, y, 9.0, 2);
        if patch > 0.53 {
            let speckle = value_noise(self.seed ^ 0x33, x * 14.0, y * 14.0);
            let k = ((patch - 0.53) * 6.0).min(1.0);
            let g = 0.35 + 0.5 * speckle;
            c = [c[0] * (1.0 - k) + g * k, c[1] * (1.0 - k) + g * 0.95 * k, c[2] * (1.0 - k) + g * 0.85 * k];
        }
        // Growth: greenish-brown patches.
        let growth = fbm(self.seed ^ 0x44, x, y, 7.0, 3);
        if growth > 0.57 {
            let k = ((growth - 0.57) * 5.0).min(0.85);
            c = [c[0] * (1.0 - k) + 0.25 * k, c[1] * (1.0 - k) + 0.42 * k, c[2] * (1.0 - k) + 0.18 * k];
        }
        c
    }

    /// The first surface along the ray `origin + s·dir` (NED, `dir` unit) within `max_range_m`.
    pub fn trace(&self, origin: Vector3<f64>, dir: Vector3<f64>, max_range_m: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut consider = |h: Option<Hit>| {
            if let Some(h) = h {
                if h.range_m > 1e-6 && h.range_m < best.map_or(max_range_m, |b| b.range_m) {
                    best = Some(h);
                }
            }
        };
        for s in &self.segments {
            consider(self.hit_pipe(origin, dir, s));
        }
        for st in &self.structures {
            consider(self.hit_structure(origin, dir, st));
        }
        consider(self.hit_seabed(origin, dir, max_range_m));
        best
    }

    fn hit_seabed(&self, o: Vector3<f64>, d: Vector3<f64>, max_range: f64) -> Option<Hit> {
        if d.z <= 1e-4 {
            return None; // looking level or up: the floor is beyond the lights
        }
        // Fixed-point iteration on s = (depth(point(s)) − o.z) / d.z from the mean plane; the floor's slope is small
        // against the rays that reach it, so a few steps converge to millimetres.
        let mut s_hit = ((self.seabed_depth_m - o.z) / d.z).max(0.0);
        // (The millimetre ripples only shade: the geometry is the relief.)
        for _ in 0..4 {
            let p = o + d * s_hit;
            s_hit = ((self.relief.sample(p.x, p.y) - o.z) / d.z).max(0.0);
        }
        if s_hit <= 0.0 {
            return None;
        }
        let s = s_hit;
        if s > max_range {
            return None;
        }
        let p = o + d * s;
        // A rock here?
        if let Some(hit) = self.hit_rock(o, d, s) {
            return Some(hit);
        }
        Some(Hit {
            range_m: s,
            normal: self.seabed_normal(p.x, p.y),
            albedo: self.seabed_albedo(p.x, p.y),
            object: Object::Seabed,
        })
    }

    /// Rocks are flattened hemispheres sitting on the seabed, tested near the floor hit at range `s_floor`.
    fn hit_rock(&self, o: Vector3<f64>, d: Vector3<f64>, s_floor: f64) -> Option<Hit> {
        let p = o + d * s_floor;
        let (i, j) = (
            (p.x / ROCK_CELL_M).floor() as i64 - self.rock_grid_origin.0,
            (p.y / ROCK_CELL_M).floor() as i64 - self.rock_grid_origin.1,
        );
        if !(0..self.rock_grid_size.0).contains(&i) || !(0..self.rock_grid_size.1).contains(&j) {
            return None;
        }
        let mut best: Option<Hit> = None;
        for &id in &self.rock_grid[(j * self.rock_grid_size.0 + i) as usize] {
            let r = &self.rocks[id];
            let base = self.seabed_depth_m;
            // Ellipsoid centred on the floor: ((x−c)/R)² + ((y−c)/R)² + ((z−base)/H)² = 1.
            let scale = Vector3::new(1.0 / r.radius, 1.0 / r.radius, 1.0 / r.height);
            let oc = Vector3::new(o.x - r.centre.x, o.y - r.centre.y, o.z - base).component_mul(&scale);
            let dd = d.component_mul(&scale);
            let (a, b, c) = (dd.dot(&dd), 2.0 * oc.dot(&dd), oc.dot(&oc) - 1.0);
            let disc = b * b - 4.0 * a * c;
            if disc < 0.0 {
                continue;
            }
            let s = (-b - disc.sqrt()) / (2.0 * a);
            if s <= 0.0 || s > s_floor + 0.5 || best.is_some_and(|h| h.range_m < s) {
                continue;
            }
            let q = o + d * s;
            if q.z > self.seabed_depth(q.x, q.y) {
                continue; // below the floor: buried part
            }
            let local = Vector3::new(q.x - r.centre.x, q.y - r.centre.y, q.z - base);
            let normal = local.component_mul(&scale).component_mul(&scale).normalize();
            let grain = 0.8 + 0.4 * value_noise(self.seed ^ 0x77, q.x * 9.0, q.y * 9.0 + q.z * 9.0);
            let g = r.shade * grain;
            best = Some(Hit { range_m: s, normal, albedo: [g, g * 0.97, g * 0.92], object: Object::Rock });
        }
        best
    }

    fn hit_pipe(&self, o: Vector3<f64>, d: Vector3<f64>, seg: &Segment) -> Option<Hit> {
        // A horizontal cylinder along a→b whose axis lies one radius above the mean seabed.
        let r = self.pipe_radius;
        let a = Vector3::new(seg.a.x, seg.a.y, self.seabed_depth_m - r + 0.05);
        let axis = Vector3::new(seg.b.x - seg.a.x, seg.b.y - seg.a.y, 0.0);
        let length = axis.norm();
        if length < 1e-9 {
            return None;
        }
        let u = axis / length;
        let oa = o - a;
        let dp = d - u * d.dot(&u);
        let op = oa - u * oa.dot(&u);
        let (qa, qb, qc) = (dp.dot(&dp), 2.0 * dp.dot(&op), op.dot(&op) - r * r);
        let disc = qb * qb - 4.0 * qa * qc;
        if qa < 1e-12 || disc < 0.0 {
            return None;
        }
        let s = (-qb - disc.sqrt()) / (2.0 * qa);
        if s <= 0.0 {
            return None;
        }
        let q = o + d * s;
        let t = (q - a).dot(&u);
        if t < 0.0 || t > length {
            return None;
        }
        let normal = (q - a - u * t).normalize();
        let along = seg.start_m + t;
        // Concrete coating, field joints every 12 m (bright bands), anodes every 24 m (dark bracelets), growth.
        let mut c = [0.30, 0.33, 0.30];
        let joint = along.rem_euclid(12.0);
        if joint < 0.35 {
            c = [0.62, 0.60, 0.55];
        }
        let anode = (along + 6.0).rem_euclid(24.0);
        if anode < 0.5 {
            c = [0.16, 0.16, 0.17];
        }
        let around = normal.y.atan2(-normal.z);
        let growth = fbm(self.seed ^ 0x99, along * 1.5, around * 2.0, 1.5, 3);
        if growth > 0.55 {
            let k = ((growth - 0.55) * 3.0).min(0.8);
            c = [c[0] * (1.0 - k) + 0.55 * k, c[1] * (1.0 - k) + 0.50 * k, c[2] * (1.0 - k) + 0.30 * k];
        }
        Some(Hit { range_m: s, normal, albedo: c, object: Object::Pipeline })
    }

    fn hit_structure(&self, o: Vector3<f64>, d: Vector3<f64>, st: &StructureSpec) -> Option<Hit> {
        let base = self.seabed_depth_m;
        match st.kind {
            StructureKind::Manifold => {
                // An oriented box: 3 m long, 2 m wide, 1.5 m high.
                let (s, c) = st.heading_deg.to_radians().sin_cos();
                let to_local = |v: Vector3<f64>| Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z);
                let centre = Vector3::new(st.at[0], st.at[1], base - 0.75);
                let lo = to_local(o - centre);
                let ld = to_local(d);
                let half = Vector3::new(1.5, 1.0, 0.75);
                let (mut t0, mut t1, mut axis) = (0.0f64, f64::INFINITY, 0);
                for k in 0..3 {
                    if ld[k].abs() < 1e-12 {
                        if lo[k].abs() > half[k] {
                            return None;
                        }
                        continue;
                    }
                    let (mut a, mut b) = ((-half[k] - lo[k]) / ld[k], (half[k] - lo[k]) / ld[k]);
                    if a > b {
                        std::mem::swap(&mut a, &mut b);
                    }
                    if a > t0 {
                        t0 = a;
                        axis = k;
                    }
                    t1 = t1.min(b);
                    if t0 > t1 {
                        return None;
                    }
                }
                let mut n_local = Vector3::zeros();
                n_local[axis] = -ld[axis].signum();
                let normal = Vector3::new(c * n_local.x - s * n_local.y, s * n_local.x + c * n_local.y, n_local.z);
                let q = lo + ld * t0;
                let frame = (q.x * 2.0).rem_euclid(1.0) < 0.12 || (q.y * 2.0).rem_euclid(1.0) < 0.12;
                let albedo = if frame { [0.85, 0.65, 0.10] } else { [0.70, 0.58, 0.20] };
                Some(Hit { range_m: t0, normal, albedo, object: Object::Structure })
            }
            StructureKind::Wellhead => {
                // Upright cylinder r 0.5 m from the floor to 2 m above it.
                let r = 0.5;
                let (cx, cy) = (st.at[0], st.at[1]);
                let (ox, oy) = (o.x - cx, o.y - cy);
                let (qa, qb, qc) = (d.x * d.x + d.y * d.y, 2.0 * (ox * d.x + oy * d.y), ox * ox + oy * oy - r * r);
                let top = base - 2.0;
                let mut best: Option<Hit> = None;
                let disc = qb * qb - 4.0 * qa * qc;
                if qa > 1e-12 && disc >= 0.0 {
                    let s = (-qb - disc.sqrt()) / (2.0 * qa);
                    let z = o.z + d.z * s;
                    if s > 0.0 && z >= top && z <= base {
                        let n = Vector3::new(ox + d.x * s, oy + d.y * s, 0.0) / r;
                        let band = (z * 3.0).rem_euclid(1.0) < 0.15;
                        best = Some(Hit {
                            range_m: s,
                            normal: n,
                            albedo: if band { [0.75, 0.75, 0.72] } else { [0.45, 0.47, 0.50] },
                            object: Object::Structure,
                        });
                    }
                }
                // The cap.
                if d.z.abs() > 1e-9 {
                    let s = (top - o.z) / d.z;
                    let (px, py) = (ox + d.x * s, oy + d.y * s);
                    if s > 0.0 && px * px + py * py <= r * r && best.is_none_or(|b| s < b.range_m) {
                        best = Some(Hit {
                            range_m: s,
                            normal: Vector3::new(0.0, 0.0, -1.0),
                            albedo: [0.60, 0.20, 0.15],
                            object: Object::Structure,
                        });
                    }
                }
                best
            }
        }
    }
}

fn distance_to_segment(p: Vector2<f64>, s: &Segment) -> f64 {
    let ab = s.b - s.a;
    let t = ((p - s.a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
    (s.a + ab * t - p).norm()
}
