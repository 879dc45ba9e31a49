//! MAVLink at the edge: reading .tlog files and encoding the estimates sent to the autopilot.
//!
//! - [`tlog`]: .tlog records (8-byte big-endian UNIX µs + one frame), read with resynchronisation.
//! - [`frames`]: splitting a byte stream into frames, and encoding MAVLink 2 frames.
//! - [`encode`]: VISION_POSITION_ESTIMATE with the covariance each autopilot expects.

pub mod encode;
pub mod frames;
pub mod tlog;
