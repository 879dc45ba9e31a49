//! The MCAP dive log of a replay, read back with the `mcap` crate and decoded with prost (the Foxglove SDK's types
//! and ours): every topic typed and protobuf-encoded, data time as log time, the map as Foxglove would show it, the
//! MAVLink frames whole; every foxglove.* message checked against Foxglove's published schemas (the official
//! generated classes, `make test` installs them); and a log whose writer was killed or stopped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Duration;

use base64::Engine;
use foxglove::messages::{scene_entity_deletion, PoseInFrame, SceneEntity, SceneUpdate};
use hippo3d::io::dive_log::hippo3d_msgs::{MavlinkFrames, Status};
use prost::Message;

mod common;

fn dive() -> &'static Path {
    static DIVE: OnceLock<PathBuf> = OnceLock::new();
    DIVE.get_or_init(|| common::generate("revisit", "mcap", true))
}

/// The replay of the dive with its log (once for the tests that read it): the MCAP file and the replay's summary.
fn replayed() -> &'static (PathBuf, serde_json::Value) {
    static REPLAY: OnceLock<(PathBuf, serde_json::Value)> = OnceLock::new();
    REPLAY.get_or_init(|| {
        let mcap = dive().join("dive.mcap");
        let run = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
            .arg("replay")
            .arg(dive().join("dive.tlog"))
            .arg("--frames")
            .arg(dive().join("frames"))
            .arg("--mcap")
            .arg(&mcap)
            .arg("--json")
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        (mcap, serde_json::from_slice(&run.stdout).unwrap())
    })
}

/// Every message of a finished log: topic, schema name, schema encoding, message encoding, log time, data.
struct Logged {
    topic: String,
    schema: String,
    schema_encoding: String,
    schema_data: Vec<u8>,
    encoding: String,
    log_time: u64,
    data: Vec<u8>,
}

fn read(mcap: &Path) -> Vec<Logged> {
    let bytes = std::fs::read(mcap).unwrap();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "finished with a summary");
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().expect("every channel has a schema");
            Logged {
                topic: m.channel.topic.clone(),
                schema: schema.name.clone(),
                schema_encoding: schema.encoding.clone(),
                schema_data: schema.data.to_vec(),
                encoding: m.channel.message_encoding.clone(),
                log_time: m.log_time,
                data: m.data.into_owned(),
            }
        })
        .collect()
}

#[test]
fn a_replay_log_has_every_topic_typed_monotonic_and_the_map_counts() {
    let (mcap, summary) = replayed();
    let logged = read(mcap);
    let mut seen: BTreeMap<String, (String, u64, usize)> = Default::default();
    let mut scene: BTreeMap<String, SceneEntity> = BTreeMap::new();
    let (mut snapshots, mut increments) = (0, 0);
    for m in &logged {
        assert_eq!((m.schema_encoding.as_str(), m.encoding.as_str()), ("protobuf", "protobuf"), "{}", m.topic);
        let entry = seen.entry(m.topic.clone()).or_insert((m.schema.clone(), 0, 0));
        assert!(m.log_time >= entry.1, "{}: log time went backwards", m.topic);
        assert!(m.log_time > 1_700_000_000_000_000_000, "UNIX ns");
        entry.1 = m.log_time;
        entry.2 += 1;
        match m.topic.as_str() {
            "/hippo3d/pose" => {
                let pose = PoseInFrame::decode(m.data.as_slice()).unwrap();
                let stamp = pose.timestamp.unwrap();
                assert_eq!(stamp.total_nanos(), m.log_time, "data time is the log time");
                assert_eq!(pose.frame_id, "ned");
            }
            "/hippo3d/experience_map" => {
                // Foxglove's rule: deletions, then entities replace by id.
                let update = SceneUpdate::decode(m.data.as_slice()).unwrap();
                if update.deletions.iter().any(|d| d.r#type == scene_entity_deletion::Type::All as i32) {
                    scene.clear();
                    snapshots += 1;
                } else {
                    increments += 1;
                }
                for e in update.entities {
                    scene.insert(e.id.clone(), e);
                }
            }
            _ => {}
        }
    }
    for (topic, schema) in hippo3d::io::dive_log::topics() {
        let (name, _, count) = seen.get(*topic).unwrap_or_else(|| panic!("{topic} missing: {seen:?}"));
        assert_eq!(name, schema, "{topic}");
        assert!(*count > 0, "{topic}");
    }
    assert!(snapshots >= 2 && increments >= 1, "{snapshots} snapshots, {increments} increments");
    // The map as shown at the end is the final map.
    let spheres: usize = scene.values().map(|e| e.spheres.len()).sum();
    assert_eq!(spheres as u64, summary["experiences"].as_u64().unwrap());
    // Links: pairs of points, or of indices into the points.
    let ends = |prefix: &str| -> u64 {
        let ids = scene.values().filter(|e| e.id.starts_with(prefix));
        let lines = ids.flat_map(|e| &e.lines);
        lines.map(|l| if l.indices.is_empty() { l.points.len() } else { l.indices.len() } as u64).sum()
    };
    let (odometry, closures) = (ends("odometry_links"), ends("loop_closures"));
    assert_eq!((odometry + closures) / 2, summary["links"].as_u64().unwrap(), "odometry + loop-closure links");
    assert_eq!(closures / 2, summary["loop_closures"].as_u64().unwrap());
    // `hippo3d map` reads the same, and exports the map and the trajectory.
    let export = dive().join("map.json");
    let trajectory = dive().join("from-mcap.tum");
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("map")
        .arg(mcap)
        .arg("--export")
        .arg(&export)
        .arg("--trajectory")
        .arg(&trajectory)
        .arg("--json")
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let m: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(m["experiences"], summary["experiences"]);
    assert_eq!(m["links"], summary["links"]);
    assert_eq!(m["undecodable"], 0);
    assert!(m["finished"].as_bool().unwrap());
    let exported: serde_json::Value = serde_json::from_slice(&std::fs::read(&export).unwrap()).unwrap();
    assert_eq!(exported["experiences"].as_array().unwrap().len() as u64, summary["experiences"].as_u64().unwrap());
    let lines = std::fs::read_to_string(&trajectory).unwrap().lines().count() as u64;
    assert_eq!(lines, summary["estimates"].as_u64().unwrap());
}

#[test]
fn mavlink_is_logged_as_whole_frames_and_the_status_plots() {
    let (mcap, summary) = replayed();
    let logged = read(mcap);
    let mut names: BTreeMap<String, usize> = BTreeMap::new();
    let mut statuses = Vec::new();
    for m in &logged {
        match m.topic.as_str() {
            "/mavlink/in" | "/mavlink/out" => {
                let batch = MavlinkFrames::decode(m.data.as_slice()).unwrap();
                // A batch is logged at its first frame's time, and holds its frames in time order.
                assert!(!batch.frames.is_empty());
                assert_eq!(m.log_time, batch.frames[0].timestamp_us * 1000);
                assert!(batch.frames.windows(2).all(|w| w[0].timestamp_us <= w[1].timestamp_us));
                for f in batch.frames {
                    // The frame parses back to the message the summary names.
                    let (header, message) = hippo3d::io::frames::decode_frame(&f.frame).expect("a whole frame");
                    assert_eq!(mavlink::Message::message_name(&message), f.name);
                    assert_eq!(mavlink::Message::message_id(&message), f.message_id);
                    assert_eq!((header.system_id, u32::from(header.component_id)), (f.system_id, f.component_id));
                    if m.topic == "/mavlink/in" {
                        *names.entry(f.name).or_default() += 1;
                    }
                }
            }
            "/hippo3d/status" => statuses.push(Status::decode(m.data.as_slice()).unwrap()),
            _ => {}
        }
    }
    // Every message the replay read is in the log, by name.
    let read: BTreeMap<String, usize> = serde_json::from_value(summary["messages"].clone()).unwrap();
    assert_eq!(names, read);
    // The status: σ, the map growing, the DVL seen.
    let last = statuses.last().unwrap();
    assert!(statuses.len() > 50, "{}", statuses.len());
    assert!(statuses.iter().all(|s| s.position_sigma_m.is_finite() && s.position_sigma_m >= 0.0));
    assert!(statuses.windows(2).all(|w| w[1].experiences >= w[0].experiences), "the map never shrinks");
    assert_eq!(u64::from(last.experiences), summary["experiences"].as_u64().unwrap());
    assert_eq!(u64::from(last.loop_closures), summary["loop_closures"].as_u64().unwrap());
    assert_eq!(u64::from(last.templates), summary["templates"].as_u64().unwrap());
    assert_eq!(u64::from(last.recognitions), summary["views_recognised"].as_u64().unwrap());
    assert!(statuses.iter().filter(|s| s.dvl_ok).count() * 10 > statuses.len() * 8, "the DVL mostly ok");
}

#[test]
fn camera_images_are_kept_small_and_decode() {
    use opencv::prelude::*;
    let (mcap, summary) = replayed();
    let params = hippo3d::io::dive_log::LogParams::default();
    let mut widths = Vec::new();
    for m in read(mcap).iter().filter(|m| m.topic == "/camera/image") {
        let image = foxglove::messages::CompressedImage::decode(m.data.as_slice()).unwrap();
        assert_eq!(image.format, "jpeg");
        let data = opencv::core::Vector::<u8>::from_slice(&image.data);
        let decoded = opencv::imgcodecs::imdecode(&data, opencv::imgcodecs::IMREAD_COLOR).unwrap();
        widths.push((decoded.cols(), decoded.rows()));
    }
    // Every `camera_every`-th looked-at frame, scaled down from the simulator's 640 × 480 (aspect kept).
    let looked_at = summary["frames_processed"].as_u64().unwrap() as usize;
    assert_eq!(widths.len(), looked_at.div_ceil(params.camera_every), "{widths:?}");
    assert!(widths.iter().all(|&(w, h)| w == params.camera_width_px as i32 && h * 4 == w * 3), "{widths:?}");
}

/// The interpreter with Foxglove's published schema classes (`make test` makes it), or `HIPPO3D_PYTHON`.
fn schema_python() -> PathBuf {
    match std::env::var_os("HIPPO3D_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("target/foxglove-schemas/bin/python3"),
    }
}

#[test]
fn every_foxglove_message_matches_the_published_schema() {
    let python = schema_python();
    assert!(
        python.exists(),
        "{} is missing: `make test-deps` installs Foxglove's published schemas (PyPI foxglove-schemas-protobuf)",
        python.display()
    );
    let (mcap, _) = replayed();
    let b64 = |d: &[u8]| base64::engine::general_purpose::STANDARD.encode(d);
    let logged = read(mcap);
    let mut schemas = serde_json::Map::new();
    for m in &logged {
        schemas.insert(
            m.schema.clone(),
            serde_json::json!({ "encoding": m.schema_encoding, "data": b64(&m.schema_data) }),
        );
    }
    let messages: Vec<serde_json::Value> = logged.iter().map(|m| serde_json::json!([m.schema, b64(&m.data)])).collect();
    let dump = dive().join("messages.json");
    let text = serde_json::json!({ "schemas": schemas, "messages": messages });
    std::fs::write(&dump, serde_json::to_vec(&text).unwrap()).unwrap();
    let checker = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/foxglove_schemas.py");
    let run = Command::new(&python).arg(checker).arg(&dump).output().unwrap();
    let report: serde_json::Value =
        serde_json::from_slice(&run.stdout).unwrap_or_else(|_| panic!("{}", String::from_utf8_lossy(&run.stderr)));
    assert!(run.status.success(), "{report:#}");
    // Every message of every schema was checked.
    let mut counts: BTreeMap<&str, u64> = BTreeMap::new();
    for m in &logged {
        *counts.entry(&m.schema).or_default() += 1;
    }
    for (schema, n) in counts {
        assert_eq!(report["checked"][schema].as_u64(), Some(n), "{schema}: {report}");
    }
}

#[test]
fn a_log_whose_writer_was_killed_is_readable_up_to_its_last_chunk() {
    let mcap = dive().join("killed.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("replay")
        .arg(dive().join("dive.tlog"))
        .arg("--realtime")
        .arg("--mcap")
        .arg(&mcap)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(5));
    child.kill().unwrap(); // SIGKILL: no chance to finish the file
    child.wait().unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d")).arg("map").arg(&mcap).arg("--json").output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let m: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(!m["finished"].as_bool().unwrap(), "{m}");
    let attitude = m["topics"]["/mavlink/in"]["mavlink_frames"].as_u64().unwrap();
    // About 4 s of the dive made it to disk (chunks are closed every second of data time).
    assert!(attitude > 100, "{m}");
    assert!(m["duration_s"].as_f64().unwrap() > 2.0, "{m}");
    assert_eq!(m["undecodable"], 0, "{m}");
}

#[test]
fn sigterm_ends_a_replay_with_its_log_finished() {
    let mcap = dive().join("terminated.mcap");
    let child = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("replay")
        .arg(dive().join("dive.tlog"))
        .args(["--realtime", "--json", "--mcap"])
        .arg(&mcap)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let status = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status().unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "a clean exit after SIGTERM");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["interrupted"], true, "{summary}");
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d")).arg("map").arg(&mcap).arg("--json").output().unwrap();
    let m: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(m["finished"].as_bool().unwrap(), "the summary was written: {m}");
}
