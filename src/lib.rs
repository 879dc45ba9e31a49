//! hippo3d: GPS-free navigation for underwater vehicles — Hippo 3D (RatSLAM extended to 3-D) on a MAVLink
//! companion computer.
//!
//! - [`core`]: the pure, deterministic SLAM (pose cells, view cells, experience map).
//! - [`app`]: the commands' wiring (benchmarks; later `run` and `replay`).
//! - [`config`]: loading parameter files.
//! - [`mavlink`]: .tlog reading and the estimates' encoding (the link itself comes with `run`).

pub mod app;
pub mod config;
pub mod core;
pub mod mavlink;
