//! The 4-D pose-cell network: a continuous attractor network over (x, y, z, yaw), wrapping on every axis.
//!
//! One [`PoseCells::step`] runs the attractor dynamics — separable Gaussian excitation, subtraction of a wider
//! Gaussian inhibition, global inhibition relative to the maximum, clamping at zero, normalisation to a sum of one —
//! and then path integration, which shifts the activity by the odometry of the step (per-yaw-layer x/y shifts, a z
//! shift and a yaw-ring shift, of any length, conserving mass). A shift is an integer roll of the activity; its
//! sub-cell fraction is carried as the packet's phase and added back when decoding (see
//! [`PoseCells::path_integrate`] for why not a linear-interpolation fraction).
//!
//! The activity is dense, but every operation is confined to the *support*: for each axis the set of indices at
//! which some cell may be non-zero. Outside the product of those sets every cell is exactly zero. The attractor
//! dynamics work on a dense box (the support widened by the excitation kernel), skip lines that are all zero, and
//! inhibit only the sub-box where a cell can survive global inhibition, so a compact packet costs a few thousand
//! cells per step whatever the size of the network, with the same result as the dense computation.

use serde::{Deserialize, Serialize};

use super::params::PoseCellParams;

/// Number of axes of the network: x, y, z, yaw.
pub const AXES: usize = 4;

/// A point in pose-cell space, in cells (fractional), each coordinate in [0, n) of its axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CellCoord {
    /// Along x (north), cells.
    pub x: f64,
    /// Along y (east), cells.
    pub y: f64,
    /// Along z (down), cells.
    pub z: f64,
    /// Around the yaw ring, cells.
    pub yaw: f64,
}

impl CellCoord {
    fn as_array(&self) -> [f64; AXES] {
        [self.x, self.y, self.z, self.yaw]
    }

    fn from_array(a: [f64; AXES]) -> Self {
        Self { x: a[0], y: a[1], z: a[2], yaw: a[3] }
    }
}

/// The motion of one step, as the pose cells consume it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseCellMotion {
    /// Horizontal translation in the vehicle's heading frame (roll and pitch removed), metres:
    /// [forward, right].
    pub heading_frame_xy_m: [f64; 2],
    /// Vertical translation (down positive), metres.
    pub down_m: f64,
    /// Yaw change, radians.
    pub dyaw_rad: f64,
    /// The vehicle's yaw from the attitude sensor, radians; used for the x/y shift when the network has a single
    /// yaw cell (3-D mode).
    pub attitude_yaw_rad: f64,
}

/// Per-axis index sets whose product contains every non-zero cell.
#[derive(Debug, Clone, PartialEq, Default)]
struct Support {
    mask: [Vec<bool>; AXES],
    list: [Vec<u16>; AXES],
}

impl Support {
    fn empty(dims: [usize; AXES]) -> Self {
        Self { mask: dims.map(|n| vec![false; n]), list: Default::default() }
    }

    fn clear(&mut self) {
        for a in 0..AXES {
            self.mask[a].iter_mut().for_each(|m| *m = false);
            self.list[a].clear();
        }
    }

    fn insert(&mut self, axis: usize, i: usize) {
        self.mask[axis][i] = true;
    }

    /// Rebuilds the sorted lists from the masks.
    fn finish(&mut self) {
        for a in 0..AXES {
            self.list[a].clear();
            self.list[a].extend(self.mask[a].iter().enumerate().filter(|(_, &m)| m).map(|(i, _)| i as u16));
        }
    }

    fn cells(&self) -> usize {
        self.list.iter().map(Vec::len).product()
    }
}

/// A normalised 1-D Gaussian kernel.
#[derive(Debug, Clone, PartialEq)]
struct Kernel {
    weights: Vec<f32>,
}

impl Kernel {
    fn gaussian(taps: usize, sigma: f64) -> Self {
        let r = (taps / 2) as i64;
        let raw: Vec<f64> = (-r..=r).map(|j| (-(j as f64).powi(2) / (2.0 * sigma * sigma)).exp()).collect();
        let total: f64 = raw.iter().sum();
        Self { weights: raw.iter().map(|w| (w / total) as f32).collect() }
    }

    fn radius(&self) -> usize {
        self.weights.len() / 2
    }
}

/// The pose-cell network.
#[derive(Clone, Serialize, Deserialize)]
#[serde(into = "PoseCellsState", try_from = "PoseCellsState")]
pub struct PoseCells {
    params: PoseCellParams,
    dims: [usize; AXES],
    strides: [usize; AXES],
    activity: Vec<f32>,
    support: Support,
    // Path integration's working buffer; zero outside the product of its support.
    buf_a: Vec<f32>,
    support_a: Support,
    // The attractor dynamics' working boxes.
    box_a: Vec<f32>,
    box_b: Vec<f32>,
    box_c: Vec<f32>,
    excite: Kernel,
    inhibit: Kernel,
    /// Sub-cell phases (cells, in [−½, ½)) carried by path integration: x/y per yaw layer, z, yaw.
    phase_xy: Vec<[f64; 2]>,
    phase_z: f64,
    phase_yaw: f64,
}

impl PoseCells {
    /// A network with the whole activity in the cell nearest to `centre`.
    pub fn new(params: &PoseCellParams, centre: CellCoord) -> Self {
        let dims = [params.n_x, params.n_y, params.n_z, params.n_yaw];
        let strides = [1, dims[0], dims[0] * dims[1], dims[0] * dims[1] * dims[2]];
        let total = dims.iter().product();
        let mut cells = Self {
            params: params.clone(),
            dims,
            strides,
            activity: vec![0.0; total],
            support: Support::empty(dims),
            buf_a: vec![0.0; total],
            support_a: Support::empty(dims),
            box_a: Vec::new(),
            box_b: Vec::new(),
            box_c: Vec::new(),
            excite: Kernel::gaussian(params.excite_taps, params.excite_sigma_cells),
            inhibit: Kernel::gaussian(params.inhibit_taps, params.inhibit_sigma_cells),
            phase_xy: vec![[0.0; 2]; dims[3]],
            phase_z: 0.0,
            phase_yaw: 0.0,
        };
        cells.reset(centre);
        cells
    }

    /// Puts the whole activity in the cell nearest to `centre`.
    pub fn reset(&mut self, centre: CellCoord) {
        clear_region(&mut self.activity, &self.support, self.strides);
        self.support.clear();
        let c = centre.as_array().map(|v| if v.is_finite() { v } else { 0.0 });
        let frac = c.map(|v| v - v.round());
        self.phase_xy.iter_mut().for_each(|p| *p = [frac[0], frac[1]]);
        self.phase_z = frac[2];
        self.phase_yaw = frac[3];
        let mut index = 0;
        for (a, &ca) in c.iter().enumerate() {
            let i = (ca.round() as i64).rem_euclid(self.dims[a] as i64) as usize;
            self.support.insert(a, i);
            index += i * self.strides[a];
        }
        self.support.finish();
        self.activity[index] = 1.0;
    }

    /// The network's size: [n_x, n_y, n_z, n_yaw].
    pub fn dims(&self) -> [usize; AXES] {
        self.dims
    }

    /// The parameters the network was built with.
    pub fn params(&self) -> &PoseCellParams {
        &self.params
    }

    /// The dense activity, x fastest, then y, z, yaw.
    pub fn activity(&self) -> &[f32] {
        &self.activity
    }

    /// Flat index of a cell.
    pub fn index(&self, x: usize, y: usize, z: usize, yaw: usize) -> usize {
        x * self.strides[0] + y * self.strides[1] + z * self.strides[2] + yaw * self.strides[3]
    }

    /// Cell coordinates of a flat index.
    pub fn coords(&self, index: usize) -> [usize; AXES] {
        let mut rest = index;
        let mut c = [0; AXES];
        for a in (0..AXES).rev() {
            c[a] = rest / self.strides[a];
            rest %= self.strides[a];
        }
        c
    }

    /// Number of cells in the current support (the cells a step works on).
    pub fn support_cells(&self) -> usize {
        self.support.cells()
    }

    /// Sum of the activity (1 after every step, up to rounding).
    pub fn total_activity(&self) -> f64 {
        let mut sum = 0.0;
        self.for_each_support_cell(|_, v| sum += v as f64);
        sum
    }

    /// The largest activity and its flat index (the lowest index among equals).
    pub fn max_cell(&self) -> (usize, f32) {
        let mut best = (0, f32::MIN);
        self.for_each_support_cell(|i, v| {
            if v > best.1 || (v == best.1 && i < best.0) {
                best = (i, v);
            }
        });
        best
    }

    /// Adds `scale · w` to each listed cell (view injection, the paper's Eq. 4). Entries with an index outside the
    /// network are ignored.
    pub fn inject(&mut self, entries: &[(u32, f32)], scale: f32) {
        if !(scale.is_finite() && scale > 0.0) {
            return;
        }
        let total = self.activity.len();
        for &(i, w) in entries {
            let i = i as usize;
            if i >= total || !(w.is_finite() && w > 0.0) {
                continue;
            }
            self.activity[i] += scale * w;
            let c = self.coords(i);
            for (a, &ci) in c.iter().enumerate() {
                self.support.insert(a, ci);
            }
        }
        self.support.finish();
    }

    /// One step: attractor dynamics, then path integration by `motion`.
    pub fn step(&mut self, motion: &PoseCellMotion) {
        self.attractor_dynamics();
        self.path_integrate(motion);
    }

    /// Excitation, inhibition, global inhibition, clamping and normalisation.
    pub fn attractor_dynamics(&mut self) {
        let dims = self.dims;
        let strides = self.strides;
        // The working box: the support dilated by the excitation radius on every axis, stored densely (x fastest)
        // with a map from box index to network index per axis. Every cell the step can make non-zero is in it.
        let re = self.excite.radius();
        let lists: [Vec<u16>; AXES] = std::array::from_fn(|a| {
            dilate(&self.support.mask[a], re).iter().enumerate().filter(|(_, &m)| m).map(|(i, _)| i as u16).collect()
        });
        let shape: [usize; AXES] = std::array::from_fn(|a| lists[a].len());
        let total: usize = shape.iter().product();
        let box_strides = [1, shape[0], shape[0] * shape[1], shape[0] * shape[1] * shape[2]];
        for buf in [&mut self.box_a, &mut self.box_b, &mut self.box_c] {
            buf.clear();
            buf.resize(total, 0.0);
        }

        // Box-local index lists: `all` per axis, and the support (where the input is non-zero).
        let all: [Vec<u16>; AXES] = shape.map(|n| (0..n as u16).collect());
        let support_local: [Vec<u16>; AXES] = std::array::from_fn(|ax| {
            (0..shape[ax] as u16).filter(|&i| self.support.mask[ax][lists[ax][i as usize] as usize]).collect()
        });
        let global = |c4: [usize; AXES]| (0..AXES).map(|ax| lists[ax][c4[ax]] as usize * strides[ax]).sum::<usize>();

        // Gather the activity into the (zeroed) box: only the support can be non-zero.
        for_each_local(&support_local, box_strides, |i, c4| self.box_a[i] = self.activity[global(c4)]);

        // Excitation, then inhibition of the excited activity: four wrapped 1-D convolutions each.
        let excite_taps = TapTable::new(&lists, dims, self.excite.radius());
        let inhibit_taps = TapTable::new(&lists, dims, self.inhibit.radius());
        let (a, b, c) = (&mut self.box_a, &mut self.box_b, &mut self.box_c);

        // Excitation: each pass spreads along its own axis only, so a pass need only visit the lines whose other
        // coordinates are where its input can be non-zero. a (p) → b → a → b → a (e).
        let ex = &self.excite.weights;
        let mut lines = support_local;
        for axis in 0..AXES {
            lines[axis] = all[axis].clone();
            let (src, dst) = if axis % 2 == 0 { (&*a, &mut *b) } else { (&*b, &mut *a) };
            convolve_lines(src, dst, shape, box_strides, axis, ex, &excite_taps, &lines);
        }

        // A cell can survive global inhibition only where e > g·(1 − w)·max(e) (there v ≤ e and max(v) ≥
        // (1 − w)·max(e)); the inhibition is needed only on the sub-box of such cells.
        let w = self.params.inhibit_weight as f32;
        let g_rel = self.params.global_inhibition as f32;
        let e_max = a.iter().fold(0.0f32, |m, &v| m.max(v));
        let floor = g_rel * (1.0 - w) * e_max;
        let mut keep: [Vec<bool>; AXES] = shape.map(|n| vec![false; n]);
        for_each_local(&all, box_strides, |i, c4| {
            if a[i] > floor {
                for ax in 0..AXES {
                    keep[ax][c4[ax]] = true;
                }
            }
        });
        let kept: [Vec<u16>; AXES] =
            std::array::from_fn(|ax| keep[ax].iter().enumerate().filter(|(_, &k)| k).map(|(i, _)| i as u16).collect());

        // Inhibition of e on the kept sub-box: a (e) → b → c → b → c (I).
        let inh = &self.inhibit.weights;
        let mut lines = all.clone();
        lines[0] = kept[0].clone();
        convolve_lines(a, b, shape, box_strides, 0, inh, &inhibit_taps, &lines);
        lines[1] = kept[1].clone();
        convolve_lines(b, c, shape, box_strides, 1, inh, &inhibit_taps, &lines);
        lines[2] = kept[2].clone();
        convolve_lines(c, b, shape, box_strides, 2, inh, &inhibit_taps, &lines);
        lines[3] = kept[3].clone();
        convolve_lines(b, c, shape, box_strides, 3, inh, &inhibit_taps, &lines);

        // v = e − w·I, global inhibition relative to max(v), clamp at zero, normalise; on the kept sub-box (every
        // other cell is zero after the clamp).
        let mut v_max = f32::MIN;
        for_each_local(&kept, box_strides, |i, _| {
            a[i] -= w * c[i];
            v_max = v_max.max(a[i]);
        });
        let g = g_rel * v_max.max(0.0);
        let mut sum = 0.0f64;
        for_each_local(&kept, box_strides, |i, _| {
            a[i] = (a[i] - g).max(0.0);
            sum += a[i] as f64;
        });
        if !(sum > 0.0 && sum.is_finite()) {
            // Cannot happen for finite input (max(v) > 0 whenever a cell is positive); recover to one cell rather
            // than carry a non-finite or empty network.
            let centre = CellCoord::from_array(self.dims.map(|n| (n / 2) as f64));
            self.reset(centre);
            return;
        }
        let inv = (1.0 / sum) as f32;

        // Scatter back: clear the old support, write the kept sub-box, record the new support.
        clear_region(&mut self.activity, &self.support, strides);
        let mut support = Support::empty(dims);
        let activity = &mut self.activity;
        let local = &self.box_a;
        for_each_local(&kept, box_strides, |i, c4| {
            let v = local[i] * inv;
            if v > 0.0 {
                let mut global = 0;
                for ax in 0..AXES {
                    let g = lists[ax][c4[ax]] as usize;
                    support.mask[ax][g] = true;
                    global += g * strides[ax];
                }
                activity[global] = v;
            }
        });
        support.finish();
        self.support = support;
    }

    /// Shifts the activity by the odometry of one step.
    ///
    /// Each axis's shift is split into an integer roll of the activity and a sub-cell phase carried by the network
    /// (per yaw layer for x and y, one for z and one for yaw), rolled in whenever it passes half a cell. Integer
    /// rolls commute exactly with the attractor dynamics, so the packet tracks the odometry without the drag that a
    /// linear-interpolation fraction suffers when the attractor clamps the thin tail it creates (about 12 % lag at
    /// 0.08 cell per step with the default kernels). The decoded centre adds the phases back, so shifts of any
    /// length, including fractions of a cell per step, move the decoded centre exactly.
    pub fn path_integrate(&mut self, motion: &PoseCellMotion) {
        let finite = motion.heading_frame_xy_m.iter().all(|v| v.is_finite())
            && motion.down_m.is_finite()
            && motion.dyaw_rad.is_finite()
            && motion.attitude_yaw_rad.is_finite();
        if !finite {
            return;
        }
        let dims = self.dims;
        let [fwd, right] = motion.heading_frame_xy_m;
        let yaw_cell_rad = std::f64::consts::TAU / dims[3] as f64;
        let cell_xy = self.params.cell_size_xy_m;

        // x/y: each yaw layer moves along its own heading. The attractor blends neighbouring layers, so the packet as
        // a whole moves by the activity-weighted mean of the layers' shifts, which is shorter than the odometry by
        // Σ m_k cos(ψ_k − ψ̄) (m_k the layer's share of the activity, ψ̄ their circular mean); the shifts are
        // lengthened by that factor so the packet travels exactly the odometry's distance.
        let scale = if dims[3] == 1 { 1.0 } else { 1.0 / self.heading_spread_factor(yaw_cell_rad) };
        let (fwd, right) = (fwd * scale, right * scale);
        let mut rolls_xy = vec![(0i64, 0i64); dims[3]];
        for (k, phase) in self.phase_xy.iter_mut().enumerate() {
            let heading =
                if dims[3] == 1 { motion.attitude_yaw_rad } else { (k as f64 + self.phase_yaw) * yaw_cell_rad };
            let (s, c) = heading.sin_cos();
            phase[0] += (c * fwd - s * right) / cell_xy;
            phase[1] += (s * fwd + c * right) / cell_xy;
            rolls_xy[k] = (take_roll(&mut phase[0]), take_roll(&mut phase[1]));
        }
        self.phase_z += motion.down_m / self.params.cell_size_z_m;
        let roll_z = take_roll(&mut self.phase_z);
        self.phase_yaw += motion.dyaw_rad / yaw_cell_rad;
        let roll_yaw = take_roll(&mut self.phase_yaw);
        if roll_yaw != 0 {
            // The x/y phases travel with their layers.
            self.phase_xy.rotate_right(wrap(roll_yaw, dims[3]));
        }
        let moves = rolls_xy.iter().any(|&r| r != (0, 0)) || roll_z != 0 || roll_yaw != 0;
        if !moves {
            return;
        }

        // Apply every roll in one copy into buf_a, then swap the buffers.
        let strides = self.strides;
        clear_region(&mut self.buf_a, &self.support_a, strides);
        let mut out = Support::empty(dims);
        for &k in &self.support.list[3] {
            let (rx, ry) = rolls_xy[k as usize];
            let ok = wrap(k as i64 + roll_yaw, dims[3]);
            out.mask[3][ok] = true;
            for &zi in &self.support.list[2] {
                let oz = wrap(zi as i64 + roll_z, dims[2]);
                out.mask[2][oz] = true;
                let src_plane = zi as usize * strides[2] + k as usize * strides[3];
                let dst_plane = oz * strides[2] + ok * strides[3];
                for &yi in &self.support.list[1] {
                    let oy = wrap(yi as i64 + ry, dims[1]);
                    out.mask[1][oy] = true;
                    for &xi in &self.support.list[0] {
                        let ox = wrap(xi as i64 + rx, dims[0]);
                        out.mask[0][ox] = true;
                        self.buf_a[dst_plane + oy * strides[1] + ox] =
                            self.activity[src_plane + yi as usize * strides[1] + xi as usize];
                    }
                }
            }
        }
        out.finish();
        std::mem::swap(&mut self.activity, &mut self.buf_a);
        // buf_a now holds the old activity over the old support: that is the region to clear before its next use.
        self.support_a = std::mem::replace(&mut self.support, out);
    }

    /// Σ m_k cos(ψ_k − ψ̄) over the yaw layers (m_k the layer's share of the activity), in [½, 1].
    fn heading_spread_factor(&self, yaw_cell_rad: f64) -> f64 {
        let strides = self.strides;
        let mut mass = Vec::with_capacity(self.support.list[3].len());
        for &k in &self.support.list[3] {
            let mut m = 0.0f64;
            for &z in &self.support.list[2] {
                let plane = k as usize * strides[3] + z as usize * strides[2];
                for &y in &self.support.list[1] {
                    let row = plane + y as usize * strides[1];
                    for &x in &self.support.list[0] {
                        m += self.activity[row + x as usize] as f64;
                    }
                }
            }
            mass.push(((k as f64 + self.phase_yaw) * yaw_cell_rad, m));
        }
        let (s, c, total) =
            mass.iter().fold((0.0, 0.0, 0.0), |(s, c, t), &(psi, m)| (s + m * psi.sin(), c + m * psi.cos(), t + m));
        if total <= 0.0 {
            return 1.0;
        }
        // Σ m cos(ψ − ψ̄) = |Σ m e^{iψ}|.
        (s.hypot(c) / total).clamp(0.5, 1.0)
    }

    /// The sub-cell phases carried by path integration, cells in [−½, ½): per yaw layer [x, y], then z, then yaw.
    pub fn phases(&self) -> (&[[f64; 2]], f64, f64) {
        (&self.phase_xy, self.phase_z, self.phase_yaw)
    }

    /// The packet centre: the arg-max, then per-axis circular means of the activity in a wrapped window of
    /// ±`decode_half_window_cells` around it, each cell at its lattice position plus the carried sub-cell phase;
    /// sub-cell precision.
    pub fn decode(&self) -> CellCoord {
        let (imax, _) = self.max_cell();
        let peak = self.coords(imax);
        let hw = self.params.decode_half_window_cells;
        let windows: [Vec<usize>; AXES] = std::array::from_fn(|a| window(peak[a], hw, self.dims[a]));
        // Marginals of the window: x and y per yaw layer (each layer carries its own phase), z and yaw.
        let (wx, wy) = (windows[0].len(), windows[1].len());
        let mut mx = vec![0.0f64; windows[3].len() * wx];
        let mut my = vec![0.0f64; windows[3].len() * wy];
        let mut mz = vec![0.0f64; windows[2].len()];
        let mut mw = vec![0.0f64; windows[3].len()];
        for (kl, &k) in windows[3].iter().enumerate() {
            for (zl, &zi) in windows[2].iter().enumerate() {
                for (yl, &yi) in windows[1].iter().enumerate() {
                    for (xl, &xi) in windows[0].iter().enumerate() {
                        let v = self.activity[self.index(xi, yi, zi, k)] as f64;
                        mx[kl * wx + xl] += v;
                        my[kl * wy + yl] += v;
                        mz[zl] += v;
                        mw[kl] += v;
                    }
                }
            }
        }
        let tau = std::f64::consts::TAU;
        let circular = |entries: &mut dyn Iterator<Item = (f64, f64)>, n: usize| -> f64 {
            if n == 1 {
                return 0.0; // a single cell holds no coordinate
            }
            let (s, c) = entries.fold((0.0, 0.0), |(s, c), (pos, m)| {
                let (sin, cos) = (tau * pos / n as f64).sin_cos();
                (s + m * sin, c + m * cos)
            });
            (s.atan2(c) / tau * n as f64).rem_euclid(n as f64)
        };
        let layers = &windows[3];
        let (mx, my) = (&mx, &my);
        let x = circular(
            &mut layers.iter().enumerate().flat_map(|(kl, &k)| {
                windows[0].iter().enumerate().map(move |(xl, &xi)| (xi as f64 + self.phase_xy[k][0], mx[kl * wx + xl]))
            }),
            self.dims[0],
        );
        let y = circular(
            &mut layers.iter().enumerate().flat_map(|(kl, &k)| {
                windows[1].iter().enumerate().map(move |(yl, &yi)| (yi as f64 + self.phase_xy[k][1], my[kl * wy + yl]))
            }),
            self.dims[1],
        );
        let z = circular(&mut windows[2].iter().zip(&mz).map(|(&zi, &m)| (zi as f64 + self.phase_z, m)), self.dims[2]);
        let yaw = circular(&mut layers.iter().zip(&mw).map(|(&k, &m)| (k as f64 + self.phase_yaw, m)), self.dims[3]);
        CellCoord { x, y, z, yaw }
    }

    /// The active cells, strongest first, as (flat index, activity / max) — at most `max_entries`, each at least
    /// `min_fraction` of the maximum. Ties keep the lower index first.
    pub fn strongest_cells(&self, min_fraction: f64, max_entries: usize) -> Vec<(u32, f32)> {
        let (_, vmax) = self.max_cell();
        if vmax <= 0.0 {
            return Vec::new();
        }
        let floor = (min_fraction as f32) * vmax;
        let mut cells = Vec::new();
        self.for_each_support_cell(|i, v| {
            if v > 0.0 && v >= floor {
                cells.push((i as u32, v / vmax));
            }
        });
        cells.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        cells.truncate(max_entries);
        cells
    }

    fn for_each_support_cell(&self, mut f: impl FnMut(usize, f32)) {
        for_each_cell(&self.support, self.strides, |i| f(i, self.activity[i]));
    }
}

impl PartialEq for PoseCells {
    /// Equal when they would evolve identically: same parameters, activity and phases (working buffers aside).
    fn eq(&self, other: &Self) -> bool {
        self.params == other.params
            && self.activity == other.activity
            && self.phase_xy == other.phase_xy
            && self.phase_z == other.phase_z
            && self.phase_yaw == other.phase_yaw
    }
}

impl std::fmt::Debug for PoseCells {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PoseCells")
            .field("dims", &self.dims)
            .field("support_cells", &self.support_cells())
            .field("centre", &self.decode())
            .finish_non_exhaustive()
    }
}

/// Wrapped difference a − b on a ring of length n, in (−n/2, n/2].
pub fn wrapped_delta(a: f64, b: f64, n: f64) -> f64 {
    let d = (a - b).rem_euclid(n);
    if d > n / 2.0 {
        d - n
    } else {
        d
    }
}

/// Takes the whole cells out of a phase, leaving it in [−½, ½); returns them.
fn take_roll(phase: &mut f64) -> i64 {
    let roll = (*phase + 0.5).floor();
    *phase -= roll;
    roll as i64
}

fn wrap(i: i64, n: usize) -> usize {
    i.rem_euclid(n as i64) as usize
}

/// The indices of a ±hw window around `centre` on a ring of n, each once.
fn window(centre: usize, hw: usize, n: usize) -> Vec<usize> {
    if 2 * hw + 1 >= n {
        return (0..n).collect();
    }
    (0..=2 * hw).map(|o| wrap(centre as i64 + o as i64 - hw as i64, n)).collect()
}

fn dilate(mask: &[bool], r: usize) -> Vec<bool> {
    let n = mask.len();
    let mut out = vec![false; n];
    if 2 * r + 1 >= n {
        if mask.iter().any(|&m| m) {
            out.iter_mut().for_each(|o| *o = true);
        }
        return out;
    }
    for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
        for o in 0..=2 * r {
            out[wrap(i as i64 + o as i64 - r as i64, n)] = true;
        }
    }
    out
}

fn for_each_cell(support: &Support, strides: [usize; AXES], mut f: impl FnMut(usize)) {
    for &k in &support.list[3] {
        for &z in &support.list[2] {
            let plane = k as usize * strides[3] + z as usize * strides[2];
            for &y in &support.list[1] {
                let row = plane + y as usize * strides[1];
                for &x in &support.list[0] {
                    f(row + x as usize);
                }
            }
        }
    }
}

fn clear_region(buf: &mut [f32], support: &Support, strides: [usize; AXES]) {
    for_each_cell(support, strides, |i| buf[i] = 0.0);
}

/// Per axis, for each box index o and tap t, the box index of the source cell `list[o] + t − r` (wrapped), or
/// `None` when that cell is outside the box (it is then zero).
struct TapTable {
    taps: usize,
    sources: [Vec<Option<u16>>; AXES],
}

impl TapTable {
    fn new(lists: &[Vec<u16>; AXES], dims: [usize; AXES], r: usize) -> Self {
        let taps = 2 * r + 1;
        let sources = std::array::from_fn(|a| {
            let n = dims[a];
            let mut inverse = vec![None; n];
            for (local, &g) in lists[a].iter().enumerate() {
                inverse[g as usize] = Some(local as u16);
            }
            let mut table = Vec::with_capacity(lists[a].len() * taps);
            for &g in &lists[a] {
                for t in 0..taps {
                    table.push(inverse[wrap(g as i64 + t as i64 - r as i64, n)]);
                }
            }
            table
        });
        Self { taps, sources }
    }
}

/// Visits the cells of the product of box-local index lists (x fastest) with their box index and coordinates.
fn for_each_local(lists: &[Vec<u16>; AXES], strides: [usize; AXES], mut f: impl FnMut(usize, [usize; AXES])) {
    for &k in &lists[3] {
        for &z in &lists[2] {
            for &y in &lists[1] {
                let row = k as usize * strides[3] + z as usize * strides[2] + y as usize * strides[1];
                for &x in &lists[0] {
                    f(row + x as usize, [x as usize, y as usize, z as usize, k as usize]);
                }
            }
        }
    }
}

/// Runs of consecutive indices in a sorted list, as (start, length).
fn runs(list: &[u16]) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for &i in list {
        match out.last_mut() {
            Some((start, len)) if *start + *len == i as usize => *len += 1,
            _ => out.push((i as usize, 1)),
        }
    }
    out
}

/// dst = src convolved along `axis` with `weights` (wrapped, through the tap table), at the outputs
/// `lists[axis]` of every line whose other coordinates are in the other lists. Sources the table marks as outside
/// the box are zero and skipped. Along y, z and yaw the work is done on runs of x, contiguous in memory.
#[allow(clippy::too_many_arguments)]
fn convolve_lines(
    src: &[f32],
    dst: &mut [f32],
    shape: [usize; AXES],
    strides: [usize; AXES],
    axis: usize,
    weights: &[f32],
    table: &TapTable,
    lists: &[Vec<u16>; AXES],
) {
    debug_assert_eq!(src.len(), shape.iter().product::<usize>());
    let taps = table.taps;
    let sources = &table.sources[axis];
    let stride = strides[axis];
    if axis == 0 {
        for &k in &lists[3] {
            for &z in &lists[2] {
                for &y in &lists[1] {
                    let row = k as usize * strides[3] + z as usize * strides[2] + y as usize * strides[1];
                    let input = &src[row..row + shape[0]];
                    for &o in &lists[0] {
                        let mut acc = 0.0f32;
                        for (w, s) in weights.iter().zip(&sources[o as usize * taps..(o as usize + 1) * taps]) {
                            if let Some(s) = s {
                                acc += w * input[*s as usize];
                            }
                        }
                        dst[row + o as usize] = acc;
                    }
                }
            }
        }
        return;
    }
    let x_runs = runs(&lists[0]);
    // The other two axes besides x and `axis`.
    let others: Vec<usize> = (1..AXES).filter(|&a| a != axis).collect();
    for &i1 in &lists[others[1]] {
        for &i0 in &lists[others[0]] {
            let base = i0 as usize * strides[others[0]] + i1 as usize * strides[others[1]];
            for &o in &lists[axis] {
                let out_base = base + o as usize * stride;
                let taps_of = &sources[o as usize * taps..(o as usize + 1) * taps];
                for &(x0, len) in &x_runs {
                    let out = &mut dst[out_base + x0..out_base + x0 + len];
                    out.iter_mut().for_each(|v| *v = 0.0);
                    for (w, s) in weights.iter().zip(taps_of) {
                        if let Some(s) = s {
                            let in_base = base + *s as usize * stride + x0;
                            for (d, x) in out.iter_mut().zip(&src[in_base..in_base + len]) {
                                *d += w * x;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The serialised form: parameters and the non-zero cells (working buffers are rebuilt).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseCellsState {
    params: PoseCellParams,
    cells: Vec<(u32, f32)>,
    phase_xy: Vec<[f64; 2]>,
    phase_z: f64,
    phase_yaw: f64,
}

impl From<PoseCells> for PoseCellsState {
    fn from(p: PoseCells) -> Self {
        let mut cells = Vec::new();
        p.for_each_support_cell(|i, v| {
            if v != 0.0 {
                cells.push((i as u32, v));
            }
        });
        cells.sort_by_key(|c| c.0);
        Self { params: p.params, cells, phase_xy: p.phase_xy, phase_z: p.phase_z, phase_yaw: p.phase_yaw }
    }
}

impl TryFrom<PoseCellsState> for PoseCells {
    type Error = String;

    fn try_from(s: PoseCellsState) -> Result<Self, String> {
        let check = super::params::Params { pose_cells: s.params.clone(), ..Default::default() };
        check.validate().map_err(|e| e.to_string())?;
        let mut p = PoseCells::new(&s.params, CellCoord::from_array([0.0; AXES]));
        clear_region(&mut p.activity, &p.support, p.strides);
        p.support.clear();
        for &(i, v) in &s.cells {
            let i = i as usize;
            if i >= p.activity.len() || !v.is_finite() || v < 0.0 {
                return Err(format!("pose cell {i} = {v} is out of range"));
            }
            p.activity[i] = v;
            let c = p.coords(i);
            for (a, &ci) in c.iter().enumerate() {
                p.support.insert(a, ci);
            }
        }
        p.support.finish();
        let phases_ok = s.phase_xy.iter().flatten().chain([&s.phase_z, &s.phase_yaw]).all(|v| v.is_finite());
        if s.phase_xy.len() != p.dims[3] || !phases_ok {
            return Err("pose-cell phases do not fit the network".to_string());
        }
        p.phase_xy = s.phase_xy;
        p.phase_z = s.phase_z;
        p.phase_yaw = s.phase_yaw;
        Ok(p)
    }
}
