//! The fuzz targets' inputs replayed on stable Rust, without the fuzzer: every file of `fuzz/corpus/<target>/` (the
//! seeds and what `cargo fuzz` found, minimised) and `fuzz/regressions/<target>/` (inputs that once failed, kept) goes
//! through the same harness function as the fuzz target (`hippo3d::tools::fuzz`). See `fuzz/README.md`.
//!
//! `write_seed_corpus` (ignored) writes the hand-made seeds into `fuzz/corpus/` again:
//! `HIPPO3D_FUZZ_TLOG=dive.tlog cargo test --release -p hippo3d --test fuzz_corpus -- --ignored write_seed_corpus`.

use std::path::{Path, PathBuf};

use hippo3d::io::frames::{encode_v2, encode_v2_signed, FrameSplitter, Signing};
use hippo3d::io::tlog::TlogReader;
use hippo3d::tools::fuzz::{SIGNING_KEY, TARGETS};
use mavlink::dialects::ardupilotmega::*;
use mavlink::MavHeader;
use sha2::Digest;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut files: Vec<PathBuf> =
        entries.map(|e| e.unwrap().path()).filter(|p| p.is_file() && !p.ends_with(".gitkeep")).collect();
    files.sort();
    files
}

#[test]
fn every_corpus_and_regression_input_passes_its_harness() {
    let mut failures = Vec::new();
    for (target, harness) in TARGETS {
        let corpus = files(&fuzz_dir().join("corpus").join(target));
        assert!(!corpus.is_empty(), "fuzz/corpus/{target}/ is empty");
        let regressions = files(&fuzz_dir().join("regressions").join(target));
        for path in corpus.iter().chain(&regressions) {
            let data = std::fs::read(path).unwrap();
            if std::panic::catch_unwind(|| harness(&data)).is_err() {
                failures.push(path.display().to_string());
            }
        }
    }
    assert!(failures.is_empty(), "inputs that fail their harness: {failures:#?}");
}

#[test]
fn the_fuzz_crate_has_one_target_per_harness() {
    let manifest = std::fs::read_to_string(fuzz_dir().join("Cargo.toml")).unwrap();
    for (target, _) in TARGETS {
        assert!(manifest.contains(&format!("name = \"{target}\"")), "fuzz/Cargo.toml has no target {target}");
        let source = std::fs::read_to_string(fuzz_dir().join(format!("fuzz_targets/{target}.rs"))).unwrap();
        assert!(source.contains(&format!("hippo3d::tools::fuzz::{target}(data)")), "{target}.rs");
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The hand-made seeds

const AUTOPILOT: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
const DVL: MavHeader = MavHeader { system_id: 1, component_id: 191, sequence: 0 };

fn messages() -> Vec<(MavHeader, MavMessage)> {
    vec![
        (
            AUTOPILOT,
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 19,
                mavtype: MavType::MAV_TYPE_SUBMARINE,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }),
        ),
        (AUTOPILOT, MavMessage::ATTITUDE(ATTITUDE_DATA { time_boot_ms: 1000, yaw: 0.5, ..Default::default() })),
        (AUTOPILOT, MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA { press_abs: 1213.0, ..Default::default() })),
        (
            DVL,
            MavMessage::VISION_POSITION_DELTA(VISION_POSITION_DELTA_DATA {
                time_delta_usec: 200_000,
                position_delta: [0.1, 0.0, 0.0],
                confidence: 100.0,
                ..Default::default()
            }),
        ),
        (
            AUTOPILOT,
            MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 123_456_789, target_system: 0, target_component: 0 }),
        ),
        (
            AUTOPILOT,
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_INFO,
                text: "ArduSub V4.1.2".into(),
                id: 0,
                chunk_seq: 0,
            }),
        ),
    ]
}

/// A frame signed with `SIGNING_KEY` and a signature timestamp of its own (the signer's would be the wall clock,
/// and a new stream more than a minute older than the verifier's clock is refused): far in the future, so that the
/// seed stays valid.
fn signed(header: MavHeader, message: &MavMessage, timestamp: u64) -> Vec<u8> {
    let mut frame = encode_v2_signed(header, message, Some(&Signing::new(SIGNING_KEY, 0)));
    let n = frame.len();
    frame[n - 12..n - 6].copy_from_slice(&timestamp.to_le_bytes()[..6]);
    let mut hasher = sha2::Sha256::new();
    hasher.update(SIGNING_KEY);
    hasher.update(&frame[..n - 6]);
    let digest = hasher.finalize();
    frame[n - 6..].copy_from_slice(&digest[..6]);
    frame
}

#[test]
fn the_signed_seed_frames_pass_the_signature_check() {
    let stream: Vec<u8> =
        messages().iter().enumerate().flat_map(|(i, (h, m))| signed(*h, m, (1 << 47) + i as u64)).collect();
    let mut splitter = FrameSplitter::with_signing(Some(Signing::new(SIGNING_KEY, 0)));
    assert_eq!(splitter.push(&stream).len(), messages().len());
    assert_eq!((splitter.bad_frames, splitter.bad_signatures, splitter.unsigned_refused), (0, 0, 0));
}

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = fuzz_dir().join("corpus").join(target);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(format!("seed-{name}")), bytes).unwrap();
}

/// One companion event (see `hippo3d::tools::fuzz::companion`): the clock step in the top 3 bits, the event below.
fn op(step: u8, event: u8) -> u8 {
    (step << 5) | event
}

#[test]
#[ignore = "writes the seed corpus into fuzz/corpus/"]
fn write_seed_corpus() {
    // frame_splitter: the first byte cuts the stream (0: byte by byte, 1: 1–8 bytes, else 1–300).
    let v2: Vec<u8> = messages().iter().flat_map(|(h, m)| encode_v2(*h, m)).collect();
    let mut v1 = Vec::new();
    for (h, m) in messages() {
        let _ = mavlink::write_v1_msg(&mut v1, h, &m); // ids above 255 are MAVLink 2 only
    }
    let signed_frames: Vec<u8> =
        messages().iter().enumerate().flat_map(|(i, (h, m))| signed(*h, m, (1 << 47) + i as u64)).collect();
    for (name, seed, stream) in [("v2", 2u8, v2.clone()), ("v1", 1, v1), ("signed", 3, signed_frames.clone())] {
        write("frame_splitter", name, &[&[seed][..], &stream].concat());
    }
    let mut mixed = vec![0u8];
    mixed.extend_from_slice(&v2[..30]); // a cut frame …
    mixed.extend_from_slice(b"\xfd\xff\x01garbage\xfe\x05");
    mixed.extend_from_slice(&signed_frames);
    let mut bad_crc = v2.clone();
    bad_crc[20] ^= 0xff;
    mixed.extend_from_slice(&bad_crc);
    write("frame_splitter", "mixed", &mixed);

    // tlog: slices of a generated dive (a record cut at each end), and its frames for the splitter.
    if let Ok(path) = std::env::var("HIPPO3D_FUZZ_TLOG") {
        let dive = std::fs::read(&path).unwrap();
        for (i, start) in [0, dive.len() / 3, dive.len() / 2 + 17].into_iter().enumerate() {
            write("tlog", &format!("dive-{i}"), &dive[start..(start + 3000).min(dive.len())]);
        }
        let frames: Vec<u8> = TlogReader::new(&dive[..20_000.min(dive.len())])
            .take(40)
            .flat_map(|r| encode_v2(r.header, &r.message))
            .collect();
        write("frame_splitter", "dive", &[&[7u8][..], &frames].concat());
    }
    let mut tlog = Vec::new();
    for (i, (h, m)) in messages().iter().enumerate() {
        tlog.extend_from_slice(&(1_700_000_000_000_000u64 + i as u64 * 20_000).to_be_bytes());
        tlog.extend_from_slice(&encode_v2(*h, m));
    }
    write("tlog", "messages", &tlog);

    // water_linked: the current protocol and json_v1, and lines that are not reports.
    let current = [
        r#"{"time":100.0,"vx":0.5,"vy":0.0,"vz":-0.1,"fom":0.01,"covariance":[[1e-4,0,0],[0,1e-4,0],[0,0,1e-4]],"altitude":3.2,"transducers":[{"id":0,"velocity":0.1,"distance":3.1,"rssi":-30.5,"nsd":-90.1,"beam_valid":true}],"velocity_valid":true,"status":0,"time_of_validity":1638191471563017,"time_of_transmission":1638191471752336,"format":"json_v3.1","type":"velocity"}"#,
        r#"{"time":200.0,"vx":0,"vy":0,"vz":0,"fom":2.6,"velocity_valid":false,"status":0,"format":"json_v3.1","type":"velocity"}"#,
        r#"{"ts":1.0,"x":1.0,"y":2.0,"z":0.0,"std":0.1,"roll":0,"pitch":0,"yaw":90,"type":"position_local","status":0,"format":"json_v3.1"}"#,
        r#"{"response_to":"get_config","success":true,"error_message":"","result":{"speed_of_sound":1475},"format":"json_v3.1","type":"response"}"#,
    ];
    write("water_linked", "json_v3", current.join("\n").as_bytes());
    let v1 = [
        r#"{"time":106.3,"vx":0.2,"vy":0.1,"vz":0.0,"fom":0.002,"altitude":3.1,"transducers":[{"id":0,"velocity":0.1,"distance":3.1,"rssi":-30.5,"nsd":-90.1,"beam_valid":true}],"velocity_valid":true,"status":0,"format":"json_v1"}"#,
        r#"{"time":106.3,"vx":0,"vy":0,"vz":0,"fom":2.6,"velocity_valid":false,"format":"json_v1"}"#,
        r#"{"response_to":"get_config","success":true,"format":"json_v1"}"#,
    ];
    write("water_linked", "json_v1", v1.join("\r\n").as_bytes());
    write(
        "water_linked",
        "not_reports",
        b"nonsense\n[1,2]\n{\"a\":1}\n{\"type\":\"velocity\",\"velocity_valid\":true,\"time\":0}\n",
    );

    // params: the defaults, a partial file, a file with an error.
    let defaults = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("params/default.toml")).unwrap();
    write("params", "default", &defaults);
    write(
        "params",
        "partial",
        b"[pose_cells]\nn_x = 9\nn_y = 9\nn_z = 3\nn_yaw = 12\n\n[companion]\nsend_odometry = true\noutput_rate_hz = 25.0\ndvl_components = [191]\n\n[inputs]\ndepth_source = \"scaled_pressure2\"\n\n[log]\n",
    );
    write("params", "bad", b"[companion]\noutput_rate_hz = 0\n[nonsense]\nx = 1\n");

    // companion: a dive (an autopilot, bursts of plausible motion with revisited views), then faults.
    let heartbeat = [op(0, 1), 0, 0, 0];
    let burst = |n: u8, speed: u8, yaw: u8, places: u8| [op(0, 15), n, speed, yaw, places];
    let mut dive = vec![0u8];
    dive.extend(heartbeat);
    for k in 0..12u8 {
        dive.extend(burst(31, 64, 128 + 3 * k, 4));
    }
    // Ticks with the clock jumping forward, back, and a long silence.
    dive.extend([op(2, 0), op(5, 0), 200, op(3, 0), 0xff, 0xff, op(4, 0)]);
    dive.extend(burst(20, 100, 100, 3));
    write("companion", "dive", &dive);
    let mut odometry_px4 = vec![0x10 | 0x01]; // ODOMETRY on; 17 % 3 = 2: PX4
    odometry_px4.extend(heartbeat);
    for _ in 0..6 {
        odometry_px4.extend(burst(31, 128, 160, 2));
    }
    write("companion", "odometry_px4", &odometry_px4);
    let mut faults = vec![0x04 | 0x20]; // direct DVL, an origin
    faults.extend(heartbeat);
    faults.extend(burst(31, 64, 128, 4));
    faults.extend([op(1, 2), 10, 0, 0, 0, 0, 0, 0, 0, 0, 0]); // ATTITUDE with NaN roll
    faults.extend([op(1, 3), 0, 0, 1, 1, 40, 40, 40, 40]); // ATTITUDE_QUATERNION, not a unit
    faults.extend([op(1, 5), 0, 0, 1, 1]); // SCALED_PRESSURE2 = inf
    faults.extend([op(1, 12), 1, 200, 200, 1, 0]); // on_dvl: inf
    faults.extend([op(1, 12), 20, 150, 150, 150, 1, 9]); // on_dvl: dt 1e300
    faults.extend([op(2, 13), op(2, 11), 0, 3, 1, 0]); // no bottom lock; a view of score NaN
    faults.extend([op(1, 8), 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 197]); // COMMAND_ACK
    faults.extend([op(1, 9), 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8]); // TIMESYNC request
    faults.extend([op(1, 7), 1, 1, 1, 0, 0, 0xff, 0xff, 144, 144, 144, 0]); // VISION_POSITION_DELTA, dt 71 min
    faults.extend([op(7, 0), 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff]); // the clock anywhere
    faults.extend(burst(31, 250, 128, 1));
    faults.extend([op(0, 31)]); // shutdown
    write("companion", "faults", &faults);
}

/// The map-file seeds: a small map whole, its body for the wrapping mode (first byte odd), and a cut header.
/// `cargo test --release -p hippo3d --test fuzz_corpus -- --ignored write_map_file_seeds`.
#[test]
#[ignore]
fn write_map_file_seeds() {
    use hippo3d::core::{BodyMotion, Hippo3d, OdometryInput, Params, ViewInput};
    use hippo3d::io::map_file::MapFile;
    use hippo3d::vision::frontend::SavedTemplate;
    use nalgebra::{UnitQuaternion, Vector3};
    let params = Params::from_toml_str("[pose_cells]\nn_x = 9\nn_y = 9\nn_z = 3\nn_yaw = 12\n").unwrap();
    let mut slam = Hippo3d::new(params).unwrap();
    for i in 0..300u64 {
        let t_us = 1_000_000 + i * 100_000;
        if i % 5 == 0 {
            slam.add_view(ViewInput::unmeasured(t_us, (i / 5) % 12, 1.0)).unwrap();
        }
        let input = OdometryInput {
            t_us,
            motion: BodyMotion::Velocity(Vector3::new(0.5, 0.0, 0.0)),
            ned_from_body: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.05 * i as f64),
            depth_m: Some(4.0),
            bridged_s: 0.0,
            lost_s: 0.0,
            camera_s: 0.0,
        };
        slam.step(&input).unwrap();
    }
    let templates = (0..slam.view_cells().len() as u64)
        .map(|t| SavedTemplate {
            t_us: t,
            histogram: Default::default(),
            geometry: Default::default(),
            structure: None,
        })
        .collect();
    let map = MapFile {
        vocabulary_sha256: "0".repeat(64),
        detector: hippo3d::vision::Detector::Sift,
        dives: Vec::new(),
        slam,
        templates,
    };
    let bytes = map.to_bytes().unwrap();
    MapFile::from_bytes(&bytes, "seed").unwrap();
    write("map_file", "small", &bytes);
    write("map_file", "small_body", &[&[1u8][..], &postcard::to_stdvec(&map).unwrap()].concat());
    write("map_file", "cut_header", &bytes[..20]);
}
