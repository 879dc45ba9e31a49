//! hippo3d-core, the pure Hippo 3D SLAM: no IO, no clocks, no globals; time is data. It may use only nalgebra,
//! serde (with serde_json and toml for saved states and parameter text) and thiserror; its Cargo.toml has no IO
//! crate, so the compiler keeps it pure. The same inputs give the same outputs, bit for bit.
//!
//! - [`pose_cells`]: the 4-D continuous attractor network over (x, y, z, yaw).
//! - [`view_cells`]: local view cells and their Hebbian links to the pose cells.
//! - [`experience_map`]: the 3-D experience graph and its correction.
//! - [`correction`]: the bounded correction of a large map (a sparse solve within a budget per step).
//! - [`hippo`]: the step that ties them together ([`Hippo3d`]).
//! - [`params`]: every tunable, with units.

pub mod correction;
pub mod experience_map;
pub mod hippo;
pub mod params;
pub mod pose_cells;
pub mod view_cells;

pub use hippo::{BodyMotion, Hippo3d, InputError, MapEvent, OdometryInput, StepOutput, ViewInput};
pub use params::{Params, ParamsError};
