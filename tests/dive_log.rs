//! The MCAP dive log of a replay, read back with the `mcap` crate; and a log whose writer was killed.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Duration;

mod common;

fn dive() -> &'static Path {
    static DIVE: OnceLock<PathBuf> = OnceLock::new();
    DIVE.get_or_init(|| common::generate("revisit", "mcap", true))
}

#[test]
fn a_replay_log_has_every_topic_typed_monotonic_and_the_map_counts() {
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
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let bytes = std::fs::read(&mcap).unwrap();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "finished with a summary");
    let mut seen: std::collections::BTreeMap<String, (String, u64, usize)> = Default::default();
    let mut last_map = None;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let schema = message.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(message.channel.message_encoding, "json");
        let entry = seen.entry(message.channel.topic.clone()).or_insert((schema.name.clone(), 0, 0));
        assert!(message.log_time >= entry.1, "{}: log time went backwards", message.channel.topic);
        assert!(message.log_time > 1_700_000_000_000_000_000, "UNIX ns");
        entry.1 = message.log_time;
        entry.2 += 1;
        let _: serde_json::Value = serde_json::from_slice(&message.data).expect("JSON");
        if message.channel.topic == "/hippo3d/experience_map" {
            last_map = Some(message.data.into_owned());
        }
    }
    for (topic, schema) in hippo3d::io::dive_log::topics() {
        let (name, _, count) = seen.get(*topic).unwrap_or_else(|| panic!("{topic} missing: {seen:?}"));
        assert_eq!(name, schema, "{topic}");
        assert!(*count > 0, "{topic}");
    }
    let map: serde_json::Value = serde_json::from_slice(&last_map.unwrap()).unwrap();
    let entity = &map["entities"][0];
    assert_eq!(entity["spheres"].as_array().unwrap().len() as u64, summary["experiences"].as_u64().unwrap());
    let points = |i: usize| entity["lines"][i]["points"].as_array().unwrap().len() as u64;
    assert_eq!((points(0) + points(1)) / 2, summary["links"].as_u64().unwrap(), "odometry + loop-closure links");
    assert_eq!(points(1) / 2, summary["loop_closures"].as_u64().unwrap());
    // `hippo3d map` reads the same, and exports the map and the trajectory.
    let export = dive().join("map.json");
    let trajectory = dive().join("from-mcap.tum");
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("map")
        .arg(&mcap)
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
    assert!(m["finished"].as_bool().unwrap());
    let exported: serde_json::Value = serde_json::from_slice(&std::fs::read(&export).unwrap()).unwrap();
    assert_eq!(exported["experiences"].as_array().unwrap().len() as u64, summary["experiences"].as_u64().unwrap());
    let lines = std::fs::read_to_string(&trajectory).unwrap().lines().count() as u64;
    assert_eq!(lines, summary["estimates"].as_u64().unwrap());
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
    let attitude = m["topics"]["/mavlink/in"]["messages"].as_u64().unwrap();
    // About 4 s of the dive made it to disk (chunks are closed every second of data time).
    assert!(attitude > 100, "{m}");
    assert!(m["duration_s"].as_f64().unwrap() > 2.0, "{m}");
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
