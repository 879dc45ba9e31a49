//! Logs shaped like real vehicles' (QGroundControl .tlogs of a BlueROV2), made by our simulator
//! (`sitl/scenarios/qgc-like.toml`): the depth on SCALED_PRESSURE with the hull's barometer on SCALED_PRESSURE2,
//! heartbeats from the GCS, the camera manager and BlueOS, bad-CRC frames and millisecond stamps. Also a log with
//! no DVL at all, as the real logs without one: the replay must say why nothing was navigated.

use std::path::Path;
use std::process::Command;

use mavlink::dialects::ardupilotmega::MavMessage;

mod common;

fn replay(tlog: &Path) -> (serde_json::Value, String) {
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d")).arg("replay").arg(tlog).arg("--json").output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    (serde_json::from_slice(&run.stdout).unwrap(), String::from_utf8_lossy(&run.stderr).into_owned())
}

#[test]
fn a_qgc_shaped_log_finds_its_depth_sensor_among_other_senders_and_bad_frames() {
    let dir = common::generate("qgc-like", "real-qgc", false);
    let (s, _) = replay(&dir.join("dive.tlog"));
    assert_eq!(s["depth_source"], "scaled_pressure", "{s}");
    assert_eq!(s["missing_inputs"], serde_json::json!([]), "{s}");
    // Both barometers and the three foreign heartbeats are in the log; bad CRCs are counted, not fatal.
    for name in ["SCALED_PRESSURE", "SCALED_PRESSURE2", "HEARTBEAT", "VISION_POSITION_DELTA"] {
        assert!(s["messages"][name].as_u64().unwrap_or(0) > 10, "{name}: {s}");
    }
    assert!(s["corrupt_records"].as_u64().unwrap() > 0, "{s}");
    assert!(s["steps"].as_u64().unwrap() > 300 && s["estimates"].as_u64().unwrap() > 1000, "{s}");
    // The estimate follows the truth in depth too: the water sensor, not the hull's barometer, gave the depth.
    let trajectory = dir.join("est.tum");
    let out = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("replay")
        .arg(dir.join("dive.tlog"))
        .arg("--trajectory")
        .arg(&trajectory)
        .output()
        .unwrap();
    assert!(out.status.success());
    let z = |path: &Path| -> Vec<(f64, f64)> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .map(|l| {
                let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
                (v[0], v[3])
            })
            .collect()
    };
    let (truth, est) = (z(&dir.join("truth.tum")), z(&trajectory));
    let (z0_truth, z0_est) = (truth[0].1, est[0].1);
    let worst = est
        .iter()
        .map(|(t, ze)| {
            let i = truth.partition_point(|(tt, _)| tt < t).min(truth.len() - 1);
            ((ze - z0_est) - (truth[i].1 - z0_truth)).abs()
        })
        .fold(0.0, f64::max);
    assert!(worst < 0.3, "depth change off by up to {worst:.2} m");
}

#[test]
fn a_log_without_a_dvl_says_so() {
    let dir = common::generate("qgc-like", "real-nodvl", false);
    // Keep every record but the DVL's (.tlog: 8-byte stamp + one frame per record).
    let bytes = std::fs::read(dir.join("dive.tlog")).unwrap();
    let mut kept = Vec::new();
    let mut pos = 0;
    while pos + 8 < bytes.len() {
        let len = hippo3d::io::frames::frame_len(&bytes[pos + 8..]).unwrap_or(0).min(bytes.len() - pos - 8);
        if len == 0 {
            break;
        }
        let frame = &bytes[pos + 8..pos + 8 + len];
        let is_dvl =
            matches!(hippo3d::io::frames::decode_frame(frame), Some((_, MavMessage::VISION_POSITION_DELTA(_))));
        if !is_dvl {
            kept.extend_from_slice(&bytes[pos..pos + 8 + len]);
        }
        pos += 8 + len;
    }
    let tlog = dir.join("no-dvl.tlog");
    std::fs::write(&tlog, kept).unwrap();
    let (s, _) = replay(&tlog);
    assert_eq!(s["steps"], 0);
    let missing = s["missing_inputs"].as_array().unwrap();
    assert_eq!(missing.len(), 1, "{s}");
    assert!(missing[0].as_str().unwrap().contains("no DVL velocity (VISION_POSITION_DELTA)"), "{s}");
    // The text summary says it too.
    let text = Command::new(env!("CARGO_BIN_EXE_hippo3d")).arg("replay").arg(&tlog).output().unwrap();
    let stdout = String::from_utf8_lossy(&text.stdout);
    assert!(stdout.contains("missing: no DVL velocity"), "{stdout}");
}
