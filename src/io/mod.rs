//! The edges: everything that touches the outside world (sockets, serial ports, files, cameras) and converts it
//! to and from the product's plain types. It may use the core's and vision's types and the `mavlink` crate; it never
//! uses the companion's state machine (the dive log takes plain records), the drivers or the tools.
//!
//! - [`link`]: the MAVLink transports (UDP, TCP, serial) with reconnection, and the one clock of all inputs.
//! - [`frames`]: splitting a byte stream into MAVLink frames, and encoding MAVLink 2 frames.
//! - [`tlog`]: .tlog records (8-byte big-endian UNIX µs + one frame), read with resynchronisation.
//! - [`water_linked`]: the Water Linked DVL's TCP JSON reports.
//! - [`camera`]: camera sources (V4L2, video file, RTSP, GStreamer, `dir:`), reopened with back-off.
//! - [`tum`]: trajectories in the TUM format (`t x y z qx qy qz qw`).
//! - [`dive_log`]: the dive log for Foxglove (MCAP through the Foxglove SDK), and its topics' live view.
//! - [`foxglove_live`]: the live view's WebSocket server (Foxglove SDK), off the navigation loop.

pub mod camera;
pub mod dive_log;
pub mod foxglove_live;
pub mod frames;
pub mod link;
pub mod map_file;
pub mod tlog;
pub mod tum;
pub mod water_linked;
