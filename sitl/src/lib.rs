//! hippo3d-sitl: the world the hippo3d tests live in — synthetic dives of a BlueROV2-like vehicle with the MAVLink
//! streams its autopilot would carry and the true trajectory.
//!
//! It shares no code with the SLAM (only the `mavlink` crate and general-purpose crates), so that its frame
//! conventions are an independent check of the SLAM's.
//!
//! - [`scenario`]: scenario files.
//! - [`vehicle`]: the kinematic vehicle (wander, speed variation, held heading) and its truth.
//! - [`sensors`]: attitude, DVL, depth, altitude, heartbeat and status messages with their noise and faults, and the
//!   other components' traffic of a real vehicle's link.
//! - [`tlog`]: the .tlog writer (and its link faults: bad checksums).
//! - [`world`]: the seabed, pipelines, structures, boulders and quay walls.
//! - [`camera`]: the ray-cast underwater camera.
//! - [`generate`]: a recorded dive on disk.
//! - [`live`]: the live fake ArduSub on a MAVLink link, and its faults.
//! - [`malformed`]: the malformed frames a noisy link or a broken driver sends.
//! - [`spoof`]: a second sender on the link, sending what a misconfigured driver or an attacker would.

pub mod camera;
pub mod generate;
pub mod live;
pub mod malformed;
pub mod scenario;
pub mod sensors;
pub mod spoof;
pub mod tlog;
pub mod vehicle;
pub mod world;
