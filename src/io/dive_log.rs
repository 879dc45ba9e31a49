//! The dive log: an MCAP file for Foxglove, with typed Foxglove schemas (JSON encoding) and log time = data time
//! (UNIX ns). Chunks are closed regularly so that a killed process leaves a file readable up to its last chunk;
//! `finish` writes the summary.
//!
//! Topics: `/tf` (`world` ENU → `ned`, `ned` → `base_link`), `/hippo3d/pose`, `/hippo3d/trajectory`,
//! `/hippo3d/dead_reckoning`, `/hippo3d/experience_map` (spheres, odometry links, loop-closure links),
//! `/hippo3d/pose_cells` (the x–y activity at the decoded z and yaw), `/hippo3d/view`, `/camera/image`,
//! `/mavlink/in`, `/mavlink/out`, `/hippo3d/events`.
//!
//! It takes plain records ([`Produced`]: frames, estimates, SLAM steps, events) and the core's state, never the
//! companion's types.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use base64::Engine;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use thiserror::Error;

use crate::core::{Hippo3d, StepOutput};
use crate::vision::frontend::ViewObservation;

/// How important a logged event is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    /// Routine.
    Info,
    /// Something is wrong or degraded.
    Warning,
}

/// An event for `/hippo3d/events`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogEvent<'a> {
    /// When, µs on the inputs' clock.
    pub t_us: u64,
    /// How important.
    pub level: LogLevel,
    /// What happened.
    pub text: &'a str,
}

/// An estimate sent to the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateRecord {
    /// The time the estimate refers to, µs on the inputs' clock.
    pub t_us: u64,
    /// The pose sent: map (NED) from body (FRD).
    pub map_from_body: Isometry3<f64>,
}

/// What the product produced up to a time, as plain records: the frames sent, the estimates, the SLAM steps and
/// the events.
#[derive(Debug, Clone, Default)]
pub struct Produced<'a> {
    /// Frames sent (header and message).
    pub messages: &'a [(MavHeader, MavMessage)],
    /// Estimates sent.
    pub estimates: Vec<EstimateRecord>,
    /// SLAM step outputs.
    pub steps: &'a [StepOutput],
    /// Notable events.
    pub events: Vec<LogEvent<'a>>,
}

/// The log cannot be written.
#[derive(Debug, Error)]
pub enum LogError {
    /// The file.
    #[error("{path}: {source}")]
    Io {
        /// Which.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The MCAP writer.
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
}

/// Log settings (`[log]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogParams {
    /// Every this many looked-at camera frames one goes to `/camera/image`.
    pub camera_every: usize,
    /// `/hippo3d/trajectory` and `/hippo3d/dead_reckoning` are republished this often, seconds (data time) …
    pub trajectory_period_s: f64,
    /// … holding one pose per this many seconds.
    pub trajectory_spacing_s: f64,
    /// The experience map is republished at most this often when it changes, seconds.
    pub map_period_s: f64,
    /// The pose-cell image is published this often, seconds.
    pub pose_cells_period_s: f64,
    /// A chunk is closed (and written out) at least this often, seconds of data time.
    pub flush_period_s: f64,
    /// Log the MAVLink messages in and out (`/mavlink/in`, `/mavlink/out`).
    pub mavlink: bool,
}

impl Default for LogParams {
    fn default() -> Self {
        Self {
            camera_every: 5,
            trajectory_period_s: 10.0,
            trajectory_spacing_s: 1.0,
            map_period_s: 5.0,
            pose_cells_period_s: 1.0,
            flush_period_s: 1.0,
            mavlink: true,
        }
    }
}

impl LogParams {
    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), crate::core::ParamsError> {
        use crate::core::params::{check, positive};
        positive("log.trajectory_period_s", self.trajectory_period_s)?;
        positive("log.trajectory_spacing_s", self.trajectory_spacing_s)?;
        positive("log.map_period_s", self.map_period_s)?;
        positive("log.pose_cells_period_s", self.pose_cells_period_s)?;
        positive("log.flush_period_s", self.flush_period_s)?;
        check("log.camera_every", self.camera_every as f64, self.camera_every >= 1, "must be at least 1")
    }
}

/// Topic, schema name.
const TOPICS: [(&str, &str); 11] = [
    ("/tf", "foxglove.FrameTransforms"),
    ("/hippo3d/pose", "foxglove.PoseInFrame"),
    ("/hippo3d/trajectory", "foxglove.PosesInFrame"),
    ("/hippo3d/dead_reckoning", "foxglove.PosesInFrame"),
    ("/hippo3d/experience_map", "foxglove.SceneUpdate"),
    ("/hippo3d/pose_cells", "foxglove.RawImage"),
    ("/hippo3d/view", "hippo3d.View"),
    ("/camera/image", "foxglove.CompressedImage"),
    ("/mavlink/in", "hippo3d.MavlinkMessage"),
    ("/mavlink/out", "hippo3d.MavlinkMessage"),
    ("/hippo3d/events", "foxglove.Log"),
];

/// The topics a dive log has, with their schema names.
pub fn topics() -> &'static [(&'static str, &'static str)] {
    &TOPICS
}

fn object(properties: Value) -> Value {
    json!({ "type": "object", "properties": properties })
}

fn time_schema() -> Value {
    object(json!({ "sec": { "type": "integer", "minimum": 0 }, "nsec": { "type": "integer", "minimum": 0 } }))
}

fn vector3() -> Value {
    object(json!({ "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } }))
}

fn quaternion() -> Value {
    object(
        json!({ "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" }, "w": { "type": "number" } }),
    )
}

fn pose_schema() -> Value {
    object(json!({ "position": vector3(), "orientation": quaternion() }))
}

fn color_schema() -> Value {
    object(
        json!({ "r": { "type": "number" }, "g": { "type": "number" }, "b": { "type": "number" }, "a": { "type": "number" } }),
    )
}

/// JSON Schemas of the messages, written from the Foxglove message definitions (the fields this log uses).
fn schema(name: &str) -> Value {
    let string = json!({ "type": "string" });
    let number = json!({ "type": "number" });
    let integer = json!({ "type": "integer" });
    let bytes = json!({ "type": "string", "contentEncoding": "base64" });
    let mut s = match name {
        "foxglove.FrameTransforms" => object(json!({
            "transforms": { "type": "array", "items": object(json!({
                "timestamp": time_schema(), "parent_frame_id": string, "child_frame_id": string,
                "translation": vector3(), "rotation": quaternion(),
            })) }
        })),
        "foxglove.PoseInFrame" => {
            object(json!({ "timestamp": time_schema(), "frame_id": string, "pose": pose_schema() }))
        }
        "foxglove.PosesInFrame" => object(json!({
            "timestamp": time_schema(), "frame_id": string, "poses": { "type": "array", "items": pose_schema() },
        })),
        "foxglove.SceneUpdate" => object(json!({
            "deletions": { "type": "array", "items": object(json!({
                "timestamp": time_schema(), "type": integer, "id": string,
            })) },
            "entities": { "type": "array", "items": object(json!({
                "timestamp": time_schema(), "frame_id": string, "id": string,
                "lifetime": object(json!({ "sec": integer, "nsec": integer })), "frame_locked": { "type": "boolean" },
                "spheres": { "type": "array", "items": object(json!({
                    "pose": pose_schema(), "size": vector3(), "color": color_schema(),
                })) },
                "lines": { "type": "array", "items": object(json!({
                    "type": integer, "pose": pose_schema(), "thickness": number,
                    "scale_invariant": { "type": "boolean" }, "points": { "type": "array", "items": vector3() },
                    "color": color_schema(), "colors": { "type": "array", "items": color_schema() },
                    "indices": { "type": "array", "items": integer },
                })) },
            })) },
        })),
        "foxglove.RawImage" => object(json!({
            "timestamp": time_schema(), "frame_id": string, "width": integer, "height": integer,
            "encoding": string, "step": integer, "data": bytes,
        })),
        "foxglove.CompressedImage" => {
            object(json!({ "timestamp": time_schema(), "frame_id": string, "data": bytes, "format": string }))
        }
        "foxglove.Log" => object(json!({
            "timestamp": time_schema(), "level": integer, "message": string, "name": string,
            "file": string, "line": integer,
        })),
        "hippo3d.View" => object(json!({
            "timestamp": time_schema(), "template": integer, "score": number, "new": { "type": "boolean" },
            "features": integer,
            "candidates": { "type": "array", "items": object(json!({
                "template": integer, "similarity": number, "inliers": integer,
            })) },
        })),
        "hippo3d.MavlinkMessage" => object(json!({
            "timestamp": time_schema(), "name": string, "system_id": integer, "component_id": integer,
            "message": { "type": "object" },
        })),
        _ => json!({ "type": "object" }),
    };
    s["title"] = json!(name);
    s
}

fn stamp(t_us: u64) -> Value {
    json!({ "sec": t_us / 1_000_000, "nsec": (t_us % 1_000_000) * 1000 })
}

fn pose_json(p: &Isometry3<f64>) -> Value {
    let (t, q) = (p.translation.vector, p.rotation);
    json!({
        "position": { "x": t.x, "y": t.y, "z": t.z },
        "orientation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
    })
}

fn point(v: &Vector3<f64>) -> Value {
    json!({ "x": v.x, "y": v.y, "z": v.z })
}

/// An open dive log.
pub struct DiveLog {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<&'static str, u16>,
    last_log_ns: BTreeMap<&'static str, u64>,
    sequence: u32,
    params: LogParams,
    next_flush_us: u64,
    next_trajectory_us: u64,
    next_map_us: u64,
    next_cells_us: u64,
    map_dirty: bool,
    trajectory: Vec<(u64, Isometry3<f64>)>,
    dead_reckoning: Vec<(u64, Isometry3<f64>)>,
    views: usize,
    world_sent: bool,
    /// Messages written per topic.
    pub counts: BTreeMap<&'static str, usize>,
}

impl DiveLog {
    /// Creates the file and declares every topic.
    pub fn create(path: &Path, params: &LogParams) -> Result<Self, LogError> {
        let file = File::create(path).map_err(|source| LogError::Io { path: path.display().to_string(), source })?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("hippo3d ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))?;
        let mut schemas: BTreeMap<&str, u16> = BTreeMap::new();
        let mut channels = BTreeMap::new();
        for (topic, name) in TOPICS {
            let schema_id = match schemas.get(name) {
                Some(id) => *id,
                None => {
                    let data = serde_json::to_vec(&schema(name)).expect("a schema serialises");
                    let id = writer.add_schema(name, "jsonschema", &data)?;
                    schemas.insert(name, id);
                    id
                }
            };
            channels.insert(topic, writer.add_channel(schema_id, topic, "json", &BTreeMap::new())?);
        }
        Ok(Self {
            writer,
            channels,
            last_log_ns: BTreeMap::new(),
            sequence: 0,
            params: params.clone(),
            next_flush_us: 0,
            next_trajectory_us: 0,
            next_map_us: 0,
            next_cells_us: 0,
            map_dirty: true,
            trajectory: Vec::new(),
            dead_reckoning: Vec::new(),
            views: 0,
            world_sent: false,
            counts: BTreeMap::new(),
        })
    }

    fn write(&mut self, topic: &'static str, t_us: u64, message: &Value) -> Result<(), LogError> {
        // Log time never goes backwards on a topic.
        let last = self.last_log_ns.get(topic).copied().unwrap_or(0);
        let log_time = (t_us * 1000).max(last);
        self.last_log_ns.insert(topic, log_time);
        let channel_id = self.channels[topic];
        self.sequence = self.sequence.wrapping_add(1);
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time, publish_time: log_time };
        let data = serde_json::to_vec(message).expect("JSON values serialise");
        self.writer.write_to_known_channel(&header, &data)?;
        *self.counts.entry(topic).or_default() += 1;
        Ok(())
    }

    fn maybe_flush(&mut self, t_us: u64) -> Result<(), LogError> {
        if t_us >= self.next_flush_us {
            if self.next_flush_us != 0 {
                self.writer.flush()?;
            }
            self.next_flush_us = t_us + (self.params.flush_period_s * 1e6) as u64;
        }
        Ok(())
    }

    /// A MAVLink message received at `t_us`.
    pub fn mavlink_in(&mut self, t_us: u64, header: &MavHeader, message: &MavMessage) -> Result<(), LogError> {
        if self.params.mavlink {
            let m = mavlink_json(t_us, header, message);
            self.write("/mavlink/in", t_us, &m)?;
        }
        self.maybe_flush(t_us)
    }

    /// What the companion produced up to `t_us`, with the SLAM's state for the map and pose-cell views.
    pub fn companion(&mut self, t_us: u64, drained: &Produced, slam: &Hippo3d) -> Result<(), LogError> {
        if !self.world_sent {
            self.world_sent = true;
            // world (ENU, as Foxglove draws) → ned: x_enu = y_ned, y_enu = x_ned, z_enu = −z_ned.
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.0, 0.5f64.sqrt(), 0.5f64.sqrt(), 0.0));
            let tf = json!({ "transforms": [{
                "timestamp": stamp(t_us), "parent_frame_id": "world", "child_frame_id": "ned",
                "translation": { "x": 0.0, "y": 0.0, "z": 0.0 },
                "rotation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
            }] });
            self.write("/tf", t_us, &tf)?;
        }
        for (header, message) in drained.messages {
            if self.params.mavlink {
                let m = mavlink_json(t_us, header, message);
                self.write("/mavlink/out", t_us, &m)?;
            }
        }
        for p in &drained.estimates {
            let (t, q) = (p.map_from_body.translation.vector, p.map_from_body.rotation);
            let tf = json!({ "transforms": [{
                "timestamp": stamp(p.t_us), "parent_frame_id": "ned", "child_frame_id": "base_link",
                "translation": point(&t), "rotation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
            }] });
            self.write("/tf", p.t_us, &tf)?;
            let pose = json!({ "timestamp": stamp(p.t_us), "frame_id": "ned", "pose": pose_json(&p.map_from_body) });
            self.write("/hippo3d/pose", p.t_us, &pose)?;
            let spacing = (self.params.trajectory_spacing_s * 1e6) as u64;
            if self.trajectory.last().is_none_or(|(t, _)| p.t_us >= t + spacing) {
                self.trajectory.push((p.t_us, p.map_from_body));
            }
        }
        for s in drained.steps {
            let spacing = (self.params.trajectory_spacing_s * 1e6) as u64;
            if self.dead_reckoning.last().is_none_or(|(t, _)| s.t_us >= t + spacing) {
                self.dead_reckoning.push((s.t_us, s.odom_from_body));
            }
            if !s.events.is_empty() {
                self.map_dirty = true;
            }
        }
        for e in &drained.events {
            let level = match e.level {
                LogLevel::Info => 2,
                LogLevel::Warning => 3,
            };
            let log = json!({
                "timestamp": stamp(e.t_us), "level": level, "message": e.text, "name": "hippo3d", "file": "", "line": 0,
            });
            self.write("/hippo3d/events", e.t_us, &log)?;
        }
        if t_us >= self.next_trajectory_us {
            self.next_trajectory_us = t_us + (self.params.trajectory_period_s * 1e6) as u64;
            let messages: Vec<(&'static str, Value)> =
                [("/hippo3d/trajectory", &self.trajectory), ("/hippo3d/dead_reckoning", &self.dead_reckoning)]
                    .into_iter()
                    .filter(|(_, poses)| !poses.is_empty())
                    .map(|(topic, poses)| {
                        let poses: Vec<Value> = poses.iter().map(|(_, p)| pose_json(p)).collect();
                        (topic, json!({ "timestamp": stamp(t_us), "frame_id": "ned", "poses": poses }))
                    })
                    .collect();
            for (topic, message) in messages {
                self.write(topic, t_us, &message)?;
            }
        }
        if (self.map_dirty || slam.experience_map().is_some_and(|m| m.is_correcting())) && t_us >= self.next_map_us {
            self.next_map_us = t_us + (self.params.map_period_s * 1e6) as u64;
            self.map_dirty = false;
            if let Some(update) = scene_update(t_us, slam) {
                self.write("/hippo3d/experience_map", t_us, &update)?;
            }
        }
        if t_us >= self.next_cells_us && slam.experience_map().is_some() {
            self.next_cells_us = t_us + (self.params.pose_cells_period_s * 1e6) as u64;
            let image = pose_cell_image(t_us, slam);
            self.write("/hippo3d/pose_cells", t_us, &image)?;
        }
        self.maybe_flush(t_us)
    }

    /// A camera frame looked at, with what vision made of it.
    pub fn view(&mut self, jpeg: &[u8], view: &ViewObservation) -> Result<(), LogError> {
        let message = json!({
            "timestamp": stamp(view.t_us), "template": view.template, "score": view.score, "new": view.new,
            "features": view.features,
            "candidates": view.candidates.iter().map(|(t, s, n)| json!({ "template": t, "similarity": s, "inliers": n }))
                .collect::<Vec<_>>(),
        });
        self.write("/hippo3d/view", view.t_us, &message)?;
        if self.views % self.params.camera_every == 0 && !jpeg.is_empty() {
            let image = json!({
                "timestamp": stamp(view.t_us), "frame_id": "camera",
                "data": base64::engine::general_purpose::STANDARD.encode(jpeg), "format": "jpeg",
            });
            self.write("/camera/image", view.t_us, &image)?;
        }
        self.views += 1;
        Ok(())
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self, t_us: u64, slam: &Hippo3d) -> Result<(), LogError> {
        if let Some(update) = scene_update(t_us, slam) {
            self.write("/hippo3d/experience_map", t_us, &update)?;
        }
        self.writer.finish()?;
        Ok(())
    }
}

fn mavlink_json(t_us: u64, header: &MavHeader, message: &MavMessage) -> Value {
    use mavlink::Message;
    json!({
        "timestamp": stamp(t_us), "name": message.message_name(), "system_id": header.system_id,
        "component_id": header.component_id,
        "message": serde_json::to_value(message).unwrap_or(Value::Null),
    })
}

/// The experience map as one scene entity: a sphere per experience, the odometry links and the loop-closure links
/// as two line lists.
fn scene_update(t_us: u64, slam: &Hippo3d) -> Option<Value> {
    let map = slam.experience_map()?;
    let identity = pose_json(&Isometry3::identity());
    let spheres: Vec<Value> = map
        .experiences()
        .iter()
        .map(|e| {
            json!({
                "pose": pose_json(&e.map_from_experience), "size": { "x": 0.3, "y": 0.3, "z": 0.3 },
                "color": { "r": 0.1, "g": 0.65, "b": 0.35, "a": 0.9 },
            })
        })
        .collect();
    let line_list = |closure: bool, color: Value| {
        let points: Vec<Value> = map
            .links()
            .iter()
            .filter(|l| l.loop_closure == closure)
            .flat_map(|l| [l.from, l.to].map(|i| point(&map.experiences()[i].map_from_experience.translation.vector)))
            .collect();
        json!({
            "type": 2, "pose": identity, "thickness": if closure { 0.08 } else { 0.04 }, "scale_invariant": false,
            "points": points, "color": color, "colors": [], "indices": [],
        })
    };
    Some(json!({
        "deletions": [],
        "entities": [{
            "timestamp": stamp(t_us), "frame_id": "ned", "id": "experience_map",
            "lifetime": { "sec": 0, "nsec": 0 }, "frame_locked": false,
            "spheres": spheres,
            "lines": [
                line_list(false, json!({ "r": 0.2, "g": 0.4, "b": 0.9, "a": 0.8 })),
                line_list(true, json!({ "r": 0.95, "g": 0.3, "b": 0.1, "a": 0.9 })),
            ],
        }],
    }))
}

/// The pose cells' x–y activity at the decoded z and yaw layer, as an 8-bit image (x down the rows).
fn pose_cell_image(t_us: u64, slam: &Hippo3d) -> Value {
    let cells = slam.pose_cells();
    let [nx, ny, nz, nyaw] = cells.dims();
    let c = cells.decode();
    let z = (c.z.round() as usize).min(nz - 1);
    let yaw = (c.yaw.round() as usize) % nyaw.max(1);
    let activity = cells.activity();
    let layer: Vec<f32> =
        (0..nx).flat_map(|x| (0..ny).map(move |y| (x, y))).map(|(x, y)| activity[cells.index(x, y, z, yaw)]).collect();
    let max = layer.iter().copied().fold(0.0f32, f32::max).max(1e-12);
    let data: Vec<u8> = layer.iter().map(|a| (a / max * 255.0).round() as u8).collect();
    json!({
        "timestamp": stamp(t_us), "frame_id": "pose_cells", "width": ny, "height": nx, "encoding": "mono8", "step": ny,
        "data": base64::engine::general_purpose::STANDARD.encode(&data),
    })
}
