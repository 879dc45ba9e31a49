//! The fuzz harnesses: one plain function per cargo-fuzz target in `fuzz/` (each target is a one-line call), also
//! replayed on stable Rust over the committed corpus and regression inputs by `tests/fuzz_corpus.rs`. Each takes
//! arbitrary bytes and panics only when a promise of the product is broken: input from outside never panics, never
//! loops or allocates without bound, and never reaches the autopilot as NaN (docs/ARCHITECTURE.md). See
//! `fuzz/README.md` for what each one checks and how to run them.

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType, ATTITUDE_DATA,
    ATTITUDE_QUATERNION_DATA, COMMAND_ACK_DATA, GPS_GLOBAL_ORIGIN_DATA, HEARTBEAT_DATA, SCALED_PRESSURE2_DATA,
    SCALED_PRESSURE3_DATA, SCALED_PRESSURE_DATA, TIMESYNC_DATA, VISION_POSITION_DELTA_DATA,
};
use mavlink::MavHeader;
use nalgebra::{UnitQuaternion, Vector3};

use crate::companion::inputs::InputParams;
use crate::companion::{
    AutopilotChoice, Companion, CompanionOptions, CompanionParams, DvlSource, GeoOrigin, Level, COMPONENT_ID,
};
use crate::config::ProgramParams;
use crate::core::{Params, ViewInput};
use crate::io::frames::{decode_frame, encode_v2, FrameSplitter, Signing};
use crate::io::tlog::TlogReader;
use crate::io::water_linked::{parse_line, DvlReader, DvlReport};

/// The signing key of the signed frame-splitter run (the seed corpus has frames signed with it).
pub const SIGNING_KEY: [u8; 32] = *b"hippo3d fuzz signing key 32 byte";

/// A harness: takes arbitrary bytes, panics only when a promise of the product is broken.
pub type Harness = fn(&[u8]);

/// The fuzz targets, by name: the folders of `fuzz/corpus/` and `fuzz/regressions/`.
pub const TARGETS: [(&str, Harness); 6] = [
    ("frame_splitter", frame_splitter),
    ("tlog", tlog),
    ("water_linked", water_linked),
    ("params", params),
    ("companion", companion),
    ("map_file", map_file),
];

// ---------------------------------------------------------------------------------------------------------------
// Map files

/// A map file (`--map-in`): whatever the bytes, a clear error or a map that holds together, re-encodes to itself,
/// and navigates a new dive with finite output. When the first byte is odd, the rest is taken as the body and
/// wrapped in a valid header (compressed, length, checksum), so that the fuzzer reaches the decoder and the
/// state's checks rather than stopping at the checksum.
pub fn map_file(data: &[u8]) {
    use crate::io::map_file::{MapFile, FORMAT_VERSION, MAGIC};
    let wrapped;
    let bytes = match data.split_first() {
        Some((first, body)) if first % 2 == 1 => {
            let compressed = zstd::bulk::compress(body, 1).expect("zstd compresses anything");
            let mut file = MAGIC.to_vec();
            file.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
            file.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
            file.extend_from_slice(&crc32fast::hash(&compressed).to_le_bytes());
            file.extend_from_slice(&compressed);
            wrapped = file;
            &wrapped[..]
        }
        _ => data,
    };
    let map = match MapFile::from_bytes(bytes, "fuzz") {
        Ok(map) => map,
        Err(e) => {
            assert!(!e.to_string().is_empty(), "an error without a message");
            return;
        }
    };
    let again = MapFile::from_bytes(&map.to_bytes().expect("a loaded map encodes"), "again").expect("re-reads");
    assert_eq!(again, map, "a map re-encodes to itself");
    let params = map.slam.params().clone();
    let Ok((mut slam, _)) = map.into_new_dive("fuzz", &params, None) else { return };
    for i in 0..50u64 {
        let input = crate::core::OdometryInput {
            t_us: 1_000_000 + i * 100_000,
            motion: crate::core::BodyMotion::Velocity(Vector3::new(0.4, 0.0, 0.0)),
            ned_from_body: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01 * i as f64),
            depth_m: Some(5.0),
            bridged_s: 0.0,
            lost_s: 0.0,
            camera_s: 0.0,
        };
        if i % 3 == 0 {
            let _ = slam.add_view(ViewInput::unmeasured(input.t_us, i % 7, 1.0));
        }
        if let Ok(out) = slam.step(&input) {
            let p = out.map_from_body;
            let finite = p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|v| v.is_finite());
            assert!(finite && out.position_sigma_m.is_finite(), "a loaded map gave a non-finite pose: {out:?}");
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The MAVLink frame splitter

/// `FrameSplitter` on arbitrary bytes, without signing and with signing on ([`SIGNING_KEY`], link 0). The first
/// byte chooses how the rest is cut into pushes. Checks: no panic; the frames and the counters are the same whether
/// the stream comes whole or in pieces; every frame it yields encodes again (`encode_v2`) to a frame that decodes
/// back to the same bytes. (Its buffer stays under one frame: a `debug_assert!` in `push`, on in fuzz builds.)
pub fn frame_splitter(data: &[u8]) {
    let Some((&seed, stream)) = data.split_first() else { return };
    for signed in [false, true] {
        // A Signing of its own for each splitter: its clones share the replay protection's timestamps.
        let signing = || signed.then(|| Signing::new(SIGNING_KEY, 0));
        let mut whole = FrameSplitter::with_signing(signing());
        let frames_whole = whole.push(stream);
        let mut pieces = FrameSplitter::with_signing(signing());
        let mut frames_pieces = Vec::new();
        for chunk in chunks(stream, seed) {
            frames_pieces.extend(pieces.push(chunk));
        }
        let encoded = |frames: &[(MavHeader, MavMessage)]| -> Vec<Vec<u8>> {
            frames.iter().map(|(h, m)| encode_v2(*h, m)).collect()
        };
        let (a, b) = (encoded(&frames_whole), encoded(&frames_pieces));
        assert_eq!(a, b, "frames depend on how the stream was cut (signing {signed})");
        assert_eq!(
            (whole.bad_frames, whole.unsigned_refused, whole.bad_signatures),
            (pieces.bad_frames, pieces.unsigned_refused, pieces.bad_signatures),
            "counters depend on how the stream was cut (signing {signed})"
        );
        if !signed {
            assert_eq!((whole.unsigned_refused, whole.bad_signatures), (0, 0), "refusals without signing");
        }
        // The smallest frame is 8 bytes (MAVLink 1, no payload).
        assert!(frames_whole.len() <= stream.len() / 8, "{} frames from {} bytes", frames_whole.len(), stream.len());
        for bytes in &a {
            let (header, message) = decode_frame(bytes).expect("a frame we encode decodes");
            assert_eq!(&encode_v2(header, &message), bytes, "encode → decode → encode changed the frame");
        }
    }
}

/// Cuts `bytes` into pieces of 1 to 300 bytes, their lengths following from `seed`.
fn chunks(bytes: &[u8], seed: u8) -> Vec<&[u8]> {
    let mut out = Vec::new();
    let (mut pos, mut state) = (0usize, u32::from(seed).wrapping_mul(2_654_435_761).wrapping_add(1));
    while pos < bytes.len() {
        state = state.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        let len = match seed % 4 {
            0 => 1,
            1 => 1 + (state >> 16) as usize % 8,
            _ => 1 + (state >> 16) as usize % 300,
        };
        let end = (pos + len).min(bytes.len());
        out.push(&bytes[pos..end]);
        pos = end;
    }
    out
}

// ---------------------------------------------------------------------------------------------------------------
// The .tlog reader

/// `TlogReader` over arbitrary bytes. Checks: no panic; it ends (each record takes at least 16 bytes: an 8-byte
/// stamp and the smallest frame); every record's stamp is in the plausible range; the skipped bytes and corrupt
/// stretches add up; once it has ended it stays ended.
pub fn tlog(data: &[u8]) {
    let mut reader = TlogReader::new(data);
    let mut records = 0usize;
    for record in reader.by_ref() {
        records += 1;
        assert!(records * 16 <= data.len(), "{records} records from {} bytes", data.len());
        assert!(
            (946_684_800_000_000..=4_102_444_800_000_000).contains(&record.unix_us),
            "record stamp {} µs",
            record.unix_us
        );
    }
    assert!(reader.next().is_none(), "the reader resumed after its end");
    assert!(records * 16 + reader.skipped_bytes <= data.len(), "more bytes read than given");
    assert!(reader.corrupt_records <= reader.skipped_bytes, "a corrupt stretch without a skipped byte");
    assert_eq!(reader.corrupt_records == 0, reader.skipped_bytes == 0, "skipped bytes without a corrupt stretch");
}

// ---------------------------------------------------------------------------------------------------------------
// The Water Linked DVL's JSON lines

/// `DvlReader::line` on each line of arbitrary text (invalid UTF-8 replaced, as a lossy reader would). Checks: no
/// panic; a velocity has a finite, positive interval and a translation without NaN; the reader's memory of the
/// protocol changes only the warning, which comes at most once (so a fresh reader gives the same answer).
pub fn water_linked(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let mut reader = DvlReader::new();
    let (mut warnings, mut lines) = (0usize, 0usize);
    for line in text.split('\n') {
        lines += 1;
        let parsed = reader.line(line);
        if let Ok(Some(DvlReport::Velocity { delta_m, dt_s, .. })) = &parsed {
            assert!(dt_s.is_finite() && *dt_s > 0.0, "velocity report with interval {dt_s} s: {line:?}");
            assert!(!delta_m.iter().any(|x| x.is_nan()), "velocity report with NaN translation: {line:?}");
        }
        // (Compared as text: an absurd report's error may hold NaN.)
        let fresh = parse_line(line);
        assert_eq!(format!("{parsed:?}"), format!("{fresh:?}"), "the protocol memory changed the report: {line:?}");
        if let Some(warning) = reader.take_warning() {
            assert!(!warning.is_empty());
            warnings += 1;
        }
    }
    assert!(warnings <= 1, "{warnings} protocol warnings");
    assert!(reader.legacy_lines <= lines);
    assert_eq!(warnings == 1, reader.legacy_lines > 0, "the json_v1 warning and the json_v1 lines disagree");
}

// ---------------------------------------------------------------------------------------------------------------
// The parameter file (`hippo3d run --params FILE`)

/// `ProgramParams::from_toml_str` (what `ProgramParams::load`, so `cli::load_params`, runs on the file's text) on
/// arbitrary text (invalid UTF-8 replaced). Checks: no panic, an error or a parameter set; a parameter set that
/// loads builds a `Companion` (its checks agree with the loader's), which then takes an autopilot, an attitude,
/// a depth, two DVL deltas and a second of ticks without panicking or publishing anything non-finite.
pub fn params(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let loaded = match ProgramParams::from_toml_str(&text) {
        Ok(loaded) => loaded,
        Err(e) => {
            assert!(!e.to_string().is_empty(), "an error without a message");
            return;
        }
    };
    let mut companion = Companion::new(
        loaded.slam.clone(),
        loaded.inputs.clone(),
        loaded.companion.clone(),
        CompanionOptions::default(),
    )
    .unwrap_or_else(|e| panic!("loaded parameters that build no companion: {e}"));
    let mut check = OutputCheck::default();
    let t0 = 1_000_000_000u64;
    let autopilot = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
    let dvl = MavHeader { system_id: 1, component_id: 191, sequence: 0 };
    companion.tick(t0);
    companion.on_mavlink(
        t0,
        &autopilot,
        &heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, MavType::MAV_TYPE_SUBMARINE),
    );
    for k in 1..=50u64 {
        let t = t0 + k * 20_000;
        companion.tick(t);
        if k % 5 == 0 {
            companion.on_mavlink(t, &autopilot, &attitude((k * 20) as u32, [0.0, 0.0, 0.1]));
            companion.on_mavlink(t, &autopilot, &pressure(0, 1213.0));
        }
        if k % 25 == 0 {
            companion.on_mavlink(t, &dvl, &dvl_delta(500_000, [0.2, 0.0, 0.0], 100.0));
        }
        check.drained(&mut companion);
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The companion fed arbitrary message sequences

/// The most events one input plays, and the most SLAM steps its bursts of plausible motion add (a bound on the time
/// an input takes, not on what it can reach).
const MAX_EVENTS: usize = 20_000;
const MAX_BURST_STEPS: usize = 300;
/// The companion's clock stays in [1 µs, 2100-01-01] (UNIX µs), going backwards or forwards as the input says.
const MAX_T_US: u64 = 4_102_444_800_000_000;

/// A `Companion` (the defaults but a smaller pose-cell network, 11×11×5×18, so that the fuzzer runs ten times more
/// inputs through the same code; a few options chosen by the first byte: autopilot kind, direct DVL, passive,
/// ODOMETRY on, an origin, a DVL component filter) fed a sequence decoded from the bytes: clock steps (forwards,
/// backwards, jumps), HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION, SCALED_PRESSURE/2/3, VISION_POSITION_DELTA,
/// COMMAND_ACK, TIMESYNC and GPS_GLOBAL_ORIGIN from chosen or arbitrary senders with arbitrary field values (NaN,
/// ±inf, huge, raw bits), views (`on_view`), direct DVL (`on_dvl`, `on_dvl_invalid`), notes, ticks, a shutdown,
/// and bursts of plausible motion (so that the SLAM runs and estimates are published). Drained after every event.
/// Checks: no panic; every VISION_POSITION_ESTIMATE and ODOMETRY is finite (position, attitude, velocity,
/// covariances), with `usec` (`time_usec`) strictly increasing over the whole run; every message out encodes to a
/// frame that decodes, from our component.
pub fn companion(data: &[u8]) {
    let mut input = Input::new(data);
    let flags = input.u8();
    let options = CompanionOptions {
        autopilot: [AutopilotChoice::Auto, AutopilotChoice::ArduPilot, AutopilotChoice::Px4][(flags % 3) as usize],
        origin: (flags & 0x20 != 0).then_some(GeoOrigin {
            latitude_deg: 47.37,
            longitude_deg: 8.54,
            altitude_m: 400.0,
        }),
        dvl: if flags & 0x04 != 0 { DvlSource::Direct } else { DvlSource::Mavlink },
        passive: flags & 0x08 != 0,
    };
    let companion_params = CompanionParams {
        send_odometry: flags & 0x10 != 0,
        dvl_components: if flags & 0x40 != 0 { vec![191] } else { Vec::new() },
        ..CompanionParams::default()
    };
    let direct = options.dvl == DvlSource::Direct;
    let mut slam = Params::default();
    (slam.pose_cells.n_x, slam.pose_cells.n_y, slam.pose_cells.n_z, slam.pose_cells.n_yaw) = (11, 11, 5, 18);
    let mut c = Companion::new(slam, InputParams::default(), companion_params, options)
        .expect("the default parameters with a smaller network are valid");
    let mut t: u64 = if flags & 0x80 != 0 { 1_700_000_000_000_000 } else { 1_000_000_000 };
    let mut check = OutputCheck::default();
    let mut burst_steps = 0usize;
    let mut boot_ms: u32 = 0;
    for _ in 0..MAX_EVENTS {
        if input.is_empty() {
            break;
        }
        let op = input.u8();
        t = input.advance(t, op >> 5);
        match op & 0x1f {
            0 | 17..=29 => c.tick(t),
            1 => {
                let from = input.sender();
                let autopilot = [
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    MavAutopilot::MAV_AUTOPILOT_PX4,
                    MavAutopilot::MAV_AUTOPILOT_GENERIC,
                    MavAutopilot::MAV_AUTOPILOT_INVALID,
                ][(input.u8() % 4) as usize];
                let mavtype = [
                    MavType::MAV_TYPE_SUBMARINE,
                    MavType::MAV_TYPE_GCS,
                    MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                    MavType::MAV_TYPE_QUADROTOR,
                ][(input.u8() % 4) as usize];
                c.on_mavlink(t, &from, &heartbeat(autopilot, mavtype));
            }
            2 => {
                let from = input.sender();
                boot_ms = input.boot_ms(boot_ms);
                let mut m = ATTITUDE_DATA { time_boot_ms: boot_ms, ..Default::default() };
                (m.roll, m.pitch, m.yaw) = (input.f32(), input.f32(), input.f32());
                (m.rollspeed, m.pitchspeed, m.yawspeed) = (input.f32(), input.f32(), input.f32());
                c.on_mavlink(t, &from, &MavMessage::ATTITUDE(m));
            }
            3 => {
                let from = input.sender();
                boot_ms = input.boot_ms(boot_ms);
                let [q1, q2, q3, q4] = if input.u8() & 1 == 0 {
                    let q = UnitQuaternion::from_euler_angles(input.f64(), input.f64(), input.f64());
                    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
                } else {
                    [input.f32(), input.f32(), input.f32(), input.f32()]
                };
                let m = ATTITUDE_QUATERNION_DATA { time_boot_ms: boot_ms, q1, q2, q3, q4, ..Default::default() };
                c.on_mavlink(t, &from, &MavMessage::ATTITUDE_QUATERNION(m));
            }
            op @ 4..=6 => {
                let from = input.sender();
                let hpa = if input.u8() & 1 == 0 { 1013.25 + f32::from(input.u16()) * 0.1 } else { input.f32() };
                c.on_mavlink(t, &from, &pressure(op - 4, hpa));
            }
            7 => {
                let from = input.sender();
                let dt_us = match input.u8() % 4 {
                    0 => 200_000,
                    1 => u64::from(input.u32()),
                    2 => input.u64(),
                    _ => 0,
                };
                let delta = [input.f32(), input.f32(), input.f32()];
                let confidence = if input.u8() & 1 == 0 { 100.0 } else { input.f32() };
                c.on_mavlink(t, &from, &dvl_delta(dt_us, delta, confidence));
            }
            8 => {
                let from = input.sender();
                let command = [
                    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    MavCmd::MAV_CMD_REQUEST_MESSAGE,
                    MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                ][(input.u8() % 4) as usize];
                let result = [
                    MavResult::MAV_RESULT_ACCEPTED,
                    MavResult::MAV_RESULT_DENIED,
                    MavResult::MAV_RESULT_UNSUPPORTED,
                    MavResult::MAV_RESULT_FAILED,
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    MavResult::MAV_RESULT_IN_PROGRESS,
                ][(input.u8() % 6) as usize];
                let ack = COMMAND_ACK_DATA {
                    command,
                    result,
                    progress: input.u8(),
                    result_param2: input.u32() as i32,
                    target_system: input.u8(),
                    target_component: input.u8(),
                };
                c.on_mavlink(t, &from, &MavMessage::COMMAND_ACK(ack));
            }
            9 => {
                let from = input.sender();
                let tc1 = if input.u8() & 1 == 0 { 0 } else { input.u64() as i64 };
                let ts1 = input.u64() as i64;
                let m = TIMESYNC_DATA { tc1, ts1, target_system: 0, target_component: 0 };
                c.on_mavlink(t, &from, &MavMessage::TIMESYNC(m));
            }
            10 => {
                let from = input.sender();
                let m = GPS_GLOBAL_ORIGIN_DATA {
                    latitude: input.u32() as i32,
                    longitude: input.u32() as i32,
                    altitude: input.u32() as i32,
                    time_usec: input.u64(),
                };
                c.on_mavlink(t, &from, &MavMessage::GPS_GLOBAL_ORIGIN(m));
            }
            11 => {
                let view_t = match input.u8() % 4 {
                    0 => t,
                    1 => t.saturating_sub(u64::from(input.u16()) * 1000),
                    2 => t.saturating_add(u64::from(input.u16()) * 1000),
                    _ => input.u64(),
                };
                let template = u64::from(input.u8() % 16);
                let score = if input.u8() & 1 == 0 { 1.0 } else { input.f64() };
                c.on_view(ViewInput::unmeasured(view_t, template, score));
            }
            12 => {
                let delta = Vector3::new(input.f64(), input.f64(), input.f64());
                let dt_s = if input.u8() & 1 == 0 { 0.2 } else { input.f64() };
                c.on_dvl(t, delta, dt_s);
            }
            13 => c.on_dvl_invalid(t),
            14 => c.note(t, Level::Warning, "a note from outside".into()),
            15 if burst_steps < MAX_BURST_STEPS => {
                let n = 1 + (input.u8() % 32) as usize;
                let speed = f64::from(input.u8()) / 64.0; // 0 to 4 m/s
                let yaw_rate = (f64::from(input.u8()) - 128.0) / 256.0; // ±0.5 rad/s
                let places = 1 + input.u8() % 8; // views cycle through this many templates: revisits
                let from_ap = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
                let from_dvl = MavHeader { system_id: 1, component_id: 191, sequence: 0 };
                c.on_mavlink(
                    t,
                    &from_ap,
                    &heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, MavType::MAV_TYPE_SUBMARINE),
                );
                for k in 0..n {
                    let yaw = (burst_steps as f64 * 0.2 * yaw_rate) % std::f64::consts::TAU;
                    burst_steps += 1;
                    c.tick(t.saturating_add(100_000).min(MAX_T_US));
                    t = t.saturating_add(200_000).min(MAX_T_US);
                    c.tick(t);
                    boot_ms = boot_ms.wrapping_add(200);
                    c.on_mavlink(t, &from_ap, &attitude(boot_ms, [0.0, 0.0, yaw as f32]));
                    c.on_mavlink(t, &from_ap, &pressure(1, 1213.0 + k as f32));
                    let forward = (speed * 0.2) as f32;
                    if direct {
                        c.on_dvl(t, Vector3::new(f64::from(forward), 0.0, 0.0), 0.2);
                    } else {
                        c.on_mavlink(t, &from_dvl, &dvl_delta(200_000, [forward, 0.0, 0.0], 100.0));
                    }
                    if k % 3 == 0 {
                        let template = u64::from((burst_steps / 3) as u8 % places);
                        c.on_view(ViewInput::unmeasured(t, template, 1.0));
                    }
                    check.drained(&mut c);
                }
            }
            15 => c.tick(t),
            16 => {
                // A frame of ours sent back to us (a loop in the router): ignored, never a crash.
                let echo = MavHeader { system_id: 1, component_id: COMPONENT_ID, sequence: 0 };
                c.on_mavlink(
                    t,
                    &echo,
                    &heartbeat(MavAutopilot::MAV_AUTOPILOT_INVALID, MavType::MAV_TYPE_ONBOARD_CONTROLLER),
                );
            }
            30 => {
                let _ = c.missing_inputs();
                let _ = c.estimate(t);
            }
            _ => c.shutdown(t),
        }
        check.drained(&mut c);
    }
    let _ = c.missing_inputs();
    check.drained(&mut c);
}

/// Checks what a companion sends, across a whole run.
#[derive(Default)]
struct OutputCheck {
    last_estimate_usec: Option<u64>,
    last_odometry_usec: Option<u64>,
}

impl OutputCheck {
    fn drained(&mut self, c: &mut Companion) {
        let drained = c.drain();
        for (header, message) in &drained.messages {
            assert_eq!(header.component_id, COMPONENT_ID, "sent from component {}", header.component_id);
            match message {
                MavMessage::VISION_POSITION_ESTIMATE(v) => {
                    let fields = [v.x, v.y, v.z, v.roll, v.pitch, v.yaw];
                    assert!(fields.iter().all(|f| f.is_finite()), "VISION_POSITION_ESTIMATE not finite: {v:?}");
                    assert!(v.covariance.iter().all(|f| f.is_finite()), "covariance not finite: {v:?}");
                    assert!(v.usec > 0, "usec 0");
                    if let Some(last) = self.last_estimate_usec {
                        assert!(v.usec > last, "usec {} after {last}", v.usec);
                    }
                    self.last_estimate_usec = Some(v.usec);
                }
                MavMessage::ODOMETRY(o) => {
                    let fields = [o.x, o.y, o.z, o.q[0], o.q[1], o.q[2], o.q[3], o.vx, o.vy, o.vz];
                    let rates = [o.rollspeed, o.pitchspeed, o.yawspeed];
                    assert!(fields.iter().chain(&rates).all(|f| f.is_finite()), "ODOMETRY not finite: {o:?}");
                    assert!(o.pose_covariance.iter().all(|f| f.is_finite()), "ODOMETRY covariance: {o:?}");
                    assert!(o.velocity_covariance.iter().all(|f| f.is_finite()), "ODOMETRY covariance: {o:?}");
                    if let Some(last) = self.last_odometry_usec {
                        assert!(o.time_usec > last, "ODOMETRY time_usec {} after {last}", o.time_usec);
                    }
                    self.last_odometry_usec = Some(o.time_usec);
                }
                _ => {}
            }
            let frame = encode_v2(*header, message);
            assert!(decode_frame(&frame).is_some(), "a message we send does not decode: {message:?}");
        }
        for p in &drained.published {
            let t = p.map_from_body.translation.vector;
            assert!(t.iter().all(|v| v.is_finite()) && p.position_sigma_m.is_finite(), "published {p:?}");
        }
    }
}

fn heartbeat(autopilot: MavAutopilot, mavtype: MavType) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 19,
        mavtype,
        autopilot,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn attitude(time_boot_ms: u32, [roll, pitch, yaw]: [f32; 3]) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA { time_boot_ms, roll, pitch, yaw, ..Default::default() })
}

fn pressure(instance: u8, press_abs: f32) -> MavMessage {
    match instance {
        0 => MavMessage::SCALED_PRESSURE(SCALED_PRESSURE_DATA { press_abs, ..Default::default() }),
        1 => MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA { press_abs, ..Default::default() }),
        _ => MavMessage::SCALED_PRESSURE3(SCALED_PRESSURE3_DATA { press_abs, ..Default::default() }),
    }
}

fn dvl_delta(time_delta_usec: u64, position_delta: [f32; 3], confidence: f32) -> MavMessage {
    MavMessage::VISION_POSITION_DELTA(VISION_POSITION_DELTA_DATA {
        time_delta_usec,
        position_delta,
        confidence,
        ..Default::default()
    })
}

/// Values read off the fuzzer's bytes (zeros once they are used up).
struct Input<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Input<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0 }
    }

    fn is_empty(&self) -> bool {
        self.pos >= self.bytes.len()
    }

    fn u8(&mut self) -> u8 {
        let b = self.bytes.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }

    fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }

    fn u64(&mut self) -> u64 {
        u64::from(self.u32()) | (u64::from(self.u32()) << 32)
    }

    /// A float: one of the special values, raw bits, or a plausible small value.
    fn f32(&mut self) -> f32 {
        match self.u8() {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => f32::NEG_INFINITY,
            3 => f32::MAX,
            4 => f32::MIN,
            5 => 0.0,
            6 => -0.0,
            7 => f32::MIN_POSITIVE,
            8 => f32::from_bits(1), // the smallest subnormal
            9 => 1e30,
            10..=31 => f32::from_bits(self.u32()),
            b => (f32::from(b) - 144.0) / 32.0, // [-3.5, 3.4] in steps of 1/32
        }
    }

    /// See [`Input::f32`].
    fn f64(&mut self) -> f64 {
        match self.u8() {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => f64::NEG_INFINITY,
            3 => f64::MAX,
            4 => f64::MIN,
            5 => 0.0,
            6 => -0.0,
            7 => f64::MIN_POSITIVE,
            8 => f64::from_bits(1),
            9 => 1e300,
            10..=31 => f64::from_bits(self.u64()),
            b => (f64::from(b) - 144.0) / 32.0,
        }
    }

    /// The sender: the autopilot (1/1), the DVL driver (1/191), another component of system 1, or anyone.
    fn sender(&mut self) -> MavHeader {
        let (system_id, component_id) = match self.u8() % 4 {
            0 => (1, 1),
            1 => (1, 191),
            2 => (1, self.u8()),
            _ => (self.u8(), self.u8()),
        };
        MavHeader { system_id: u32::from(system_id), component_id, sequence: 0 }
    }

    /// The autopilot's time since boot: on from `prev`, back (a reboot), or anything.
    fn boot_ms(&mut self, prev: u32) -> u32 {
        match self.u8() % 4 {
            0 | 1 => prev.wrapping_add(20),
            2 => prev.wrapping_sub(u32::from(self.u16())),
            _ => self.u32(),
        }
    }

    /// The clock after a step of kind `kind` (0 ..= 7): none, a few ms, 20 ms, up to 6.5 s, 200 ms, back up to
    /// 255 ms, up to 71 minutes, or anywhere in [1 µs, 2100].
    fn advance(&mut self, t: u64, kind: u8) -> u64 {
        let t = match kind {
            0 => t,
            1 => t.saturating_add(u64::from(self.u8()) * 1000),
            2 => t.saturating_add(20_000),
            3 => t.saturating_add(u64::from(self.u16()) * 100),
            4 => t.saturating_add(200_000),
            5 => t.saturating_sub(u64::from(self.u8()) * 1000),
            6 => t.saturating_add(u64::from(self.u32())),
            _ => self.u64() % MAX_T_US,
        };
        t.clamp(1, MAX_T_US)
    }
}
