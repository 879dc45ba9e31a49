//! The Hippo 3D step: one synchronous, deterministic object fed timestamped inputs.
//!
//! Frames: the map frame is NED with its origin at the first odometry sample's position and its axes those of the
//! attitude sensor (so the published yaw starts equal to the compass yaw); the body frame is FRD. Odometry is
//! integrated in the `odom` frame (dead reckoning, same origin); the experience map corrects it.
//!
//! A step per odometry sample: the view observations buffered since the last step are applied (learning and
//! injection), then the pose cells run their attractor dynamics and path integration, the centre is decoded, the
//! experience map is updated and corrected, and the published pose is the current experience's pose composed with
//! the odometry since that experience.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::experience_map::{
    level_pose, yaw_of, ClosureGate, Experience, ExperienceMap, MapChange, MapError, VisitGeometry,
};
use super::params::{Params, ParamsError};
use super::pose_cells::{wrapped_delta, CellCoord, PoseCellMotion, PoseCells};
use super::view_cells::{TemplateId, ViewActivation, ViewCells, ViewCellsError};

/// Body motion of one odometry sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum BodyMotion {
    /// Body-frame (FRD) velocity, metres per second, held over the interval since the previous sample.
    Velocity(Vector3<f64>),
    /// Body-frame (FRD) translation since the previous sample, metres.
    Delta(Vector3<f64>),
}

/// One odometry sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OdometryInput {
    /// Data time, µs (strictly increasing).
    pub t_us: u64,
    /// The motion since the previous sample.
    pub motion: BodyMotion,
    /// Attitude: the rotation from the body frame (FRD) to NED.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Depth below the surface from a pressure sensor, metres (down positive), when there is one.
    pub depth_m: Option<f64>,
    /// Seconds of this sample's interval whose motion the DVL did not measure but was bridged by holding the last
    /// body velocity (already in `motion`); grows the position σ by `uncertainty.bridged_mps` per second.
    #[serde(default)]
    pub bridged_s: f64,
    /// Seconds of this sample's interval whose motion is lost (not in `motion`: a gap too long to bridge, refused
    /// odometry); grows the position σ by `uncertainty.lost_mps` per second.
    #[serde(default)]
    pub lost_s: f64,
    /// Seconds of this sample's interval whose motion the DVL did not measure but the camera did, registering
    /// successive images on the seabed (already in `motion`); grows the position σ by `uncertainty.camera_mps`
    /// per second.
    #[serde(default)]
    pub camera_s: f64,
}

impl OdometryInput {
    /// Seconds of an interval of `dt_s` seconds ending at this sample whose motion the DVL measured (not bridged,
    /// lost or measured by the camera).
    fn measured_s(&self, dt_s: f64) -> f64 {
        (dt_s - self.bridged_s - self.lost_s - self.camera_s).max(0.0)
    }
}

/// One view observation: which template the camera saw, and how well it matched.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewInput {
    /// Data time, µs.
    pub t_us: u64,
    /// The template (a new id creates a new view cell).
    pub template: TemplateId,
    /// Match strength in [0, 1] (1 for the template-id benchmark).
    pub score: f64,
    /// For a recognised template, when the front end measured it: the body's heading now minus its heading when
    /// the template was learned, radians (a downward-looking camera's registration on the seabed).
    #[serde(default)]
    pub heading_change_rad: Option<f64>,
    /// … and, when measured with it, where the body is from where it was when the template was learned, in the
    /// level body frame then (forward, starboard), metres.
    #[serde(default)]
    pub offset_from_template_m: Option<[f64; 2]>,
}

impl ViewInput {
    /// A view of `template` at `t_us` with match strength `score`, whose turn and offset from the template were not
    /// measured.
    pub fn unmeasured(t_us: u64, template: TemplateId, score: f64) -> Self {
        Self { t_us, template, score, heading_change_rad: None, offset_from_template_m: None }
    }
}

/// An input the core refuses.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum InputError {
    /// A field is NaN or infinite.
    #[error("{0} is not finite")]
    NonFinite(&'static str),
    /// A timestamp is not after the previous one.
    #[error("timestamp {now_us} µs is not after the previous {previous_us} µs")]
    OutOfOrder {
        /// The previous accepted timestamp, µs.
        previous_us: u64,
        /// The refused timestamp, µs.
        now_us: u64,
    },
    /// A speed above `odometry.max_speed_mps`.
    #[error("speed {speed_mps:.2} m/s is above the limit {limit_mps:.2} m/s")]
    AbsurdSpeed {
        /// The implied speed, metres per second.
        speed_mps: f64,
        /// The limit, metres per second.
        limit_mps: f64,
    },
    /// A match score outside [0, 1].
    #[error("view score {0} is outside [0, 1]")]
    BadScore(f64),
    /// Seconds of an interval (bridged, lost, measured by the camera) that are negative or not finite.
    #[error("{0} of {1} s is not a duration")]
    BadSeconds(&'static str, f64),
}

/// A change of the map reported by a step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum MapEvent {
    /// A new experience.
    NewExperience {
        /// Its id.
        id: usize,
        /// Its view cell.
        view: Option<usize>,
    },
    /// A new link between experiences.
    NewLink {
        /// Source experience.
        from: usize,
        /// Target experience.
        to: usize,
    },
    /// A loop closure: the current experience was linked to an existing one and the map corrected.
    LoopClosure {
        /// The experience the vehicle was at.
        from: usize,
        /// The existing experience it recognised.
        to: usize,
        /// How far the published position jumped, metres.
        jump_m: f64,
    },
    /// The vehicle was found on a map loaded from an earlier dive ([`Hippo3d::begin_dive`]): from this step on the
    /// published pose is in the map's frame.
    Relocalised {
        /// The experience it was found at.
        experience: usize,
        /// The recognitions that agreed.
        recognitions: usize,
        /// How far the published position moved from the provisional frame, metres.
        jump_m: f64,
    },
    /// A new view cell (template).
    NewViewCell {
        /// Its index.
        cell: usize,
        /// Its template.
        template: TemplateId,
    },
}

/// The output of one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepOutput {
    /// Data time, µs.
    pub t_us: u64,
    /// The published pose: map (NED) from body (FRD), the map's position and yaw with the sensor's roll and pitch.
    pub map_from_body: Isometry3<f64>,
    /// Dead reckoning: odometry frame from body.
    pub odom_from_body: Isometry3<f64>,
    /// One-sigma position uncertainty, metres.
    pub position_sigma_m: f64,
    /// One-sigma yaw uncertainty, radians.
    pub yaw_sigma_rad: f64,
    /// The current experience (while the vehicle is not yet found on a loaded map, the map's last one).
    pub experience: usize,
    /// The pose is in the map's frame; false while a map loaded from an earlier dive has not yet found the vehicle
    /// (the pose is then in this dive's provisional frame: its odometry from where it started).
    #[serde(default = "yes")]
    pub on_map: bool,
    /// The decoded pose-cell centre, cells.
    pub centre: CellCoord,
    /// The view activations applied in this step.
    pub views: Vec<ViewActivation>,
    /// View observations dropped since the previous step instead of applied: beyond
    /// `view_cells.max_pending_views` waiting, older than `view_cells.max_pending_view_age_s` by this sample, or
    /// seen before motion this sample lost (`OdometryInput::lost_s`: no odometry relates that place to the body).
    #[serde(default)]
    pub dropped_views: usize,
    /// What changed in the map.
    pub events: Vec<MapEvent>,
}

/// State carried between odometry samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct OdometryState {
    t_us: u64,
    ned_from_body: UnitQuaternion<f64>,
    depth_m: Option<f64>,
    /// Dead-reckoned position in the odometry frame (NED), metres.
    position: Vector3<f64>,
    /// Odometry pose (position + yaw) when the current experience became current.
    odom_at_experience: Isometry3<f64>,
    /// Position σ grown since the last loop closure (or the start): horizontal path, time and unmeasured motion,
    /// metres; and when that closure was, µs.
    sigma_growth_m: f64,
    closure_t_us: u64,
    /// When `sigma_growth_m` last started again (a move to a recognised experience, a re-anchoring, the start), µs:
    /// experiences made since were placed by the same dead reckoning as the estimate.
    #[serde(default)]
    sigma_since_us: u64,
    /// How well the map knows the place the estimate was last placed on (a recognised experience made before the
    /// chain of `sigma_since_us`, a re-anchoring's or a fix's experience): its σ relative to the map's origin
    /// ([`ExperienceMap::sigma_from_origin_m`]), metres; 0 before the first. The gate and the fusion weigh the
    /// estimate against the map (`sigma_growth_m`); the published σ, against the world, adds this in quadrature.
    #[serde(default)]
    map_sigma_m: f64,
    /// Odometry path length since the map began (a dive on a loaded map goes on from it), metres.
    #[serde(default)]
    path_m: f64,
    /// Position σ grown from motion odometry did not measure (bridged or lost) since the estimate was last
    /// re-anchored or confirmed by agreeing recognitions, metres (`relocalisation.reanchor_sigma_m`).
    #[serde(default)]
    unverified_m: f64,
    /// Position σ grown from motion odometry did not measure since `odom_at_experience`, metres: the link made from
    /// the current experience carries it ([`crate::experience_map::Link::unmeasured_m`]).
    #[serde(default)]
    unmeasured_since_experience_m: f64,
    /// When `unverified_m` began to grow from zero (the start of the DVL gap), µs: experiences made since were
    /// placed from the displaced estimate and cannot re-anchor it.
    #[serde(default)]
    unverified_since_us: u64,
}

/// The Hippo 3D SLAM: pose cells, view cells and the experience map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hippo3d {
    params: Params,
    pose_cells: PoseCells,
    view_cells: ViewCells,
    map: Option<ExperienceMap>,
    odometry: Option<OdometryState>,
    /// Views waiting for the next odometry sample, in time order (at most `view_cells.max_pending_views`).
    pending_views: Vec<ViewInput>,
    /// Views dropped since the last step (reported by the next one).
    #[serde(default)]
    dropped_views: usize,
    /// The view cell the map treats as current (confirmed by `view_confirmations` consecutive observations).
    active_view: Option<usize>,
    /// The last observed view cell and how many consecutive observations it has had.
    view_streak: Option<(usize, usize)>,
    /// When a view was last observed, µs.
    #[serde(default)]
    last_view_us: Option<u64>,
    last_view_t_us: Option<u64>,
    /// While the vehicle is not yet found on a map from an earlier dive: the recognitions so far.
    #[serde(default)]
    relocalisation: Option<Relocalisation>,
    /// The depth at the map's origin (its first sample), metres: the map's z is depth below it, so a later dive's
    /// depth sensor places it on the map's z directly.
    #[serde(default)]
    depth_datum_m: Option<f64>,
    /// During a dive, while the position σ is large: recognitions of mapped places that may re-anchor the estimate
    /// (`relocalisation.reanchor_sigma_m`).
    #[serde(default)]
    reanchor: Relocalisation,
    /// The current visit of a view cell: its consecutive observations so far.
    #[serde(default)]
    visit: Option<ViewVisit>,
    /// The view cell learned last, with the odometry pose (NED metres, yaw radians) and the time (µs) of its first
    /// observation, until the map makes its experience: that experience is placed where the view was learned, not
    /// where its confirmations (`experience_map.view_confirmations`) came in.
    #[serde(default)]
    learning: Option<(usize, Isometry3<f64>, u64)>,
}

/// Consecutive observations of one view cell, with the odometry poses (NED metres, yaw radians) of the first and
/// the last: at its end, where the view was recognised ([`ExperienceMap::place_visit`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ViewVisit {
    view_cell: usize,
    /// The view cell was new at the visit's first observation: the visit is where its template was learned.
    learned: bool,
    /// The last experience of the view that the pose cells chose during the visit (a recognition they agree
    /// with).
    #[serde(default)]
    agreed: Option<usize>,
    first: Isometry3<f64>,
    last: Isometry3<f64>,
    /// How far the heading turned between the visit's observations, summed, radians.
    #[serde(default)]
    turn_rad: f64,
    /// The odometry headings at which the template was learned, as the observations that measured their heading
    /// change put it (heading then − the change): Σ sin, Σ cos and their count.
    #[serde(default)]
    learned_heading: [f64; 3],
    /// The odometry positions (north, east) at which the template was learned, as the observations that measured
    /// their offset from it put them: Σ north, Σ east and their count.
    #[serde(default)]
    learned_position: [f64; 3],
    /// Another view cell observed once since the last observation of this one, where (odometry) and whether it
    /// was new. With `experience_map.visit_outlasts_views` = 1, one observation of another view (a wrong match, as
    /// a front end makes) does not end a visit; a second one does, and the next visit starts from it.
    #[serde(default)]
    interrupted: Option<(usize, bool, Isometry3<f64>)>,
}

impl ViewVisit {
    /// Follows an observation of `cell` (`is_new`: just learned) at the odometry pose `at` in the visit under way;
    /// returns the visit that this observation ended, if any.
    /// `outlasts`: whether the visit outlasts one observation of another view (else that ends it).
    /// `measured`: the observation's measured heading change from the template and offset from it, if any
    /// ([`ViewInput`]).
    fn observe(
        visit: &mut Option<ViewVisit>,
        cell: usize,
        is_new: bool,
        at: Isometry3<f64>,
        measured: (Option<f64>, Option<[f64; 2]>),
        outlasts: bool,
    ) -> Option<ViewVisit> {
        let learned_at = |heading: &mut [f64; 3], position: &mut [f64; 3]| {
            let Some((yaw, place)) = learned_place(&at, measured) else { return };
            let (s, c) = yaw.sin_cos();
            *heading = [heading[0] + s, heading[1] + c, heading[2] + 1.0];
            if let Some([north, east]) = place {
                *position = [position[0] + north, position[1] + east, position[2] + 1.0];
            }
        };
        match visit {
            Some(v) if v.view_cell == cell => {
                v.turn_rad += heading_change(&v.last, &at);
                v.last = at;
                v.interrupted = None;
                learned_at(&mut v.learned_heading, &mut v.learned_position);
                None
            }
            Some(v) if outlasts && v.interrupted.is_none() => {
                v.interrupted = Some((cell, is_new, at));
                None
            }
            _ => {
                let (view_cell, learned, first) = match visit.as_ref().and_then(|v| v.interrupted) {
                    Some((other, new, first)) if other == cell => (other, new, first),
                    _ => (cell, is_new, at),
                };
                let turn_rad = heading_change(&first, &at);
                let (mut learned_heading, mut learned_position) = ([0.0; 3], [0.0; 3]);
                learned_at(&mut learned_heading, &mut learned_position);
                visit.replace(ViewVisit {
                    view_cell,
                    learned,
                    agreed: None,
                    first,
                    last: at,
                    turn_rad,
                    learned_heading,
                    learned_position,
                    interrupted: None,
                })
            }
        }
    }

    /// The odometry heading at which the visit's template was learned, from the observations that measured it
    /// (their circular mean), radians.
    fn learned_heading(&self) -> Option<f64> {
        let [s, c, n] = self.learned_heading;
        (n > 0.0).then(|| s.atan2(c))
    }

    /// The odometry position (north, east) at which the visit's template was learned, from the observations that
    /// measured it (their mean), metres.
    fn learned_position(&self) -> Option<[f64; 2]> {
        let [n, e, k] = self.learned_position;
        (k > 0.0).then(|| [n / k, e / k])
    }

    /// The odometry pose at the visit's middle (level).
    fn middle(&self) -> Isometry3<f64> {
        let (a, b) = (&self.first, &self.last);
        let yaw_a = yaw_of(&a.rotation);
        let yaw = yaw_a + 0.5 * wrapped_delta(yaw_of(&b.rotation), yaw_a, std::f64::consts::TAU);
        level_pose((a.translation.vector + b.translation.vector) / 2.0, yaw)
    }
}

/// Where and at what heading a template was learned, in the odometry frame, as an observation at odometry pose
/// `at` measured it (`measured`: its heading change from the template, radians, and its offset from it in the
/// level body frame then, forward and starboard, metres, [`ViewInput`]): the heading (radians) and, with the
/// offset, the position (north, east, metres).
fn learned_place(at: &Isometry3<f64>, measured: (Option<f64>, Option<[f64; 2]>)) -> Option<(f64, Option<[f64; 2]>)> {
    let yaw = yaw_of(&at.rotation) - measured.0?;
    let (s, c) = yaw.sin_cos();
    // The body then was `offset` behind the body now, in its own heading's frame.
    let place = measured.1.map(|[forward, right]| {
        [at.translation.vector.x - (c * forward - s * right), at.translation.vector.y - (s * forward + c * right)]
    });
    Some((yaw, place))
}

/// Where, in odometry, the template of `view` seen at odometry pose `odom_now` was learned, as its registration
/// measured it (at the depth now), metres; `None` when the registration did not measure it.
fn measured_learned_at(odom_now: &Isometry3<f64>, view: &ViewInput) -> Option<Vector3<f64>> {
    let measured = (view.heading_change_rad, view.offset_from_template_m);
    match learned_place(odom_now, measured) {
        Some((_, Some([north, east]))) => Some(Vector3::new(north, east, odom_now.translation.vector.z)),
        _ => None,
    }
}

/// Where, in odometry, the template of `view` seen at odometry pose `odom_now` was learned, as its registration
/// measured it (at the depth now), or else the odometry position now, metres.
fn recognised_at(odom_now: &Isometry3<f64>, view: &ViewInput) -> Vector3<f64> {
    measured_learned_at(odom_now, view).unwrap_or(odom_now.translation.vector)
}

/// The absolute change of heading from pose `a` to pose `b`, radians.
fn heading_change(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    wrapped_delta(yaw_of(&b.rotation), yaw_of(&a.rotation), std::f64::consts::TAU).abs()
}

fn yes() -> bool {
    true
}

/// The search for the vehicle on a loaded map, or for where to re-anchor it during a dive
/// ([`crate::params::RelocalisationParams`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct Relocalisation {
    /// Recognised views of mapped places, oldest first, within `fix_window_m` of path.
    recognitions: Vec<Recognition>,
    /// During a dive: the re-anchoring search they were gathered for.
    #[serde(default)]
    reanchoring: Option<Reanchoring>,
}

/// Why the estimate may need re-anchoring during a dive ([`Hippo3d::reanchor`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
enum Reanchoring {
    /// Motion odometry did not measure (a DVL gap, bridged or lost) grew σ by `reanchor_sigma_m`.
    AfterLoss,
    /// Recognitions of places mapped long ago may show the estimate farther from them than the map matches.
    Displaced,
}

/// One recognised view of a mapped place, with the offsets (map position − odometry position, NED metres) it
/// proposes: one per experience of its view cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Recognition {
    view_cell: usize,
    /// Odometry path length when it was seen, metres.
    path_m: f64,
    /// Odometry position when it was seen, NED metres.
    #[serde(default)]
    at: Vector3<f64>,
    offsets: Vec<(usize, Vector3<f64>)>,
}

impl Recognition {
    /// A view of `view_cell` seen now, if it is a mapped place: one offset per experience of the view that
    /// `independent` accepts (one placed from the estimate as it is now would only confirm it: after a DVL gap,
    /// those made since it began; while the estimate drifts, those of the current pass). `at`: where, in odometry,
    /// the view's template was learned, as the registration on the seabed measured it, or else the odometry
    /// position now.
    fn of(
        map: &ExperienceMap,
        view_cell: usize,
        at: Vector3<f64>,
        state: &OdometryState,
        independent: impl Fn(&Experience) -> bool,
    ) -> Option<Self> {
        let offsets: Vec<(usize, Vector3<f64>)> = map
            .experiences_of_view(view_cell)
            .iter()
            .filter(|&&id| independent(&map.experiences()[id]))
            .map(|&id| (id, map.experiences()[id].map_from_experience.translation.vector - at))
            .collect();
        (!offsets.is_empty()).then_some(Self { view_cell, path_m: state.path_m, at, offsets })
    }
}

/// A saved state that cannot be loaded.
#[derive(Debug, Error)]
pub enum StateError {
    /// Not a valid state file (this includes a map or view cells that do not hold together).
    #[error("state: {0}")]
    Format(#[from] serde_json::Error),
    /// Its parameters are invalid.
    #[error("state: {0}")]
    Params(#[from] ParamsError),
    /// Its experience map does not hold together.
    #[error("state: {0}")]
    Map(#[from] MapError),
    /// Its view cells do not hold together or link outside the network.
    #[error("state: {0}")]
    ViewCells(#[from] ViewCellsError),
    /// Its parts do not fit together.
    #[error("state: {0}")]
    Inconsistent(&'static str),
}

impl Hippo3d {
    /// A fresh SLAM with validated parameters.
    pub fn new(params: Params) -> Result<Self, ParamsError> {
        params.validate()?;
        let centre = CellCoord {
            x: (params.pose_cells.n_x / 2) as f64,
            y: (params.pose_cells.n_y / 2) as f64,
            z: (params.pose_cells.n_z / 2) as f64,
            yaw: 0.0,
        };
        Ok(Self {
            pose_cells: PoseCells::new(&params.pose_cells, centre),
            view_cells: ViewCells::new(&params.view_cells),
            map: None,
            odometry: None,
            pending_views: Vec::new(),
            dropped_views: 0,
            active_view: None,
            view_streak: None,
            last_view_us: None,
            last_view_t_us: None,
            relocalisation: None,
            depth_datum_m: None,
            reanchor: Relocalisation::default(),
            visit: None,
            learning: None,
            params,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The pose-cell network.
    pub fn pose_cells(&self) -> &PoseCells {
        &self.pose_cells
    }

    /// The view cells.
    pub fn view_cells(&self) -> &ViewCells {
        &self.view_cells
    }

    /// The experience map (none before the first odometry sample).
    pub fn experience_map(&self) -> Option<&ExperienceMap> {
        self.map.as_ref()
    }

    /// Starts a new dive on the map this SLAM holds (a map saved at the end of an earlier dive of the site and loaded
    /// again): the odometry starts again where the vehicle is, which may be anywhere on the site. Until recognised
    /// views of mapped places agree on where it is ([`crate::params::RelocalisationParams`]) the published pose is
    /// in a provisional frame (`StepOutput::on_map` false) and the map does not grow; then a
    /// [`MapEvent::Relocalised`] puts it on the map, and the map grows and is corrected with the new dive. Without
    /// a map (no odometry step yet) there is nothing to find the vehicle on, and the dive starts a map as usual.
    pub fn begin_dive(&mut self) {
        if self.map.is_none() {
            return;
        }
        self.odometry = None;
        self.pending_views.clear();
        self.dropped_views = 0;
        self.active_view = None;
        self.view_streak = None;
        self.visit = None;
        self.learning = None;
        self.last_view_us = None;
        self.last_view_t_us = None;
        self.relocalisation = Some(Relocalisation::default());
        self.reanchor = Relocalisation::default();
    }

    /// Takes new settings for what does not shape the network: the experience map's matching and correction,
    /// uncertainty, odometry and relocalisation (a loaded map with this run's parameter file). The pose-cell and
    /// view-cell parameters must stay the state's own.
    pub fn retune(&mut self, params: Params) -> Result<(), StateError> {
        params.validate()?;
        if params.pose_cells != self.params.pose_cells || params.view_cells != self.params.view_cells {
            return Err(StateError::Inconsistent("the pose-cell and view-cell parameters are the state's own"));
        }
        if let Some(map) = &mut self.map {
            map.set_params(params.experience_map.clone());
        }
        self.params = params;
        Ok(())
    }

    /// Whether the vehicle is still to be found on a loaded map (see [`Hippo3d::begin_dive`]).
    pub fn seeking_fix(&self) -> bool {
        self.relocalisation.is_some()
    }

    /// Queues a view observation; it is applied in the next step. Views must come in time order. At most
    /// `view_cells.max_pending_views` wait (while odometry is missing): the oldest is dropped for a new one.
    pub fn add_view(&mut self, view: ViewInput) -> Result<(), InputError> {
        if !view.score.is_finite() {
            return Err(InputError::NonFinite("view score"));
        }
        if view.heading_change_rad.is_some_and(|h| !h.is_finite()) {
            return Err(InputError::NonFinite("view heading change"));
        }
        if view.offset_from_template_m.is_some_and(|o| !o.iter().all(|v| v.is_finite())) {
            return Err(InputError::NonFinite("view offset from its template"));
        }
        if !(0.0..=1.0).contains(&view.score) {
            return Err(InputError::BadScore(view.score));
        }
        if let Some(prev) = self.last_view_t_us {
            if view.t_us < prev {
                return Err(InputError::OutOfOrder { previous_us: prev, now_us: view.t_us });
            }
        }
        self.last_view_t_us = Some(view.t_us);
        if self.pending_views.len() >= self.params.view_cells.max_pending_views {
            let excess = self.pending_views.len() + 1 - self.params.view_cells.max_pending_views;
            self.pending_views.drain(..excess);
            self.dropped_views += excess;
        }
        self.pending_views.push(view);
        Ok(())
    }

    /// One step on an odometry sample.
    pub fn step(&mut self, input: &OdometryInput) -> Result<StepOutput, InputError> {
        self.check(input)?;
        let yaw_now = yaw_of(&input.ned_from_body);
        let mut events = Vec::new();

        let Some(prev) = self.odometry.clone() else {
            return Ok(self.start(input, yaw_now));
        };

        // The motion since the previous sample.
        let dt_s = (input.t_us - prev.t_us) as f64 * 1e-6;
        let body_m = match input.motion {
            BodyMotion::Velocity(v) => v * dt_s.min(self.params.odometry.max_integration_interval_s),
            BodyMotion::Delta(d) => d,
        };
        let ned_from_body_mid = prev.ned_from_body.slerp(&input.ned_from_body, 0.5);
        let step_ned = ned_from_body_mid * body_m;
        let yaw_mid = yaw_of(&ned_from_body_mid);
        let (s, c) = yaw_mid.sin_cos();
        let forward = c * step_ned.x + s * step_ned.y;
        let right = -s * step_ned.x + c * step_ned.y;
        let down = match (prev.depth_m, input.depth_m) {
            (Some(a), Some(b)) => b - a,
            _ => step_ned.z,
        };
        let dyaw = wrapped_delta(yaw_now, yaw_of(&prev.ned_from_body), std::f64::consts::TAU);
        let position = prev.position + Vector3::new(step_ned.x, step_ned.y, down);
        let motion = PoseCellMotion {
            heading_frame_xy_m: [forward, right],
            down_m: down,
            dyaw_rad: dyaw,
            attitude_yaw_rad: yaw_now,
        };
        let mut state = OdometryState {
            t_us: input.t_us,
            ned_from_body: input.ned_from_body,
            depth_m: input.depth_m,
            position,
            odom_at_experience: prev.odom_at_experience,
            sigma_growth_m: self.grown_sigma(prev.sigma_growth_m, step_ned.x.hypot(step_ned.y), dt_s, input),
            closure_t_us: prev.closure_t_us,
            sigma_since_us: prev.sigma_since_us,
            map_sigma_m: prev.map_sigma_m,
            path_m: prev.path_m + Vector3::new(step_ned.x, step_ned.y, down).norm(),
            unverified_m: prev.unverified_m + self.unmeasured_growth(input),
            unmeasured_since_experience_m: prev.unmeasured_since_experience_m + self.unmeasured_growth(input),
            unverified_since_us: if prev.unverified_m > 0.0 { prev.unverified_since_us } else { prev.t_us },
        };
        if self.relocalisation.is_some() {
            self.pose_cells.step(&motion);
            return Ok(self.seek_fix(state, input));
        }

        // Views: learning and injection; a view that waited too long (odometry was missing) is dropped.
        let max_wait_us = (self.params.view_cells.max_pending_view_age_s * 1e6) as u64;
        // A view seen before motion was lost (a DVL gap too long to bridge: the gap's time comes before the
        // sample's last, measured, interval) was seen at a place that odometry cannot relate to the body now.
        let placeable_from_us =
            if input.lost_s > 0.0 { input.t_us.saturating_sub((input.measured_s(dt_s) * 1e6) as u64) } else { 0 };
        let waiting = self.pending_views.len();
        self.pending_views.retain(|v| input.t_us.saturating_sub(v.t_us) <= max_wait_us && v.t_us >= placeable_from_us);
        let dropped_views = std::mem::take(&mut self.dropped_views) + waiting - self.pending_views.len();
        let mut views = Vec::with_capacity(self.pending_views.len());
        let mut recognised = Vec::new();
        if input.lost_s > 0.0 {
            self.visit = None; // odometry cannot relate the places before the loss to the body now
            self.learning = None;
        }
        let odom_now = level_pose(position, yaw_now);
        let mut ended_visit = None;
        for view in std::mem::take(&mut self.pending_views) {
            self.last_view_us = Some(self.last_view_us.map_or(view.t_us, |t| t.max(view.t_us)));
            // A view injects once the map would take it (`view_confirmations` consecutive observations), as its
            // experience and its loop closure wait for that: a wrong match of a place learned elsewhere, as a front
            // end makes one frame in a few, would otherwise drag the packet there before the next right view, and
            // the pose cells would choose experiences from where it was dragged.
            let streak = match (self.view_streak, self.view_cells.cell_of(view.template)) {
                (Some((cell, n)), Some(this)) if cell == this => n + 1,
                _ => 1,
            };
            let confirmed = streak >= self.params.experience_map.view_confirmations;
            let activation =
                self.view_cells.observe(view.template, view.score, view.t_us, &mut self.pose_cells, confirmed);
            let outlasts = self.params.experience_map.visit_outlasts_views > 0;
            let measured = (view.heading_change_rad, view.offset_from_template_m);
            ended_visit =
                ViewVisit::observe(&mut self.visit, activation.cell, activation.is_new, odom_now, measured, outlasts)
                    .or(ended_visit);
            if activation.is_new {
                self.learning = Some((activation.cell, odom_now, input.t_us));
                events.push(MapEvent::NewViewCell { cell: activation.cell, template: view.template });
            } else {
                let measured = measured_learned_at(&odom_now, &view);
                recognised.push((activation.cell, measured.unwrap_or(odom_now.translation.vector), measured.is_some()));
            }
            self.view_streak = Some((activation.cell, streak));
            if confirmed {
                self.active_view = Some(activation.cell);
            }
            views.push(activation);
        }
        let max_age_us = (self.params.experience_map.view_max_age_s * 1e6) as u64;
        if self.last_view_us.is_none_or(|t| input.t_us.saturating_sub(t) > max_age_us) {
            self.active_view = None;
            ended_visit = self.visit.take().or(ended_visit);
        }

        // Pose cells.
        self.pose_cells.step(&motion);
        let centre = self.pose_cells.decode();

        // Experience map: first where the visit that just ended puts the body, then the pose cells' choice.
        let map = self.map.as_ref().expect("the map exists once odometry has started");
        let published_before =
            map.current_experience().map_from_experience * state.odom_at_experience.inverse() * odom_now;
        let mut moved = false;
        if let Some((visit, agreed)) = ended_visit.filter(|v| !v.learned).and_then(|v| v.agreed.map(|a| (v, a))) {
            let gate = self.closure_gate(&state, input);
            let map = self.map.as_mut().expect("the map exists once odometry has started");
            // Where the template was learned: as the registrations measured it, or else the visit's middle.
            let middle = visit.middle();
            let learned = visit.learned_position().map(|[north, east]| {
                level_pose(Vector3::new(north, east, middle.translation.vector.z), yaw_of(&middle.rotation))
            });
            let current_from_middle = state.odom_at_experience.inverse() * learned.unwrap_or(middle);
            let current_from_body = state.odom_at_experience.inverse() * odom_now;
            let odom_yaw_at_experience = yaw_of(&state.odom_at_experience.rotation);
            let geometry = VisitGeometry {
                turn_rad: visit.turn_rad,
                current_from_learned_yaw_rad: visit.learned_heading().map(|yaw| yaw - odom_yaw_at_experience),
                position_measured: learned.is_some(),
            };
            let placement =
                map.place_visit(agreed, &current_from_middle, geometry, &current_from_body, input.t_us, gate);
            if let Some(change) = placement {
                moved = true;
                self.apply_map_change(change, &mut state, odom_now, published_before, input.t_us, true, &mut events);
            }
        }
        let gate = self.closure_gate(&state, input);
        let map = self.map.as_mut().expect("the map exists once odometry has started");
        // A view cell learned since the newest experience was made and now the map's view, which has no experience
        // yet (so the map makes one): it is made where and when the view was first seen.
        let newest_us = map.experiences().last().map_or(0, |e| e.t_us);
        let learned = self
            .learning
            .filter(|&(cell, _, t_us)| {
                Some(cell) == self.active_view && t_us >= newest_us && map.experiences_of_view(cell).is_empty()
            })
            .map(|(_, pose, t_us)| (pose, t_us));
        let (made_odom, made_us) = learned.unwrap_or((odom_now, input.t_us));
        let current_from_body = state.odom_at_experience.inverse() * made_odom;
        let change = map.update(centre, self.active_view, &current_from_body, made_us, gate);
        if let MapChange::Created { .. } = change {
            self.learning = None;
        }
        if let (MapChange::Associated { to, .. } | MapChange::Moved { to, .. }, Some(visit)) =
            (&change, &mut self.visit)
        {
            if map.experiences()[*to].view == Some(visit.view_cell) {
                visit.agreed = Some(*to);
            }
        }
        // A choice of the pose cells, linked or not, defers the re-anchoring to the next step, as a move always has.
        moved |= matches!(change, MapChange::Associated { .. } | MapChange::Moved { .. });
        // (Only a creation reads `made_odom`, the odometry pose of the new experience; with a learned view, the
        // change is one.)
        self.apply_map_change(change, &mut state, made_odom, published_before, input.t_us, false, &mut events);
        let reanchor_m = self.params.relocalisation.reanchor_sigma_m;
        let search = if reanchor_m > 0.0 && state.unverified_m >= reanchor_m {
            Some(Reanchoring::AfterLoss)
        } else if self.params.relocalisation.reanchor_when_displaced {
            Some(Reanchoring::Displaced)
        } else {
            None
        };
        if search != self.reanchor.reanchoring {
            // Offsets gathered for one search do not hold for the other (a loss moves odometry from the map).
            self.reanchor.recognitions.clear();
            self.reanchor.reanchoring = search;
        }
        match search {
            None => self.reanchor.recognitions.clear(),
            Some(search) if !moved => self.reanchor(&mut state, input, &recognised, gate, search, &mut events),
            Some(_) => {}
        }
        let map = self.map.as_mut().expect("the map exists once odometry has started");
        map.correct();
        let mut output = self.publish(&state, input, events, views, centre);
        output.dropped_views = dropped_views;
        self.odometry = Some(state);
        Ok(output)
    }

    /// What the map needs to know of the estimate now ([`ClosureGate`]).
    fn closure_gate(&self, state: &OdometryState, input: &OdometryInput) -> ClosureGate {
        let u = &self.params.uncertainty;
        ClosureGate {
            path_m: state.path_m,
            sigma_m: self.position_sigma(state),
            world_sigma_m: self.published_sigma(state),
            yaw_sigma_rad: self.yaw_sigma(state, input.t_us),
            depth_measured: input.depth_m.is_some(),
            base_m: u.base_m,
            sigmas: u.max_closure_sigmas,
            unmeasured_m: state.unmeasured_since_experience_m,
            chain_start_us: state.sigma_since_us,
        }
    }

    /// Follows a change of the map in the odometry state (`odom_now`: the odometry pose now): a new experience,
    /// or a move to an existing one, where the body is `body_in_to`. A move that placed the body by a recognition
    /// (`placed`) starts the estimate's σ again from the fused σ; a move of the pose cells' choice keeps it.
    #[allow(clippy::too_many_arguments)]
    fn apply_map_change(
        &mut self,
        change: MapChange,
        state: &mut OdometryState,
        odom_now: Isometry3<f64>,
        published_before: Isometry3<f64>,
        t_us: u64,
        placed: bool,
        events: &mut Vec<MapEvent>,
    ) {
        let map = self.map.as_ref().expect("the map exists once odometry has started");
        match change {
            MapChange::None | MapChange::Associated { .. } => {}
            MapChange::Created { id, link } => {
                state.odom_at_experience = odom_now;
                state.unmeasured_since_experience_m = 0.0;
                events.push(MapEvent::NewExperience { id, view: self.active_view });
                events.push(MapEvent::NewLink { from: map.links()[link].from, to: id });
            }
            MapChange::Moved { from, to, new_link, body_in_to, sigma_m } => {
                state.odom_at_experience = odom_now * body_in_to.inverse();
                state.unmeasured_since_experience_m = 0.0;
                // The estimate is now held by `to`'s place in the map: one made before the estimate's σ last
                // started again is known to the map's σ of it, not to the estimate's.
                if map.experiences()[to].t_us < state.sigma_since_us {
                    state.map_sigma_m = self.sigma_from_origin_m(to);
                }
                if placed {
                    state.sigma_growth_m = (sigma_m - self.params.uncertainty.base_m).max(0.0);
                    state.sigma_since_us = t_us;
                }
                if new_link.is_some() {
                    events.push(MapEvent::NewLink { from, to });
                    let after = map.experiences()[to].map_from_experience * body_in_to;
                    events.push(MapEvent::LoopClosure {
                        from,
                        to,
                        jump_m: (after.translation.vector - published_before.translation.vector).norm(),
                    });
                    state.closure_t_us = t_us;
                }
            }
        }
    }

    /// Re-anchors the estimate on the recognitions of mapped places, once enough of them agree on a place that the
    /// loop-closure gate allows ([`Hippo3d::seek_fix`]'s offsets, from the odometry frame): the pose cells reset at
    /// the place, and the map closes the loop from the current experience, without waiting for the view injections
    /// to drag the packet there. Two searches ([`Reanchoring`]):
    /// - after motion odometry did not measure (at least `reanchor_sigma_m` of σ from bridged or lost motion), the
    ///   recognitions of places mapped before the gap began; a fix within the spread of its recognitions (at least
    ///   `uncertainty.base_m`) of the estimate confirms it; either way the search ends until odometry is lost again;
    /// - otherwise (`reanchor_when_displaced`), the recognitions whose registration measured where their template
    ///   was learned (a template alone places the vehicle only within the place it stands for, up to about
    ///   `closure_view_sigma_m` away, which the visits' fusion weighs) of places mapped at least `fix_window_m` of
    ///   path ago (not this pass's, which drift with it) that the map cannot take: every experience of the view farther
    ///   than `experience_map.match_distance_m` from where the estimate puts it, as when the odometry drifted (a
    ///   heading or scale error) or lost motion it did not know it lost. One the map can take (the estimate is not
    ///   displaced: its visits close the loop) ends the search; a fix nearer than the match distance is left to the
    ///   visits.
    fn reanchor(
        &mut self,
        state: &mut OdometryState,
        input: &OdometryInput,
        recognised: &[(usize, Vector3<f64>, bool)],
        gate: ClosureGate,
        search: Reanchoring,
        events: &mut Vec<MapEvent>,
    ) {
        if recognised.is_empty() {
            // Nothing to gather (the window's forgetting waits for the next recognition: it keeps the same ones).
            return;
        }
        let r = self.params.relocalisation.clone();
        let match_m = self.params.experience_map.match_distance_m;
        let map = self.map.as_mut().expect("the map exists once odometry has started");
        let yaw_now = yaw_of(&input.ned_from_body);
        let odom_now = level_pose(state.position, yaw_now);
        let current_from_body = state.odom_at_experience.inverse() * odom_now;
        let before = map.current_experience().map_from_experience * current_from_body;
        // Map position − odometry position of the estimate now, NED metres.
        let estimate_offset = before.translation.vector - state.position;
        let horizontal = |v: Vector3<f64>| v.x.hypot(v.y);
        let mut added = false;
        for &(cell, at, measured) in recognised {
            if search == Reanchoring::Displaced && !measured {
                // A template alone places the vehicle only within its place, as far as the visits' fusion knows.
                continue;
            }
            let recognition = match search {
                Reanchoring::AfterLoss => Recognition::of(map, cell, at, state, |e| e.t_us < state.unverified_since_us),
                Reanchoring::Displaced => {
                    Recognition::of(map, cell, at, state, |e| e.path_m + r.fix_window_m <= state.path_m)
                }
            };
            let Some(recognition) = recognition else { continue };
            if search == Reanchoring::Displaced
                && recognition.offsets.iter().any(|(_, o)| horizontal(o - estimate_offset) <= match_m)
            {
                self.reanchor.recognitions.clear();
                added = false;
                continue;
            }
            self.reanchor.recognitions.push(recognition);
            added = true;
        }
        self.reanchor.recognitions.retain(|x| state.path_m - x.path_m <= r.fix_window_m);
        let Some(mut fix) = added.then(|| best_fix(map, &self.reanchor.recognitions, &r)).flatten() else { return };
        if let (Some(datum), Some(depth)) = (self.depth_datum_m, input.depth_m) {
            fix.offset.z = depth - datum - state.position.z;
        }
        let found = level_pose(state.position + fix.offset, yaw_of(&before.rotation));
        let jump_m = (found.translation.vector - before.translation.vector).norm();
        let allowed = map.closure_reach_m(&gate);
        let from = map.current();
        if gate.sigmas > 0.0 && jump_m > allowed {
            return;
        }
        if search == Reanchoring::Displaced
            && horizontal(found.translation.vector - before.translation.vector) <= match_m
        {
            return;
        }
        self.reanchor.recognitions.clear();
        state.unverified_m = 0.0;
        if fix.experience == from || fix.confirms(jump_m, self.params.uncertainty.base_m) {
            return; // The recognitions confirm the estimate.
        }
        let experience_from_body = map.experiences()[fix.experience].map_from_experience.inverse() * found;
        self.pose_cells.reset(map.cell_of_body(fix.experience, &experience_from_body));
        let from_to = current_from_body * experience_from_body.inverse();
        // The link carries what odometry did not measure since the current experience and, for a displaced estimate
        // (whose odometry measured everything but is wrong), the fix itself: registered recognitions, each known to
        // about `closure_image_sigma_m`, as a visit's closure link weighs (not as motion the DVL measured, which would
        // hold the map to the fix as firmly as to its odometry).
        let fix_sigma_m = match search {
            Reanchoring::AfterLoss => 0.0,
            Reanchoring::Displaced => fix.spread_m.max(self.params.experience_map.closure_image_sigma_m),
        };
        let unmeasured_m = state.unmeasured_since_experience_m.hypot(fix_sigma_m);
        map.close_loop(from, fix.experience, from_to, input.t_us, unmeasured_m);
        map.set_current(fix.experience);
        state.odom_at_experience = odom_now * experience_from_body.inverse();
        state.unmeasured_since_experience_m = 0.0;
        state.sigma_growth_m = (fix.spread_m - self.params.uncertainty.base_m).max(0.0);
        state.map_sigma_m = self.sigma_from_origin_m(fix.experience);
        state.closure_t_us = input.t_us;
        state.sigma_since_us = input.t_us;
        events.push(MapEvent::NewLink { from, to: fix.experience });
        events.push(MapEvent::LoopClosure { from, to: fix.experience, jump_m });
    }

    /// The position σ's growth (above the floor) after one sample, from `growth_m` before it: the velocity noise's
    /// random walk over the measured time in quadrature (`random_walk_m_per_sqrt_s`, on the whole σ), then
    /// `per_metre` of the horizontal path (depth comes from the pressure sensor and does not drift), `per_second`
    /// of the time, and the motion odometry did not measure (`bridged_mps` per second bridged, `lost_mps` per second
    /// lost, `camera_mps` per second the camera measured), metres.
    fn grown_sigma(&self, growth_m: f64, horizontal_m: f64, dt_s: f64, input: &OdometryInput) -> f64 {
        let u = &self.params.uncertainty;
        let sigma = u.base_m + growth_m;
        let noisy = (sigma * sigma + u.random_walk_m_per_sqrt_s.powi(2) * input.measured_s(dt_s)).sqrt() - u.base_m;
        noisy + u.per_metre * horizontal_m + u.per_second * dt_s + self.unmeasured_growth(input)
    }

    /// The growth of the position σ over one sample from the motion the DVL did not measure: `bridged_mps` per
    /// second bridged, `lost_mps` per second lost and `camera_mps` per second the camera measured, metres.
    fn unmeasured_growth(&self, input: &OdometryInput) -> f64 {
        let u = &self.params.uncertainty;
        u.bridged_mps * input.bridged_s + u.lost_mps * input.lost_s + u.camera_mps * input.camera_s
    }

    /// One-sigma position uncertainty: the floor plus what has grown since the last loop closure, metres.
    fn position_sigma(&self, state: &OdometryState) -> f64 {
        let u = &self.params.uncertainty;
        (u.base_m + state.sigma_growth_m).min(u.max_m)
    }

    /// One-sigma position uncertainty of the published estimate, relative to the world (the map's origin): the σ
    /// relative to the map ([`Hippo3d::position_sigma`]) and the σ of the map's place the estimate was last placed
    /// on, in quadrature (capped at `max_m`), metres.
    fn published_sigma(&self, state: &OdometryState) -> f64 {
        self.position_sigma(state).hypot(state.map_sigma_m).min(self.params.uncertainty.max_m)
    }

    /// [`ExperienceMap::sigma_from_origin_m`] of experience `id`, with the estimate's σ model, metres.
    fn sigma_from_origin_m(&self, id: usize) -> f64 {
        let map = self.map.as_ref().expect("the map exists once odometry has started");
        map.sigma_from_origin_m(id, &self.params.uncertainty)
    }

    /// One-sigma yaw uncertainty at `t_us`: the floor plus the growth with time since the last loop closure, radians.
    fn yaw_sigma(&self, state: &OdometryState, t_us: u64) -> f64 {
        let u = &self.params.uncertainty;
        let elapsed_s = t_us.saturating_sub(state.closure_t_us) as f64 * 1e-6;
        (u.yaw_base_rad + u.yaw_per_second * elapsed_s).min(std::f64::consts::PI)
    }

    /// The first sample: the map origin, the anchor experience and the packet's yaw.
    fn start(&mut self, input: &OdometryInput, yaw_now: f64) -> StepOutput {
        let pc = &self.params.pose_cells;
        let centre = CellCoord {
            x: (pc.n_x / 2) as f64,
            y: (pc.n_y / 2) as f64,
            z: (pc.n_z / 2) as f64,
            yaw: (yaw_now / std::f64::consts::TAU * pc.n_yaw as f64).rem_euclid(pc.n_yaw as f64),
        };
        let cell_size = [pc.cell_size_xy_m, pc.cell_size_z_m, std::f64::consts::TAU / pc.n_yaw as f64];
        self.pose_cells.reset(centre);
        let odom_now = level_pose(Vector3::zeros(), yaw_now);
        // On a loaded map the path goes on a fix window past its newest experience's: every place of an earlier dive
        // was mapped at least that long ago, in path (`reanchor_when_displaced`; the path between dives is unknown).
        let start_path_m = self.map.as_ref().map_or(0.0, |m| {
            m.experiences().iter().map(|e| e.path_m).fold(0.0, f64::max) + self.params.relocalisation.fix_window_m
        });
        let state = OdometryState {
            t_us: input.t_us,
            ned_from_body: input.ned_from_body,
            depth_m: input.depth_m,
            position: Vector3::zeros(),
            odom_at_experience: odom_now,
            sigma_growth_m: 0.0,
            closure_t_us: input.t_us,
            sigma_since_us: input.t_us,
            map_sigma_m: 0.0,
            unverified_since_us: input.t_us,
            path_m: start_path_m,
            unverified_m: 0.0,
            unmeasured_since_experience_m: 0.0,
        };
        if self.relocalisation.is_some() {
            // A new dive on a loaded map: the map stays, the vehicle is found on it later.
            return self.seek_fix(state, input);
        }
        let centre = self.pose_cells.decode();
        self.depth_datum_m = input.depth_m;
        self.map = Some(ExperienceMap::new(
            &self.params.experience_map,
            self.pose_cells.dims(),
            cell_size,
            odom_now,
            centre,
            self.active_view,
            input.t_us,
        ));
        let output = self.publish(
            &state,
            input,
            vec![MapEvent::NewExperience { id: 0, view: self.active_view }],
            Vec::new(),
            centre,
        );
        self.odometry = Some(state);
        StepOutput { dropped_views: std::mem::take(&mut self.dropped_views), ..output }
    }

    fn publish(
        &self,
        state: &OdometryState,
        input: &OdometryInput,
        events: Vec<MapEvent>,
        views: Vec<ViewActivation>,
        centre: CellCoord,
    ) -> StepOutput {
        let map = self.map.as_ref().expect("the map exists once odometry has started");
        let yaw_att = yaw_of(&input.ned_from_body);
        let odom_now = level_pose(state.position, yaw_att);
        let on_map = self.relocalisation.is_none();
        let level = if on_map {
            map.current_experience().map_from_experience * (state.odom_at_experience.inverse() * odom_now)
        } else {
            odom_now
        };
        // Replace the attitude's yaw by the map's, keep its roll and pitch.
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -yaw_att) * input.ned_from_body;
        let map_from_body = Isometry3::from_parts(level.translation, level.rotation * tilt);
        let odom_from_body = Isometry3::from_parts(odom_now.translation, input.ned_from_body);
        let position_sigma_m = self.published_sigma(state);
        let yaw_sigma_rad = self.yaw_sigma(state, input.t_us);
        StepOutput {
            t_us: input.t_us,
            map_from_body,
            odom_from_body,
            position_sigma_m,
            yaw_sigma_rad,
            experience: map.current(),
            on_map,
            centre,
            views,
            events,
            dropped_views: 0,
        }
    }

    /// A step while the vehicle is not yet found on the loaded map: the views of mapped places are gathered as
    /// recognitions, and when enough agree on one offset the vehicle is put on the map (see
    /// [`crate::params::RelocalisationParams`]). The map neither grows nor learns views until then.
    fn seek_fix(&mut self, mut state: OdometryState, input: &OdometryInput) -> StepOutput {
        let r = self.params.relocalisation.clone();
        let max_wait_us = (self.params.view_cells.max_pending_view_age_s * 1e6) as u64;
        let views = std::mem::take(&mut self.pending_views);
        let dropped_views = std::mem::take(&mut self.dropped_views)
            + views.iter().filter(|v| input.t_us.saturating_sub(v.t_us) > max_wait_us).count();
        let map = self.map.as_ref().expect("a map is loaded while seeking a fix");
        let search = self.relocalisation.as_mut().expect("seeking a fix");
        let mut added = false;
        for view in views.iter().filter(|v| input.t_us.saturating_sub(v.t_us) <= max_wait_us) {
            self.last_view_us = Some(self.last_view_us.map_or(view.t_us, |t| t.max(view.t_us)));
            let Some(cell) = self.view_cells.cell_of(view.template) else { continue };
            let at = recognised_at(&level_pose(state.position, yaw_of(&input.ned_from_body)), view);
            if let Some(recognition) = Recognition::of(map, cell, at, &state, |_| true) {
                search.recognitions.push(recognition);
                added = true;
            }
        }
        search.recognitions.retain(|x| state.path_m - x.path_m <= r.fix_window_m);
        let fix = if added { best_fix(map, &search.recognitions, &r) } else { None };
        let mut events = Vec::new();
        if let Some(mut fix) = fix {
            // Depth is absolute: the map's z is the depth below its datum, whatever the views say.
            if let (Some(datum), Some(depth)) = (self.depth_datum_m, input.depth_m) {
                fix.offset.z = depth - datum - state.position.z;
            }
            let yaw_now = yaw_of(&input.ned_from_body);
            let map = self.map.as_mut().expect("a map is loaded while seeking a fix");
            let found = level_pose(state.position + fix.offset, yaw_now);
            let experience_from_body = map.experiences()[fix.experience].map_from_experience.inverse() * found;
            self.pose_cells.reset(map.cell_of_body(fix.experience, &experience_from_body));
            map.set_current(fix.experience);
            state.odom_at_experience = level_pose(state.position, yaw_now) * experience_from_body.inverse();
            state.unmeasured_since_experience_m = 0.0;
            state.sigma_growth_m = fix.spread_m;
            state.map_sigma_m = self.sigma_from_origin_m(fix.experience);
            state.closure_t_us = input.t_us;
            state.sigma_since_us = input.t_us;
            self.relocalisation = None;
            events.push(MapEvent::Relocalised {
                experience: fix.experience,
                recognitions: fix.recognitions,
                jump_m: fix.offset.norm(),
            });
        }
        let centre = self.pose_cells.decode();
        let mut output = self.publish(&state, input, events, Vec::new(), centre);
        output.dropped_views = dropped_views;
        self.odometry = Some(state);
        output
    }

    fn check(&self, input: &OdometryInput) -> Result<(), InputError> {
        let v = match input.motion {
            BodyMotion::Velocity(v) | BodyMotion::Delta(v) => v,
        };
        if !v.iter().all(|c| c.is_finite()) {
            return Err(InputError::NonFinite("body motion"));
        }
        let q = input.ned_from_body.quaternion();
        if !q.coords.iter().all(|c| c.is_finite()) {
            return Err(InputError::NonFinite("attitude"));
        }
        if let Some(d) = input.depth_m {
            if !d.is_finite() {
                return Err(InputError::NonFinite("depth"));
            }
        }
        for (what, seconds) in [("bridged", input.bridged_s), ("lost", input.lost_s), ("camera", input.camera_s)] {
            if !(seconds.is_finite() && seconds >= 0.0) {
                return Err(InputError::BadSeconds(what, seconds));
            }
        }
        if let Some(prev) = &self.odometry {
            if input.t_us <= prev.t_us {
                return Err(InputError::OutOfOrder { previous_us: prev.t_us, now_us: input.t_us });
            }
            let dt_s = (input.t_us - prev.t_us) as f64 * 1e-6;
            let speed = match input.motion {
                BodyMotion::Velocity(v) => v.norm(),
                BodyMotion::Delta(d) => d.norm() / dt_s,
            };
            let limit = self.params.odometry.max_speed_mps;
            if speed > limit {
                return Err(InputError::AbsurdSpeed { speed_mps: speed, limit_mps: limit });
            }
        }
        Ok(())
    }

    /// The whole state as JSON (a reloaded state continues bit-identically).
    pub fn save_state(&self) -> Result<String, StateError> {
        Ok(serde_json::to_string(self)?)
    }

    /// Loads a state written by [`Hippo3d::save_state`] and validates it ([`Hippo3d::validate`]): a corrupt state
    /// is an error, never a panic later.
    pub fn load_state(text: &str) -> Result<Self, StateError> {
        let state: Hippo3d = serde_json::from_str(text)?;
        state.validate()?;
        Ok(state)
    }

    /// Checks that the state holds together: valid parameters, the same in every part; view cells linked inside the
    /// network; a consistent experience map whose experiences' views exist; finite odometry; a bounded, ordered
    /// queue of valid views.
    pub fn validate(&self) -> Result<(), StateError> {
        self.params.validate()?;
        let inconsistent = |what| Err(StateError::Inconsistent(what));
        if self.pose_cells.params() != &self.params.pose_cells || self.view_cells.params() != &self.params.view_cells {
            return inconsistent("the pose or view cells were made with other parameters than the state's");
        }
        self.view_cells.validate(self.pose_cells.activity().len())?;
        let n_views = self.view_cells.len();
        if let Some(map) = &self.map {
            map.validate()?;
            if map.params() != &self.params.experience_map || map.pose_cell_dims() != self.pose_cells.dims() {
                return inconsistent("the experience map was made with other parameters than the state's");
            }
            if map.experiences().iter().any(|e| e.view.is_some_and(|v| v >= n_views)) {
                return inconsistent("an experience refers to a view cell that does not exist");
            }
        }
        match (&self.map, &self.odometry) {
            (None, None) => {}
            (Some(_), Some(odometry)) => {
                let o = odometry;
                let finite = o.position.iter().chain(o.ned_from_body.coords.iter()).all(|v| v.is_finite())
                    && o.depth_m.is_none_or(f64::is_finite)
                    && [o.sigma_growth_m, o.map_sigma_m, o.path_m, o.unverified_m, o.unmeasured_since_experience_m]
                        .iter()
                        .all(|v| v.is_finite())
                    && o.odom_at_experience.translation.vector.iter().all(|v| v.is_finite())
                    && o.odom_at_experience.rotation.coords.iter().all(|v| v.is_finite());
                if !finite {
                    return inconsistent("the odometry state is not finite");
                }
            }
            (Some(_), None) if self.relocalisation.is_some() => {}
            _ => return inconsistent("the experience map and the odometry start together"),
        }
        if self.depth_datum_m.is_some_and(|d| !d.is_finite()) {
            return inconsistent("the map's depth datum is not finite");
        }
        let n_experiences = self.map.as_ref().map_or(0, |m| m.experiences().len());
        let fits = |search: &Relocalisation| {
            search.recognitions.iter().all(|x| {
                x.view_cell < n_views
                    && x.path_m.is_finite()
                    && x.at.iter().all(|v| v.is_finite())
                    && x.offsets.iter().all(|(e, o)| *e < n_experiences && o.iter().all(|v| v.is_finite()))
            })
        };
        if let Some(search) = &self.relocalisation {
            if self.map.is_none() || !fits(search) {
                return inconsistent("the search for the vehicle on the map does not fit the map");
            }
        }
        if !fits(&self.reanchor) || (self.map.is_none() && !self.reanchor.recognitions.is_empty()) {
            return inconsistent("the re-anchoring search does not fit the map");
        }
        if self.active_view.is_some_and(|v| v >= n_views) || self.view_streak.is_some_and(|(v, _)| v >= n_views) {
            return inconsistent("the current view cell does not exist");
        }
        if let Some((cell, pose, _)) = &self.learning {
            let finite = pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite());
            if *cell >= n_views || !finite {
                return inconsistent("the view cell being learned does not fit the map");
            }
        }
        if let Some(visit) = &self.visit {
            let poses_finite = [&visit.first, &visit.last]
                .into_iter()
                .chain(visit.interrupted.as_ref().map(|i| &i.2))
                .all(|p| p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|v| v.is_finite()));
            if visit.view_cell >= n_views
                || visit.interrupted.is_some_and(|(v, ..)| v >= n_views)
                || visit.agreed.is_some_and(|e| e >= n_experiences)
                || !poses_finite
            {
                return inconsistent("the visit of the current view does not fit the map");
            }
        }
        let p = &self.pending_views;
        if p.len() > self.params.view_cells.max_pending_views
            || !p.iter().all(|v| v.score.is_finite() && (0.0..=1.0).contains(&v.score))
            || !p.windows(2).all(|w| w[0].t_us <= w[1].t_us)
        {
            return inconsistent("the waiting views are too many, out of order or invalid");
        }
        Ok(())
    }
}

/// Where the recognitions put the vehicle on the map.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fix {
    /// The newest recognition's experience.
    experience: usize,
    /// Map position − odometry position, NED metres: the agreeing offsets centred per view cell
    /// ([`centred_offset`]), z then from the depth datum.
    offset: Vector3<f64>,
    /// Recognitions that agree (the newest included).
    recognitions: usize,
    /// RMS distance of the agreeing offsets from their mean, metres.
    spread_m: f64,
}

impl Fix {
    /// Whether this fix, `jump_m` from the estimate, confirms it rather than corrects it: it places the body no
    /// closer than its recognitions agree, so a jump within their spread (at least the σ floor `base_m`) confirms
    /// the estimate. A larger one is a correction, however small against `fix_tolerance_m`, which is how far two of
    /// the offsets may disagree, not how far the estimate may be off.
    fn confirms(&self, jump_m: f64, base_m: f64) -> bool {
        jump_m <= self.spread_m.max(base_m)
    }
}

/// The fix the newest recognition makes with the older ones, if enough agree: for each experience the newest one
/// proposes, the older recognitions whose nearest offset lies within the tolerance (which grows with the path
/// between them) agree with it. The proposal with the most agreeing recognitions wins, then the smallest spread; it
/// is a fix when it has `fix_recognitions` of them, from at least `fix_distinct_views` view cells.
fn best_fix(map: &ExperienceMap, recognitions: &[Recognition], r: &crate::params::RelocalisationParams) -> Option<Fix> {
    let (newest, older) = recognitions.split_last()?;
    let mut best: Option<Fix> = None;
    for &(experience, proposed) in &newest.offsets {
        let mut agreeing = vec![proposed];
        let mut views = vec![newest.view_cell];
        for old in older {
            let tolerance = r.fix_tolerance_m + r.fix_tolerance_per_metre * (newest.path_m - old.path_m).abs();
            let nearest = old
                .offsets
                .iter()
                .map(|(_, o)| *o)
                .min_by(|a, b| (a - proposed).norm_squared().total_cmp(&(b - proposed).norm_squared()));
            if let Some(o) = nearest.filter(|o| (o - proposed).norm() <= tolerance) {
                agreeing.push(o);
                if !views.contains(&old.view_cell) {
                    views.push(old.view_cell);
                }
            }
        }
        if agreeing.len() < r.fix_recognitions || views.len() < r.fix_distinct_views {
            continue;
        }
        let offset = centred_offset(map, recognitions, proposed, newest.path_m, r)
            .unwrap_or_else(|| agreeing.iter().sum::<Vector3<f64>>() / agreeing.len() as f64);
        let spread_m =
            (agreeing.iter().map(|o| (o - offset).norm_squared()).sum::<f64>() / agreeing.len() as f64).sqrt();
        let fix = Fix { experience, offset, recognitions: agreeing.len(), spread_m };
        let better = best.is_none_or(|b| {
            fix.recognitions > b.recognitions || (fix.recognitions == b.recognitions && fix.spread_m < b.spread_m)
        });
        if better {
            best = Some(fix);
        }
    }
    best
}

/// The offset that places the agreeing recognitions on the map without the bias of a single view: a view is
/// recognised from some way before the place where it was learned to some way after it, so for each view cell the
/// places where it was learned (the runs' first experiences, [`ExperienceMap::run_start`], of the mapped
/// experiences that agree with `proposed`) are matched with the centre of the odometry positions where that view
/// was recognised, and the cells' offsets are averaged. `None` when no recognition agrees.
fn centred_offset(
    map: &ExperienceMap,
    recognitions: &[Recognition],
    proposed: Vector3<f64>,
    newest_path_m: f64,
    r: &crate::params::RelocalisationParams,
) -> Option<Vector3<f64>> {
    /// One view cell's agreeing experiences and the positions where it was recognised.
    #[derive(Default)]
    struct Cell {
        experience_sum: Vector3<f64>,
        experiences: Vec<usize>,
        recognised_sum: Vector3<f64>,
        recognitions: usize,
    }
    let mut cells: std::collections::BTreeMap<usize, Cell> = std::collections::BTreeMap::new();
    for x in recognitions {
        let tolerance = r.fix_tolerance_m + r.fix_tolerance_per_metre * (newest_path_m - x.path_m).abs();
        let agreeing: Vec<&(usize, Vector3<f64>)> =
            x.offsets.iter().filter(|(_, o)| (o - proposed).norm() <= tolerance).collect();
        if agreeing.is_empty() {
            continue;
        }
        let cell = cells.entry(x.view_cell).or_default();
        for &&(e, _) in &agreeing {
            let start = map.run_start(e);
            if !cell.experiences.contains(&start) {
                cell.experiences.push(start);
                cell.experience_sum += map.experiences()[start].map_from_experience.translation.vector;
            }
        }
        cell.recognised_sum += x.at;
        cell.recognitions += 1;
    }
    if cells.is_empty() {
        return None;
    }
    let sum: Vector3<f64> = cells
        .values()
        .map(|c| c.experience_sum / c.experiences.len() as f64 - c.recognised_sum / c.recognitions as f64)
        .sum();
    Some(sum / cells.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x_m: f64) -> Isometry3<f64> {
        level_pose(Vector3::new(x_m, 0.0, 0.0), 0.0)
    }

    /// A registration's turn and offset put the place its template was learned behind the body, in the heading
    /// the body had then.
    #[test]
    fn a_registration_places_where_its_template_was_learned() {
        // Learned at (2, 1) heading east (90°); now 1 m on and 0.5 m to starboard (south) of it, heading 100°.
        let now = level_pose(Vector3::new(1.5, 2.0, 3.0), 100f64.to_radians());
        let view = ViewInput {
            t_us: 0,
            template: 0,
            score: 1.0,
            heading_change_rad: Some(10f64.to_radians()),
            offset_from_template_m: Some([1.0, 0.5]),
        };
        let at = recognised_at(&now, &view);
        assert!((at - Vector3::new(2.0, 1.0, 3.0)).norm() < 1e-12, "learned at {at:?}");
        let (yaw, _) = learned_place(&now, (view.heading_change_rad, view.offset_from_template_m)).unwrap();
        assert!((yaw - 90f64.to_radians()).abs() < 1e-12);
        // Without a registration, the recognition is where the body is.
        let unmeasured = ViewInput { heading_change_rad: None, offset_from_template_m: None, ..view };
        assert_eq!(recognised_at(&now, &unmeasured), now.translation.vector);
    }

    /// A fix confirms the estimate only within the spread of its recognitions (at least the σ floor).
    #[test]
    fn a_fix_confirms_the_estimate_only_within_the_spread_of_its_recognitions() {
        let fix = |spread_m| Fix { experience: 0, offset: Vector3::zeros(), recognitions: 3, spread_m };
        // Pipeline-dives seed 1 after its 433 s lock loss: 0.99 m from the estimate, recognitions 0.48 m apart.
        assert!(!fix(0.48).confirms(0.99, 0.2), "a fix farther than its spread corrects");
        assert!(fix(0.48).confirms(0.3, 0.2));
        assert!(fix(0.05).confirms(0.15, 0.2), "within the σ floor");
        assert!(!fix(0.05).confirms(0.25, 0.2));
    }

    /// A visit runs from a view's first observation to its last; one observation of another view (a wrong match)
    /// does not end it, a second one does, and the next visit starts where the other view was first seen.
    #[test]
    fn a_visit_outlasts_one_wrong_view_and_ends_at_a_second() {
        let mut visit = None;
        assert_eq!(ViewVisit::observe(&mut visit, 3, false, at(0.0), (None, None), true), None);
        assert_eq!(ViewVisit::observe(&mut visit, 3, false, at(1.0), (None, None), true), None);
        assert_eq!(ViewVisit::observe(&mut visit, 7, false, at(1.5), (None, None), true), None, "one wrong view");
        assert_eq!(ViewVisit::observe(&mut visit, 3, false, at(2.0), (None, None), true), None);
        assert_eq!(ViewVisit::observe(&mut visit, 4, true, at(2.5), (None, None), true), None);
        let ended = ViewVisit::observe(&mut visit, 4, false, at(3.0), (None, None), true)
            .expect("a second observation of another view");
        assert_eq!((ended.view_cell, ended.learned), (3, false));
        assert_eq!(ended.middle().translation.vector.x, 1.0, "from 0 m to its last observation at 2 m");
        let next = visit.as_ref().expect("the next visit");
        assert_eq!((next.view_cell, next.learned), (4, true), "it starts where view 4 was first seen, new then");
        assert_eq!((next.first.translation.vector.x, next.last.translation.vector.x), (2.5, 3.0));
        // Two different other views in a row also end it; the next visit is the latest view's.
        assert_eq!(ViewVisit::observe(&mut visit, 8, false, at(3.5), (None, None), true), None);
        let ended = ViewVisit::observe(&mut visit, 9, false, at(4.0), (None, None), true).expect("ended");
        assert_eq!(ended.view_cell, 4);
        assert_eq!(visit.map(|v| v.view_cell), Some(9));
    }

    /// With `visit_outlasts_views` = 0, any observation of another view ends a visit and starts the next.
    #[test]
    fn a_visit_that_outlasts_no_view_ends_at_the_first_other_one() {
        let mut visit = None;
        assert_eq!(ViewVisit::observe(&mut visit, 3, false, at(0.0), (None, None), false), None);
        assert_eq!(ViewVisit::observe(&mut visit, 3, false, at(1.0), (None, None), false), None);
        let ended =
            ViewVisit::observe(&mut visit, 7, true, at(1.5), (None, None), false).expect("another view ends it");
        assert_eq!((ended.view_cell, ended.middle().translation.vector.x), (3, 0.5));
        let next = visit.as_ref().expect("the next visit");
        assert_eq!((next.view_cell, next.learned, next.first.translation.vector.x), (7, true, 1.5));
    }
}
