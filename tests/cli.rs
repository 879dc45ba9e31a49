//! The `hippo3d` command line: the benchmark's JSON and table, the plot, and clear errors.

use std::process::Command;

fn hippo3d() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hippo3d"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn short_config(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("short.toml");
    std::fs::write(&path, "[scenario]\nlaps = 1\nsurvey_length_m = 12.0\nsurvey_width_m = 8.0\n[slam]\n").unwrap();
    path
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("hippo3d-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn case_study_one_json_has_the_documented_fields() {
    let dir = temp_dir("json");
    let out = hippo3d()
        .args(["bench", "case-study-one", "--seeds", "2,5", "--json", "--params"])
        .arg(short_config(&dir))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["seed"], 2);
    assert_eq!(runs[1]["seed"], 5);
    for run in runs {
        for key in [
            "dr_ate_rmse_m",
            "map_ate_rmse_m",
            "ratio",
            "dr_final_error_m",
            "map_final_error_m",
            "final_map_rmse_m",
            "final_map_ratio",
            "loop_closures",
            "steps_per_s",
        ] {
            assert!(run[key].is_number(), "{key} missing in {run}");
        }
    }
    assert_eq!(v["summary"]["runs"], 2);
    assert!(v["summary"]["median_ratio"].is_number());
    assert!(v["summary"]["median_final_map_ratio"].is_number());
    assert_eq!(v["summary"]["variant"], "paper");
    assert_eq!(v["variants"].as_array().unwrap().len(), 1, "one variant unless --variants asks for more");
}

#[test]
fn case_study_one_table_and_plot() {
    let dir = temp_dir("plot");
    let png = dir.join("fig.png");
    let out = hippo3d()
        .args(["bench", "case-study-one", "--seeds", "1", "--plot"])
        .arg(&png)
        .arg("--params")
        .arg(short_config(&dir))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("DR ATE") && text.contains("median ratio"), "{text}");
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "a PNG is written");
}

#[test]
fn bad_arguments_and_files_get_clear_errors() {
    let dir = temp_dir("errors");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[slam.pose_cells]\nn_x = 0\n").unwrap();
    let unknown = dir.join("unknown.toml");
    std::fs::write(&unknown, "[scenario]\nlapz = 3\n").unwrap();
    for (args, expect) in [
        (vec!["--seeds", "x-y"], "seeds"),
        (vec!["--wrong-template-rate", "1.5"], "wrong-template-rate"),
        (vec!["--seeds", "12"], "held out"),
        (vec!["--held-out", "--seeds", "3"], "held-out range"),
        (vec!["--variants", "paper,gyro"], "gyro-bias"),
        (vec!["--params", "/nonexistent/params.toml"], "cannot read"),
        (vec!["--params", bad.to_str().unwrap()], "pose_cells.n_x"),
        (vec!["--params", unknown.to_str().unwrap()], "lapz"),
    ] {
        let out = hippo3d().args(["bench", "case-study-one"]).args(&args).output().unwrap();
        assert!(!out.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    }
}
