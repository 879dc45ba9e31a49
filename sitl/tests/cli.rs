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
