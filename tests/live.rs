//! `hippo3d run` against the simulator's live vehicle (`hippo3d-sitl vehicle`) on loopback, ~20 s each: the
//! handshake, the requested rates, the estimates (rate, ids, no NaN, error against the truth), and the faults.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::sitl_binary;

/// Waits for a child, killing it after `limit` (a test never hangs).
fn wait(mut child: Child, limit: Duration, what: &str) -> std::process::Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("{what} did not stop within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

struct Session {
    vehicle: serde_json::Value,
    companion: serde_json::Value,
}

/// Starts the vehicle on `vehicle_link` (port 0), then the companion on `companion_kind` to the address the
/// vehicle announced; both stop by themselves.
fn session(tag: &str, vehicle_link: &str, companion_kind: &str, vehicle_args: &[&str], run_args: &[&str]) -> Session {
    let report = std::env::temp_dir().join(format!("hippo3d-live-{tag}-{}.json", std::process::id()));
    let scenario = common::scenario("short");
    let mut vehicle = Command::new(sitl_binary())
        .args(["vehicle", "--duration", "20", "--link", vehicle_link, "--scenario"])
        .arg(&scenario)
        .arg("--report")
        .arg(&report)
        .args(vehicle_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(vehicle.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    // "listening udpin:127.0.0.1:PORT"
    let addr = line.split_whitespace().nth(1).and_then(|a| a.split_once(':')).map(|(_, a)| a.to_string());
    let addr = addr.unwrap_or_else(|| panic!("vehicle said {line:?}"));
    // "… wl-dvl HOST:PORT" when the vehicle also serves a Water Linked DVL.
    let wl = line.split_whitespace().skip_while(|w| *w != "wl-dvl").nth(1).map(|a| format!("wl:{a}"));
    let run_args: Vec<String> =
        run_args.iter().map(|a| if *a == "WL" { wl.clone().unwrap() } else { a.to_string() }).collect();
    let companion = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .args(["run", "--duration", "21", "--json", "--link"])
        .arg(format!("{companion_kind}:{addr}"))
        .args(run_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let companion = wait(companion, Duration::from_secs(60), "hippo3d run");
    let vehicle_out = wait(vehicle, Duration::from_secs(60), "hippo3d-sitl vehicle");
    assert!(companion.status.success(), "run: {}", String::from_utf8_lossy(&companion.stderr));
    assert!(vehicle_out.status.success(), "vehicle: {}", String::from_utf8_lossy(&vehicle_out.stderr));
    let vehicle: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let companion: serde_json::Value = serde_json::from_slice(&companion.stdout).unwrap();
    Session { vehicle, companion }
}

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} missing in {v}"))
}

fn requested(vehicle: &serde_json::Value, id: u64) -> usize {
    vehicle["intervals_set"].as_array().unwrap().iter().filter(|p| p[0].as_u64() == Some(id)).count()
}

#[test]
fn tcp_session_with_a_water_linked_dvl_handshake_rates_origin_and_estimates() {
    let frames = std::env::temp_dir().join(format!("hippo3d-live-frames-{}", std::process::id()));
    std::fs::create_dir_all(&frames).unwrap();
    let mcap = std::env::temp_dir().join(format!("hippo3d-live-{}.mcap", std::process::id()));
    let camera = format!("dir:{}", frames.display());
    let s = session(
        "tcp",
        "tcpin:127.0.0.1:0",
        "tcpout",
        &["--wl-dvl", "127.0.0.1:0", "--frames-out", frames.to_str().unwrap()],
        &["--origin", "47.1,-3.2,12", "--dvl", "WL", "--camera", &camera, "--mcap", mcap.to_str().unwrap()],
    );
    let (v, c) = (&s.vehicle, &s.companion);
    // Our identity: the vehicle's system id, component 197.
    assert_eq!(v["heartbeat_senders"], serde_json::json!([[1, 197]]), "{v}");
    assert_eq!(v["estimate_senders"], serde_json::json!([[1, 197]]), "{v}");
    // Every input rate requested, acknowledged, and re-asserted after ~10 s.
    for id in [30, 137, 132] {
        assert!(requested(v, id) >= 2, "message {id} requested and re-asserted: {v}");
    }
    assert!(f(&c["companion"], "intervals_accepted") >= 6.0, "{c}");
    assert_eq!(f(&c["companion"], "commands_unacknowledged"), 0.0, "{c}");
    // The origin was set once (the autopilot had none); TIMESYNC answered.
    assert_eq!(f(v, "origin_sets"), 1.0, "{v}");
    assert!(f(v, "timesync_replies") >= 3.0, "{v}");
    // Estimates at the configured 20 Hz, finite, usec increasing, no resets without jumps.
    let rate = f(v, "estimate_rate_hz");
    assert!((18.0..=22.0).contains(&rate), "estimate rate {rate} Hz");
    assert!(f(v, "estimates") > 300.0, "{v}");
    assert_eq!(f(v, "non_finite_estimates"), 0.0);
    assert_eq!(f(v, "non_increasing_usec"), 0.0);
    assert_eq!(f(v, "reset_counter_changes"), 0.0);
    // The DVL was read directly (Water Linked JSON), its VISION_POSITION_DELTA copies on the link ignored.
    assert!(f(c, "dvl_reports") > 60.0, "{c}");
    assert!(f(&c["companion"], "steps") > 60.0, "{c}");
    // The camera frames the vehicle wrote were looked at (a view every 0.75 m or 5 s).
    assert!(f(c, "camera_frames") > 20.0 && f(c, "views") >= 5.0, "{c}");
    // The dive log was finished on the way out and holds the session.
    let log = Command::new(env!("CARGO_BIN_EXE_hippo3d")).arg("map").arg(&mcap).arg("--json").output().unwrap();
    let log: serde_json::Value = serde_json::from_slice(&log.stdout).unwrap();
    assert!(log["finished"].as_bool().unwrap(), "{log}");
    assert!(log["topics"]["/hippo3d/pose"]["messages"].as_u64().unwrap() > 300, "{log}");
    assert!(log["topics"]["/hippo3d/view"]["messages"].as_u64().unwrap() >= 5, "{log}");
    // No loop can close in 20 s without a camera, so the estimate is dead reckoning: it must stay as good as the
    // vehicle's own sum of the DVL deltas it sent (a little noise from the pressure depth and propagation).
    let (rms, dr) = (f(v, "rms_error_m"), f(v, "dead_reckoning_rms_m"));
    eprintln!("tcp: rms {rms:.3} m, dead reckoning {dr:.3} m");
    assert!(rms < 0.3 && rms < dr + 0.1, "rms {rms} m vs dead reckoning {dr} m");
}

#[test]
fn udp_session_survives_link_drop_reboot_and_malformed_frames() {
    // The drop (6 s) is longer than the bridge (companion.max_propagation_s, 5 s): estimates go on through the
    // first 5 s of it, then stop.
    let faults = ["--drop-link", "6:6", "--reboot-at", "15", "--malformed-every", "0.5"];
    let s = session("udp", "udpin:127.0.0.1:0", "udpout", &faults, &[]);
    let (v, c) = (&s.vehicle, &s.companion);
    let stats = &c["companion"];
    assert_eq!(v["estimate_senders"], serde_json::json!([[1, 197]]), "{v}");
    // The drop was noticed, the link regained and the start-up redone; the reboot was noticed and the rates asked
    // for again (the reboot forgets them).
    assert!(f(stats, "autopilot_lost") >= 1.0 && f(stats, "autopilot_regained") >= 1.0, "{c}");
    assert_eq!(f(stats, "autopilot_reboots"), 1.0, "{c}");
    for id in [30, 137, 132] {
        assert!(requested(v, id) >= 3, "message {id} requested at start, after the drop and after the reboot: {v}");
    }
    // Sending stopped once the estimate was stale (no inputs past the bridge) and resumed with reset_counter + 1;
    // the reboot also resets the EKF's position to ours.
    assert!(f(stats, "output_stops") >= 1.0, "{c}");
    assert!(f(v, "reset_counter_changes") >= 2.0, "{v}");
    // Malformed frames were skipped, nothing non-finite went out, usec kept increasing.
    assert!(f(c, "bad_frames") >= 10.0, "{c}");
    assert_eq!(f(v, "non_finite_estimates"), 0.0);
    assert_eq!(f(v, "non_increasing_usec"), 0.0);
    // The 6 s without inputs is bridged with the last DVL velocity for 5 s; the vehicle's plain sum of the deltas it
    // sent loses that motion, so the estimate is better than dead reckoning on this run.
    let (rms, dr) = (f(v, "rms_error_m"), f(v, "dead_reckoning_rms_m"));
    eprintln!("udp with faults: rms {rms:.3} m, dead reckoning {dr:.3} m");
    assert!(rms < dr && rms < 0.5, "rms {rms} m vs dead reckoning {dr} m");
}
