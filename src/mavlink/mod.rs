//! MAVLink at the edge: reading .tlog files and encoding the estimates sent to the autopilot.
//!
//! - [`tlog`]: .tlog records (8-byte big-endian UNIX µs + one frame), read with resynchronisation.
//! - [`encode`]: VISION_POSITION_ESTIMATE with the covariance each autopilot expects.

pub mod encode;
pub mod tlog;
