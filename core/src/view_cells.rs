//! Local view cells and their Hebbian links to the pose cells (the paper's Eqs. 1–4, DESIGN.md §2.2).
//!
//! A view cell stands for one visual template, known here by its [`TemplateId`] (the vision front end, or the
//! Case Study One benchmark, decides which template an observation is). Each cell keeps a sparse weight tensor
//! β^m to the pose cells — at most `max_link_entries` (cell index, weight) pairs, so memory per template does not grow
//! with the network.
//!
//! - On creation, β^m is a scaled copy of the current activity on its strongest cells: β^m = `init_energy` · p, so
//!   Σβ^m ≤ `init_energy` (the network's activity sums to 1) and one injection raises a packet at most
//!   `init_energy` times as high as the packet that was there when the template was learned.
//! - On each co-activation, Eq. 1: Δβ = k·β·p̂ (p̂ the activity relative to its maximum); then Eqs. 2–3: when
//!   Σβ ≥ MAX_ENERGY, β is rescaled to sum to MAX_ENERGY.
//! - Eq. 4: p ← p + s·β, with s the match score times the injection schedule: a template among the most recently
//!   created ones is not injected, and a template active many times in a row is injected less (its familiarity
//!   grows by `active_decay` per activation, is capped at `max_familiarity`, and falls by `familiarity_decay_per_s`
//!   per second of data time), so a stationary vehicle cannot snap the packet, yet no place goes silent: the most
//!   familiar template still injects (1 − `max_familiarity`) of its weight, and a template recovers in time, not in
//!   observations of other places.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::params::{Params, ViewCellParams};
use super::pose_cells::PoseCells;

/// The identity of a visual template.
pub type TemplateId = u64;

/// One local view cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewCell {
    /// The template this cell stands for.
    pub template: TemplateId,
    /// Sparse β^m: (pose-cell flat index, weight), sorted by index.
    links: Vec<(u32, f32)>,
    /// Familiarity at data time `familiarity_at_us`.
    familiarity: f64,
    familiarity_at_us: u64,
    /// Number of times this cell has been active.
    pub activations: u64,
}

impl ViewCell {
    /// Σβ^m, the total link weight.
    pub fn link_energy(&self) -> f64 {
        self.links.iter().map(|&(_, w)| w as f64).sum()
    }

    /// The sparse links (pose-cell index, weight).
    pub fn links(&self) -> &[(u32, f32)] {
        &self.links
    }

    /// Familiarity at `t_us`: decayed by `decay_per_s` per second since it was last raised.
    fn familiarity_at(&self, t_us: u64, decay_per_s: f64) -> f64 {
        let elapsed_s = t_us.saturating_sub(self.familiarity_at_us) as f64 * 1e-6;
        (self.familiarity - decay_per_s * elapsed_s).max(0.0)
    }
}

/// What one view observation did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewActivation {
    /// Index of the active view cell.
    pub cell: usize,
    /// The template was seen for the first time (a new cell was made).
    pub is_new: bool,
    /// The scale s of the injection p ← p + s·β (0 when nothing was injected).
    pub injection_scale: f64,
}

/// The set of local view cells. A deserialized set is checked for consistency; [`ViewCells::validate`] also checks
/// its links against a network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ViewCellsState")]
pub struct ViewCells {
    params: ViewCellParams,
    cells: Vec<ViewCell>,
    by_template: BTreeMap<TemplateId, usize>,
}

/// The serialized form of [`ViewCells`], checked into one.
#[derive(Deserialize)]
struct ViewCellsState {
    params: ViewCellParams,
    cells: Vec<ViewCell>,
    by_template: BTreeMap<TemplateId, usize>,
}

impl TryFrom<ViewCellsState> for ViewCells {
    type Error = ViewCellsError;

    fn try_from(s: ViewCellsState) -> Result<Self, ViewCellsError> {
        let cells = Self { params: s.params, cells: s.cells, by_template: s.by_template };
        cells.check(None)?;
        Ok(cells)
    }
}

/// View cells that do not hold together (a corrupt saved state).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ViewCellsError {
    /// Their parameters are invalid.
    #[error("view cells: {0}")]
    Params(String),
    /// A cell is broken.
    #[error("view cell {cell}: {reason}")]
    Cell {
        /// Its index.
        cell: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// The template index does not match the cells.
    #[error("view cells: the template index does not match the cells")]
    Index,
}

impl ViewCells {
    /// No view cells yet.
    pub fn new(params: &ViewCellParams) -> Self {
        Self { params: params.clone(), cells: Vec::new(), by_template: BTreeMap::new() }
    }

    /// Number of view cells (templates).
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// No templates yet.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// A view cell by index.
    pub fn cell(&self, index: usize) -> Option<&ViewCell> {
        self.cells.get(index)
    }

    /// Checks that the cells hold together and that every link is to a cell of a network of `pose_cells` cells.
    pub fn validate(&self, pose_cells: usize) -> Result<(), ViewCellsError> {
        self.check(Some(pose_cells))
    }

    fn check(&self, pose_cells: Option<usize>) -> Result<(), ViewCellsError> {
        let params = Params { view_cells: self.params.clone(), ..Params::default() };
        params.validate().map_err(|e| ViewCellsError::Params(e.to_string()))?;
        for (index, c) in self.cells.iter().enumerate() {
            let bad = |reason| Err(ViewCellsError::Cell { cell: index, reason });
            if !c.links.windows(2).all(|w| w[0].0 < w[1].0) {
                return bad("its links are not sorted by pose cell");
            }
            if pose_cells.is_some_and(|n| c.links.last().is_some_and(|l| l.0 as usize >= n)) {
                return bad("a link is to a pose cell outside the network");
            }
            if !c.links.iter().all(|l| l.1.is_finite() && l.1 >= 0.0) {
                return bad("a link weight is negative or not finite");
            }
            if !(c.familiarity.is_finite() && c.familiarity >= 0.0) {
                return bad("its familiarity is negative or not finite");
            }
        }
        let index_ok = self.by_template.len() == self.cells.len()
            && self.by_template.iter().all(|(&t, &i)| self.cells.get(i).is_some_and(|c| c.template == t));
        if !index_ok {
            return Err(ViewCellsError::Index);
        }
        Ok(())
    }

    /// The parameters the cells were made with.
    pub fn params(&self) -> &ViewCellParams {
        &self.params
    }

    /// The view cell of a template, if seen before.
    pub fn cell_of(&self, template: TemplateId) -> Option<usize> {
        self.by_template.get(&template).copied()
    }

    /// Activates the cell of `template` at data time `t_us` (creating it on first sight, linked to the current
    /// activity), learns, and injects into the pose cells. `score` in [0, 1] is the match strength. A view that is
    /// not `confirmed` (seen on fewer consecutive observations than the map waits for) is activated and learns,
    /// but does not inject: a single wrong match does not pull the packet to the place it stands for.
    pub fn observe(
        &mut self,
        template: TemplateId,
        score: f64,
        t_us: u64,
        pose_cells: &mut PoseCells,
        confirmed: bool,
    ) -> ViewActivation {
        let p = &self.params;
        let score = if score.is_finite() { score.clamp(0.0, 1.0) } else { 0.0 };

        let Some(&index) = self.by_template.get(&template) else {
            // β = init_energy · p on the strongest cells: the same shape as the packet, so that one injection
            // raises a packet whose peak is init_energy times the current one (Σβ ≤ init_energy since Σp = 1).
            let (_, pmax) = pose_cells.max_cell();
            let mut links = pose_cells.strongest_cells(p.link_min_activity, p.max_link_entries);
            let scale = p.init_energy as f32 * pmax;
            links.iter_mut().for_each(|l| l.1 *= scale);
            links.sort_by_key(|l| l.0);
            let index = self.cells.len();
            self.cells.push(ViewCell {
                template,
                links,
                familiarity: p.active_decay.min(p.max_familiarity),
                familiarity_at_us: t_us,
                activations: 1,
            });
            self.by_template.insert(template, index);
            return ViewActivation { cell: index, is_new: true, injection_scale: 0.0 };
        };

        let recent = self.cells.len() - index <= p.recent_templates_skip;
        let cell = &mut self.cells[index];
        cell.activations += 1;

        // Eq. 1: Hebbian strengthening where the view and the pose cells fire together.
        let (_, pmax) = pose_cells.max_cell();
        if pmax > 0.0 && p.hebbian_rate > 0.0 {
            let activity = pose_cells.activity();
            let k = p.hebbian_rate as f32;
            for (i, w) in cell.links.iter_mut() {
                // A link outside the network (only a corrupt state has one) learns nothing.
                let rate = activity.get(*i as usize).map_or(0.0, |a| a / pmax);
                *w += k * *w * rate;
            }
        }
        // Eqs. 2–3: limit the energy one view can inject.
        let energy = cell.link_energy();
        if energy >= p.max_energy && energy > 0.0 {
            let scale = (p.max_energy / energy) as f32;
            cell.links.iter_mut().for_each(|l| l.1 *= scale);
        }

        // Eq. 4 with the injection schedule.
        let familiarity = cell.familiarity_at(t_us, p.familiarity_decay_per_s);
        let schedule = (1.0 - familiarity).max(0.0);
        cell.familiarity = (familiarity + p.active_decay).min(p.max_familiarity);
        cell.familiarity_at_us = cell.familiarity_at_us.max(t_us);
        let injection_scale = if recent || !confirmed || score < p.min_score { 0.0 } else { schedule * score };
        if injection_scale > 0.0 {
            pose_cells.inject(&cell.links, injection_scale as f32);
        }
        ViewActivation { cell: index, is_new: false, injection_scale }
    }
}
