//! The bounded experience-map correction: the fixed point of Eq. 10 by a sparse pose-graph solve that runs in the
//! background, at most a fixed amount of work per step (DESIGN.md §2.3; [`crate::experience_map`]).
//!
//! Eq. 10 sweeps move every experience but the anchor to the average of its own pose and of its links' estimates
//! (and of where it was made, by its hold); they stop where every experience sits at the average of its links'
//! estimates (and hold) alone. That fixed point is what this module computes, without sweeping the whole map step
//! after step:
//!
//! - Yaw does not depend on position: at the fixed point F_i(y) = Σ_links sin(ŷ_l − y_i) = 0 for every experience
//!   i, ŷ_l the yaw its link l estimates for it (the circular mean of the estimates is y_i). Chord–Newton:
//!   y ← y + L⁻¹ F(y), L the graph Laplacian (each experience's link count on the diagonal, −1 per link off it)
//!   with the anchor fixed; F's Jacobian is −L weighted by the cosines of the residuals, so the iteration contracts
//!   by about (residual)²/2 per round.
//! - Given the yaws, positions satisfy L_w t = c, L_w the Laplacian with each link weighted by its position weight
//!   ([`Link::position_weight`]: a link across motion the DVL did not measure is weak) and c the links' weighted
//!   offsets rotated by the yaws: one linear solve of L_w δ = c − L_w t. (Eq. 10 weighs every link alike: that is
//!   L_w when the DVL measured every link; a map with a weak link is always corrected by this solve.) Each
//!   experience may also be held where it was made, m_i, by h_i ([`Experience::made_position_weight`]): L_w gains
//!   h_i on its diagonal and the right-hand side h_i (m_i − t_i); a diagonal does not change the tree factor's
//!   structure below.
//! - Each solve is conjugate gradients preconditioned by the odometry tree: every experience but the anchor was made
//!   by a link from an older one (its first incoming link), so those links form a spanning tree in which a parent's
//!   id is below its children's. The preconditioner M is L without the off-diagonal entries of the other links (the
//!   loop closures); it is factored exactly, without fill, by eliminating experiences in descending id order. L − M
//!   has the rank of the number of closures, so CG converges in at most (closures + 1) iterations in exact
//!   arithmetic — one or two for a single closure — whatever the size of the map.
//!
//! Every part is a pass over the experiences or over the links, run in chunks from a cursor; a call does at most
//! `budget` work units (plus one element) and returns, to continue on the next call. Sums are accumulated in the
//! same order however the passes are chunked, so the result does not depend on the budget. The map is not touched
//! until the solve is done; then the poses are written (in chunks as well), and experiences made since the solve
//! began are re-placed along their odometry link from their corrected parent (a new experience with only that link
//! sits exactly there at the fixed point; any new loop closure is left to the next solve).

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::experience_map::{level_pose, yaw_of, Experience, Link};
use super::params::ExperienceMapParams;

/// Work units of one link relaxation of an Eq. 10 sweep (a pose composition, its yaw and their sine and cosine),
/// the unit of `experience_map.correction_budget_links_per_step`. The costs of the solve's elements below are in
/// the same units, measured against a sweep's link relaxation on the development machine (within a factor of about
/// 1.5), so that a budget takes about as long whatever the solve is doing.
pub const UNITS_PER_LINK_RELAXATION: u64 = 16;
/// Snapshot of one experience: its yaw (an atan2), position and tree parent.
const COST_SNAPSHOT_NODE: u64 = 8;
/// Snapshot of one link: the yaws of the link and of its inverse.
const COST_SNAPSHOT_LINK: u64 = 12;
/// One element of a node pass of the solver, per lane.
const COST_NODE: u64 = 1;
/// One experience of the tree factor (a division).
const COST_FACTOR: u64 = 3;
/// One link of the yaw residual (two sines).
const COST_YAW_RESIDUAL: u64 = 3;
/// One link of the position residual (two sines and cosines, two rotations).
const COST_POSITION_RESIDUAL: u64 = 15;
/// One element of the matrix–vector product over the links, per lane.
const COST_MATVEC_LINK: u64 = 1;
/// Writing one corrected pose (a sine and cosine, a yaw for the move).
const COST_APPLY: u64 = 11;
/// Re-placing one experience made during the solve (a pose composition).
const COST_REPLACE: u64 = 16;
/// Chord–Newton rounds of the yaw at most (each contracts the error by about the square of the residuals).
const MAX_YAW_ROUNDS: usize = 50;

/// A solve's state that does not fit the map it is applied to (a corrupt saved state).
#[derive(Debug, Clone, PartialEq, Error)]
#[error("map correction state: {0}")]
pub struct CorrectionError(pub String);

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
enum Stage {
    /// Yaw, position and tree parent of each experience.
    SnapshotNodes,
    /// The links' estimate terms and the experiences' link counts.
    SnapshotLinks,
    /// The tree factor of the preconditioner (descending ids).
    Factor,
    /// F(y) into the solver's right-hand side.
    YawResidual,
    /// L δ = F(y).
    YawSolve,
    /// y += δ.
    YawUpdate,
    /// c − L_w t into a fresh solver's right-hand side.
    PositionResidual,
    /// L_w δ = c − L_w t.
    PositionSolve,
    /// t += δ.
    PositionUpdate,
    /// Write the poses of the snapshot's experiences.
    Apply,
    /// Re-place the experiences made since the snapshot.
    Replace,
    /// Finished.
    Done,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
enum PcgStage {
    /// x += αp, r −= αq and the forward half of the tree solve (descending ids).
    Reverse,
    /// The backward half of the tree solve, z = M⁻¹ r, and r·z (ascending ids).
    Forward,
    /// p = z + βp, q = D p (the diagonal part of L p).
    Nodes,
    /// q −= the off-diagonal part of L p, over the links.
    Links,
}

/// One link's estimates of its two ends: `to` is at (y_from + d_ft, t_from + R(y_from) t_ft), `from` at
/// (y_to + d_tf, t_to + R(y_to) t_tf). An estimate from the anchor is constant (its terms are the estimate itself),
/// so the anchor's pose is used exactly as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Term {
    from: usize,
    to: usize,
    d_ft: f64,
    t_ft: [f64; 3],
    d_tf: f64,
    t_tf: [f64; 3],
    /// The link's position weight ([`Link::position_weight`]); yaw is not weighted.
    weight: f64,
}

/// Conjugate gradients on L x = r with the tree preconditioner, on `lanes` independent right-hand sides (1 for yaw,
/// 3 for position) stored experience-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Pcg {
    lanes: usize,
    x: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    /// The tree solve's accumulator; zero between passes.
    w: Vec<f64>,
    rz: [f64; 3],
    rz_next: [f64; 3],
    pq: [f64; 3],
    alpha: [f64; 3],
    beta: [f64; 3],
    stage: PcgStage,
    cursor: usize,
    iterations: usize,
    /// The largest |α p| of the last iteration.
    step_max: f64,
}

impl Pcg {
    fn new(n: usize, lanes: usize) -> Self {
        let v = || vec![0.0; n * lanes];
        Self {
            lanes,
            x: v(),
            r: v(),
            z: v(),
            p: v(),
            q: v(),
            w: v(),
            rz: [0.0; 3],
            rz_next: [0.0; 3],
            pq: [0.0; 3],
            alpha: [0.0; 3],
            beta: [0.0; 3],
            stage: PcgStage::Reverse,
            cursor: n,
            iterations: 0,
            step_max: 0.0,
        }
    }

    /// Restarts on the right-hand side now in `r` (x must be zero).
    fn restart(&mut self, n: usize) {
        self.alpha = [0.0; 3];
        self.stage = PcgStage::Reverse;
        self.cursor = n;
        self.iterations = 0;
        self.step_max = 0.0;
    }
}

/// The tree and the link terms of the map as it was when the solve began.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Graph {
    /// Tree parent of each experience (the anchor's is 0).
    parent: Vec<usize>,
    /// Link count of each experience (L's diagonal).
    degree: Vec<f64>,
    /// The tree factor's pivots.
    pivot: Vec<f64>,
    /// The same for position, whose links are weighted ([`Link::position_weight`]): the sum of the weights of each
    /// experience's links, the weight of its tree link (the anchor's is unused) and the weighted tree factor.
    position_degree: Vec<f64>,
    tree_weight: Vec<f64>,
    position_pivot: Vec<f64>,
    /// Each experience's hold where it was made ([`Experience::made_position_weight`]) times its offset from
    /// there: its part of the position solve's right-hand side (the hold itself is in `position_degree`).
    held_offset: Vec<[f64; 3]>,
    terms: Vec<Term>,
}

impl Graph {
    /// The Laplacian that a solve on `lanes` right-hand sides uses: yaw's (1 lane) counts links, position's
    /// (3 lanes) weighs them.
    fn laplacian(&self, lanes: usize) -> Laplacian<'_> {
        if lanes == 1 {
            Laplacian { degree: &self.degree, pivot: &self.pivot, tree_weight: None }
        } else {
            Laplacian {
                degree: &self.position_degree,
                pivot: &self.position_pivot,
                tree_weight: Some(&self.tree_weight),
            }
        }
    }
}

/// A Laplacian of the snapshot's graph and its tree factor (see [`Graph::laplacian`]).
struct Laplacian<'a> {
    degree: &'a [f64],
    pivot: &'a [f64],
    /// The off-diagonal magnitude of each experience's tree link; `None`: links are not weighted (all 1).
    tree_weight: Option<&'a [f64]>,
}

impl Laplacian<'_> {
    fn tree_weight(&self, i: usize) -> f64 {
        self.tree_weight.map_or(1.0, |w| w[i])
    }

    fn weight(&self, term: &Term) -> f64 {
        if self.tree_weight.is_some() {
            term.weight
        } else {
            1.0
        }
    }
}

/// A correction under way (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Correction {
    /// Experiences and links in the snapshot.
    n: usize,
    m: usize,
    /// `experience_map.link_sigma_m` for the links' position weights, metres.
    link_sigma_m: f64,
    /// `experience_map.made_position_weight`.
    made_position_weight: f64,
    stage: Stage,
    cursor: usize,
    graph: Graph,
    yaw: Vec<f64>,
    position: Vec<[f64; 3]>,
    /// Largest distance of an experience from the anchor, metres (a yaw error is a position error this far out).
    extent_m: f64,
    pcg: Option<Pcg>,
    yaw_rounds: usize,
    yaw_step_max: f64,
    /// Largest move and turn written to the map so far.
    moved_m: f64,
    turned_rad: f64,
}

/// What a call of [`Correction::run`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Progress {
    /// Not finished; continue on the next step.
    Running,
    /// Finished: the largest move (metres) and turn (radians) written to the map.
    Done { moved_m: f64, turned_rad: f64 },
}

impl Correction {
    /// A correction of the map as it is now: `params.link_sigma_m` weighs the links' positions
    /// ([`Link::position_weight`]), `made_position_weight` holds the experiences where they were made
    /// ([`Experience::made_position_weight`]).
    pub(crate) fn new(experiences: &[Experience], links: &[Link], params: &ExperienceMapParams) -> Self {
        let n = experiences.len();
        Self {
            n,
            m: links.len(),
            link_sigma_m: params.link_sigma_m,
            made_position_weight: params.made_position_weight,
            stage: Stage::SnapshotNodes,
            cursor: 1,
            graph: Graph {
                parent: vec![0; n],
                degree: vec![0.0; n],
                pivot: vec![0.0; n],
                position_degree: vec![0.0; n],
                tree_weight: vec![1.0; n],
                position_pivot: vec![0.0; n],
                held_offset: vec![[0.0; 3]; n],
                terms: Vec::with_capacity(links.len()),
            },
            yaw: vec![0.0; n],
            position: vec![[0.0; 3]; n],
            extent_m: 0.0,
            pcg: None,
            yaw_rounds: 0,
            yaw_step_max: 0.0,
            moved_m: 0.0,
            turned_rad: 0.0,
        }
    }

    /// Links in the snapshot: later ones are not part of this solve.
    pub(crate) fn snapshot_links(&self) -> usize {
        self.m
    }

    /// What the solve is doing: its stage, the yaw rounds done and the iterations of the current linear solve.
    pub fn progress(&self) -> (&'static str, usize, usize) {
        let stage = match self.stage {
            Stage::SnapshotNodes => "snapshot experiences",
            Stage::SnapshotLinks => "snapshot links",
            Stage::Factor => "factor",
            Stage::YawResidual => "yaw residual",
            Stage::YawSolve => "yaw solve",
            Stage::YawUpdate => "yaw update",
            Stage::PositionResidual => "position residual",
            Stage::PositionSolve => "position solve",
            Stage::PositionUpdate => "position update",
            Stage::Apply => "apply",
            Stage::Replace => "re-place",
            Stage::Done => "done",
        };
        let stage = match (&self.pcg, self.stage) {
            (Some(pcg), Stage::YawSolve | Stage::PositionSolve) => match pcg.stage {
                PcgStage::Reverse => "solve: update and tree forward",
                PcgStage::Forward => "solve: tree backward",
                PcgStage::Nodes => "solve: diagonal",
                PcgStage::Links => "solve: links",
            },
            _ => stage,
        };
        (stage, self.yaw_rounds, self.pcg.as_ref().map_or(0, |p| p.iterations))
    }

    /// Runs at most `budget` work units (at least one element); `tolerance_m` and `tolerance_rad` bound the solve's
    /// last steps.
    pub(crate) fn run(
        &mut self,
        experiences: &mut [Experience],
        links: &[Link],
        budget: u64,
        tolerance_m: f64,
        tolerance_rad: f64,
    ) -> Progress {
        let mut budget = budget.max(1);
        // A yaw error is a position error as far out as the map reaches.
        let yaw_tolerance = |extent_m: f64| tolerance_rad.min(tolerance_m / extent_m.max(1.0));
        while budget > 0 && self.stage != Stage::Done {
            let b = &mut budget;
            match self.stage {
                Stage::SnapshotNodes => self.snapshot_nodes(experiences, links, b),
                Stage::SnapshotLinks => self.snapshot_links_pass(experiences, links, b),
                Stage::Factor => self.factor(b),
                Stage::YawResidual => self.yaw_residual(b),
                Stage::YawSolve => {
                    let tolerance = 0.1 * yaw_tolerance(self.extent_m);
                    if pcg_run(self.pcg.as_mut().expect("the yaw solver exists"), &self.graph, b, tolerance) {
                        self.yaw_step_max = 0.0;
                        self.next(Stage::YawUpdate, 1);
                    }
                }
                Stage::YawUpdate => self.yaw_update(b, yaw_tolerance(self.extent_m)),
                Stage::PositionResidual => self.position_residual(b),
                Stage::PositionSolve => {
                    let tolerance = 0.1 * tolerance_m;
                    if pcg_run(self.pcg.as_mut().expect("the position solver exists"), &self.graph, b, tolerance) {
                        self.next(Stage::PositionUpdate, 1);
                    }
                }
                Stage::PositionUpdate => self.position_update(b),
                Stage::Apply => self.apply(experiences, b),
                Stage::Replace => self.replace(experiences, links, b),
                Stage::Done => {}
            }
        }
        if self.stage == Stage::Done {
            Progress::Done { moved_m: self.moved_m, turned_rad: self.turned_rad }
        } else {
            Progress::Running
        }
    }

    /// Yaw, position and tree parent of each experience.
    fn snapshot_nodes(&mut self, experiences: &[Experience], links: &[Link], budget: &mut u64) {
        let end = chunk_end(self.cursor, self.n, COST_SNAPSHOT_NODE, budget);
        let anchor = experiences[0].map_from_experience.translation.vector;
        for (i, e) in experiences.iter().enumerate().take(end).skip(self.cursor) {
            let t = e.map_from_experience.translation.vector;
            self.yaw[i] = yaw_of(&e.map_from_experience.rotation);
            self.position[i] = [t.x, t.y, t.z];
            let tree_link = &links[e.links_in[0]];
            self.graph.parent[i] = tree_link.from;
            self.graph.tree_weight[i] = tree_link.position_weight(self.link_sigma_m);
            let hold = e.made_position_weight(self.link_sigma_m, self.made_position_weight);
            self.graph.position_degree[i] += hold;
            self.graph.held_offset[i] = (hold * (e.made_at - t)).into();
            self.extent_m = self.extent_m.max((t - anchor).norm());
        }
        self.cursor = end;
        if end == self.n {
            self.next(Stage::SnapshotLinks, 0);
        }
    }

    /// The links' estimate terms (constant for an estimate from the anchor) and the link counts.
    fn snapshot_links_pass(&mut self, experiences: &[Experience], links: &[Link], budget: &mut u64) {
        let end = chunk_end(self.cursor, self.m, COST_SNAPSHOT_LINK, budget);
        let anchor = experiences[0].map_from_experience;
        let term = |from: usize, from_to: &Isometry3<f64>| {
            if from == 0 {
                let est = anchor * from_to;
                (yaw_of(&est.rotation), est.translation.vector.into())
            } else {
                (yaw_of(&from_to.rotation), from_to.translation.vector.into())
            }
        };
        for link in links[self.cursor..end].iter().filter(|l| l.from != l.to) {
            let (d_ft, t_ft) = term(link.from, &link.from_to);
            let (d_tf, t_tf) = term(link.to, &link.from_to.inverse());
            let weight = link.position_weight(self.link_sigma_m);
            let g = &mut self.graph;
            g.degree[link.from] += 1.0;
            g.degree[link.to] += 1.0;
            g.position_degree[link.from] += weight;
            g.position_degree[link.to] += weight;
            g.terms.push(Term { from: link.from, to: link.to, d_ft, t_ft, d_tf, t_tf, weight });
        }
        self.cursor = end;
        if end == self.m {
            self.next(Stage::Factor, self.n);
        }
    }

    /// The tree factors, of yaw's Laplacian and of position's: eliminate leaves first (descending ids), so a pivot
    /// is complete once all its children (higher ids) are in: D_i = degree_i − Σ_children a_child²/D_child, a the
    /// tree link's off-diagonal magnitude (1 for yaw, the link's weight for position).
    fn factor(&mut self, budget: &mut u64) {
        let start = chunk_start(self.cursor, 1, 2 * COST_FACTOR, budget);
        let g = &mut self.graph;
        for i in (start..self.cursor).rev() {
            g.pivot[i] += g.degree[i];
            g.position_pivot[i] += g.position_degree[i];
            let parent = g.parent[i];
            if parent != 0 {
                g.pivot[parent] -= 1.0 / g.pivot[i];
                let a = g.tree_weight[i];
                g.position_pivot[parent] -= a * a / g.position_pivot[i];
            }
        }
        self.cursor = start;
        if start == 1 {
            self.pcg = Some(Pcg::new(self.n, 1));
            self.next(Stage::YawResidual, 0);
        }
    }

    /// F(y) = Σ sin(ŷ − y) per experience into the solver's right-hand side.
    fn yaw_residual(&mut self, budget: &mut u64) {
        let terms = &self.graph.terms;
        let end = chunk_end(self.cursor, terms.len(), COST_YAW_RESIDUAL, budget);
        let pcg = self.pcg.as_mut().expect("the yaw solver exists");
        let yaw = &self.yaw;
        for term in &terms[self.cursor..end] {
            if term.to != 0 {
                let estimate = if term.from == 0 { term.d_ft } else { yaw[term.from] + term.d_ft };
                pcg.r[term.to] += (estimate - yaw[term.to]).sin();
            }
            if term.from != 0 {
                let estimate = if term.to == 0 { term.d_tf } else { yaw[term.to] + term.d_tf };
                pcg.r[term.from] += (estimate - yaw[term.from]).sin();
            }
        }
        self.cursor = end;
        if end == terms.len() {
            pcg.restart(self.n);
            self.next(Stage::YawSolve, 0);
        }
    }

    /// y += δ; another chord round unless δ was below the tolerance.
    fn yaw_update(&mut self, budget: &mut u64, tolerance: f64) {
        let end = chunk_end(self.cursor, self.n, COST_NODE, budget);
        let pcg = self.pcg.as_mut().expect("the yaw solver exists");
        for i in self.cursor..end {
            self.yaw[i] += pcg.x[i];
            self.yaw_step_max = self.yaw_step_max.max(pcg.x[i].abs());
            pcg.x[i] = 0.0;
            pcg.r[i] = 0.0;
        }
        self.cursor = end;
        if end == self.n {
            self.yaw_rounds += 1;
            if self.yaw_step_max < tolerance || self.yaw_rounds >= MAX_YAW_ROUNDS {
                let mut pcg = Pcg::new(self.n, 3);
                pcg.r = self.graph.held_offset.iter().flatten().copied().collect();
                self.pcg = Some(pcg);
                self.next(Stage::PositionResidual, 0);
            } else {
                self.next(Stage::YawResidual, 0);
            }
        }
    }

    /// c − L_w t (the links' weighted estimates minus the positions, per experience) into a fresh solver's
    /// right-hand side.
    fn position_residual(&mut self, budget: &mut u64) {
        let terms = &self.graph.terms;
        let end = chunk_end(self.cursor, terms.len(), COST_POSITION_RESIDUAL, budget);
        let pcg = self.pcg.as_mut().expect("the position solver exists");
        let (yaw, position) = (&self.yaw, &self.position);
        let estimate = |from: usize, t: &[f64; 3]| -> [f64; 3] {
            if from == 0 {
                *t
            } else {
                let (s, c) = yaw[from].sin_cos();
                let p = &position[from];
                [p[0] + c * t[0] - s * t[1], p[1] + s * t[0] + c * t[1], p[2] + t[2]]
            }
        };
        for term in &terms[self.cursor..end] {
            for (at, est) in [(term.to, estimate(term.from, &term.t_ft)), (term.from, estimate(term.to, &term.t_tf))] {
                if at != 0 {
                    for (k, e) in est.iter().enumerate() {
                        pcg.r[3 * at + k] += term.weight * (e - position[at][k]);
                    }
                }
            }
        }
        self.cursor = end;
        if end == terms.len() {
            pcg.restart(self.n);
            self.next(Stage::PositionSolve, 0);
        }
    }

    /// t += δ.
    fn position_update(&mut self, budget: &mut u64) {
        let end = chunk_end(self.cursor, self.n, 3 * COST_NODE, budget);
        let pcg = self.pcg.as_ref().expect("the position solver exists");
        for (i, p) in self.position.iter_mut().enumerate().take(end).skip(self.cursor) {
            for (k, v) in p.iter_mut().enumerate() {
                *v += pcg.x[3 * i + k];
            }
        }
        self.cursor = end;
        if end == self.n {
            self.pcg = None;
            self.next(Stage::Apply, 1);
        }
    }

    /// Writes the corrected poses of the snapshot's experiences.
    fn apply(&mut self, experiences: &mut [Experience], budget: &mut u64) {
        let end = chunk_end(self.cursor, self.n, COST_APPLY, budget);
        for (i, e) in experiences.iter_mut().enumerate().take(end).skip(self.cursor) {
            let pose = &mut e.map_from_experience;
            let t = Vector3::from(self.position[i]);
            let yaw = wrap(self.yaw[i]);
            self.moved_m = self.moved_m.max((t - pose.translation.vector).norm());
            self.turned_rad = self.turned_rad.max(wrap(yaw - yaw_of(&pose.rotation)).abs());
            *pose = level_pose(t, yaw);
        }
        self.cursor = end;
        if end == self.n {
            self.next(Stage::Replace, self.n);
        }
    }

    /// Re-places the experiences made since the snapshot along their odometry links (parents come first). Where
    /// each was made moves with it: it was made by an estimate based on its uncorrected parent.
    fn replace(&mut self, experiences: &mut [Experience], links: &[Link], budget: &mut u64) {
        let end = chunk_end(self.cursor, experiences.len(), COST_REPLACE, budget);
        for i in self.cursor..end {
            let link = &links[experiences[i].links_in[0]];
            let pose = experiences[link.from].map_from_experience * link.from_to;
            let e = &mut experiences[i];
            e.made_at += pose.translation.vector - e.map_from_experience.translation.vector;
            e.map_from_experience = level_pose(pose.translation.vector, yaw_of(&pose.rotation));
        }
        self.cursor = end;
        if end == experiences.len() {
            self.next(Stage::Done, 0);
        }
    }

    fn next(&mut self, stage: Stage, cursor: usize) {
        self.stage = stage;
        self.cursor = cursor;
    }

    /// Checks that this state fits a map of `experiences` and `links` (for a loaded state).
    pub(crate) fn validate(&self, experiences: usize, links: usize) -> Result<(), CorrectionError> {
        let bad = |what: &str| Err(CorrectionError(what.to_string()));
        let (n, m) = (self.n, self.m);
        if n == 0 || n > experiences || m > links {
            return bad("the snapshot is larger than the map");
        }
        let g = &self.graph;
        let lengths = [
            g.parent.len(),
            g.degree.len(),
            g.pivot.len(),
            g.position_degree.len(),
            g.tree_weight.len(),
            g.position_pivot.len(),
            g.held_offset.len(),
            self.yaw.len(),
            self.position.len(),
        ];
        if lengths.iter().any(|&l| l != n) || g.terms.len() > m {
            return bad("its vectors do not fit its snapshot");
        }
        if g.parent.iter().enumerate().skip(1).any(|(i, &p)| p >= i) {
            return bad("a tree parent is not older than its child");
        }
        if g.terms.iter().any(|t| t.from >= n || t.to >= n || t.from == t.to) {
            return bad("a link term refers to no experience of the snapshot");
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let terms_finite = g.terms.iter().all(|t| finite(&[t.d_ft, t.d_tf]) && finite(&t.t_ft) && finite(&t.t_tf));
        let weights_positive = g.terms.iter().map(|t| t.weight).chain(g.tree_weight.iter().copied()).all(|w| w > 0.0);
        if !(weights_positive && self.link_sigma_m.is_finite() && self.link_sigma_m > 0.0) {
            return bad("a link weight is not positive");
        }
        if !(self.made_position_weight.is_finite() && self.made_position_weight >= 0.0) {
            return bad("the weight of the holds where experiences were made is not a finite number ≥ 0");
        }
        if !(finite(&g.degree)
            && finite(&g.pivot)
            && finite(&g.position_degree)
            && finite(&g.tree_weight)
            && finite(&g.position_pivot)
            && finite(&self.yaw)
            && self.position.iter().all(|p| finite(p))
            && g.held_offset.iter().all(|p| finite(p))
            && terms_finite
            && finite(&[self.extent_m, self.yaw_step_max, self.moved_m, self.turned_rad]))
        {
            return bad("a value is not finite");
        }
        let cursor_end = match self.stage {
            Stage::SnapshotNodes
            | Stage::Factor
            | Stage::YawUpdate
            | Stage::PositionUpdate
            | Stage::Apply
            | Stage::YawSolve
            | Stage::PositionSolve => n,
            Stage::SnapshotLinks => m,
            Stage::YawResidual | Stage::PositionResidual => g.terms.len(),
            Stage::Replace => experiences,
            Stage::Done => 0,
        };
        if self.cursor > cursor_end {
            return bad("its cursor is out of range");
        }
        let pcg_lanes = match self.stage {
            Stage::YawResidual | Stage::YawSolve | Stage::YawUpdate => Some(1),
            Stage::PositionResidual | Stage::PositionSolve | Stage::PositionUpdate => Some(3),
            _ => None,
        };
        match (&self.pcg, pcg_lanes) {
            (None, None) => {}
            (Some(pcg), Some(lanes)) => {
                let len = n * lanes;
                let vectors = [&pcg.x, &pcg.r, &pcg.z, &pcg.p, &pcg.q, &pcg.w];
                if pcg.lanes != lanes || vectors.iter().any(|v| v.len() != len) {
                    return bad("its solver does not fit its snapshot");
                }
                let end = if pcg.stage == PcgStage::Links { g.terms.len() } else { n };
                if pcg.cursor > end || !vectors.iter().all(|v| finite(v)) {
                    return bad("its solver's state is out of range");
                }
            }
            _ => return bad("its solver does not fit its stage"),
        }
        Ok(())
    }
}

/// One chunk of the PCG; true when the solve has converged (the largest step of an iteration below `tolerance`,
/// or the iteration cap reached).
fn pcg_run(pcg: &mut Pcg, g: &Graph, budget: &mut u64, tolerance: f64) -> bool {
    let n = g.parent.len();
    let lanes = pcg.lanes;
    let l = g.laplacian(lanes);
    // CG ends in (closures + 1) iterations in exact arithmetic; rounding may take a few more.
    let closures = g.terms.len().saturating_sub(n - 1);
    let max_iterations = 4 * (closures + 1) + 50;
    while *budget > 0 {
        match pcg.stage {
            PcgStage::Reverse => {
                let start = chunk_start(pcg.cursor, 1, lanes as u64 * 2 * COST_NODE, budget);
                for i in (start..pcg.cursor).rev() {
                    let parent = g.parent[i];
                    for k in 0..lanes {
                        let j = i * lanes + k;
                        let step = pcg.alpha[k] * pcg.p[j];
                        pcg.x[j] += step;
                        pcg.r[j] -= pcg.alpha[k] * pcg.q[j];
                        pcg.step_max = pcg.step_max.max(step.abs());
                        pcg.w[j] += pcg.r[j];
                        if parent != 0 {
                            pcg.w[parent * lanes + k] += l.tree_weight(i) * pcg.w[j] / l.pivot[i];
                        }
                    }
                }
                pcg.cursor = start;
                if start == 1 {
                    pcg.stage = PcgStage::Forward;
                    pcg.rz_next = [0.0; 3];
                }
            }
            PcgStage::Forward => {
                let end = chunk_end(pcg.cursor, n, lanes as u64 * COST_NODE, budget);
                for i in pcg.cursor..end {
                    let parent = g.parent[i];
                    for k in 0..lanes {
                        let j = i * lanes + k;
                        let up = if parent == 0 { 0.0 } else { l.tree_weight(i) * pcg.z[parent * lanes + k] };
                        pcg.z[j] = (pcg.w[j] + up) / l.pivot[i];
                        pcg.w[j] = 0.0;
                        pcg.rz_next[k] += pcg.r[j] * pcg.z[j];
                    }
                }
                pcg.cursor = end;
                if end == n {
                    let done = pcg.iterations > 0 && pcg.step_max < tolerance;
                    let exact = pcg.rz_next[..lanes].iter().all(|&v| v == 0.0);
                    if done || exact || pcg.iterations >= max_iterations {
                        return true;
                    }
                    for k in 0..lanes {
                        pcg.beta[k] =
                            if pcg.iterations == 0 || pcg.rz[k] <= 0.0 { 0.0 } else { pcg.rz_next[k] / pcg.rz[k] };
                        pcg.rz[k] = pcg.rz_next[k];
                    }
                    pcg.pq = [0.0; 3];
                    pcg.stage = PcgStage::Nodes;
                    pcg.cursor = 1;
                }
            }
            PcgStage::Nodes => {
                let end = chunk_end(pcg.cursor, n, lanes as u64 * COST_NODE, budget);
                for i in pcg.cursor..end {
                    for k in 0..lanes {
                        let j = i * lanes + k;
                        pcg.p[j] = pcg.z[j] + pcg.beta[k] * pcg.p[j];
                        pcg.q[j] = l.degree[i] * pcg.p[j];
                        pcg.pq[k] += l.degree[i] * pcg.p[j] * pcg.p[j];
                    }
                }
                pcg.cursor = end;
                if end == n {
                    pcg.stage = PcgStage::Links;
                    pcg.cursor = 0;
                }
            }
            PcgStage::Links => {
                let end = chunk_end(pcg.cursor, g.terms.len(), lanes as u64 * COST_MATVEC_LINK, budget);
                for term in &g.terms[pcg.cursor..end] {
                    let (a, b) = (term.from, term.to);
                    if a == 0 || b == 0 {
                        continue;
                    }
                    let w = l.weight(term);
                    for k in 0..lanes {
                        let (pa, pb) = (pcg.p[a * lanes + k], pcg.p[b * lanes + k]);
                        pcg.q[a * lanes + k] -= w * pb;
                        pcg.q[b * lanes + k] -= w * pa;
                        pcg.pq[k] -= 2.0 * w * pa * pb;
                    }
                }
                pcg.cursor = end;
                if end == g.terms.len() {
                    for k in 0..lanes {
                        let ok = pcg.pq[k] > 0.0 && pcg.pq[k].is_finite() && pcg.rz[k] > 0.0;
                        pcg.alpha[k] = if ok { pcg.rz[k] / pcg.pq[k] } else { 0.0 };
                    }
                    pcg.iterations += 1;
                    pcg.step_max = 0.0;
                    pcg.stage = PcgStage::Reverse;
                    pcg.cursor = n;
                }
            }
        }
    }
    false
}

/// The end of the next ascending chunk from `cursor` towards `end` that fits `budget` at `cost` per element (at
/// least one element); takes its cost from the budget.
fn chunk_end(cursor: usize, end: usize, cost: u64, budget: &mut u64) -> usize {
    let count = (end.saturating_sub(cursor) as u64).min(budget.div_ceil(cost.max(1))).max(1);
    *budget = budget.saturating_sub(count * cost);
    (cursor + count as usize).min(end)
}

/// The start of the next descending chunk below `cursor` down to `start` (see [`chunk_end`]).
fn chunk_start(cursor: usize, start: usize, cost: u64, budget: &mut u64) -> usize {
    let count = (cursor.saturating_sub(start) as u64).min(budget.div_ceil(cost.max(1))).max(1);
    *budget = budget.saturating_sub(count * cost);
    cursor.saturating_sub(count as usize).max(start)
}

/// An angle wrapped to (−π, π].
fn wrap(angle: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let a = angle.rem_euclid(tau);
    if a > std::f64::consts::PI {
        a - tau
    } else {
        a
    }
}
