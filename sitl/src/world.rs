//! The seabed world: a height-mapped floor with multi-scale texture (sand ripples, gravel, rocks, patches of
//! growth), pipelines (cylinders with field joints, anodes and marine growth), structures (a manifold, a
//! wellhead), boulders with strong relief (a rock reef) and vertical quay walls (concrete blocks, fender piles,
//! growth, a rubble toe). Everything is a pure function of the world seed and the scenario's layout.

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
    /// Height of the seabed's large undulations, metres (above 0.5 m, or with boulders, the floor is ray-marched
    /// so that steep relief occludes correctly).
    pub relief_m: f64,
    /// Size of those undulations, metres.
    pub relief_scale_m: f64,
    /// Height of the sand ripples, metres (they shade the floor; the geometry is the relief).
    pub ripple_height_m: f64,
    /// Distance between ripple crests, metres.
    pub ripple_wavelength_m: f64,
    /// Gravel covers the floor where a slow noise field (0–1) exceeds this: higher, less gravel; 1, none.
    pub gravel_threshold: f64,
    /// Growth covers the floor where another noise field (0–1) exceeds this: higher, less growth; 1, none.
    pub growth_threshold: f64,
    /// Shell fragments and pebbles (2–4 cm, pale or dark) per m² of seabed (0: none).
    pub shells_per_m2: f64,
    /// Darkening of the ripple troughs by detritus, 0–1 (0: none).
    pub trough_detritus: f64,
    /// Boulders (irregular domes, part of the relief, with encrusting growth) per 100 m² of seabed.
    pub boulders_per_100m2: f64,
    /// Their radius, [smallest, largest], metres (their height is 0.45–0.85 of it).
    pub boulder_radius_m: [f64; 2],
    /// Vertical walls (harbour quays).
    pub walls: Vec<WallSpec>,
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
            relief_scale_m: 12.0,
            ripple_height_m: 0.006,
            ripple_wavelength_m: 0.35,
            gravel_threshold: 0.53,
            growth_threshold: 0.57,
            shells_per_m2: 0.0,
            trough_detritus: 0.0,
            boulders_per_100m2: 0.0,
            boulder_radius_m: [0.8, 2.0],
            walls: Vec::new(),
        }
    }
}

/// A vertical quay wall (`[[world.walls]]`): a plane from `from` to `to` ([north, east], metres) standing from below
/// the seabed up to `top_depth_m`, faced with concrete blocks laid in courses (mortar joints, stains, rust streaks,
/// drain holes, bolt plates, cracks, mussels, weed and barnacles, ladders every 23 m), with optional timber fender
/// piles and a toe of rubble along its foot. Its face (fenders and toe) is on the right of `from` → `to` seen from
/// above with north up (e.g. a wall from north to south has its face to the west).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSpec {
    /// One end [north, east], metres.
    pub from: [f64; 2],
    /// The other end, metres.
    pub to: [f64; 2],
    /// Depth of the wall's top, metres (negative: above the surface).
    #[serde(default = "default_wall_top")]
    pub top_depth_m: f64,
    /// Block size [length, height], metres.
    #[serde(default = "default_block")]
    pub block_m: [f64; 2],
    /// Distance between fender piles along the wall, metres (0: none). Each is 0.35 m square, 0.35 m proud.
    #[serde(default)]
    pub fender_spacing_m: f64,
    /// Rubble blocks along the foot, per metre of wall (within 2.5 m of the face).
    #[serde(default = "default_toe")]
    pub toe_rocks_per_m: f64,
}

fn default_wall_top() -> f64 {
    -1.5
}
fn default_block() -> [f64; 2] {
    [2.0, 0.8]
}
fn default_toe() -> f64 {
    1.2
}

impl WorldSpec {
    /// Checks the new-style keys; returns the offending key and why.
    pub fn validate(&self) -> Result<(), (&'static str, &'static str)> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let checks: [(&'static str, bool, &'static str); 11] = [
            ("world.shells_per_m2", (0.0..=50.0).contains(&self.shells_per_m2), "must be 0 ..= 50"),
            ("world.trough_detritus", (0.0..=1.0).contains(&self.trough_detritus), "must be 0 ..= 1"),
            ("world.relief_m", self.relief_m.is_finite() && (0.0..=5.0).contains(&self.relief_m), "must be 0 ..= 5 m"),
            ("world.relief_scale_m", positive(self.relief_scale_m), "must be > 0"),
            ("world.ripple_height_m", (0.0..=0.2).contains(&self.ripple_height_m), "must be 0 ..= 0.2 m"),
            ("world.ripple_wavelength_m", positive(self.ripple_wavelength_m), "must be > 0"),
            ("world.gravel_threshold", (0.0..=1.0).contains(&self.gravel_threshold), "must be 0 ..= 1"),
            ("world.growth_threshold", (0.0..=1.0).contains(&self.growth_threshold), "must be 0 ..= 1"),
            ("world.rocks_per_100m2", (0.0..=100.0).contains(&self.rocks_per_100m2), "must be 0 ..= 100"),
            ("world.boulders_per_100m2", (0.0..=20.0).contains(&self.boulders_per_100m2), "must be 0 ..= 20"),
            (
                "world.boulder_radius_m",
                self.boulder_radius_m[0] >= 0.3
                    && self.boulder_radius_m[0] <= self.boulder_radius_m[1]
                    && self.boulder_radius_m[1] <= 4.0,
                "must be [min, max] with 0.3 <= min <= max <= 4 m",
            ),
        ];
        for (key, ok, why) in checks {
            if !ok {
                return Err((key, why));
            }
        }
        for w in &self.walls {
            let len = (Vector2::from(w.to) - Vector2::from(w.from)).norm();
            if !(len.is_finite() && len >= 1.0) {
                return Err(("world.walls", "each wall must be at least 1 m long"));
            }
            if !(positive(w.block_m[0]) && positive(w.block_m[1])) {
                return Err(("world.walls.block_m", "block sizes must be > 0"));
            }
            if !(w.fender_spacing_m == 0.0 || w.fender_spacing_m >= 1.0) {
                return Err(("world.walls.fender_spacing_m", "must be 0 (none) or ≥ 1 m"));
            }
            if !(0.0..=10.0).contains(&w.toe_rocks_per_m) || !w.top_depth_m.is_finite() {
                return Err(("world.walls", "toe_rocks_per_m must be 0 ..= 10 and top_depth_m finite"));
            }
        }
        Ok(())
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
    /// A quay wall or its fenders.
    Wall,
}

struct Segment {
    a: Vector2<f64>,
    b: Vector2<f64>,
    /// Distance along the pipeline at `a`, metres.
    start_m: f64,
}

struct Rock {
    centre: Vector2<f64>,
    /// Depth of the floor it sits on, metres.
    base: f64,
    radius: f64,
    height: f64,
    shade: f64,
}

struct Wall {
    a: Vector2<f64>,
    /// Unit vector along the wall, from `from` to `to`.
    u: Vector2<f64>,
    /// Unit normal of the face (toward the water).
    n: Vector2<f64>,
    length: f64,
    top: f64,
    bottom: f64,
    block: [f64; 2],
    toe_per_m: f64,
    /// Positions of the fender piles along the wall, metres.
    fenders: Vec<f64>,
    seed: u64,
}

/// A strong relief, ray-marched: its depth range and bounds on its slope.
struct March {
    min_depth: f64,
    max_depth: f64,
    /// Per tile of `TILE` × `TILE` grid cells: the largest rate of change of the floor's depth along any
    /// horizontal direction anywhere in the tile and the eight around it.
    lipschitz: Vec<f32>,
    /// Per tile: the shallowest depth of the floor in the tile and the eight around it.
    shallowest: Vec<f32>,
    tiles: (usize, usize),
    /// Rock cover (boulders) on the relief's grid, 0–1.
    cover: Vec<f32>,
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
        self.sample_of(&self.depth, x, y)
    }

    /// Bilinear sample of a field on this grid.
    fn sample_of(&self, field: &[f32], x: f64, y: f64) -> f64 {
        let gx = ((x - self.origin.x) / self.step_m).clamp(0.0, (self.nx - 2) as f64);
        let gy = ((y - self.origin.y) / self.step_m).clamp(0.0, (self.ny - 2) as f64);
        // gx, gy ≥ 0 here, so truncation is the floor (and cheaper than `floor`, a libm call on baseline x86-64).
        let (ix, iy) = (gx as usize, gy as usize);
        let (fx, fy) = (gx - ix as f64, gy - iy as f64);
        let at = |i: usize, j: usize| field[j * self.nx + i] as f64;
        let top = at(ix, iy) * (1.0 - fx) + at(ix + 1, iy) * fx;
        let bottom = at(ix, iy + 1) * (1.0 - fx) + at(ix + 1, iy + 1) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

/// The world, ready for ray queries.
pub struct World {
    relief: Relief,
    march: Option<March>,
    walls: Vec<Wall>,
    ripple_k: f64,
    ripple_height: f64,
    gravel_threshold: f64,
    growth_threshold: f64,
    shells_per_cell: f64,
    trough_detritus: f64,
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
/// Shells are placed one at most per cell of this size, metres.
const SHELL_CELL_M: f64 = 0.25;
/// Ray-marching tiles, in relief grid cells (2 m).
const TILE: usize = 8;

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
    let (xi, yi) = (fast_floor(x), fast_floor(y));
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

/// `x.floor()` for |x| < 2⁶³ without a libm call (the results are the same).
#[inline]
fn fast_floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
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
                let large = (fbm(spec.seed, x, y, spec.relief_scale_m, 3) - 0.5) * 2.0 * spec.relief_m;
                depth.push((seabed_depth_m + large) as f32);
            }
        }
        let mut relief = Relief { origin, step_m, nx, ny, depth };
        let march =
            (spec.relief_m > 0.5 || spec.boulders_per_100m2 > 0.0).then(|| add_boulders(spec, &mut relief, area));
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
                    let base = if march.is_some() { relief.sample(centre.x, centre.y) } else { seabed_depth_m };
                    rocks.push(Rock {
                        centre,
                        base,
                        radius,
                        height: radius * (0.4 + 0.4 * hash(spec.seed ^ 0xE9, gx, gy + k)),
                        shade: 0.35 + 0.3 * hash(spec.seed ^ 0xF1, gx - k, gy),
                    });
                    register_rock(&mut rock_grid, (gx0, gy0), size, centre, rocks.len() - 1);
                }
            }
        }
        let walls: Vec<Wall> = spec
            .walls
            .iter()
            .enumerate()
            .map(|(k, w)| make_wall(spec.seed, w, k, seabed_depth_m, spec.relief_m))
            .collect();
        for w in &walls {
            for rock in toe_rocks(w, &relief, march.is_some(), seabed_depth_m) {
                let centre = rock.centre;
                rocks.push(rock);
                register_rock(&mut rock_grid, (gx0, gy0), size, centre, rocks.len() - 1);
            }
        }
        Self {
            relief,
            march,
            walls,
            ripple_k: std::f64::consts::TAU / spec.ripple_wavelength_m,
            ripple_height: spec.ripple_height_m,
            gravel_threshold: spec.gravel_threshold,
            growth_threshold: spec.growth_threshold,
            shells_per_cell: spec.shells_per_m2 * SHELL_CELL_M * SHELL_CELL_M,
            trough_detritus: spec.trough_detritus,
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
        let k = self.ripple_k;
        let phase = k * x + 1.3 * (y / 3.1).sin() + 0.7 * (y / 1.7 + x / 5.0).sin();
        let amplitude = self.ripple_height * (1.0 + 0.8 * (y / 2.3).sin() * (x / 3.7 + 0.5).sin());
        (amplitude * phase.sin(), amplitude * k * phase.cos())
    }

    fn seabed_normal(&self, x: f64, y: f64) -> Vector3<f64> {
        let e = self.relief.step_m;
        if let Some(m) = &self.march {
            // Central differences (the relief is steep); no ripples on rock.
            let cover = self.relief.sample_of(&m.cover, x, y);
            let dzdx = (self.relief.sample(x + e, y) - self.relief.sample(x - e, y)) / (2.0 * e)
                + self.ripple(x, y).1 * (1.0 - cover);
            let dzdy = (self.relief.sample(x, y + e) - self.relief.sample(x, y - e)) / (2.0 * e);
            let (bx, by) = if cover > 0.0 {
                // Rough rock: a few centimetres of bumps at a 0.3 m scale.
                let bump = |x: f64, y: f64| 0.12 * fbm(self.seed ^ 0x1BB, x, y, 0.4, 3);
                let (b, h) = (bump(x, y), 0.04);
                (cover * (bump(x + h, y) - b) / h, cover * (bump(x, y + h) - b) / h)
            } else {
                (0.0, 0.0)
            };
            return Vector3::new(dzdx + bx, dzdy + by, -1.0).normalize();
        }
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
        if patch > self.gravel_threshold {
            let speckle = value_noise(self.seed ^ 0x33, x * 14.0, y * 14.0);
            let k = ((patch - self.gravel_threshold) * 6.0).min(1.0);
            let g = 0.35 + 0.5 * speckle;
            c = [c[0] * (1.0 - k) + g * k, c[1] * (1.0 - k) + g * 0.95 * k, c[2] * (1.0 - k) + g * 0.85 * k];
        }
        // Growth: greenish-brown patches.
        let growth = fbm(self.seed ^ 0x44, x, y, 7.0, 3);
        if growth > self.growth_threshold {
            let k = ((growth - self.growth_threshold) * 5.0).min(0.85);
            c = [c[0] * (1.0 - k) + 0.25 * k, c[1] * (1.0 - k) + 0.42 * k, c[2] * (1.0 - k) + 0.18 * k];
        }
        if self.trough_detritus > 0.0 {
            // Detritus gathers in the ripples' troughs, in patches.
            let phase = self.ripple_k * x + 1.3 * (y / 3.1).sin() + 0.7 * (y / 1.7 + x / 5.0).sin();
            let trough = ((phase.sin() - 0.3) / 0.7).clamp(0.0, 1.0);
            let patch = fbm(self.seed ^ 0x2C2, x, y, 3.0, 2);
            let dark = self.trough_detritus * trough * (0.4 + patch);
            c = [c[0] * (1.0 - 0.55 * dark), c[1] * (1.0 - 0.5 * dark), c[2] * (1.0 - 0.45 * dark)];
        }
        if self.shells_per_cell > 0.0 {
            let (i, j) = (fast_floor(x / SHELL_CELL_M) as i64, fast_floor(y / SHELL_CELL_M) as i64);
            if hash(self.seed ^ 0x3D3, i, j) < self.shells_per_cell {
                let r = 0.01 + 0.012 * hash(self.seed ^ 0x4E4, i, j);
                let span = SHELL_CELL_M - 2.0 * r;
                let cx = i as f64 * SHELL_CELL_M + r + span * hash(self.seed ^ 0x5F5, i, j);
                let cy = j as f64 * SHELL_CELL_M + r + span * hash(self.seed ^ 0x606, i, j);
                let (dx, dy) = (x - cx, (y - cy) * 1.6);
                if dx * dx + dy * dy < r * r {
                    let pale = hash(self.seed ^ 0x717, i, j) < 0.6;
                    c = if pale { [0.95, 0.92, 0.84] } else { [0.14, 0.12, 0.11] };
                }
            }
        }
        c
    }

    /// The first surface along the ray `origin + s·dir` (NED, `dir` unit) within `max_range_m`.
    pub fn trace(&self, origin: Vector3<f64>, dir: Vector3<f64>, max_range_m: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let consider = |best: &mut Option<Hit>, h: Option<Hit>| {
            if let Some(h) = h {
                if h.range_m > 1e-6 && h.range_m < best.map_or(max_range_m, |b| b.range_m) {
                    *best = Some(h);
                }
            }
        };
        for s in &self.segments {
            consider(&mut best, self.hit_pipe(origin, dir, s));
        }
        for st in &self.structures {
            consider(&mut best, self.hit_structure(origin, dir, st));
        }
        for w in &self.walls {
            consider(&mut best, self.hit_wall(origin, dir, w));
        }
        // The floor last: it is not shaded when something nearer was hit already.
        let nearer_than = best.map_or(f64::INFINITY, |b| b.range_m);
        consider(&mut best, self.hit_seabed(origin, dir, max_range_m, nearer_than));
        best
    }

    /// The floor (or a rock on it) along a ray; a floor hit at `nearer_than` or beyond is not shaded (`None`).
    fn hit_seabed(&self, o: Vector3<f64>, d: Vector3<f64>, max_range: f64, nearer_than: f64) -> Option<Hit> {
        if let Some(m) = &self.march {
            return self.hit_relief(m, o, d, max_range, nearer_than);
        }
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
        if s >= nearer_than {
            return None;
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
            let base = r.base;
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

    /// A strong relief, ray-marched: steps bounded by the floor's slope (so no ridge is stepped over), then
    /// bisection to the surface.
    fn hit_relief(&self, m: &March, o: Vector3<f64>, d: Vector3<f64>, max_range: f64, nearer_than: f64) -> Option<Hit> {
        if o.z >= m.max_depth || (d.z <= 1e-6 && o.z < m.min_depth) {
            return None;
        }
        let gap = |s: f64| {
            let p = o + d * s;
            self.relief.sample(p.x, p.y) - p.z
        };
        let dh = d.xy().norm();
        let tile_m = TILE as f64 * self.relief.step_m;
        // A step shorter than a tile (horizontally) stays within the tile's neighbourhood, whose slope bound holds.
        let longest = if dh > 1e-9 { 0.999 * tile_m / dh } else { f64::INFINITY };
        let inv_tile = 1.0 / tile_m;
        // From the tile under the ray at range s: the shortest step that may reach the floor.
        let safe_step = |s: f64, g: f64| {
            let p = o + d * s;
            // Truncation of a value clamped at 0 is its floor.
            let tx = ((p.x - self.relief.origin.x) * inv_tile).clamp(0.0, (m.tiles.0 - 1) as f64) as usize;
            let ty = ((p.y - self.relief.origin.y) * inv_tile).clamp(0.0, (m.tiles.1 - 1) as f64) as usize;
            let t = ty * m.tiles.0 + tx;
            // The gap (floor depth − ray depth) closes by at most this much per metre along the ray...
            let closing = (m.lipschitz[t] as f64 * dh + d.z).max(1e-3);
            // ...and the ray cannot meet a floor deeper than the neighbourhood's shallowest point above it.
            let top = m.shallowest[t] as f64;
            let free = if p.z >= top {
                0.0
            } else if d.z > 1e-9 {
                (top - p.z) / d.z
            } else {
                f64::INFINITY
            };
            (g / closing).max(free).min(longest)
        };
        let mut s = if o.z < m.min_depth { (m.min_depth - o.z) / d.z } else { 0.0 };
        let mut g = gap(s);
        if g < 0.0 {
            return None; // the eye is inside the floor
        }
        let mut found = false;
        for _ in 0..400 {
            if s > max_range {
                return None;
            }
            if g < 1e-3 {
                found = true;
                break;
            }
            // At least a third of a grid cell (a bilinear floor has no narrower feature) and 0.8 % of the range.
            let next = s + safe_step(s, g).max(0.08 + 0.008 * s);
            let g_next = gap(next);
            if g_next < 0.0 {
                // Crossed the floor: regula falsi (Illinois) between the last point above and the first below.
                let (mut lo, mut g_lo, mut hi, mut g_hi) = (s, g, next, g_next);
                let mut side = 0;
                for _ in 0..4 {
                    let mid = (lo * -g_hi + hi * g_lo) / (g_lo - g_hi);
                    let g_mid = gap(mid);
                    if g_mid > 0.0 {
                        (lo, g_lo) = (mid, g_mid);
                        if side == 1 {
                            g_hi *= 0.5;
                        }
                        side = 1;
                    } else {
                        (hi, g_hi) = (mid, g_mid);
                        if side == -1 {
                            g_lo *= 0.5;
                        }
                        side = -1;
                    }
                    if g_mid.abs() < 2e-3 {
                        break;
                    }
                }
                s = if g_lo < -g_hi { lo } else { hi };
                found = true;
                break;
            }
            s = next;
            g = g_next;
            let z = o.z + d.z * s;
            if (d.z <= 0.0 && z < m.min_depth) || z > m.max_depth {
                return None;
            }
        }
        if !found || s > max_range {
            return None;
        }
        if let Some(hit) = self.hit_rock(o, d, s) {
            return Some(hit);
        }
        if s >= nearer_than {
            return None;
        }
        let p = o + d * s;
        let cover = self.relief.sample_of(&m.cover, p.x, p.y);
        let sand = self.seabed_albedo(p.x, p.y);
        let albedo = if cover > 0.0 {
            let rock = self.boulder_albedo(p);
            [0, 1, 2].map(|k| sand[k] * (1.0 - cover) + rock[k] * cover)
        } else {
            sand
        };
        Some(Hit { range_m: s, normal: self.seabed_normal(p.x, p.y), albedo, object: Object::Seabed })
    }

    /// Boulder surfaces: mottled grey-brown rock, dark crevices, encrusting growth (coralline pink, orange sponge,
    /// green weed) and sea urchins.
    fn boulder_albedo(&self, p: Vector3<f64>) -> [f64; 3] {
        let (x, y) = (p.x + 0.7 * p.z, p.y - 0.4 * p.z);
        let grain = 0.75 + 0.5 * value_noise(self.seed ^ 0x144, x * 9.0, y * 9.0);
        let tone = (0.12 + 0.3 * fbm(self.seed ^ 0x155, x, y, 0.7, 3)) * grain;
        let mut c = [tone, tone * 0.96, tone * 0.9];
        // Cracks: a network of thin dark lines where a noise field crosses its middle.
        let crack = (fbm(self.seed ^ 0x166, x, y, 0.6, 3) - 0.5).abs();
        if crack < 0.02 {
            c = c.map(|v| v * (0.2 + 10.0 * crack));
        }
        let patch = fbm(self.seed ^ 0x177, x, y, 1.0, 3);
        if patch > 0.52 {
            let kind = hash(self.seed ^ 0x188, fast_floor(x / 1.3) as i64, fast_floor(y / 1.3) as i64);
            let tint = if kind < 0.4 {
                [0.72, 0.36, 0.45]
            } else if kind < 0.65 {
                [0.85, 0.45, 0.12]
            } else {
                [0.25, 0.42, 0.14]
            };
            let k = ((patch - 0.52) * 5.0).min(0.9);
            let grain = 0.6 + 0.8 * value_noise(self.seed ^ 0x199, x * 12.0, y * 12.0);
            c = [0, 1, 2].map(|i| c[i] * (1.0 - k) + tint[i] * grain * k);
        }
        if value_noise(self.seed ^ 0x1AA, x * 14.0, y * 14.0) > 0.93 {
            c = [0.05, 0.03, 0.06]; // an urchin
        }
        c
    }

    /// A quay wall: its face plane and its fender piles.
    fn hit_wall(&self, o: Vector3<f64>, d: Vector3<f64>, w: &Wall) -> Option<Hit> {
        let rel = Vector2::new(o.x - w.a.x, o.y - w.a.y);
        let (lo_u, lo_n) = (rel.dot(&w.u), rel.dot(&w.n));
        let (ld_u, ld_n) = (d.x * w.u.x + d.y * w.u.y, d.x * w.n.x + d.y * w.n.y);
        let mut best: Option<Hit> = None;
        if ld_n.abs() > 1e-9 {
            let s = -lo_n / ld_n;
            let (t, z) = (lo_u + ld_u * s, o.z + d.z * s);
            if s > 0.0 && (0.0..=w.length).contains(&t) && z >= w.top && z <= w.bottom {
                let side = if ld_n < 0.0 { 1.0 } else { -1.0 };
                best = Some(Hit {
                    range_m: s,
                    normal: Vector3::new(w.n.x * side, w.n.y * side, 0.0),
                    albedo: wall_albedo(w, t, z),
                    object: Object::Wall,
                });
            }
        }
        // Fender piles: 0.35 m square, standing proud of the face from the top to the foot.
        let (half, proud) = (0.175, 0.35);
        for &f in &w.fenders {
            let lo = Vector3::new(lo_u - f, lo_n - proud / 2.0, o.z - (w.top + w.bottom) / 2.0);
            let ld = Vector3::new(ld_u, ld_n, d.z);
            let size = Vector3::new(half, proud / 2.0, (w.bottom - w.top) / 2.0);
            let Some((s, axis, sign)) = ray_box(lo, ld, size) else {
                continue;
            };
            if best.is_some_and(|b| b.range_m <= s) {
                continue;
            }
            let q = lo + ld * s;
            let normal2 = match axis {
                0 => w.u * sign,
                _ => w.n * sign,
            };
            let normal = if axis == 2 { Vector3::new(0.0, 0.0, sign) } else { Vector3::new(normal2.x, normal2.y, 0.0) };
            let across = if axis == 0 { q.y } else { q.x };
            best = Some(Hit {
                range_m: s,
                normal,
                albedo: fender_albedo(w, f, across, o.z + d.z * s),
                object: Object::Wall,
            });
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
                let (t0, axis, sign) = ray_box(lo, ld, Vector3::new(1.5, 1.0, 0.75))?;
                let mut n_local = Vector3::zeros();
                n_local[axis] = sign;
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

/// Registers a rock in its 4 m cell and the eight around it.
fn register_rock(grid: &mut [Vec<usize>], origin: (i64, i64), size: (i64, i64), centre: Vector2<f64>, id: usize) {
    let (cx, cy) = ((centre.x / ROCK_CELL_M).floor() as i64, (centre.y / ROCK_CELL_M).floor() as i64);
    for dx in -1..=1 {
        for dy in -1..=1 {
            let (i, j) = (cx + dx - origin.0, cy + dy - origin.1);
            if (0..size.0).contains(&i) && (0..size.1).contains(&j) {
                grid[(j * size.0 + i) as usize].push(id);
            }
        }
    }
}

/// Bakes the boulders into the relief (irregular, lumpy domes on a jittered 5 m grid) and measures the result for
/// ray marching.
fn add_boulders(spec: &WorldSpec, relief: &mut Relief, area: [[f64; 2]; 2]) -> March {
    const CELL: f64 = 5.0;
    let mut cover = vec![0f32; relief.depth.len()];
    let bare = relief.depth.clone();
    let per_cell = spec.boulders_per_100m2 * CELL * CELL / 100.0;
    let [r0, r1] = spec.boulder_radius_m;
    let cells = |lo: f64, hi: f64| (lo / CELL).floor() as i64 - 1..(hi / CELL).ceil() as i64 + 1;
    for gx in cells(area[0][0], area[1][0]) {
        for gy in cells(area[0][1], area[1][1]) {
            let n = (per_cell + hash(spec.seed ^ 0x1A1, gx, gy)).floor() as i64;
            for k in 0..n {
                let centre = Vector2::new(
                    (gx as f64 + hash(spec.seed ^ 0x2B2, gx * 31 + k, gy)) * CELL,
                    (gy as f64 + hash(spec.seed ^ 0x3C3, gx, gy * 31 + k)) * CELL,
                );
                let radius = r0 + (r1 - r0) * hash(spec.seed ^ 0x4D4, gx + k, gy - k).powf(1.5);
                let height = radius * (0.45 + 0.4 * hash(spec.seed ^ 0x5E5, gx - k, gy + k));
                let shape = spec.seed
                    ^ ((gx as u64).wrapping_mul(0x9E37_79B9) ^ (gy as u64).wrapping_mul(0x85EB_CA6B))
                        .wrapping_add(k as u64);
                let reach = radius * 1.3;
                let i0 = (((centre.x - reach - relief.origin.x) / relief.step_m).floor().max(0.0)) as usize;
                let i1 =
                    (((centre.x + reach - relief.origin.x) / relief.step_m).ceil().max(0.0) as usize).min(relief.nx);
                let j0 = (((centre.y - reach - relief.origin.y) / relief.step_m).floor().max(0.0)) as usize;
                let j1 =
                    (((centre.y + reach - relief.origin.y) / relief.step_m).ceil().max(0.0) as usize).min(relief.ny);
                for j in j0..j1 {
                    for i in i0..i1 {
                        let x = relief.origin.x + i as f64 * relief.step_m;
                        let y = relief.origin.y + j as f64 * relief.step_m;
                        let (dx, dy) = (x - centre.x, y - centre.y);
                        let dist = dx.hypot(dy);
                        if dist >= reach {
                            continue;
                        }
                        // An irregular outline: the radius varies smoothly around the boulder.
                        let (sa, ca) = if dist > 1e-9 { (dy / dist, dx / dist) } else { (0.0, 1.0) };
                        let rr = radius * (0.75 + 0.5 * value_noise(shape, 1.4 * ca + 7.0, 1.4 * sa + 7.0));
                        let r = dist / rr;
                        if r >= 1.0 {
                            continue;
                        }
                        let lumps = 0.8 + 0.4 * fbm(shape ^ 0x77, x, y, 0.9, 2);
                        let h = height * (1.0 - r * r).powf(0.6) * lumps;
                        let at = j * relief.nx + i;
                        relief.depth[at] = relief.depth[at].min((bare[at] as f64 - h) as f32);
                        cover[at] = cover[at].max((h / 0.12).min(1.0) as f32);
                    }
                }
            }
        }
    }
    let tiles = (relief.nx.div_ceil(TILE), relief.ny.div_ceil(TILE));
    let mut steepest = vec![0f64; tiles.0 * tiles.1];
    let mut tile_top = vec![f64::INFINITY; tiles.0 * tiles.1];
    let (mut min_depth, mut max_depth) = (f64::INFINITY, f64::NEG_INFINITY);
    for j in 0..relief.ny {
        for i in 0..relief.nx {
            let v = relief.depth[j * relief.nx + i] as f64;
            min_depth = min_depth.min(v);
            max_depth = max_depth.max(v);
            // The cell (i, j)–(i+1, j+1): its edges' largest difference, charged to the tile holding it.
            let at = |i: usize, j: usize| relief.depth[j.min(relief.ny - 1) * relief.nx + i.min(relief.nx - 1)] as f64;
            let edge = (at(i + 1, j) - v)
                .abs()
                .max((at(i, j + 1) - v).abs())
                .max((at(i + 1, j + 1) - at(i + 1, j)).abs())
                .max((at(i + 1, j + 1) - at(i, j + 1)).abs());
            let t = (j / TILE) * tiles.0 + i / TILE;
            steepest[t] = steepest[t].max(edge);
            // The cell's floor lies between its corners; the tile's shallowest point is its shallowest corner.
            let shallow = v.min(at(i + 1, j)).min(at(i, j + 1)).min(at(i + 1, j + 1));
            tile_top[t] = tile_top[t].min(shallow);
        }
    }
    // A bilinear patch's slope along any direction is at most √2 times its largest edge slope; a tile's bound is the
    // largest over it and its neighbours (a point's clamped sample outside the grid repeats the edge: no steeper).
    let mut lipschitz = vec![0f32; tiles.0 * tiles.1];
    let mut shallowest = vec![0f32; tiles.0 * tiles.1];
    for ty in 0..tiles.1 {
        for tx in 0..tiles.0 {
            let (mut worst, mut top) = (0.0f64, f64::INFINITY);
            for ny in ty.saturating_sub(1)..(ty + 2).min(tiles.1) {
                for nx in tx.saturating_sub(1)..(tx + 2).min(tiles.0) {
                    worst = worst.max(steepest[ny * tiles.0 + nx]);
                    top = top.min(tile_top[ny * tiles.0 + nx]);
                }
            }
            lipschitz[ty * tiles.0 + tx] = (std::f64::consts::SQRT_2 * worst / relief.step_m * 1.02 + 1e-3) as f32;
            shallowest[ty * tiles.0 + tx] = (top - 1e-3) as f32;
        }
    }
    March { min_depth: min_depth - 1e-3, max_depth: max_depth + 1e-3, lipschitz, shallowest, tiles, cover }
}

fn make_wall(seed: u64, w: &WallSpec, k: usize, seabed_depth_m: f64, relief_m: f64) -> Wall {
    let a = Vector2::from(w.from);
    let along = Vector2::from(w.to) - a;
    let length = along.norm();
    let u = along / length;
    let fenders = if w.fender_spacing_m > 0.0 {
        let n = (length / w.fender_spacing_m).floor() as usize;
        let first = (length - (n.saturating_sub(1)) as f64 * w.fender_spacing_m) / 2.0;
        (0..n).map(|i| first + i as f64 * w.fender_spacing_m).collect()
    } else {
        Vec::new()
    };
    Wall {
        a,
        u,
        n: Vector2::new(-u.y, u.x),
        length,
        top: w.top_depth_m,
        bottom: seabed_depth_m + relief_m + 2.0,
        block: w.block_m,
        toe_per_m: w.toe_rocks_per_m,
        fenders,
        seed: seed ^ ((k as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D)),
    }
}

/// Rubble along a wall's foot, densest against the face.
fn toe_rocks(w: &Wall, relief: &Relief, march: bool, seabed_depth_m: f64) -> Vec<Rock> {
    let count = (w.length * w.toe_per_m).round() as i64;
    (0..count)
        .map(|k| {
            let t = (k as f64 + hash(w.seed ^ 0x5A, k, 0)) / w.toe_per_m;
            let off = 0.1 + 2.4 * hash(w.seed ^ 0x6B, k, 1).powf(1.5);
            let centre = w.a + w.u * t + w.n * off;
            let radius = 0.2 + 0.5 * hash(w.seed ^ 0x7C, k, 2).powi(2);
            Rock {
                centre,
                base: if march { relief.sample(centre.x, centre.y) } else { seabed_depth_m },
                radius,
                height: radius * (0.5 + 0.4 * hash(w.seed ^ 0x8D, k, 3)),
                shade: 0.3 + 0.35 * hash(w.seed ^ 0x9E, k, 4),
            }
        })
        .collect()
}

/// The first entry of a ray into an axis-aligned box centred on the origin with half-sizes `half`: the range, the
/// axis of the face hit and the sign of its outward normal.
fn ray_box(o: Vector3<f64>, d: Vector3<f64>, half: Vector3<f64>) -> Option<(f64, usize, f64)> {
    let (mut t0, mut t1, mut axis) = (0.0f64, f64::INFINITY, usize::MAX);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k].abs() > half[k] {
                return None;
            }
            continue;
        }
        let (mut a, mut b) = ((-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]);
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
    (axis != usize::MAX).then(|| (t0, axis, -d[axis].signum()))
}

/// The face of a quay wall at distance `t` along it and depth `z`: concrete blocks in courses, each its own.
fn wall_albedo(w: &Wall, t: f64, z: f64) -> [f64; 3] {
    let [bl, bh] = w.block;
    let course = (z / bh).floor();
    let ci = course as i64;
    let ut = t + if ci.rem_euclid(2) == 1 { bl / 2.0 } else { 0.0 };
    let block = (ut / bl).floor();
    let bi = block as i64;
    let (fu, fv) = (ut - block * bl, z - course * bh);
    let edge = fu.min(bl - fu).min(fv).min(bh - fv);
    let h = |salt: u64| hash(w.seed ^ salt, bi, ci);
    // Ladders every 23 m: two rails and rungs, rusty steel.
    let ladder = (t - 11.5).rem_euclid(23.0) - 11.5;
    let rust = [0.42, 0.22, 0.10];
    if ladder.abs() < 0.27 && ((ladder.abs() - 0.22).abs() < 0.025 || (z.rem_euclid(0.3) < 0.03)) {
        return rust.map(|v| v * (0.8 + 0.4 * value_noise(w.seed ^ 0x0F, t * 30.0, z * 30.0)));
    }
    if edge < 0.03 {
        return [0.07, 0.07, 0.065]; // the open joint between blocks
    }
    let tone = 0.36 + 0.30 * h(0x01);
    let warm = 0.94 + 0.12 * h(0x02);
    let weather =
        (0.65 + 0.7 * fbm(w.seed ^ 0x04, t, z, 1.8, 3)) * (0.85 + 0.3 * value_noise(w.seed ^ 0x03, t * 18.0, z * 18.0));
    let chamfer = if edge < 0.06 { 0.75 } else { 1.0 };
    let mut c = [tone * warm, tone, tone * (2.0 - warm) * 0.96].map(|v| v * weather * chamfer);
    // Rust streaks running down from the fixings.
    let streak = value_noise(w.seed ^ 0x05, t * 3.0, z * 0.12);
    if streak > 0.74 {
        let k = ((streak - 0.74) * 3.0).min(0.6);
        c = [0, 1, 2].map(|i| c[i] * (1.0 - k) + rust[i] * k);
    }
    // Something of each block's own.
    let (cu, cv) = (fu - bl / 2.0, fv - bh / 2.0);
    let feature = h(0x06);
    if feature < 0.08 {
        let r = cu.hypot(cv);
        if r < 0.11 {
            return [0.02, 0.02, 0.02]; // a drain hole
        } else if r < 0.16 {
            c = [0, 1, 2].map(|i| 0.5 * c[i] + 0.5 * rust[i]);
        }
    } else if feature < 0.15 {
        if cu.abs() < 0.3 && cv.abs() < 0.2 {
            let bolt = (cu.abs() - 0.24).abs() < 0.03 && (cv.abs() - 0.14).abs() < 0.03;
            c = if bolt { [0.75, 0.72, 0.65] } else { [0.25, 0.17, 0.12] }; // a steel plate and its bolts
        }
    } else if feature < 0.24 {
        let slope = 0.6 * (h(0x07) - 0.5);
        let wobble = 0.02 * (fu * 9.0 + bi as f64).sin();
        if (cv - slope * cu - wobble).abs() < 0.012 && cu.abs() < bl * 0.4 {
            c = c.map(|v| v * 0.3); // a crack
        }
    } else if feature < 0.28 && cu.abs() < 0.35 && cv.abs() < 0.08 {
        c = [0.80, 0.68, 0.15]; // a painted mark
    }
    // Growth: mussel beds (more of them toward the foot), weed, barnacles.
    let deep = ((z - w.top) / (w.bottom - w.top)).clamp(0.0, 1.0);
    let mussels = fbm(w.seed ^ 0x08, t, z, 1.4, 3) + 0.12 * deep;
    if mussels > 0.62 {
        let k = ((mussels - 0.62) * 6.0).min(1.0);
        let shell = 0.6 + 0.8 * value_noise(w.seed ^ 0x09, t * 14.0, z * 14.0);
        let m = [0.05, 0.06, 0.09].map(|v| v * shell);
        c = [0, 1, 2].map(|i| c[i] * (1.0 - k) + m[i] * k);
    }
    let weed = fbm(w.seed ^ 0x0A, t * 0.8, z, 2.2, 2);
    if weed > 0.62 {
        let k = ((weed - 0.62) * 4.0).min(0.8);
        c = [0, 1, 2].map(|i| c[i] * (1.0 - k) + [0.22, 0.33, 0.10][i] * k);
    }
    // Barnacles: pale discs of 1–2.5 cm, one at most per 8 cm cell, in patches.
    let (bi, bj) = (fast_floor(t / 0.08) as i64, fast_floor(z / 0.08) as i64);
    let crowd = fbm(w.seed ^ 0x0C, t, z, 0.8, 2);
    if hash(w.seed ^ 0x0B, bi, bj) < (crowd - 0.45).max(0.0) * 1.5 {
        let r = 0.01 + 0.015 * hash(w.seed ^ 0x0D, bi, bj);
        let span = 0.08 - 2.0 * r;
        let cu = bi as f64 * 0.08 + r + span * hash(w.seed ^ 0x0E, bi, bj);
        let cv = bj as f64 * 0.08 + r + span * hash(w.seed ^ 0x10, bi, bj);
        let d = (t - cu).hypot(z - cv);
        if d < r {
            c = if d < 0.35 * r { [0.25, 0.24, 0.22] } else { [0.85, 0.83, 0.77] };
        }
    }
    c
}

/// A timber fender pile: dark, grained, with mussel clumps.
fn fender_albedo(w: &Wall, at: f64, across: f64, z: f64) -> [f64; 3] {
    let seed = w.seed ^ at.to_bits();
    let grain = 0.7 + 0.6 * value_noise(seed, across * 25.0, z * 0.8);
    let mut c = [0.24, 0.17, 0.11].map(|v| v * grain);
    let clump = fbm(seed ^ 0x1, across * 3.0, z, 0.7, 2);
    if clump > 0.58 {
        c = [0.05, 0.06, 0.08].map(|v| v * (0.6 + 0.8 * value_noise(seed ^ 0x2, across * 16.0, z * 16.0)));
    }
    if z.rem_euclid(2.5) < 0.06 {
        c = [0.35, 0.20, 0.10]; // a steel band
    }
    c
}

fn distance_to_segment(p: Vector2<f64>, s: &Segment) -> f64 {
    let ab = s.b - s.a;
    let t = ((p - s.a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
    (s.a + ab * t - p).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quay() -> World {
        let spec = WorldSpec {
            walls: vec![WallSpec {
                from: [30.0, 3.5],
                to: [-10.0, 3.5],
                top_depth_m: -1.5,
                block_m: [2.0, 0.8],
                fender_spacing_m: 9.0,
                toe_rocks_per_m: 0.0,
            }],
            ..WorldSpec::default()
        };
        World::new(&spec, 9.0, [[-20.0, -20.0], [40.0, 20.0]])
    }

    #[test]
    fn a_ray_toward_the_wall_hits_its_face_at_the_stand_off() {
        let world = quay();
        // From 3.5 m off the face (east 0), level, toward the wall (east), between two fenders.
        let fenders = &world.walls[0].fenders;
        let north = 30.0 - (fenders[0] + fenders[1]) / 2.0;
        let hit = world.trace(Vector3::new(north, 0.0, 5.0), Vector3::new(0.0, 1.0, 0.0), 30.0).unwrap();
        assert_eq!(hit.object, Object::Wall);
        assert!((hit.range_m - 3.5).abs() < 1e-9, "range {}", hit.range_m);
        assert!((hit.normal - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-9, "the face looks west: {:?}", hit.normal);
        // Slanting down, it still meets the wall above the floor (9 m), farther along the ray.
        let d = Vector3::new(0.0, 1.0, 0.5).normalize();
        let hit = world.trace(Vector3::new(north, 0.0, 5.0), d, 30.0).unwrap();
        assert_eq!(hit.object, Object::Wall);
        assert!((hit.range_m * d.y - 3.5).abs() < 1e-9);
        // Along the wall, it misses it; from behind, the wall is seen too (two-sided).
        let along = world.trace(Vector3::new(0.0, 0.0, 5.0), Vector3::new(1.0, 0.0, 0.0), 30.0);
        assert!(along.is_none_or(|h| h.object != Object::Wall));
        let back = world.trace(Vector3::new(north, 8.0, 5.0), Vector3::new(0.0, -1.0, 0.0), 30.0).unwrap();
        assert_eq!(back.object, Object::Wall);
        assert!((back.range_m - 4.5).abs() < 1e-9);
        // Past its ends (north 30, south −10) there is no wall.
        let past = world.trace(Vector3::new(35.0, 0.0, 5.0), Vector3::new(0.0, 1.0, 0.0), 30.0);
        assert!(past.is_none_or(|h| h.object != Object::Wall));
        // Below the floor it is hidden: a steep ray meets the floor first.
        let steep = Vector3::new(0.0, 0.3, 1.0).normalize();
        assert_eq!(world.trace(Vector3::new(north, 0.0, 5.0), steep, 30.0).unwrap().object, Object::Seabed);
    }

    #[test]
    fn fender_piles_stand_proud_of_the_face() {
        let world = quay();
        let f = world.walls[0].fenders[1];
        let hit = world.trace(Vector3::new(30.0 - f, 0.0, 5.0), Vector3::new(0.0, 1.0, 0.0), 30.0).unwrap();
        assert_eq!(hit.object, Object::Wall);
        assert!((hit.range_m - (3.5 - 0.35)).abs() < 1e-9, "range {}", hit.range_m);
        // Its side, seen along the wall from between it and the face.
        let side = world.trace(Vector3::new(30.0 - f - 2.0, 3.3, 5.0), Vector3::new(1.0, 0.0, 0.0), 30.0).unwrap();
        assert!((side.range_m - (2.0 - 0.175)).abs() < 1e-9, "range {}", side.range_m);
        assert!((side.normal - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn the_wall_is_textured() {
        let world = quay();
        let w = &world.walls[0];
        let mut tones = Vec::new();
        for i in 0..400 {
            let (t, z) = (i as f64 * 0.097, 4.0 + (i % 37) as f64 * 0.11);
            let c = wall_albedo(w, t, z);
            assert!(c.iter().all(|v| (0.0..=1.0).contains(v)), "{c:?}");
            tones.push(c[1]);
        }
        let mean = tones.iter().sum::<f64>() / tones.len() as f64;
        let sd = (tones.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / tones.len() as f64).sqrt();
        assert!(sd > 0.08, "contrast σ {sd:.3}");
    }

    #[test]
    fn the_marched_relief_is_found_where_a_fine_search_finds_it() {
        let spec = WorldSpec {
            seed: 5,
            relief_m: 0.9,
            relief_scale_m: 9.0,
            boulders_per_100m2: 4.0,
            boulder_radius_m: [0.7, 2.0],
            rocks_per_100m2: 0.0,
            ..WorldSpec::default()
        };
        let world = World::new(&spec, 12.0, [[-20.0, -20.0], [20.0, 20.0]]);
        let m = world.march.as_ref().unwrap();
        assert!(m.max_depth - m.min_depth > 2.0, "strong relief: {:.2} m", m.max_depth - m.min_depth);
        let mut checked = 0;
        for k in 0..400 {
            let (a, b) = (hash(77, k, 1), hash(77, k, 2));
            let o = Vector3::new(-8.0 + 16.0 * a, -8.0 + 16.0 * b, 8.5);
            let yaw = std::f64::consts::TAU * hash(77, k, 3);
            let down = 0.05 + 1.2 * hash(77, k, 4); // 3° to 72° below level
            let d = Vector3::new(yaw.cos() * down.cos(), yaw.sin() * down.cos(), down.sin());
            let marched = world.trace(o, d, 30.0).map(|h| h.range_m);
            // The first crossing by 1 mm steps.
            let mut fine = None;
            let mut s = 0.0;
            while s < 30.0 {
                let p = o + d * s;
                if world.relief.sample(p.x, p.y) - p.z <= 0.0 {
                    fine = Some(s);
                    break;
                }
                s += 0.001;
            }
            match (marched, fine) {
                (Some(a), Some(b)) => {
                    // The march takes steps of at least 8 cm + 0.8 % of the range: it may step over a sliver that
                    // short, never more; and it stops within a pixel or so (vertically) of the floor.
                    assert!(a - b < 0.1 + 0.01 * b, "ray {k}: marched {a:.3} m, the floor is at {b:.3} m");
                    let p = o + d * a;
                    let gap = world.relief.sample(p.x, p.y) - p.z;
                    assert!(gap > -0.01 && gap < 0.002, "ray {k}: {gap:.4} m off the floor at {a:.2} m");
                    assert!(b - a < 0.05, "ray {k}: marched {a:.3} m, the floor is at {b:.3} m");
                    checked += 1;
                }
                (None, None) => {}
                (a, b) => assert!(b.is_some_and(|b| b > 29.5), "ray {k}: marched {a:?}, fine {b:?}"),
            }
        }
        assert!(checked > 300, "{checked} rays hit");
    }

    #[test]
    fn defaults_keep_the_flat_seabed_unmarched() {
        let world = World::new(&WorldSpec::default(), 12.0, [[-10.0, -10.0], [10.0, 10.0]]);
        assert!(world.march.is_none() && world.walls.is_empty());
    }
}
