//! Parameters of the SLAM core.
//!
//! Every tunable of the core lives here with its unit; `params/default.toml` holds the same defaults (a test keeps
//! them equal). Parameter files are parsed strictly: an unknown key is an error naming the key, and
//! [`Params::validate`] rejects out-of-range values naming the key.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A parameter file or value that cannot be used.
#[derive(Debug, Error)]
pub enum ParamsError {
    /// The TOML did not parse or had an unknown key or a wrong type (the message names the key).
    #[error("parameter file: {0}")]
    Parse(String),
    /// A value is outside its allowed range.
    #[error("parameter `{key}` = {value}: {reason}")]
    OutOfRange {
        /// Dotted key, e.g. `pose_cells.n_x`.
        key: &'static str,
        /// The offending value as written.
        value: String,
        /// What the allowed range is.
        reason: &'static str,
    },
}

/// All parameters of the core.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// The 4-D pose-cell network.
    pub pose_cells: PoseCellParams,
    /// Local view cells and their links to the pose cells.
    pub view_cells: ViewCellParams,
    /// The experience map.
    pub experience_map: ExperienceMapParams,
    /// The position uncertainty reported with the published pose.
    pub uncertainty: UncertaintyParams,
    /// Odometry intake.
    pub odometry: OdometryParams,
    /// Finding the vehicle on a map loaded from an earlier dive.
    pub relocalisation: RelocalisationParams,
}

/// Pose-cell network (DESIGN.md §2.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseCellParams {
    /// Cells along x (north); ≥ 1.
    pub n_x: usize,
    /// Cells along y (east); ≥ 1.
    pub n_y: usize,
    /// Cells along z (down); ≥ 1 (1 gives classic RatSLAM).
    pub n_z: usize,
    /// Cells around the yaw ring; ≥ 1 (1 = heading taken from the attitude sensor).
    pub n_yaw: usize,
    /// Size of one cell in x and y, metres.
    pub cell_size_xy_m: f64,
    /// Size of one cell in z, metres.
    pub cell_size_z_m: f64,
    /// Width of the excitation kernel, cells (odd).
    pub excite_taps: usize,
    /// Standard deviation of the excitation Gaussian, cells (may be fractional).
    pub excite_sigma_cells: f64,
    /// Width of the inhibition kernel, cells (odd).
    pub inhibit_taps: usize,
    /// Standard deviation of the inhibition Gaussian, cells (may be fractional).
    pub inhibit_sigma_cells: f64,
    /// Weight of the (normalised) inhibition kernel subtracted from the excited activity, dimensionless.
    pub inhibit_weight: f64,
    /// Global inhibition as a fraction of the current maximum activity, subtracted from every cell before
    /// clamping at zero; in [0, 1).
    pub global_inhibition: f64,
    /// Half width of the decode window around the arg-max, cells.
    pub decode_half_window_cells: usize,
}

impl Default for PoseCellParams {
    fn default() -> Self {
        Self {
            n_x: 21,
            n_y: 21,
            n_z: 11,
            n_yaw: 36,
            cell_size_xy_m: 0.5,
            cell_size_z_m: 0.25,
            excite_taps: 7,
            excite_sigma_cells: 1.0,
            inhibit_taps: 5,
            inhibit_sigma_cells: 2.0,
            inhibit_weight: 0.5,
            global_inhibition: 0.1,
            decode_half_window_cells: 3,
        }
    }
}

/// Local view cells and the Hebbian view → pose-cell links (DESIGN.md §2.2, the paper's Eqs. 1–4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewCellParams {
    /// A new template's links are β = init_energy · p (the activity when it is created, on its strongest cells), so
    /// Σβ ≤ init_energy, a fraction of the network's activity (which sums to 1); dimensionless.
    pub init_energy: f64,
    /// MAX_ENERGY of Eqs. 2–3: Σβ is rescaled to this when it reaches it; fraction of the network's activity.
    pub max_energy: f64,
    /// Hebbian rate k of Eq. 1 (Δβ = k·β·p̂, p̂ the activity relative to its maximum), dimensionless.
    pub hebbian_rate: f64,
    /// Most link entries stored per template (the strongest are kept); bounds memory per template.
    pub max_link_entries: usize,
    /// Cells whose activity is below this fraction of the maximum are not linked when a template is created.
    pub link_min_activity: f64,
    /// Templates created among the most recent this many are not injected (a vehicle that just saw a place
    /// must not be pulled back to it).
    pub recent_templates_skip: usize,
    /// Familiarity added to a view cell each time it is active; injection is scaled by (1 − familiarity).
    pub active_decay: f64,
    /// Familiarity lost per second of data time (a template not seen lately recovers), per second.
    pub familiarity_decay_per_s: f64,
    /// Familiarity never exceeds this, in [0, 1): the most familiar place still injects (1 − this) of its weight.
    pub max_familiarity: f64,
    /// Matches with a score below this are not injected; in [0, 1].
    pub min_score: f64,
    /// View observations waiting for the next odometry sample at most (they wait while odometry is missing); the
    /// oldest is dropped to make room for a new one; ≥ 1.
    pub max_pending_views: usize,
    /// A waiting view older than this when the odometry sample that would apply it arrives (the view's stamp
    /// against the sample's) is dropped instead, seconds.
    pub max_pending_view_age_s: f64,
}

impl Default for ViewCellParams {
    fn default() -> Self {
        Self {
            init_energy: 0.2,
            max_energy: 0.4,
            hebbian_rate: 0.1,
            max_link_entries: 256,
            link_min_activity: 0.05,
            recent_templates_skip: 5,
            active_decay: 0.2,
            familiarity_decay_per_s: 0.1,
            max_familiarity: 0.9,
            min_score: 0.0,
            max_pending_views: 64,
            max_pending_view_age_s: 5.0,
        }
    }
}

/// Experience map (DESIGN.md §2.3, the paper's Eq. 10).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperienceMapParams {
    /// A new experience is created when the decoded pose-cell centre has left the current experience's by these
    /// per-axis thresholds: horizontally this far, metres (with wrap) …
    pub create_distance_m: f64,
    /// … in depth this far, metres …
    pub create_depth_m: f64,
    /// … and in yaw this far, radians; the axes combine as an ellipsoid: a new experience when
    /// (d_xy / create_distance_m)² + (d_z / create_depth_m)² + (d_yaw / create_yaw_rad)² > 1.
    pub create_yaw_rad: f64,
    /// An experience of the active view cell whose pose-cell centre is within these thresholds of the decoded one
    /// (the same ellipsoid) is re-used, a loop closure when newly linked: horizontally, metres …
    pub match_distance_m: f64,
    /// … in depth, metres (a view is recognised from a little above or below where it was learned; the depth
    /// itself comes from the pressure sensor) …
    pub match_depth_m: f64,
    /// … and in yaw, radians.
    pub match_yaw_rad: f64,
    /// A view cell must be active on this many consecutive view observations before the map takes it as the
    /// current view and it injects into the pose cells (a single wrong match then neither makes an experience, nor
    /// closes a loop, nor pulls the packet to the place it stands for); ≥ 1. One suits a
    /// verified camera front end (precision near 1, views a metre apart); the template-id benchmark, with random
    /// wrong templates several times a second, uses 3.
    pub view_confirmations: usize,
    /// The current view is forgotten when no view has been observed for this long (a camera that stopped), so
    /// that new experiences are not tied to a stale view, seconds.
    pub view_max_age_s: f64,
    /// A visit of a recognised view (placed at its end, see `closure_view_sigma_m`) outlasts this many
    /// consecutive observations of other views (wrong matches inside it): 0 or 1; the next observation of another
    /// view ends it, and the next visit starts at the first of them. 0 measured better on the development dives
    /// (the pipeline's templates are about a metre apart, so another view is usually the next place, not a wrong
    /// match).
    pub visit_outlasts_views: usize,
    /// Whether the pose cells' choice of an existing experience links it from the current one and re-bases the
    /// body on it (true: RatSLAM's loop closure, the link carrying the estimate, which holds the map to its present
    /// geometry) or is only an association (false: links carry measured motion and recognitions' placements only,
    /// so the correction can move the first lap's dead reckoning; [`crate::experience_map::MapChange::Associated`]).
    /// false needs `made_position_weight`: with links alone, the correction splits a placement's disagreement
    /// between the two passes however certain each was, and pulls a good first lap towards worse later passes
    /// (the pipeline demo 0.43 → 0.61).
    pub link_pose_cell_choices: bool,
    /// One-sigma distance of a recognised view's visit (its middle) from where its template was learned (a place
    /// is recognised over about this much of the path around it): when the visit ends, its middle is fused with
    /// that place by this and the estimate's σ relative to it
    /// ([`crate::experience_map::ExperienceMap::place_visit`]), and the loop closure's link weighs in the correction
    /// as a link of this much unmeasured motion ([`crate::experience_map::Link::position_weight`]), metres.
    pub closure_view_sigma_m: f64,
    /// The same for the heading, radians.
    pub closure_view_sigma_yaw_rad: f64,
    /// A visit over which the heading turned by more than this (summed between its observations) is placed in
    /// position only: its middle's heading is not the heading its template was learned at, radians.
    pub closure_view_max_turn_rad: f64,
    /// One-sigma error of the heading at which a recognised view's template was learned, when the front end
    /// measured the heading change from the template (a camera that sees the seabed): the visit's heading is
    /// fused by this instead of `closure_view_sigma_yaw_rad`, at any turn, radians.
    pub closure_image_sigma_yaw_rad: f64,
    /// One-sigma error of where a recognised view's template was learned when the front end measured the offset
    /// from it (registration on the seabed, with the altitude): the visit is placed there by this instead of its
    /// middle by `closure_view_sigma_m`, and its loop closure's link weighs as one across this much unmeasured
    /// motion, metres.
    pub closure_image_sigma_m: f64,
    /// One-sigma error of the motion of a link that odometry measured, as the correction weighs links: a link
    /// across motion the DVL did not measure (a bridged or lost gap, σ u from `uncertainty.bridged_mps` and
    /// `lost_mps`) weighs link_sigma_m² / (link_sigma_m² + u²) of a measured one in position, so a loop closure
    /// after a lock loss puts the disagreement in the lost motion rather than bending the map
    /// ([`crate::experience_map::Link::position_weight`]); a visit's loop closure is such a link with u =
    /// `closure_view_sigma_m`, metres.
    pub link_sigma_m: f64,
    /// How firmly the correction holds each experience where it was made, by the estimate's σ then
    /// ([`crate::experience_map::Experience::made_position_weight`]): weight × link_sigma_m² / σ² relative to a
    /// measured link (0: not held; 1: that σ taken at its word). Without it, the correction splits a
    /// recognition's disagreement between the two passes by their links alone, however certain each pass was.
    /// Each experience's dead reckoning is then counted twice (in its links and in its hold), so a full weight
    /// holds a later pass at its own dead reckoning too. On the development dives, with a visit's loop closure
    /// weighed as its recognition, 0.02 was best of 0–0.25 (0 gives the same median and a worse worst, and the
    /// pipeline demo needed the hold while those links weighed as measured motion).
    pub made_position_weight: f64,
    /// Correction sweeps at most per step.
    pub max_sweeps_per_step: usize,
    /// A map with at most this many links is corrected by whole sweeps, up to `max_sweeps_per_step` a step (the
    /// correction of old, bit for bit; such a step relaxes at most 2 × `max_sweeps_per_step` × this many links); a
    /// larger map, or one with a link across motion the DVL did not measure (`link_sigma_m`), by the bounded solve,
    /// within `correction_budget_links_per_step`; links.
    pub full_sweeps_max_links: usize,
    /// Work of the bounded correction of a larger map per step, in link relaxations (the work of one link's
    /// estimate of one of its ends in a sweep; the solve's work is counted in the same unit); ≥ 1.
    pub correction_budget_links_per_step: usize,
    /// Correction stops when the largest move of a sweep is below this, metres …
    pub correction_tolerance_m: f64,
    /// … and the largest yaw change is below this, radians.
    pub correction_tolerance_rad: f64,
}

impl Default for ExperienceMapParams {
    fn default() -> Self {
        Self {
            create_distance_m: 1.0,
            create_depth_m: 0.5,
            create_yaw_rad: 0.349,
            match_distance_m: 1.5,
            match_depth_m: 0.75,
            match_yaw_rad: 0.524,
            view_confirmations: 1,
            view_max_age_s: 10.0,
            visit_outlasts_views: 0,
            link_pose_cell_choices: false,
            closure_view_sigma_m: 1.0,
            closure_view_sigma_yaw_rad: 0.2,
            closure_view_max_turn_rad: 0.175,
            closure_image_sigma_yaw_rad: 0.035,
            closure_image_sigma_m: 0.3,
            link_sigma_m: 0.5,
            made_position_weight: 0.01,
            max_sweeps_per_step: 50,
            full_sweeps_max_links: 400,
            correction_budget_links_per_step: 10_000,
            correction_tolerance_m: 0.001,
            correction_tolerance_rad: 0.0001,
        }
    }
}

/// One-sigma uncertainty of the published pose. The position σ grows with the horizontal path travelled (DVL scale
/// error and heading drift; depth comes from the pressure sensor and does not drift), with time, and with the motion
/// that odometry did not measure: a gap bridged by holding the last velocity, or motion lost altogether. A loop
/// closure starts the growth again from the fused σ relative to the map; the published σ adds, in quadrature, how
/// well the map knows the place it was closed on (the same growth along the map's links from its origin,
/// [`crate::experience_map::ExperienceMap::sigma_from_origin_m`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UncertaintyParams {
    /// Floor of the position σ, metres.
    pub base_m: f64,
    /// Growth of σ per metre of horizontal path, metres per metre.
    pub per_metre: f64,
    /// Growth of σ per second, metres per second.
    pub per_second: f64,
    /// White noise on the measured velocity, as a velocity random walk: σ² grows by its square per second of
    /// measured odometry (σ_v·√Δt of a sensor with speed noise σ_v sampled every Δt), metres per √second. The terms
    /// above add to σ (errors that persist, like a scale error, grow with the path); this one adds in quadrature
    /// (independent noise averages out: after t seconds it alone gives this × √t).
    pub random_walk_m_per_sqrt_s: f64,
    /// Growth of σ per second of a DVL gap bridged with the last body velocity (the speed error of that hold),
    /// metres per second.
    pub bridged_mps: f64,
    /// Growth of σ per second of motion lost (a gap too long to bridge, or refused odometry), per axis: a plausible
    /// speed over √2 (the lost motion's direction is unknown), metres per second. The default, 0.25, is what the
    /// lock losses of the development dives (seeds 1–2, travel at 0.26–0.44 m/s) cost dead reckoning: 0.24 m/s of
    /// lost time, RMS per axis; a faster vehicle needs more.
    pub lost_mps: f64,
    /// Growth of σ per second of a DVL gap whose motion the camera measured instead (successive images registered
    /// on the seabed with the altitude), metres per second.
    pub camera_mps: f64,
    /// Cap of σ, metres.
    pub max_m: f64,
    /// A loop closure with the estimate farther from the recognised experience than this many
    /// √(σ² + `experience_map.closure_view_sigma_m`²) is refused as a false recognition (pose cells wrap, so a
    /// wrong view match can look like a place one wrap away); 0 turns the gate off.
    pub max_closure_sigmas: f64,
    /// One-sigma yaw uncertainty floor, radians.
    pub yaw_base_rad: f64,
    /// Growth of the yaw σ per second, radians per second.
    pub yaw_per_second: f64,
}

impl Default for UncertaintyParams {
    fn default() -> Self {
        Self {
            base_m: 0.2,
            per_metre: 0.005,
            per_second: 0.0,
            random_walk_m_per_sqrt_s: 0.0045,
            bridged_mps: 0.1,
            lost_mps: 0.25,
            camera_mps: 0.05,
            max_m: 50.0,
            max_closure_sigmas: 4.0,
            yaw_base_rad: 0.02,
            yaw_per_second: 0.0005,
        }
    }
}

/// Odometry intake.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometryParams {
    /// A velocity sample is integrated over at most this interval (a longer gap is not bridged), seconds.
    pub max_integration_interval_s: f64,
    /// Speeds above this are rejected as absurd, metres per second.
    pub max_speed_mps: f64,
}

impl Default for OdometryParams {
    fn default() -> Self {
        Self { max_integration_interval_s: 1.0, max_speed_mps: 5.0 }
    }
}

/// Finding the vehicle on a map from an earlier dive ([`crate::Hippo3d::begin_dive`]). Until it is found, the
/// vehicle is in a provisional frame: this dive's odometry from where it started. Every recognised view of a mapped
/// place proposes where that frame lies on the map: the offset from the vehicle's odometry position to each
/// experience of the view cell. The vehicle is found when enough recognitions, of more than one place, propose the
/// same offset. The attitude's yaw is absolute (compass), so the offset is a translation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RelocalisationParams {
    /// Recognitions that must agree on one offset (the newest included); ≥ 2.
    pub fix_recognitions: usize,
    /// Of them, at least this many different view cells (one look-alike place seen again and again is not a fix); ≥ 1.
    pub fix_distinct_views: usize,
    /// Two recognitions agree when their offsets differ by at most this, metres …
    pub fix_tolerance_m: f64,
    /// … plus this fraction of the odometry path between them (its drift), metres per metre.
    pub fix_tolerance_per_metre: f64,
    /// Recognitions older than this much odometry path are forgotten, metres.
    pub fix_window_m: f64,
    /// During a dive, once motion odometry did not measure (a DVL gap, bridged or lost) has grown the position σ by
    /// this much, recognitions of mapped places are gathered the same way until they agree; a fix that the
    /// loop-closure gate allows re-anchors the estimate there (the pose cells reset at the place, the map closes the
    /// loop); 0: never, metres.
    pub reanchor_sigma_m: f64,
    /// Also re-anchor, without a DVL gap, when registered recognitions (their offset from where the template was
    /// learned measured) of places mapped at least `fix_window_m` of path ago all put the estimate farther from
    /// them than `experience_map.match_distance_m` (where the map's visits no longer close the loop: a heading or
    /// DVL scale error drifted it, or motion was lost unnoticed) and agree on where it is; the loop-closure gate
    /// bounds the jump.
    pub reanchor_when_displaced: bool,
}

impl Default for RelocalisationParams {
    fn default() -> Self {
        Self {
            fix_recognitions: 3,
            fix_distinct_views: 2,
            fix_tolerance_m: 1.0,
            fix_tolerance_per_metre: 0.05,
            fix_window_m: 30.0,
            reanchor_sigma_m: 0.5,
            reanchor_when_displaced: true,
        }
    }
}

impl Params {
    /// Parses a TOML parameter file (missing keys take their defaults) and validates it.
    pub fn from_toml_str(text: &str) -> Result<Self, ParamsError> {
        let params: Params = toml::from_str(text).map_err(|e| ParamsError::Parse(e.to_string()))?;
        params.validate()?;
        Ok(params)
    }

    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), ParamsError> {
        let p = &self.pose_cells;
        for (key, n) in [
            ("pose_cells.n_x", p.n_x),
            ("pose_cells.n_y", p.n_y),
            ("pose_cells.n_z", p.n_z),
            ("pose_cells.n_yaw", p.n_yaw),
        ] {
            check(key, n as f64, (1..=255).contains(&n), "must be 1 ..= 255 cells")?;
        }
        check(
            "pose_cells.n_x*n_y*n_z*n_yaw",
            (p.n_x * p.n_y * p.n_z * p.n_yaw) as f64,
            p.n_x * p.n_y * p.n_z * p.n_yaw <= 16_000_000,
            "the network must have at most 16 million cells",
        )?;
        positive("pose_cells.cell_size_xy_m", p.cell_size_xy_m)?;
        positive("pose_cells.cell_size_z_m", p.cell_size_z_m)?;
        for (key, taps) in [("pose_cells.excite_taps", p.excite_taps), ("pose_cells.inhibit_taps", p.inhibit_taps)] {
            check(key, taps as f64, taps % 2 == 1 && taps <= 31, "must be odd and at most 31")?;
        }
        positive("pose_cells.excite_sigma_cells", p.excite_sigma_cells)?;
        positive("pose_cells.inhibit_sigma_cells", p.inhibit_sigma_cells)?;
        let w = p.inhibit_weight;
        check("pose_cells.inhibit_weight", w, (0.0..1.0).contains(&w), "must be in [0, 1)")?;
        let g = p.global_inhibition;
        check("pose_cells.global_inhibition", g, (0.0..1.0).contains(&g), "must be in [0, 1)")?;
        let hw = p.decode_half_window_cells;
        check("pose_cells.decode_half_window_cells", hw as f64, hw <= 20, "must be at most 20")?;

        let v = &self.view_cells;
        positive("view_cells.init_energy", v.init_energy)?;
        positive("view_cells.max_energy", v.max_energy)?;
        check(
            "view_cells.max_energy",
            v.max_energy,
            v.max_energy >= v.init_energy,
            "must be at least view_cells.init_energy",
        )?;
        non_negative("view_cells.hebbian_rate", v.hebbian_rate)?;
        let n = v.max_link_entries;
        check("view_cells.max_link_entries", n as f64, (1..=65_536).contains(&n), "must be 1 ..= 65536")?;
        let a = v.link_min_activity;
        check("view_cells.link_min_activity", a, (0.0..1.0).contains(&a), "must be in [0, 1)")?;
        non_negative("view_cells.active_decay", v.active_decay)?;
        non_negative("view_cells.familiarity_decay_per_s", v.familiarity_decay_per_s)?;
        let f = v.max_familiarity;
        check("view_cells.max_familiarity", f, (0.0..1.0).contains(&f), "must be in [0, 1)")?;
        let s = v.min_score;
        check("view_cells.min_score", s, (0.0..=1.0).contains(&s), "must be in [0, 1]")?;
        let n = v.max_pending_views;
        check("view_cells.max_pending_views", n as f64, (1..=100_000).contains(&n), "must be 1 ..= 100000")?;
        positive("view_cells.max_pending_view_age_s", v.max_pending_view_age_s)?;

        let e = &self.experience_map;
        positive("experience_map.create_distance_m", e.create_distance_m)?;
        positive("experience_map.create_depth_m", e.create_depth_m)?;
        positive("experience_map.create_yaw_rad", e.create_yaw_rad)?;
        positive("experience_map.match_distance_m", e.match_distance_m)?;
        positive("experience_map.match_depth_m", e.match_depth_m)?;
        positive("experience_map.match_yaw_rad", e.match_yaw_rad)?;
        check(
            "experience_map.view_max_age_s",
            e.view_max_age_s,
            e.view_max_age_s.is_finite() && e.view_max_age_s > 0.0,
            "must be > 0",
        )?;
        positive("experience_map.closure_view_sigma_m", e.closure_view_sigma_m)?;
        positive("experience_map.closure_view_sigma_yaw_rad", e.closure_view_sigma_yaw_rad)?;
        non_negative("experience_map.closure_view_max_turn_rad", e.closure_view_max_turn_rad)?;
        positive("experience_map.closure_image_sigma_yaw_rad", e.closure_image_sigma_yaw_rad)?;
        positive("experience_map.closure_image_sigma_m", e.closure_image_sigma_m)?;
        positive("experience_map.link_sigma_m", e.link_sigma_m)?;
        non_negative("experience_map.made_position_weight", e.made_position_weight)?;
        let c = e.view_confirmations;
        check("experience_map.view_confirmations", c as f64, (1..=100).contains(&c), "must be 1 ..= 100")?;
        let v = e.visit_outlasts_views;
        check("experience_map.visit_outlasts_views", v as f64, v <= 1, "must be 0 or 1")?;
        let s = e.max_sweeps_per_step;
        check("experience_map.max_sweeps_per_step", s as f64, s <= 10_000, "must be at most 10000")?;
        let f = e.full_sweeps_max_links;
        check("experience_map.full_sweeps_max_links", f as f64, f <= 1_000_000_000, "must be at most 1000000000")?;
        let b = e.correction_budget_links_per_step;
        check(
            "experience_map.correction_budget_links_per_step",
            b as f64,
            (1..=1_000_000_000).contains(&b),
            "must be 1 ..= 1000000000 link relaxations",
        )?;
        positive("experience_map.correction_tolerance_m", e.correction_tolerance_m)?;
        positive("experience_map.correction_tolerance_rad", e.correction_tolerance_rad)?;

        let u = &self.uncertainty;
        positive("uncertainty.base_m", u.base_m)?;
        non_negative("uncertainty.per_metre", u.per_metre)?;
        non_negative("uncertainty.per_second", u.per_second)?;
        non_negative("uncertainty.random_walk_m_per_sqrt_s", u.random_walk_m_per_sqrt_s)?;
        non_negative("uncertainty.bridged_mps", u.bridged_mps)?;
        non_negative("uncertainty.lost_mps", u.lost_mps)?;
        non_negative("uncertainty.camera_mps", u.camera_mps)?;
        non_negative("uncertainty.max_closure_sigmas", u.max_closure_sigmas)?;
        check(
            "uncertainty.max_m",
            u.max_m,
            u.max_m.is_finite() && u.max_m >= u.base_m,
            "must be ≥ uncertainty.base_m",
        )?;
        positive("uncertainty.yaw_base_rad", u.yaw_base_rad)?;
        non_negative("uncertainty.yaw_per_second", u.yaw_per_second)?;

        let o = &self.odometry;
        positive("odometry.max_integration_interval_s", o.max_integration_interval_s)?;
        positive("odometry.max_speed_mps", o.max_speed_mps)?;
        let r = &self.relocalisation;
        check("relocalisation.fix_recognitions", r.fix_recognitions as f64, r.fix_recognitions >= 2, "must be ≥ 2")?;
        check(
            "relocalisation.fix_distinct_views",
            r.fix_distinct_views as f64,
            (1..=r.fix_recognitions).contains(&r.fix_distinct_views),
            "must be 1 ..= relocalisation.fix_recognitions",
        )?;
        positive("relocalisation.fix_tolerance_m", r.fix_tolerance_m)?;
        non_negative("relocalisation.fix_tolerance_per_metre", r.fix_tolerance_per_metre)?;
        positive("relocalisation.fix_window_m", r.fix_window_m)?;
        non_negative("relocalisation.reanchor_sigma_m", r.reanchor_sigma_m)?;
        Ok(())
    }
}

/// `value` must be finite and `ok`; otherwise an error naming `key` with `reason`.
pub fn check(key: &'static str, value: f64, ok: bool, reason: &'static str) -> Result<(), ParamsError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ParamsError::OutOfRange { key, value: value.to_string(), reason })
    }
}

/// `value` must be a finite number > 0.
pub fn positive(key: &'static str, value: f64) -> Result<(), ParamsError> {
    check(key, value, value > 0.0, "must be a finite number > 0")
}

/// `value` must be a finite number ≥ 0.
pub fn non_negative(key: &'static str, value: f64) -> Result<(), ParamsError> {
    check(key, value, value >= 0.0, "must be a finite number ≥ 0")
}
