//! hippo3d: GPS-free navigation for underwater vehicles — Hippo 3D (RatSLAM extended to 3-D) on a MAVLink
//! companion computer.
//!
//! - [`core`]: the pure, deterministic SLAM (pose cells, view cells, experience map).
//! - [`app`]: the commands' wiring: the companion logic, `run`, `replay`, the benchmarks.
//! - [`config`]: loading parameter files.
//! - [`mavlink`]: .tlog reading, frame splitting and the estimates' encoding.
//! - [`link`]: the MAVLink transports (UDP, TCP, serial) with reconnection, and the one clock of all inputs.

pub mod app;
pub mod config;
pub mod core;
pub mod link;
pub mod mavlink;
pub mod vision;
