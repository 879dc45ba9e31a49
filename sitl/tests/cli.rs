//! The `hippo3d-sitl` command line.

use std::process::Command;

#[test]
fn generate_writes_the_dive_and_reports_it() {
    let out = std::env::temp_dir().join(format!("hippo3d-sitl-cli-{}", std::process::id()));
    let scenario = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/short.toml");
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d-sitl"))
        .args(["generate", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .arg("--no-frames")
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(String::from_utf8_lossy(&run.stdout).contains("messages"));
    for f in ["dive.tlog", "truth.tum", "scenario.toml"] {
        assert!(out.join(f).metadata().unwrap().len() > 0, "{f}");
    }
    assert!(!out.join("frames").exists(), "--no-frames renders nothing");
}

#[test]
fn a_missing_or_bad_scenario_is_a_clear_error() {
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d-sitl"))
        .args(["generate", "--scenario", "/nonexistent.toml", "--out", "/tmp/x"])
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("/nonexistent.toml") && !err.contains("panicked"), "{err}");
}

#[test]
fn the_vehicle_command_announces_its_port_writes_frames_and_reports_json() {
    use std::io::{BufRead, BufReader};
    let frames = std::env::temp_dir().join(format!("hippo3d-sitl-live-frames-{}", std::process::id()));
    let report = frames.with_extension("json");
    let _ = std::fs::remove_dir_all(&frames);
    let scenario = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/short.toml");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hippo3d-sitl"))
        .args(["vehicle", "--link", "udpin:127.0.0.1:0", "--duration", "1.5", "--scenario"])
        .arg(&scenario)
        .arg("--frames-out")
        .arg(&frames)
        .arg("--report")
        .arg(&report)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    assert!(first.starts_with("listening udpin:127.0.0.1:"), "{first}");
    let rest: String = lines.map(|l| l.unwrap() + "\n").collect();
    assert!(child.wait().unwrap().success());
    let printed: serde_json::Value = serde_json::from_str(&rest).expect("a JSON report");
    let written: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(printed, written);
    assert_eq!(printed["estimates"], 0);
    assert!(printed["frames_written"].as_u64().unwrap() >= 3, "{printed}");
    assert_eq!(std::fs::read_dir(&frames).unwrap().count() as u64, printed["frames_written"].as_u64().unwrap());
}
