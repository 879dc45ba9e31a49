//! `hippo3d map FILE.mcap`: what a dive log holds (duration, topics and counts, the final experience map), read with
//! the `mcap` crate; a file whose writer was killed is read up to its last whole chunk. The final map exports to
//! JSON and the published trajectory to TUM.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::io::tum::Stamped;

/// One topic of a dive log.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TopicSummary {
    /// Schema name.
    pub schema: String,
    /// Messages.
    pub messages: usize,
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
    /// The final map.
    #[serde(skip)]
    pub map: MapExport,
    /// The published trajectory (`/hippo3d/pose`).
    #[serde(skip)]
    pub trajectory: Vec<Stamped>,
}

fn xyz(v: &serde_json::Value) -> [f64; 3] {
    ["x", "y", "z"].map(|k| v[k].as_f64().unwrap_or(f64::NAN))
}

fn pairs(points: &serde_json::Value) -> Vec<[[f64; 3]; 2]> {
    let points: Vec<[f64; 3]> = points.as_array().map(|a| a.iter().map(xyz).collect()).unwrap_or_default();
    points.chunks_exact(2).map(|p| [p[0], p[1]]).collect()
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
    let mut last_map = None;
    let mut loop_closure_events = 0;
    let mut trajectory = Vec::new();
    for message in stream {
        // A file cut mid-chunk ends with an error: everything before it is kept.
        let Ok(message) = message else { break };
        let topic = message.channel.topic.clone();
        let schema = message.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        let entry = topics.entry(topic.clone()).or_insert(TopicSummary { schema, messages: 0, monotonic: true });
        entry.messages += 1;
        let previous = last_time.insert(topic.clone(), message.log_time);
        if previous.is_some_and(|p| message.log_time < p) {
            entry.monotonic = false;
        }
        first = first.min(message.log_time);
        last = last.max(message.log_time);
        match topic.as_str() {
            "/hippo3d/experience_map" => last_map = Some(message.data.into_owned()),
            "/hippo3d/events" => {
                let v: serde_json::Value = serde_json::from_slice(&message.data).unwrap_or_default();
                loop_closure_events +=
                    usize::from(v["message"].as_str().is_some_and(|m| m.starts_with("loop closure")));
            }
            "/hippo3d/pose" => {
                let v: serde_json::Value = serde_json::from_slice(&message.data).unwrap_or_default();
                let p = xyz(&v["pose"]["position"]);
                let q = &v["pose"]["orientation"];
                let [qx, qy, qz, qw] = ["x", "y", "z", "w"].map(|k| q[k].as_f64().unwrap_or(0.0));
                let rotation = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz));
                let pose = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(p[0], p[1], p[2]), rotation);
                trajectory.push((message.log_time / 1000, pose));
            }
            _ => {}
        }
    }
    let mut map = MapExport::default();
    if let Some(data) = last_map {
        let v: serde_json::Value = serde_json::from_slice(&data).context("the experience map message")?;
        let entity = &v["entities"][0];
        map.experiences = entity["spheres"]
            .as_array()
            .map(|a| a.iter().map(|s| xyz(&s["pose"]["position"])).collect())
            .unwrap_or_default();
        map.odometry_links = pairs(&entity["lines"][0]["points"]);
        map.loop_closure_links = pairs(&entity["lines"][1]["points"]);
    }
    Ok(LogSummary {
        finished,
        duration_s: if last >= first { (last - first) as f64 * 1e-9 } else { 0.0 },
        topics,
        experiences: map.experiences.len(),
        links: map.odometry_links.len() + map.loop_closure_links.len(),
        loop_closures: map.loop_closure_links.len(),
        loop_closure_events,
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
        lines.extend(self.topics.iter().map(|(topic, t)| format!("  {topic:<26} {:<26} {:>7}", t.schema, t.messages)));
        lines.join("\n")
    }
}
