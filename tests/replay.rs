//! `hippo3d replay` on dives recorded by the simulator (its binary, built with the workspace: `make test` does).

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

fn dive(tag: &str) -> PathBuf {
    common::generate("short", &format!("replay-{tag}"), false)
}

fn replay(tlog: &Path, trajectory: &Path) -> serde_json::Value {
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("replay")
        .arg(tlog)
        .arg("--trajectory")
        .arg(trajectory)
        .arg("--json")
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    serde_json::from_slice(&run.stdout).unwrap()
}

fn load_tum(path: &Path) -> Vec<[f64; 8]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect::<Vec<f64>>().try_into().unwrap())
        .collect()
}

#[test]
fn a_sitl_dive_replays_deterministically_and_follows_the_truth() {
    let dir = dive("det");
    let a = replay(&dir.join("dive.tlog"), &dir.join("a.tum"));
    let b = replay(&dir.join("dive.tlog"), &dir.join("b.tum"));
    assert_eq!(std::fs::read(dir.join("a.tum")).unwrap(), std::fs::read(dir.join("b.tum")).unwrap());
    assert_eq!(a["steps"], b["steps"]);
    assert_eq!(a["corrupt_records"], 0);
    assert!(a["steps"].as_u64().unwrap() > 400, "{a}");
    assert!(a["messages"]["VISION_POSITION_DELTA"].as_u64().unwrap() > 400);
    // Dead reckoning on DVL + attitude + depth stays near the truth; the 3 s loss of bottom lock is bridged with the
    // last velocity (without it the motion during the gap, about 1 m, would be lost).
    assert_eq!(a["dvl_gaps_bridged"], 1, "{a}");
    let truth = load_tum(&dir.join("truth.tum"));
    let est = load_tum(&dir.join("a.tum"));
    let mut sq = 0.0;
    for e in &est {
        let i = truth.partition_point(|t| t[0] < e[0]).min(truth.len() - 1);
        sq += (1..4).map(|k| (e[k] - truth[i][k]).powi(2)).sum::<f64>();
    }
    let ate = (sq / est.len() as f64).sqrt();
    assert!(ate < 0.3, "ATE {ate:.2} m");
}

#[test]
fn corrupt_and_truncated_tlogs_replay_with_the_records_counted() {
    let dir = dive("bad");
    let mut bytes = std::fs::read(dir.join("dive.tlog")).unwrap();
    let n = bytes.len();
    for i in (n / 3..n / 3 + 400).step_by(7) {
        bytes[i] ^= 0xA5;
    }
    bytes.truncate(n - 17);
    let bad = dir.join("bad.tlog");
    std::fs::write(&bad, &bytes).unwrap();
    let clean = replay(&dir.join("dive.tlog"), &dir.join("clean.tum"));
    let summary = replay(&bad, &dir.join("bad.tum"));
    let corrupt = summary["corrupt_records"].as_u64().unwrap();
    assert!(corrupt >= 2, "corrupt records counted: {summary}");
    let (s_bad, s_clean) = (summary["steps"].as_u64().unwrap(), clean["steps"].as_u64().unwrap());
    assert!(s_bad > s_clean * 9 / 10 && s_bad <= s_clean, "{s_bad} of {s_clean} steps survive");
}

#[test]
fn replay_errors_are_clear() {
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d")).args(["replay", "/nonexistent.tlog"]).output().unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("/nonexistent.tlog") && !err.contains("panicked"), "{err}");
}

/// The first `seconds` of a tlog (whole records, by their stamps).
fn head_of(tlog: &Path, seconds: f64, out: &Path) {
    let bytes = std::fs::read(tlog).unwrap();
    let records = hippo3d::io::tlog::TlogReader::new(&bytes).collect::<Vec<_>>();
    let t0 = records[0].unix_us;
    let mut w = Vec::new();
    for r in records.iter().take_while(|r| (r.unix_us - t0) as f64 * 1e-6 < seconds) {
        w.extend_from_slice(&r.unix_us.to_be_bytes());
        w.extend(hippo3d::io::frames::encode_v2(r.header, &r.message));
    }
    std::fs::write(out, w).unwrap();
}

#[test]
fn realtime_replay_gives_the_fast_replays_trajectory_and_send_emits_the_estimates() {
    let dir = dive("rt");
    let short = dir.join("head.tlog");
    head_of(&dir.join("dive.tlog"), 6.0, &short);
    let fast = replay(&short, &dir.join("fast.tum"));
    // Real time, sending the estimates to a UDP socket of ours.
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.set_read_timeout(Some(std::time::Duration::from_millis(200))).unwrap();
    let addr = socket.local_addr().unwrap();
    let receiver = std::thread::spawn(move || {
        let mut splitter = hippo3d::io::frames::FrameSplitter::new();
        let mut frames = Vec::new();
        let mut buf = [0u8; 2048];
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        let mut quiet = 0;
        while std::time::Instant::now() < deadline && quiet < 10 {
            match socket.recv(&mut buf) {
                Ok(n) => {
                    quiet = 0;
                    frames.extend(splitter.push(&buf[..n]));
                }
                Err(_) => quiet += usize::from(!frames.is_empty()),
            }
        }
        frames
    });
    let started = std::time::Instant::now();
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("replay")
        .arg(&short)
        .args(["--realtime", "--json", "--send"])
        .arg(format!("udpout:{addr}"))
        .arg("--trajectory")
        .arg(dir.join("realtime.tum"))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(started.elapsed().as_secs_f64() > 5.0, "paced to the log's time");
    assert_eq!(std::fs::read(dir.join("fast.tum")).unwrap(), std::fs::read(dir.join("realtime.tum")).unwrap());
    let frames = receiver.join().unwrap();
    let estimates: Vec<_> = frames
        .iter()
        .filter_map(|(h, m)| match m {
            mavlink::dialects::ardupilotmega::MavMessage::VISION_POSITION_ESTIMATE(v) => Some((h.component_id, v.x)),
            _ => None,
        })
        .collect();
    assert_eq!(estimates.len() as u64, fast["estimates"].as_u64().unwrap(), "every estimate sent");
    assert!(estimates.iter().all(|(component, x)| *component == 197 && x.is_finite()));
}
