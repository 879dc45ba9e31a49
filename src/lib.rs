//! hippo3d: GPS-free navigation for underwater vehicles — Hippo 3D (RatSLAM extended to 3-D) on a MAVLink
//! companion computer. The rooms, from the bottom up (a module uses only the rooms above it in this list; see
//! docs/ARCHITECTURE.md):
//!
//! - [`core`]: the pure, deterministic SLAM (the `hippo3d-core` crate: pose cells, view cells, experience map).
//! - [`companion`]: the pure companion: MAVLink messages and the clock in, messages out (start-up and commands,
//!   input fusion, the estimate publisher, health).
//! - [`vision`]: camera images → view observations (OpenCV).
//! - [`io`]: the edges: link transports, MAVLink framing and .tlog, the Water Linked DVL, camera sources, TUM
//!   trajectories, the MCAP dive log.
//! - [`config`]: the one place that gathers every section's parameters from a file.
//! - [`run`] and [`replay`]: the drivers, the only places where the edges meet the companion and the core.
//! - [`tools`]: benchmarks, eval, plots, the demo, vocabulary training and map summaries; they use the product, the
//!   product never uses them.

pub use hippo3d_core as core;

pub mod companion;
pub mod config;
pub mod io;
pub mod replay;
pub mod run;
pub mod tools;
pub mod vision;
