//! A generated dive: the tlog parses with rust-mavlink and has the documented rates, the truth is continuous, the
//! same seed gives the same bytes, and the sensor models agree with the truth.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hippo3d_sitl::generate::{generate, Options};
use hippo3d_sitl::scenario::{Scenario, ScenarioError};
use mavlink::dialects::ardupilotmega::{MavAutopilot, MavMessage, MavType};
use mavlink::{MavHeader, MavlinkReader, Message};

fn scenario_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios").join(name)
}

fn out_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hippo3d-sitl-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn generate_short(tag: &str) -> (Scenario, PathBuf) {
    let text = std::fs::read_to_string(scenario_path("short.toml")).unwrap();
    let scenario = Scenario::from_toml(&text).unwrap();
    let dir = out_dir(tag);
    generate(&scenario, &text, &dir, Options { frames: false, progress: false }).unwrap();
    (scenario, dir)
}

/// Parses a .tlog: 8-byte big-endian µs, then one MAVLink 2 frame (length from its header).
fn read_tlog(path: &Path) -> Vec<(u64, MavHeader, MavMessage)> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let t = u64::from_be_bytes(bytes[at..at + 8].try_into().unwrap());
        let frame = &bytes[at + 8..];
        assert_eq!(frame[0], 0xFD, "MAVLink 2 frame at byte {}", at + 8);
        let signed = frame[2] & 1 == 1;
        let len = 12 + frame[1] as usize + if signed { 13 } else { 0 };
        let mut reader = MavlinkReader::new(&frame[..len]);
        let (header, message) = reader.read_any_message::<MavMessage>().expect("a valid frame");
        out.push((t, header, message));
        at += 8 + len;
    }
    out
}

fn read_truth(path: &Path) -> Vec<[f64; 8]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            v.try_into().unwrap()
        })
        .collect()
}

#[test]
fn the_tlog_parses_and_has_the_documented_rates() {
    let (scenario, dir) = generate_short("rates");
    let records = read_tlog(&dir.join("dive.tlog"));
    let first = records.first().unwrap().0;
    let last = records.last().unwrap().0;
    assert!(records.windows(2).all(|w| w[0].0 <= w[1].0), "record times never go back");
    let duration_s = (last - first) as f64 * 1e-6;
    assert!(duration_s > 90.0, "a dive of {duration_s} s");
    let mut counts: BTreeMap<&'static str, usize> = BTreeMap::new();
    for (_, header, message) in &records {
        *counts.entry(message.message_name()).or_default() += 1;
        assert_eq!(header.system_id, 1);
        if let MavMessage::HEARTBEAT(h) = message {
            assert_eq!(header.component_id, 1);
            assert_eq!(h.mavtype, MavType::MAV_TYPE_SUBMARINE);
            assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
        }
    }
    let rate = |name: &str| counts.get(name).copied().unwrap_or(0) as f64 / duration_s;
    let near = |name: &str, want: f64| {
        let got = rate(name);
        assert!((got - want).abs() <= 0.05 * want + 0.02, "{name}: {got:.2} Hz, expected {want} Hz");
    };
    near("ATTITUDE", 50.0);
    near("SCALED_PRESSURE2", 10.0);
    near("DISTANCE_SENSOR", 10.0);
    near("HEARTBEAT", 1.0);
    near("SYSTEM_TIME", 1.0);
    near("EKF_STATUS_REPORT", 1.0);
    // The DVL at 5 Hz, less its 3 s dropout.
    let dropout: f64 = scenario.sensors.dvl.dropouts_s.iter().map(|d| d[1] - d[0]).sum();
    let expected = 5.0 * (duration_s - dropout) / duration_s;
    near("VISION_POSITION_DELTA", expected);
}

#[test]
fn the_dvl_is_silent_without_bottom_lock_and_its_deltas_follow_the_truth() {
    let (scenario, dir) = generate_short("dvl");
    let start = (scenario.vehicle.start_unix_s * 1e6).round() as u64;
    let truth = read_truth(&dir.join("truth.tum"));
    let deltas: Vec<_> = read_tlog(&dir.join("dive.tlog"))
        .into_iter()
        .filter_map(|(t, h, m)| match m {
            MavMessage::VISION_POSITION_DELTA(d) => Some(((t - start) as f64 * 1e-6, h, d)),
            _ => None,
        })
        .collect();
    let [gap_start, gap_end] = scenario.sensors.dvl.dropouts_s[0];
    assert!(deltas.iter().all(|(t, _, _)| *t < gap_start || *t >= gap_end), "no message while lock is lost");
    let after = deltas.iter().find(|(t, _, _)| *t >= gap_end).unwrap();
    assert_eq!(after.2.time_delta_usec, 200_000, "the first delta after a gap covers one ping interval");
    for (t, header, d) in &deltas {
        assert_eq!(header.component_id, 191);
        assert_eq!(d.time_usec, 0, "BlueOS drivers send time_usec 0");
        assert!(d.confidence > 0.0);
        // Speed from the delta against the truth's speed over the same interval.
        let dt = d.time_delta_usec as f64 * 1e-6;
        let speed = (d.position_delta.iter().map(|v| (*v as f64).powi(2)).sum::<f64>()).sqrt() / dt;
        let i1 = (t * 50.0).round() as usize;
        let i0 = i1 - (dt * 50.0).round() as usize;
        let moved = ((0..3).map(|k| (truth[i1][k + 1] - truth[i0][k + 1]).powi(2)).sum::<f64>()).sqrt();
        assert!((speed - moved / dt).abs() < 0.06, "t {t:.1}: DVL {speed:.3} m/s, truth {:.3} m/s", moved / dt);
        // The delta is in the body frame (FRD): rotated by the attitude it is the NED displacement.
        let q =
            |r: &[f64; 8]| nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r[7], r[4], r[5], r[6]));
        let mid = q(&truth[i0]).slerp(&q(&truth[i1]), 0.5);
        let delta = nalgebra::Vector3::new(d.position_delta[0], d.position_delta[1], d.position_delta[2]).cast::<f64>();
        let ned = mid * delta;
        let truth_ned = nalgebra::Vector3::new(
            truth[i1][1] - truth[i0][1],
            truth[i1][2] - truth[i0][2],
            truth[i1][3] - truth[i0][3],
        );
        assert!((ned - truth_ned).norm() < 0.012, "t {t:.1}: DVL in NED {ned:?} vs truth {truth_ned:?}");
    }
}

#[test]
fn pressure_gives_the_true_depth_and_the_truth_is_continuous() {
    let (scenario, dir) = generate_short("depth");
    let start = (scenario.vehicle.start_unix_s * 1e6).round() as u64;
    let truth = read_truth(&dir.join("truth.tum"));
    let start_depth = scenario.path.waypoints[0][2];
    let d = &scenario.sensors.depth;
    for (t, _, m) in read_tlog(&dir.join("dive.tlog")) {
        if let MavMessage::SCALED_PRESSURE2(p) = m {
            let depth = (p.press_abs as f64 - d.surface_pressure_hpa) * 100.0 / (d.water_density_kgpm3 * 9.80665);
            let i = (((t - start) as f64 * 1e-6) * 50.0).round() as usize;
            let true_depth = start_depth + truth[i.min(truth.len() - 1)][3];
            assert!((depth - true_depth).abs() < 0.02, "depth {depth:.3} m vs truth {true_depth:.3} m");
        }
    }
    let max_step = scenario.path.speed_mps.hypot(scenario.path.max_vertical_speed_mps) / 50.0 * 1.01;
    for w in truth.windows(2) {
        assert!((w[1][0] - w[0][0] - 0.02).abs() < 1e-6, "truth at 50 Hz");
        let step = ((1..4).map(|k| (w[1][k] - w[0][k]).powi(2)).sum::<f64>()).sqrt();
        assert!(step <= max_step, "a jump of {step} m in the truth");
        let qn = (4..8).map(|k| w[1][k] * w[1][k]).sum::<f64>();
        assert!((qn - 1.0).abs() < 1e-6);
    }
    // The loop comes back to its start.
    let end = truth.last().unwrap();
    assert!(end[1].hypot(end[2]) < 1.0, "the short dive ends near its start");
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let (_, a) = generate_short("same-a");
    let (_, b) = generate_short("same-b");
    for f in ["dive.tlog", "truth.tum", "scenario.toml"] {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{f} differs");
    }
}

#[test]
fn every_shipped_scenario_loads() {
    for name in ["short.toml", "survey.toml", "pipeline.toml"] {
        Scenario::load(&scenario_path(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn bad_scenarios_get_errors_naming_the_key() {
    let good = std::fs::read_to_string(scenario_path("short.toml")).unwrap();
    let unknown = format!("{good}\n[sensors.sonar]\nrate_hz = 1.0\n");
    let err = Scenario::from_toml(&unknown).unwrap_err();
    assert!(err.to_string().contains("sonar"), "{err}");
    let fast = good.replace("speed_mps = 0.4", "speed_mps = 40.0");
    assert!(matches!(Scenario::from_toml(&fast), Err(ScenarioError::Invalid { key: "path.speed_mps", .. })));
    let deep = good.replace("[0.0, 0.0, 9.0], [12.0", "[0.0, 0.0, 19.0], [12.0");
    assert!(matches!(Scenario::from_toml(&deep), Err(ScenarioError::Invalid { key: "path.waypoints", .. })));
    let err = Scenario::load(Path::new("/nonexistent.toml")).unwrap_err();
    assert!(err.to_string().contains("cannot read"), "{err}");
}
