//! The 3-D experience map (the paper's §III-C, DESIGN.md §2.3).
//!
//! An experience e_i = {P_i, V_i, pos_i}: the pose-cell centre where it was made, its view cell, and its pose in the
//! map frame (NED, `map_from_experience`: position and yaw; roll and pitch are the attitude sensor's and are not part
//! of the map). A link i → j stores T_ij, the pose of j in the frame of i as odometry measured it; a new experience is
//! placed at pos_j = pos_i · T_ij. A loop closure links the current experience to an old one; the map is then
//! corrected by the paper's Eq. 10: every experience but the first (the anchor) moves to the average of its own
//! position and of the estimates its links give (pos_j · T_ji for an incoming link, pos_k · T_ik⁻¹ for an outgoing
//! one), its yaw to the circular mean of the same estimates. Sweeps (in id order, each using the positions already
//! updated) repeat until the largest move is below a tolerance, at most a set number per step; a correction not
//! finished in one step continues in the next. Beyond the paper, each experience's position is also held where it
//! was made, by the estimate's σ then ([`Experience::made_position_weight`]): that place joins the average with
//! its weight.
//!
//! A map of at most `full_sweeps_max_links` links is corrected exactly so. A larger one is corrected by
//! [`crate::correction`] instead: the same fixed point by a sparse solve, in the background, with at most
//! `correction_budget_links_per_step` link relaxations of work a step, whatever the size of the map; the map changes
//! when the solve is done.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::correction::{Correction, CorrectionError, Progress, UNITS_PER_LINK_RELAXATION};
use super::params::{ExperienceMapParams, Params, UncertaintyParams};
use super::pose_cells::{wrapped_delta, CellCoord};

/// One experience.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Experience {
    /// Pose in the map frame (NED), yaw-only rotation.
    pub map_from_experience: Isometry3<f64>,
    /// Pose-cell centre when it was made, cells.
    pub cell: CellCoord,
    /// View cell active when it was made (none before the first view).
    pub view: Option<usize>,
    /// Data time at creation, µs.
    pub t_us: u64,
    /// Odometry path length at creation, metres.
    #[serde(default)]
    pub path_m: f64,
    /// One-sigma position uncertainty of the estimate when it was made, relative to the map (grown since the
    /// estimate was last placed), metres.
    #[serde(default)]
    pub sigma_m: f64,
    /// … and relative to the map's origin (the published σ then: `sigma_m` with the σ of the place the estimate was
    /// last placed on), metres: how firmly the correction holds it where it was made.
    #[serde(default)]
    pub world_sigma_m: f64,
    /// Position in the map frame where it was made (the estimate then, whose σ from the origin is `world_sigma_m`),
    /// metres: the correction holds it there by that σ (`experience_map.made_position_weight`).
    pub made_at: Vector3<f64>,
    /// Links from this experience, by id.
    pub(crate) links_out: Vec<usize>,
    /// Links to this experience, by id; the first is the odometry link it was made by (none for the anchor).
    pub(crate) links_in: Vec<usize>,
}

impl Experience {
    /// The weight with which the correction holds this experience at `made_at`, relative to a link whose motion
    /// odometry measured (σ `link_sigma_m`): `scale` × link_sigma_m² / σ², σ its `world_sigma_m`
    /// (`experience_map.made_position_weight` is `scale`). So an experience made where the estimate was certain
    /// (near the start) keeps its place where a later, less certain pass disagrees with it, and one made after a
    /// long dead reckoning gives way, as does one made just after a placement on a place the map knew only so well.
    /// An experience made without a σ (0) is not held; the weight is at most [`MAX_MADE_POSITION_WEIGHT`] (a σ of
    /// almost nothing, as a corrupt map may hold, would make it infinite).
    pub fn made_position_weight(&self, link_sigma_m: f64, scale: f64) -> f64 {
        if scale > 0.0 && self.world_sigma_m > 0.0 {
            (scale * (link_sigma_m / self.world_sigma_m).powi(2)).min(MAX_MADE_POSITION_WEIGHT)
        } else {
            0.0
        }
    }
}

/// The largest weight of an experience's hold where it was made, relative to a measured link: held a million times
/// more firmly than a link, it stays where it was made as if fixed.
pub const MAX_MADE_POSITION_WEIGHT: f64 = 1e6;

/// A σ and an experience, ordered by σ (then id) for [`ExperienceMap::sigma_from_origin_m`]'s search.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OrderedSigma(f64, usize);

impl Eq for OrderedSigma {}

impl PartialOrd for OrderedSigma {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for OrderedSigma {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0).then(self.1.cmp(&other.1))
    }
}

/// What the map needs to know of the estimate to judge and place a loop closure: how uncertain it is now, and the
/// gate. A closure is refused when the estimate is farther from the recognised experience than `sigmas` ×
/// √(σ² + σ_view²) (σ the estimate's uncertainty relative to the map, grown since its last closure; σ_view
/// `closure_view_sigma_m`: how far from its experience a view is recognised), at least `sigmas` × `base_m`; depth is
/// left out when it is measured. A loss of odometry grows σ, so the right correction after it is allowed, and no
/// larger one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosureGate {
    /// Odometry path length now, metres.
    pub path_m: f64,
    /// One-sigma position uncertainty of the estimate now, relative to the map, metres.
    pub sigma_m: f64,
    /// … and relative to the map's origin (the published σ), metres.
    pub world_sigma_m: f64,
    /// One-sigma yaw uncertainty of the estimate now, radians.
    pub yaw_sigma_rad: f64,
    /// Depth is measured (a pressure sensor), not integrated: a closure does not move the estimate's depth.
    pub depth_measured: bool,
    /// σ floor, metres.
    pub base_m: f64,
    /// Allowed σ (0: no gate).
    pub sigmas: f64,
    /// Position σ of the motion since the current experience that odometry did not measure (bridged or lost),
    /// metres: a link made now carries it ([`Link::unmeasured_m`]).
    pub unmeasured_m: f64,
    /// When the estimate's σ last started again (its last move to a recognised experience or re-anchoring, or the
    /// start), µs: experiences made since were placed by the same dead reckoning and share its error up to their
    /// making (the fusion weighs only the error relative to them).
    pub chain_start_us: u64,
}

/// A link between two experiences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Link {
    /// Source experience.
    pub from: usize,
    /// Target experience.
    pub to: usize,
    /// T_from_to: the pose of `to` in the frame of `from`, from odometry.
    pub from_to: Isometry3<f64>,
    /// The link closed a loop (it joined the current experience to an existing one).
    pub loop_closure: bool,
    /// Data time at creation, µs.
    pub t_us: u64,
    /// Position σ of what within `from_to` odometry did not measure, metres: a DVL gap bridged with the last
    /// velocity, motion lost, or a recognition (a visit's placement joins the current experience to the place
    /// where the view was learned, which the view knows only to `closure_view_sigma_m`,
    /// [`ExperienceMap::place_visit`]). Such a link is weaker in the correction ([`Link::position_weight`]).
    #[serde(default)]
    pub unmeasured_m: f64,
}

impl Link {
    /// The weight of this link's position estimate in the correction, relative to a link whose motion odometry
    /// measured: `link_sigma_m² / (link_sigma_m² + unmeasured_m²)` (`experience_map.link_sigma_m`, σ of a measured
    /// link). So a link across a lock loss, whose motion is unknown by metres, gives way where a loop closure
    /// disagrees with it, and the links the DVL measured keep their shape. Yaw is measured by the attitude whatever
    /// the DVL did, so yaw is not weighted.
    pub fn position_weight(&self, link_sigma_m: f64) -> f64 {
        let (s2, u2) = (link_sigma_m * link_sigma_m, self.unmeasured_m * self.unmeasured_m);
        if s2 + u2 > 0.0 {
            (s2 / (s2 + u2)).max(MIN_POSITION_WEIGHT)
        } else {
            1.0
        }
    }
}

/// The least position weight of a link, so that an experience whose links are all unmeasured stays tied to the map.
const MIN_POSITION_WEIGHT: f64 = 1e-6;

/// What a map update did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum MapChange {
    /// Nothing: the current experience still fits.
    None,
    /// A new experience was made and linked from the previous one.
    Created {
        /// The new experience.
        id: usize,
        /// The link that joins it.
        link: usize,
    },
    /// The pose cells chose another existing experience of the active view. Nothing is linked and the body is
    /// not re-based: the choice measures nothing (the estimate is kept), so the odometry is still measured from
    /// the current experience, and links only ever carry measured motion or a placement.
    Associated {
        /// The experience chosen before.
        from: usize,
        /// The experience chosen now.
        to: usize,
    },
    /// The current experience changed to an existing one.
    Moved {
        /// The previous current experience.
        from: usize,
        /// The new current experience.
        to: usize,
        /// A new link was made (a loop closure); `None` when the two were already linked.
        new_link: Option<usize>,
        /// Where the body now is relative to `to`, yaw-only: the estimate ([`ExperienceMap::update`]), or the
        /// estimate placed by a visit of a recognised view ([`ExperienceMap::place_visit`]).
        body_in_to: Isometry3<f64>,
        /// One-sigma position uncertainty of the body now, metres: the estimate's, or after a visit, the estimate's
        /// σ fused with the view's.
        sigma_m: f64,
    },
}

/// What a visit of a recognised view measured of where and at what heading its template was learned
/// ([`ExperienceMap::place_visit`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisitGeometry {
    /// How far the heading turned over the visit, summed between its observations, radians.
    pub turn_rad: f64,
    /// The heading at which the template was learned, relative to the current experience, as the front end
    /// measured it (the heading at each observation minus its measured change from the template), radians;
    /// `None` when not measured.
    pub current_from_learned_yaw_rad: Option<f64>,
    /// The visit's `current_from_middle` is where the template was learned as the front end measured it (each
    /// observation's offset from the template), not the visit's middle: it is fused by
    /// `closure_image_sigma_m`, not `closure_view_sigma_m`.
    pub position_measured: bool,
}

/// The experience map. A deserialized map is validated ([`ExperienceMap::validate`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ExperienceMapState")]
pub struct ExperienceMap {
    params: ExperienceMapParams,
    dims: [usize; 4],
    /// Size of a pose cell: x/y metres, z metres, yaw radians.
    cell_size: [f64; 3],
    experiences: Vec<Experience>,
    links: Vec<Link>,
    by_view: BTreeMap<usize, Vec<usize>>,
    current: usize,
    /// The existing experience the pose cells chose since the body was last based on an experience (made, or
    /// placed by a recognition): the one the next choice and the creation rule compare with. `None`: the current one.
    #[serde(default)]
    associated: Option<usize>,
    correcting: bool,
    /// Odometry path length at the last update, metres.
    #[serde(default)]
    path_m: f64,
    /// The estimate's position σ at the last update, metres (a new experience keeps it).
    #[serde(default)]
    sigma_m: f64,
    /// … relative to the map's origin, metres (a new experience keeps it too).
    #[serde(default)]
    world_sigma_m: f64,
    /// The bounded correction under way, when the map is too large for whole sweeps.
    #[serde(default)]
    correction: Option<Box<Correction>>,
}

/// The serialized form of [`ExperienceMap`], validated into one.
#[derive(Deserialize)]
struct ExperienceMapState {
    params: ExperienceMapParams,
    dims: [usize; 4],
    cell_size: [f64; 3],
    experiences: Vec<Experience>,
    links: Vec<Link>,
    by_view: BTreeMap<usize, Vec<usize>>,
    current: usize,
    #[serde(default)]
    associated: Option<usize>,
    correcting: bool,
    #[serde(default)]
    path_m: f64,
    #[serde(default)]
    sigma_m: f64,
    #[serde(default)]
    world_sigma_m: f64,
    #[serde(default)]
    correction: Option<Box<Correction>>,
}

impl TryFrom<ExperienceMapState> for ExperienceMap {
    type Error = MapError;

    fn try_from(s: ExperienceMapState) -> Result<Self, MapError> {
        let map = Self {
            params: s.params,
            dims: s.dims,
            cell_size: s.cell_size,
            experiences: s.experiences,
            links: s.links,
            by_view: s.by_view,
            current: s.current,
            associated: s.associated,
            correcting: s.correcting,
            path_m: s.path_m,
            sigma_m: s.sigma_m,
            world_sigma_m: s.world_sigma_m,
            correction: s.correction,
        };
        map.validate()?;
        Ok(map)
    }
}

/// A map that does not hold together (a corrupt saved state).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MapError {
    /// Its parameters are invalid.
    #[error("experience map: {0}")]
    Params(String),
    /// An experience is broken.
    #[error("experience map: experience {id}: {reason}")]
    Experience {
        /// Its id.
        id: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// A link is broken.
    #[error("experience map: link {id}: {reason}")]
    Link {
        /// Its id.
        id: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// Something else does not fit.
    #[error("experience map: {0}")]
    Inconsistent(&'static str),
    /// The correction under way does not fit the map.
    #[error("experience map: {0}")]
    Correction(#[from] CorrectionError),
}

impl ExperienceMap {
    /// A map with one experience, the anchor, at `map_from_start`.
    pub fn new(
        params: &ExperienceMapParams,
        pose_cell_dims: [usize; 4],
        cell_size: [f64; 3],
        map_from_start: Isometry3<f64>,
        cell: CellCoord,
        view: Option<usize>,
        t_us: u64,
    ) -> Self {
        let mut map = Self {
            params: params.clone(),
            dims: pose_cell_dims,
            cell_size,
            experiences: Vec::new(),
            links: Vec::new(),
            by_view: BTreeMap::new(),
            current: 0,
            associated: None,
            correcting: false,
            path_m: 0.0,
            sigma_m: 0.0,
            world_sigma_m: 0.0,
            correction: None,
        };
        map.push_experience(map_from_start, cell, view, t_us);
        map
    }

    /// All experiences, by id.
    pub fn experiences(&self) -> &[Experience] {
        &self.experiences
    }

    /// All links, by id.
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    /// The current experience's id.
    pub fn current(&self) -> usize {
        self.current
    }

    /// The experiences made while view cell `view` was current, by id.
    pub fn experiences_of_view(&self, view: usize) -> &[usize] {
        self.by_view.get(&view).map_or(&[], Vec::as_slice)
    }

    /// Makes experience `id` the current one (the vehicle was found there on a loaded map).
    /// # Panics
    /// If `id` is not an experience of this map.
    pub fn set_current(&mut self, id: usize) {
        assert!(id < self.experiences.len(), "experience {id} is not in the map");
        self.current = id;
        self.associated = None;
    }

    /// The pose-cell centre at which the body is at `experience_from_body` from experience `id`, wrapped into the
    /// network: the experience's centre plus the offset in cells, in the packet's axes (rotated by the experience's
    /// pose-cell yaw; with a single yaw cell, by its map yaw).
    pub fn cell_of_body(&self, id: usize, experience_from_body: &Isometry3<f64>) -> CellCoord {
        let e = &self.experiences[id];
        let [xy, z, yaw_cell] = self.cell_size;
        let frame_yaw = if self.dims[3] == 1 { yaw_of(&e.map_from_experience.rotation) } else { e.cell.yaw * yaw_cell };
        let d =
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), frame_yaw) * experience_from_body.translation.vector;
        let wrap = |v: f64, n: usize| v.rem_euclid(n as f64);
        let dyaw = if self.dims[3] == 1 { 0.0 } else { yaw_of(&experience_from_body.rotation) / yaw_cell };
        CellCoord {
            x: wrap(e.cell.x + d.x / xy, self.dims[0]),
            y: wrap(e.cell.y + d.y / xy, self.dims[1]),
            z: wrap(e.cell.z + d.z / z, self.dims[2]),
            yaw: wrap(e.cell.yaw + dyaw, self.dims[3]),
        }
    }

    /// The current experience.
    pub fn current_experience(&self) -> &Experience {
        &self.experiences[self.current]
    }

    /// A correction is still under way.
    pub fn is_correcting(&self) -> bool {
        self.correcting
    }

    /// Takes new matching and correction settings (see [`crate::Hippo3d::retune`]).
    pub fn set_params(&mut self, params: ExperienceMapParams) {
        self.params = params;
    }

    /// The parameters the map was made with.
    pub fn params(&self) -> &ExperienceMapParams {
        &self.params
    }

    /// The size of the pose-cell network the map's cells are in: [n_x, n_y, n_z, n_yaw].
    pub fn pose_cell_dims(&self) -> [usize; 4] {
        self.dims
    }

    /// The bounded correction under way, if any (see [`ExperienceMap::correct`]).
    pub fn correction(&self) -> Option<&Correction> {
        self.correction.as_deref()
    }

    /// How far apart two pose-cell centres are against per-axis thresholds (horizontal metres, depth metres, yaw
    /// radians): √((d_xy / xy_m)² + (d_z / z_m)² + (d_yaw / yaw_rad)²), each axis wrapped and converted with the
    /// cell sizes. At most 1 is within the thresholds.
    pub fn separation(&self, a: CellCoord, b: CellCoord, [xy_m, z_m, yaw_rad]: [f64; 3]) -> f64 {
        let d = |a: f64, b: f64, axis: usize| wrapped_delta(a, b, self.dims[axis] as f64);
        let [xy, z, yaw] = self.cell_size;
        let horizontal = d(a.x, b.x, 0).hypot(d(a.y, b.y, 1)) * xy / xy_m;
        let depth = d(a.z, b.z, 2) * z / z_m;
        let turn = d(a.yaw, b.yaw, 3) * yaw / yaw_rad;
        (horizontal * horizontal + depth * depth + turn * turn).sqrt()
    }

    fn create_thresholds(&self) -> [f64; 3] {
        let p = &self.params;
        [p.create_distance_m, p.create_depth_m, p.create_yaw_rad]
    }

    fn match_thresholds(&self) -> [f64; 3] {
        let p = &self.params;
        [p.match_distance_m, p.match_depth_m, p.match_yaw_rad]
    }

    /// Applies the creation and loop-closure rules for the decoded centre `cell`, the active view cell `view` and
    /// the odometry since the current experience (`current_from_body`, yaw-only). Returns what changed.
    ///
    /// The pose cells choose the experience (the closest of the active view's in pose-cell space, within
    /// `match_distance_m`, `match_depth_m` and `match_yaw_rad`, [`ExperienceMap::separation`], that the gate
    /// allows). With `link_pose_cell_choices`, the choice is RatSLAM's loop closure: the current experience moves
    /// to it ([`MapChange::Moved`]), keeping the estimate, with a link that carries the estimate. Without (the
    /// default), it is an association ([`MapChange::Associated`]): it links nothing and keeps the estimate (the
    /// current experience composed with the odometry since it). A link made there would only repeat the map's
    /// present geometry between the two experiences, dead reckoning's, with the full weight of a measurement, and
    /// hold the map to it: the first lap's error would stay in the map however the next recognitions disagree.
    /// Where a recognition puts the body is measured when its visit ends ([`ExperienceMap::place_visit`]), not at
    /// each choice: a view is recognised along a stretch, and the pose cells' choice within it follows the
    /// estimate's own error. The chosen experience is what the next choice and the creation rule compare with; a new
    /// experience is made from the current one by the odometry since it.
    pub fn update(
        &mut self,
        cell: CellCoord,
        view: Option<usize>,
        current_from_body: &Isometry3<f64>,
        t_us: u64,
        gate: ClosureGate,
    ) -> MapChange {
        self.path_m = gate.path_m;
        self.sigma_m = gate.sigma_m;
        self.world_sigma_m = gate.world_sigma_m;
        let estimate = self.experiences[self.current].map_from_experience * current_from_body;
        let chosen = self.associated.unwrap_or(self.current);
        let cur = &self.experiences[chosen];
        let view_changed = view != cur.view;
        if !view_changed && self.separation(cell, cur.cell, self.create_thresholds()) <= 1.0 {
            return MapChange::None;
        }
        // The closest experience of this view in pose-cell space.
        let thresholds = self.match_thresholds();
        let best = view
            .and_then(|v| self.by_view.get(&v))
            .into_iter()
            .flatten()
            .map(|&id| (id, self.separation(cell, self.experiences[id].cell, thresholds)))
            .filter(|&(id, _)| self.closure_plausible(id, &estimate, &gate))
            .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        match best {
            Some((id, d)) if d <= 1.0 => {
                if id == chosen {
                    return MapChange::None;
                }
                if !self.params.link_pose_cell_choices {
                    self.associated = (id != self.current).then_some(id);
                    return MapChange::Associated { from: chosen, to: id };
                }
                let from = self.current;
                let body_in_to = self.experiences[id].map_from_experience.inverse() * estimate;
                let new_link = if self.linked(from, id) {
                    None
                } else {
                    Some(self.close_loop(from, id, current_from_body * body_in_to.inverse(), t_us, gate.unmeasured_m))
                };
                self.current = id;
                self.associated = None;
                MapChange::Moved { from, to: id, new_link, body_in_to, sigma_m: gate.sigma_m }
            }
            _ => {
                let (id, link) = self.extend(self.current, *current_from_body, cell, view, t_us, gate.unmeasured_m);
                self.current = id;
                self.associated = None;
                MapChange::Created { id, link }
            }
        }
    }

    /// Whether experiences `a` and `b` are joined by a link (either way).
    fn linked(&self, a: usize, b: usize) -> bool {
        let e = &self.experiences[a];
        e.links_out.iter().chain(&e.links_in).any(|&l| self.links[l].from == b || self.links[l].to == b)
    }

    /// A visit of a recognised view has ended: the view was seen from one place to another, the pose cells chose
    /// experience `chosen` of it meanwhile, and `current_from_middle` is the odometry at the middle of the visit,
    /// relative to the current experience (yaw-only). A template is recognised around the place where it was
    /// learned, from before it to after it (`bench place-recognition`: the mean offset of right matches along the
    /// stretch their template was kept over is under 0.1 m from its learning place), not anywhere along that
    /// stretch. So the visit's middle is matched, within `closure_view_sigma_m`, with the first experience of the
    /// run `chosen` belongs to ([`ExperienceMap::run_start`]): where the template was learned, or where a
    /// look-alike place was first taken for it.
    ///
    /// What the visit can correct is the estimate's error relative to that experience: all of σ for an experience
    /// made before the estimate's σ last started again (`gate.chain_start_us`), only the part grown since it was
    /// made for a later one (it was placed by the same dead reckoning). The middle's offset from the experience is
    /// scaled by σ_view² / (σ_view² + σ_rel²) (depth is kept when it is measured) and the body moves with it; the
    /// heading moves with the visit's heading offset from the experience, scaled by `closure_view_sigma_yaw_rad`
    /// the same way, when the two agree within `match_yaw_rad` (a downward camera recognises a place at any
    /// heading; then only the position is fused) and the heading turned by at most `closure_view_max_turn_rad`
    /// over the visit (`visit_turn_rad`, summed between its observations): a visit seen while turning, as at
    /// the corner of a lap, recognises the place but not the heading it was learned at.
    ///
    /// The body is then placed relative to that experience ([`MapChange::Moved`]; a loop closure when the two were
    /// not linked). The closure's link is as certain as the recognition, not as a measured motion: it carries
    /// `closure_view_sigma_m` (with the motion since the current experience that odometry did not measure) as
    /// [`Link::unmeasured_m`], so where it disagrees with the links the DVL measured, the correction bends it
    /// rather than them. `None` when the visit's middle is farther from it than the gate allows ([`ClosureGate`]).
    /// # Panics
    /// If `chosen` is not an experience of this map.
    pub fn place_visit(
        &mut self,
        chosen: usize,
        current_from_middle: &Isometry3<f64>,
        geometry: VisitGeometry,
        current_from_body: &Isometry3<f64>,
        t_us: u64,
        gate: ClosureGate,
    ) -> Option<MapChange> {
        let anchor = self.run_start(chosen);
        let map_from_current = self.experiences[self.current].map_from_experience;
        let middle = map_from_current * current_from_middle;
        let body = map_from_current * current_from_body;
        if !self.closure_plausible(anchor, &middle, &gate) {
            return None;
        }
        let keep = |sigma: f64, view_sigma: f64| {
            let (s2, v2) = (sigma * sigma, view_sigma * view_sigma);
            if s2 + v2 > 0.0 {
                v2 / (s2 + v2)
            } else {
                1.0
            }
        };
        let e = &self.experiences[anchor];
        let relative_m = if e.t_us >= gate.chain_start_us { (gate.sigma_m - e.sigma_m).max(0.0) } else { gate.sigma_m };
        let view_sigma_m = if geometry.position_measured {
            self.params.closure_image_sigma_m
        } else {
            self.params.closure_view_sigma_m
        };
        let w = keep(relative_m, view_sigma_m);
        let mut offset = middle.translation.vector - e.map_from_experience.translation.vector;
        if gate.depth_measured {
            offset.z = 0.0;
        }
        let position = body.translation.vector - (1.0 - w) * offset;
        let anchor_yaw = yaw_of(&e.map_from_experience.rotation);
        let yaw_shift = match geometry.current_from_learned_yaw_rad {
            // Measured: the offset is the estimate's heading error relative to the anchor, gated as a position is.
            Some(current_from_learned) => {
                let learned = yaw_of(&map_from_current.rotation) + current_from_learned;
                let offset = wrapped_delta(learned, anchor_yaw, std::f64::consts::TAU);
                let sigma = self.params.closure_image_sigma_yaw_rad;
                let reach = gate.sigmas * gate.yaw_sigma_rad.hypot(sigma);
                if gate.sigmas <= 0.0 || offset.abs() <= reach.min(self.params.match_yaw_rad) {
                    (1.0 - keep(gate.yaw_sigma_rad, sigma)) * offset
                } else {
                    0.0
                }
            }
            None => {
                let offset = wrapped_delta(yaw_of(&middle.rotation), anchor_yaw, std::f64::consts::TAU);
                let heading_seen = geometry.turn_rad <= self.params.closure_view_max_turn_rad;
                if heading_seen && offset.abs() <= self.params.match_yaw_rad {
                    (1.0 - keep(gate.yaw_sigma_rad, self.params.closure_view_sigma_yaw_rad)) * offset
                } else {
                    0.0
                }
            }
        };
        let fused = level_pose(position, yaw_of(&body.rotation) - yaw_shift);
        let body_in_to = e.map_from_experience.inverse() * fused;
        let sigma_m = (gate.sigma_m - relative_m) + relative_m * w.sqrt();
        let from = self.current;
        let new_link = if from == anchor || self.linked(from, anchor) {
            None
        } else {
            // The link is as certain as the recognition: the view places the body only to σ_view of the anchor.
            let unmeasured_m = gate.unmeasured_m.hypot(view_sigma_m);
            Some(self.close_loop(from, anchor, current_from_body * body_in_to.inverse(), t_us, unmeasured_m))
        };
        self.current = anchor;
        self.associated = None;
        Some(MapChange::Moved { from, to: anchor, new_link, body_in_to, sigma_m })
    }

    /// The first experience of the run that `id` belongs to: the experiences of its view made one after the
    /// other, each from the one before. For a run made when the view's template was learned, that is the
    /// experience made where it was learned.
    pub fn run_start(&self, id: usize) -> usize {
        let view = self.experiences[id].view;
        let mut e = id;
        while let Some(&link) = self.experiences[e].links_in.first() {
            let before = self.links[link].from;
            if before >= e || self.experiences[before].view != view {
                break;
            }
            e = before;
        }
        e
    }

    /// Whether re-using experience `id` is plausible: an experience already linked to the current one always is;
    /// a new loop closure is when the estimate is no farther from the experience than the gate allows.
    fn closure_plausible(&self, id: usize, estimate: &Isometry3<f64>, gate: &ClosureGate) -> bool {
        if id == self.current || self.linked(self.current, id) || gate.sigmas <= 0.0 {
            return true;
        }
        let e = &self.experiences[id];
        let mut apart = estimate.translation.vector - e.map_from_experience.translation.vector;
        if gate.depth_measured {
            apart.z = 0.0;
        }
        apart.norm() <= self.closure_reach_m(gate)
    }

    /// How far from a recognised experience the estimate may be for a new loop closure or a re-anchoring to it:
    /// `sigmas` × √(σ² + `closure_view_sigma_m`²) (at least `sigmas` × the floor), metres.
    pub fn closure_reach_m(&self, gate: &ClosureGate) -> f64 {
        gate.sigmas * gate.sigma_m.hypot(self.params.closure_view_sigma_m).max(gate.base_m)
    }

    /// How well the map knows where experience `id` is in the map's frame: the one-sigma position uncertainty of its
    /// place relative to the first experience (the map's origin, known to `u.base_m`), metres. A link adds to it
    /// the σ of its motion as the estimate's σ grows ([`UncertaintyParams`]): `per_metre` of its horizontal length,
    /// which adds up along a chain (a scale error or a heading offset persists from link to link), and in
    /// quadrature to their sum what is independent from one link to the next: the velocity noise's random walk over
    /// the time it spans (`random_walk_m_per_sqrt_s`) and what odometry did not measure ([`Link::unmeasured_m`]: one
    /// lock loss's motion, one recognition's placement). So it is at most the estimate's σ over the same motion,
    /// which takes the random walk step by step and adds up what it did not measure. The experience is as certain
    /// as the least uncertain chain of links from the origin to it (Dijkstra's search on that σ, links taken both
    /// ways). So, on a loop closed at the origin, the experiences of the loop are the least certain halfway round;
    /// one made late in a first lap becomes certain once a closure joins it to the start. An estimate placed on an
    /// experience inherits this σ: the map corrects where its places are, but only as well as its links know them.
    /// The search is over the whole map at worst
    /// (`cargo bench -p hippo3d-core --bench correction -- sigma_from_origin`: 0.23 ms at 10⁴ experiences, 5 ms at
    /// 10⁵ on a 2-core x86 machine).
    /// # Panics
    /// If `id` is not an experience of this map.
    pub fn sigma_from_origin_m(&self, id: usize, u: &UncertaintyParams) -> f64 {
        assert!(id < self.experiences.len(), "experience {id} is not in the map");
        let rw2 = u.random_walk_m_per_sqrt_s * u.random_walk_m_per_sqrt_s;
        // Per link: the σ that adds up (metres: the error per metre persists from link to link) and the variance
        // of what is independent from link to link (m²: the random walk over the time from its source experience
        // to when the link was made, the motion it carries, and what odometry did not measure in it).
        let growth = |l: &Link| {
            let spans_s = l.t_us.abs_diff(self.experiences[l.from].t_us) as f64 * 1e-6;
            (u.per_metre * l.from_to.translation.vector.xy().norm(), rw2 * spans_s + l.unmeasured_m * l.unmeasured_m)
        };
        let sigma_of = |(summed, variance): (f64, f64)| (summed * summed + variance).sqrt();
        let mut best = vec![(f64::INFINITY, 0.0); self.experiences.len()];
        let mut frontier = std::collections::BinaryHeap::new();
        best[0] = (u.base_m, 0.0);
        frontier.push(std::cmp::Reverse(OrderedSigma(u.base_m, 0)));
        while let Some(std::cmp::Reverse(OrderedSigma(s, e))) = frontier.pop() {
            if e == id {
                return s;
            }
            if s > sigma_of(best[e]) {
                continue;
            }
            let (summed, variance) = best[e];
            let ex = &self.experiences[e];
            for &l in ex.links_out.iter().chain(&ex.links_in) {
                let link = &self.links[l];
                let next = if link.from == e { link.to } else { link.from };
                let (add, add_variance) = growth(link);
                let through = (summed + add, variance + add_variance);
                if sigma_of(through) < sigma_of(best[next]) {
                    best[next] = through;
                    frontier.push(std::cmp::Reverse(OrderedSigma(sigma_of(through), next)));
                }
            }
        }
        // Unreachable in a valid map (every experience was made from an older one); its own σ then.
        self.experiences[id].sigma_m.max(u.base_m)
    }

    /// Adds an experience at `from · from_to`, linked from `from` (`unmeasured_m`: see [`Link::unmeasured_m`]);
    /// returns its id and the link's.
    /// # Panics
    /// If `from` is not an experience of this map.
    pub fn extend(
        &mut self,
        from: usize,
        from_to: Isometry3<f64>,
        cell: CellCoord,
        view: Option<usize>,
        t_us: u64,
        unmeasured_m: f64,
    ) -> (usize, usize) {
        let pose = self.experiences[from].map_from_experience * from_to;
        let id = self.push_experience(level_pose(pose.translation.vector, yaw_of(&pose.rotation)), cell, view, t_us);
        let link = self.push_link(from, id, from_to, false, t_us, unmeasured_m);
        (id, link)
    }

    /// Links `from` to the existing experience `to` (a loop closure) and starts a correction; returns the link's id.
    /// `unmeasured_m`: see [`Link::unmeasured_m`].
    /// # Panics
    /// If either is not an experience of this map, or they are the same experience.
    pub fn close_loop(
        &mut self,
        from: usize,
        to: usize,
        from_to: Isometry3<f64>,
        t_us: u64,
        unmeasured_m: f64,
    ) -> usize {
        assert_ne!(from, to, "a loop closure joins two experiences");
        let link = self.push_link(from, to, from_to, true, t_us, unmeasured_m);
        self.correcting = true;
        link
    }

    /// One step of the correction, if one is under way.
    ///
    /// A map of at most `full_sweeps_max_links` links, all of whose motion the DVL measured, runs up to
    /// `max_sweeps_per_step` sweeps of Eq. 10, stopping when the largest move is below the tolerances (exactly as
    /// the map has always been corrected). A larger map, or one with a link across unmeasured motion or a
    /// recognition (weak in position, [`Link::position_weight`]: sweeps would converge across it only slowly and
    /// stop short of it by their tolerance), runs the bounded solve ([`crate::correction`]) for at most
    /// `correction_budget_links_per_step` link relaxations of work towards the (weighted) fixed point; the map
    /// changes when it is done, and a loop closed meanwhile is corrected by the next solve.
    ///
    /// Returns the sweeps run (0 when the solve ran instead) and the largest move of the last sweep, or of the
    /// solve when it finished in this step, metres.
    pub fn correct(&mut self) -> (usize, f64) {
        if !self.correcting {
            return (0, 0.0);
        }
        let measured = || self.links.iter().all(|l| l.unmeasured_m == 0.0);
        if self.correction.is_none() && self.links.len() <= self.params.full_sweeps_max_links && measured() {
            return self.correct_by_sweeps();
        }
        let budget = self.params.correction_budget_links_per_step as u64;
        let correction = self
            .correction
            .get_or_insert_with(|| Box::new(Correction::new(&self.experiences, &self.links, &self.params)));
        let progress = correction.run(
            &mut self.experiences,
            &self.links,
            budget.saturating_mul(UNITS_PER_LINK_RELAXATION),
            self.params.correction_tolerance_m,
            self.params.correction_tolerance_rad,
        );
        match progress {
            Progress::Running => (0, 0.0),
            Progress::Done { moved_m, .. } => {
                let solved = correction.snapshot_links();
                self.correction = None;
                // A loop closed during the solve needs another one (new experiences were re-placed already).
                self.correcting = self.links[solved..].iter().any(|l| l.loop_closure);
                (0, moved_m)
            }
        }
    }

    /// Runs up to `max_sweeps_per_step` correction sweeps; returns the sweeps run and the largest move of the last
    /// one, metres.
    fn correct_by_sweeps(&mut self) -> (usize, f64) {
        let mut last_move = 0.0;
        for sweep in 0..self.params.max_sweeps_per_step {
            let (moved_m, turned_rad) = self.sweep();
            last_move = moved_m;
            if moved_m < self.params.correction_tolerance_m && turned_rad < self.params.correction_tolerance_rad {
                self.correcting = false;
                return (sweep + 1, last_move);
            }
        }
        (self.params.max_sweeps_per_step, last_move)
    }

    /// Checks that the map holds together: links join existing experiences and are listed at both ends, every
    /// experience but the anchor was made by an odometry link from an older one, poses are finite, the view index
    /// matches the experiences, and a correction under way fits the map.
    pub fn validate(&self) -> Result<(), MapError> {
        let check = Params { experience_map: self.params.clone(), ..Params::default() };
        check.validate().map_err(|e| MapError::Params(e.to_string()))?;
        let (n, m) = (self.experiences.len(), self.links.len());
        if n == 0 {
            return Err(MapError::Inconsistent("it has no experiences"));
        }
        if self.current >= n {
            return Err(MapError::Inconsistent("the current experience does not exist"));
        }
        if self.associated.is_some_and(|a| a >= n) {
            return Err(MapError::Inconsistent("the experience the pose cells chose does not exist"));
        }
        if self.dims.contains(&0) || !self.cell_size.iter().all(|c| c.is_finite() && *c > 0.0) {
            return Err(MapError::Inconsistent("the pose-cell size is invalid"));
        }
        if !(self.path_m.is_finite() && self.sigma_m.is_finite() && self.world_sigma_m.is_finite()) {
            return Err(MapError::Inconsistent("the path length or σ is not finite"));
        }
        for (id, link) in self.links.iter().enumerate() {
            let bad = |reason| Err(MapError::Link { id, reason });
            if link.from >= n || link.to >= n {
                return bad("it joins an experience that does not exist");
            }
            if link.from == link.to {
                return bad("it joins an experience to itself");
            }
            if !pose_is_finite(&link.from_to) {
                return bad("its transform is not finite");
            }
            if !(link.unmeasured_m.is_finite() && link.unmeasured_m >= 0.0) {
                return bad("its unmeasured σ is not a finite length");
            }
        }
        let mut listed_out = vec![false; m];
        let mut listed_in = vec![false; m];
        for (id, e) in self.experiences.iter().enumerate() {
            let bad = |reason| Err(MapError::Experience { id, reason });
            if !(pose_is_finite(&e.map_from_experience) && e.made_at.iter().all(|c| c.is_finite())) {
                return bad("its pose or where it was made is not finite");
            }
            let cell = [e.cell.x, e.cell.y, e.cell.z, e.cell.yaw];
            if !(cell.iter().all(|c| c.is_finite())
                && e.path_m.is_finite()
                && e.sigma_m.is_finite()
                && e.world_sigma_m.is_finite())
            {
                return bad("its cell, path length or σ is not finite");
            }
            for (list, listed, out) in [(&e.links_out, &mut listed_out, true), (&e.links_in, &mut listed_in, false)] {
                for &l in list {
                    let Some(link) = self.links.get(l) else { return bad("it lists a link that does not exist") };
                    if (if out { link.from } else { link.to }) != id || std::mem::replace(&mut listed[l], true) {
                        return bad("it lists a link that is not its own, or twice");
                    }
                }
            }
            if id > 0 {
                let made_by = e.links_in.first().map(|&l| &self.links[l]);
                if !made_by.is_some_and(|l| !l.loop_closure && l.from < id) {
                    return bad("its first incoming link is not the odometry link from an older experience");
                }
            }
        }
        if listed_out.contains(&false) || listed_in.contains(&false) {
            return Err(MapError::Inconsistent("a link is not listed at its experiences"));
        }
        let mut indexed = 0;
        for (&view, ids) in &self.by_view {
            if !ids.windows(2).all(|w| w[0] < w[1]) {
                return Err(MapError::Inconsistent("the view index is not in id order"));
            }
            for &id in ids {
                if self.experiences.get(id).is_none_or(|e| e.view != Some(view)) {
                    return Err(MapError::Inconsistent("the view index does not match the experiences"));
                }
            }
            indexed += ids.len();
        }
        if indexed != self.experiences.iter().filter(|e| e.view.is_some()).count() {
            return Err(MapError::Inconsistent("the view index misses experiences"));
        }
        if let Some(c) = &self.correction {
            if !self.correcting {
                return Err(MapError::Inconsistent("a correction is under way but the map is not correcting"));
            }
            c.validate(n, m)?;
        }
        Ok(())
    }

    /// One Gauss–Seidel sweep of Eq. 10 over every experience but the anchor (a map whose links the DVL all
    /// measured: every link weighs the same), each experience's position also held where it was made
    /// ([`Experience::made_position_weight`]). Returns the largest translation (metres) and yaw (radians) move.
    fn sweep(&mut self) -> (f64, f64) {
        let mut max_move: f64 = 0.0;
        let mut max_turn: f64 = 0.0;
        for i in 1..self.experiences.len() {
            let own = self.experiences[i].map_from_experience;
            let own_yaw = yaw_of(&own.rotation);
            let mut sum = own.translation.vector;
            let (mut sin_sum, mut cos_sum) = own_yaw.sin_cos();
            let mut n = 1.0;
            let mut add = |est: Isometry3<f64>| {
                sum += est.translation.vector;
                let (s, c) = yaw_of(&est.rotation).sin_cos();
                sin_sum += s;
                cos_sum += c;
                n += 1.0;
            };
            for &l in &self.experiences[i].links_in {
                let link = &self.links[l];
                add(self.experiences[link.from].map_from_experience * link.from_to);
            }
            for &l in &self.experiences[i].links_out {
                let link = &self.links[l];
                add(self.experiences[link.to].map_from_experience * link.from_to.inverse());
            }
            let made = &self.experiences[i];
            let hold = made.made_position_weight(self.params.link_sigma_m, self.params.made_position_weight);
            let t = (sum + hold * made.made_at) / (n + hold);
            let yaw = if sin_sum.hypot(cos_sum) < 1e-12 { own_yaw } else { sin_sum.atan2(cos_sum) };
            max_move = max_move.max((t - own.translation.vector).norm());
            max_turn = max_turn.max(wrapped_delta(yaw, own_yaw, std::f64::consts::TAU).abs());
            self.experiences[i].map_from_experience = level_pose(t, yaw);
        }
        (max_move, max_turn)
    }

    fn push_experience(&mut self, pose: Isometry3<f64>, cell: CellCoord, view: Option<usize>, t_us: u64) -> usize {
        let id = self.experiences.len();
        self.experiences.push(Experience {
            map_from_experience: pose,
            made_at: pose.translation.vector,
            cell,
            view,
            t_us,
            path_m: self.path_m,
            sigma_m: self.sigma_m,
            world_sigma_m: self.world_sigma_m,
            links_out: Vec::new(),
            links_in: Vec::new(),
        });
        if let Some(v) = view {
            self.by_view.entry(v).or_default().push(id);
        }
        id
    }

    fn push_link(
        &mut self,
        from: usize,
        to: usize,
        from_to: Isometry3<f64>,
        loop_closure: bool,
        t_us: u64,
        unmeasured_m: f64,
    ) -> usize {
        let id = self.links.len();
        self.links.push(Link { from, to, from_to, loop_closure, t_us, unmeasured_m });
        self.experiences[from].links_out.push(id);
        self.experiences[to].links_in.push(id);
        id
    }
}

fn pose_is_finite(pose: &Isometry3<f64>) -> bool {
    let q = pose.rotation.quaternion();
    pose.translation.vector.iter().chain(q.coords.iter()).all(|v| v.is_finite()) && (q.norm() - 1.0).abs() < 1e-6
}

/// Yaw (rotation about the down axis) of a rotation, radians in (−π, π]; the same for q and −q.
pub fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Circular mean of angles (radians): the angle of the sum of their unit vectors. `None` when they cancel.
pub fn circular_mean(angles: &[f64]) -> Option<f64> {
    let (s, c) = angles.iter().fold((0.0, 0.0), |(s, c), a| (s + a.sin(), c + a.cos()));
    if s.hypot(c) < 1e-12 {
        None
    } else {
        Some(s.atan2(c))
    }
}

/// Mean yaw of orientations given as quaternions (sign-flip invariant).
pub fn mean_yaw(orientations: &[UnitQuaternion<f64>]) -> Option<f64> {
    let yaws: Vec<f64> = orientations.iter().map(yaw_of).collect();
    circular_mean(&yaws)
}

/// A pose with position `t` and a rotation of `yaw` about the down axis.
pub fn level_pose(t: Vector3<f64>, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw))
}
