//! hippo3d: GPS-free navigation for underwater vehicles — Hippo 3D (RatSLAM extended to 3-D) on a MAVLink
//! companion computer.
//!
//! - [`core`]: the pure, deterministic SLAM (pose cells, view cells, experience map).
//! - [`app`]: the commands' wiring: the companion logic, `run`, `replay`, the benchmarks.
//! - [`config`]: loading parameter files.
//! - [`mavlink`]: .tlog reading, frame splitting and the estimates' encoding.
//! - [`dive_log`]: the MCAP dive log for Foxglove.
//! - [`vision`]: camera images → view observations (OpenCV).
//! - [`link`]: the MAVLink transports (UDP, TCP, serial) with reconnection, and the one clock of all inputs.

pub mod app;
pub mod config;
pub mod core;
pub mod dive_log;
pub mod link;
pub mod mavlink;
pub mod vision;
