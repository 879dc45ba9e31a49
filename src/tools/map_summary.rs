//! `hippo3d map FILE.mcap`: what a dive log holds (duration, topics and counts, the final experience map), read with
//! the `mcap` crate and decoded with the Foxglove SDK's protobuf types; a file whose writer was killed is read up to
//! its last whole chunk. The map is what Foxglove would show at the end: the last snapshot with the increments
//! after it. The final map exports to JSON and the published trajectory to TUM.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use foxglove::messages::{Log, Pose, PoseInFrame, SceneEntity, SceneUpdate};
use prost::Message;
use serde::Serialize;

use crate::io::dive_log::hippo3d_msgs::MavlinkFrames;
use crate::io::dive_log::scene;

use crate::io::tum::Stamped;

/// One topic of a dive log.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TopicSummary {
    /// Schema name.
    pub schema: String,
    /// Messages.
    pub messages: usize,
    /// MAVLink frames, for `/mavlink/*` (whose messages are batches of frames).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mavlink_frames: Option<usize>,
    /// Whether log times never decrease on this topic.
    pub monotonic: bool,
}

/// The last experience map of a log.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct MapExport {
    /// Experience positions, NED metres.
    pub experiences: Vec<[f64; 3]>,
    /// Odometry links as pairs of positions.
    pub odometry_links: Vec<[[f64; 3]; 2]>,
    /// Loop-closure links as pairs of positions.
    pub loop_closure_links: Vec<[[f64; 3]; 2]>,
}

/// What `hippo3d map` prints.
#[derive(Debug, Clone, Serialize)]
pub struct LogSummary {
    /// Whether the file has its summary section (finished cleanly).
    pub finished: bool,
    /// Data time covered, seconds.
    pub duration_s: f64,
    /// Topics.
    pub topics: BTreeMap<String, TopicSummary>,
    /// Experiences, links and loop closures in the last map.
    pub experiences: usize,
    /// See `experiences`.
    pub links: usize,
    /// See `experiences`.
    pub loop_closures: usize,
    /// Loop-closure events logged.
    pub loop_closure_events: usize,
    /// Messages of the map, event, pose and MAVLink topics that did not decode.
    pub undecodable: usize,
    /// The final map.
    #[serde(skip)]
    pub map: MapExport,
    /// The published trajectory (`/hippo3d/pose`).
    #[serde(skip)]
    pub trajectory: Vec<Stamped>,
}

fn xyz(p: &foxglove::messages::Point3) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// A line list's segments: consecutive pairs of its points, or of the points its indices name.
fn pairs(line: &foxglove::messages::LinePrimitive) -> Vec<[[f64; 3]; 2]> {
    if line.indices.is_empty() {
        return line.points.chunks_exact(2).map(|p| [xyz(&p[0]), xyz(&p[1])]).collect();
    }
    let at = |i: u32| line.points.get(i as usize).map(xyz);
    line.indices.chunks_exact(2).filter_map(|p| Some([at(p[0])?, at(p[1])?])).collect()
}

/// A scene topic's entities as Foxglove shows them after a message: deletions first, then entities by id.
fn apply(scene: &mut BTreeMap<String, SceneEntity>, update: SceneUpdate) {
    use foxglove::messages::scene_entity_deletion::Type;
    for deletion in update.deletions {
        if deletion.r#type == Type::All as i32 {
            scene.clear();
        } else {
            scene.remove(&deletion.id);
        }
    }
    for entity in update.entities {
        scene.insert(entity.id.clone(), entity);
    }
}

/// The map shown by the experience map's entities (a snapshot and the increments since).
fn map_of(scene: &BTreeMap<String, SceneEntity>) -> MapExport {
    let mut map = MapExport::default();
    let kind = |id: &str| id.split('/').next().unwrap_or_default().to_string();
    // Entities sort by id; increments (`base/n`) are put in the order they were made.
    let mut entities: Vec<&SceneEntity> = scene.values().collect();
    entities.sort_by_key(|e| (e.id.split('/').nth(1).and_then(|n| n.parse::<u64>().ok()).unwrap_or(0), e.id.clone()));
    for entity in entities {
        match kind(&entity.id).as_str() {
            scene::EXPERIENCES => map
                .experiences
                .extend(entity.spheres.iter().filter_map(|s| s.pose.and_then(|p| p.position)).map(|v| [v.x, v.y, v.z])),
            scene::ODOMETRY_LINKS => map.odometry_links.extend(entity.lines.iter().flat_map(pairs)),
            scene::LOOP_CLOSURES => map.loop_closure_links.extend(entity.lines.iter().flat_map(pairs)),
            _ => {}
        }
    }
    map
}

/// Reads a dive log.
pub fn summarise(path: &Path) -> Result<LogSummary> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let finished = mcap::Summary::read(&bytes).ok().flatten().is_some();
    let options = if finished { enumset::EnumSet::empty() } else { mcap::read::Options::IgnoreEndMagic.into() };
    let stream = mcap::MessageStream::new_with_options(&bytes, options).context("not an MCAP file")?;
    let mut topics: BTreeMap<String, TopicSummary> = BTreeMap::new();
    let mut last_time: BTreeMap<String, u64> = BTreeMap::new();
    let (mut first, mut last) = (u64::MAX, 0u64);
    let mut scene = BTreeMap::new();
    let mut loop_closure_events = 0;
    let mut trajectory = Vec::new();
    let mut undecodable = 0;
    for message in stream {
        // A file cut mid-chunk ends with an error: everything before it is kept.
        let Ok(message) = message else { break };
        let topic = message.channel.topic.clone();
        let schema = message.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        let entry = topics.entry(topic.clone()).or_insert(TopicSummary {
            schema,
            messages: 0,
            mavlink_frames: None,
            monotonic: true,
        });
        entry.messages += 1;
        let previous = last_time.insert(topic.clone(), message.log_time);
        if previous.is_some_and(|p| message.log_time < p) {
            entry.monotonic = false;
        }
        first = first.min(message.log_time);
        last = last.max(message.log_time);
        let data: &[u8] = &message.data;
        match topic.as_str() {
            "/hippo3d/experience_map" => match SceneUpdate::decode(data) {
                Ok(update) => apply(&mut scene, update),
                Err(_) => undecodable += 1,
            },
            "/mavlink/in" | "/mavlink/out" => match MavlinkFrames::decode(data) {
                Ok(batch) => *entry.mavlink_frames.get_or_insert(0) += batch.frames.len(),
                Err(_) => undecodable += 1,
            },
            "/hippo3d/events" => match Log::decode(data) {
                Ok(log) => loop_closure_events += usize::from(log.message.starts_with("loop closure")),
                Err(_) => undecodable += 1,
            },
            "/hippo3d/pose" => match PoseInFrame::decode(data) {
                Ok(PoseInFrame { pose: Some(Pose { position: Some(p), orientation: Some(q) }), .. }) => {
                    let rotation =
                        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
                    let pose = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(p.x, p.y, p.z), rotation);
                    trajectory.push((message.log_time / 1000, pose));
                }
                _ => undecodable += 1,
            },
            _ => {}
        }
    }
    let map = map_of(&scene);
    Ok(LogSummary {
        finished,
        duration_s: if last >= first { (last - first) as f64 * 1e-9 } else { 0.0 },
        topics,
        experiences: map.experiences.len(),
        links: map.odometry_links.len() + map.loop_closure_links.len(),
        loop_closures: map.loop_closure_links.len(),
        loop_closure_events,
        undecodable,
        map,
        trajectory,
    })
}

impl LogSummary {
    /// The summary as text: one line, then the topics with their schemas and message counts.
    pub fn text(&self, file: &Path) -> String {
        let mut lines = vec![format!(
            "{}: {:.0} s{}, {} experiences, {} links, {} loop closures",
            file.display(),
            self.duration_s,
            if self.finished { "" } else { " (not finished: read up to its last whole chunk)" },
            self.experiences,
            self.links,
            self.loop_closures
        )];
        lines.extend(self.topics.iter().map(|(topic, t)| {
            let frames = t.mavlink_frames.map(|n| format!(" ({n} frames)")).unwrap_or_default();
            format!("  {topic:<26} {:<26} {:>7}{frames}", t.schema, t.messages)
        }));
        lines.join("\n")
    }
}

/// What `hippo3d map FILE` prints for a map file (`--map-out`).
#[derive(Debug, Clone, Serialize)]
pub struct MapFileSummary {
    /// The file's format version.
    pub format_version: u32,
    /// Its size, bytes.
    pub bytes: u64,
    /// Reading and checking it took, seconds.
    pub load_s: f64,
    /// Experiences, links and loop closures.
    pub experiences: usize,
    /// See `experiences`.
    pub links: usize,
    /// See `experiences`.
    pub loop_closures: usize,
    /// Vision templates and view cells.
    pub templates: usize,
    /// See `templates`.
    pub view_cells: usize,
    /// The covered area: the experiences' bounding box in the map frame, NED metres, [min, max].
    pub extent_m: Option<[[f64; 3]; 2]>,
    /// The vocabulary it needs (SHA-256) and its detector.
    pub vocabulary_sha256: String,
    /// See `vocabulary_sha256`.
    pub detector: String,
    /// The dives that built it.
    pub dives: Vec<crate::io::map_file::DiveRecord>,
    /// The map (for `--export`).
    #[serde(skip)]
    pub map: MapExport,
}

/// Whether `path` is a map file (not a dive log).
pub fn is_map_file(path: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 12];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut head)).is_ok() && &head == crate::io::map_file::MAGIC
}

/// Reads a map file.
pub fn summarise_map_file(path: &Path) -> Result<MapFileSummary> {
    let started = std::time::Instant::now();
    let file = crate::io::map_file::MapFile::load(path)?;
    let load_s = started.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    let mut export = MapExport::default();
    let (mut links, mut loop_closures, mut extent) = (0, 0, None::<[[f64; 3]; 2]>);
    if let Some(map) = file.slam.experience_map() {
        let position = |id: usize| -> [f64; 3] {
            let v = map.experiences()[id].map_from_experience.translation.vector;
            [v.x, v.y, v.z]
        };
        for id in 0..map.experiences().len() {
            let p = position(id);
            export.experiences.push(p);
            let e = extent.get_or_insert([p, p]);
            for axis in 0..3 {
                e[0][axis] = e[0][axis].min(p[axis]);
                e[1][axis] = e[1][axis].max(p[axis]);
            }
        }
        for link in map.links() {
            let pair = [position(link.from), position(link.to)];
            if link.loop_closure {
                export.loop_closure_links.push(pair);
            } else {
                export.odometry_links.push(pair);
            }
        }
        links = map.links().len();
        loop_closures = export.loop_closure_links.len();
    }
    Ok(MapFileSummary {
        format_version: crate::io::map_file::FORMAT_VERSION,
        bytes,
        load_s,
        experiences: export.experiences.len(),
        links,
        loop_closures,
        templates: file.templates.len(),
        view_cells: file.slam.view_cells().len(),
        extent_m: extent,
        vocabulary_sha256: file.vocabulary_sha256.clone(),
        detector: file.detector.name().to_string(),
        dives: file.dives.clone(),
        map: export,
    })
}

impl MapFileSummary {
    /// The summary as text.
    pub fn text(&self, file: &Path) -> String {
        let mut lines = vec![format!(
            "{}: map (format {}), {:.2} MB, loaded in {:.3} s: {} experiences, {} links, {} loop closures, {} templates",
            file.display(),
            self.format_version,
            self.bytes as f64 * 1e-6,
            self.load_s,
            self.experiences,
            self.links,
            self.loop_closures,
            self.templates
        )];
        if let Some([lo, hi]) = self.extent_m {
            lines.push(format!(
                "  covers north {:.1} … {:.1} m, east {:.1} … {:.1} m, down {:.1} … {:.1} m (map frame)",
                lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]
            ));
        }
        lines.push(format!(
            "  vocabulary {} ({}…)",
            self.detector,
            &self.vocabulary_sha256[..12.min(self.vocabulary_sha256.len())]
        ));
        for d in &self.dives {
            lines.push(format!(
                "  dive {}: {:.0} s, {} experiences, {} templates at its end",
                d.source,
                d.end_us.saturating_sub(d.start_us) as f64 * 1e-6,
                d.experiences,
                d.templates
            ));
        }
        lines.join("\n")
    }
}
