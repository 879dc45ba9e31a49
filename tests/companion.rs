//! The companion's protocol logic driven with hand-made messages and a hand-made clock (no sockets): start-up,
//! commands one at a time with retries, TIMESYNC, origin fallbacks, the estimate stream, stale stops, resets, PX4.

use hippo3d::companion::encode::{decoded_sigmas, Autopilot};
use hippo3d::companion::inputs::InputParams;
use hippo3d::companion::{
    AutopilotChoice, Companion, CompanionOptions, CompanionParams, GeoOrigin, Level, COMPONENT_ID,
};
use hippo3d::core::Params;
use mavlink::dialects::ardupilotmega::*;
use mavlink::MavHeader;

const AUTOPILOT: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
const DVL: MavHeader = MavHeader { system_id: 1, component_id: 191, sequence: 0 };

fn companion(options: CompanionOptions) -> Companion {
    Companion::new(Params::default(), InputParams::default(), CompanionParams::default(), options).unwrap()
}

fn heartbeat(autopilot: MavAutopilot) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 19,
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: 1,
        target_component: COMPONENT_ID,
    })
}

fn attitude(boot_ms: u32, yaw: f32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA { time_boot_ms: boot_ms, yaw, ..Default::default() })
}

fn dvl_delta(forward_m: f32, dt_us: u64) -> MavMessage {
    MavMessage::VISION_POSITION_DELTA(VISION_POSITION_DELTA_DATA {
        time_delta_usec: dt_us,
        position_delta: [forward_m, 0.0, 0.0],
        confidence: 100.0,
        ..Default::default()
    })
}

/// Drives a vehicle going forward at 0.5 m/s (heading north) from `t0_s` to `t1_s`: attitude at 50 Hz, DVL at
/// 5 Hz, ticks every 10 ms, an autopilot HEARTBEAT every second. Returns every message sent.
fn drive(c: &mut Companion, t0_s: f64, t1_s: f64, dvl: bool) -> Vec<(MavHeader, MavMessage)> {
    drive_timed(c, t0_s, t1_s, dvl, |_, _| {}).into_iter().map(|(_, m)| m).collect()
}

/// [`drive`], calling `each_tick` with the companion and the time (µs) after each tick's messages, and returning
/// every message sent with the time it was sent at.
fn drive_timed(
    c: &mut Companion,
    t0_s: f64,
    t1_s: f64,
    dvl: bool,
    mut each_tick: impl FnMut(&mut Companion, u64),
) -> Vec<(u64, (MavHeader, MavMessage))> {
    let mut sent = Vec::new();
    let mut k = (t0_s * 100.0).round() as u64;
    while (k as f64) / 100.0 < t1_s {
        let t_us = 1_000_000_000 + k * 10_000;
        c.tick(t_us);
        if k % 100 == 0 {
            c.on_mavlink(t_us, &AUTOPILOT, &heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA));
        }
        if k % 2 == 0 {
            c.on_mavlink(t_us, &AUTOPILOT, &attitude((k * 10) as u32, 0.0));
        }
        if dvl && k % 20 == 0 {
            c.on_mavlink(t_us, &DVL, &dvl_delta(0.1, 200_000));
        }
        each_tick(c, t_us);
        sent.extend(c.drain().messages.into_iter().map(|m| (t_us, m)));
        k += 1;
    }
    sent
}

fn estimates(sent: &[(MavHeader, MavMessage)]) -> Vec<VISION_POSITION_ESTIMATE_DATA> {
    sent.iter()
        .filter_map(|(_, m)| match m {
            MavMessage::VISION_POSITION_ESTIMATE(v) => Some(v.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn start_up_sends_heartbeats_and_one_command_at_a_time_with_retries() {
    let mut c = companion(CompanionOptions::default());
    c.tick(1_000_000);
    let first = c.drain().messages;
    let (header, message) = &first[0];
    assert_eq!((header.system_id, header.component_id), (1, COMPONENT_ID));
    match message {
        MavMessage::HEARTBEAT(h) => {
            assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
            assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
            assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
        }
        other => panic!("first message {other:?}"),
    }
    c.on_mavlink(1_100_000, &AUTOPILOT, &heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA));
    let commands = |msgs: &[(MavHeader, MavMessage)]| -> Vec<(u32, f32, u8)> {
        msgs.iter()
            .filter_map(|(_, m)| match m {
                MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                    Some((c.param1 as u32, c.param2, c.confirmation))
                }
                _ => None,
            })
            .collect()
    };
    let out = c.drain().messages;
    assert_eq!(commands(&out), vec![(30, 20_000.0, 0)], "one command in flight: ATTITUDE at 50 Hz");
    assert!(out.iter().any(|(_, m)| matches!(m, MavMessage::STATUSTEXT(_))), "\"Hippo3D started\"");
    // Acknowledged: the next goes out.
    c.on_mavlink(1_200_000, &AUTOPILOT, &ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(commands(&c.drain().messages), vec![(137, 100_000.0, 0)]);
    // Not acknowledged: resent after 1 s with confirmation 1, 2, then given up and the next sent.
    c.tick(2_300_000);
    assert_eq!(commands(&c.drain().messages), vec![(137, 100_000.0, 1)]);
    c.tick(3_400_000);
    assert_eq!(commands(&c.drain().messages), vec![(137, 100_000.0, 2)]);
    c.on_mavlink(3_450_000, &AUTOPILOT, &heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA));
    c.tick(4_500_000);
    assert_eq!(commands(&c.drain().messages), vec![(132, 100_000.0, 0)]);
    assert_eq!(c.stats.commands_unacknowledged, 1);
    assert_eq!(c.stats.intervals_accepted, 1);
}

#[test]
fn timesync_requests_are_answered_with_our_time_and_their_stamp() {
    let mut c = companion(CompanionOptions::default());
    let request = MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 123_456_789, ..Default::default() });
    c.on_mavlink(5_000_000, &AUTOPILOT, &request);
    let reply = MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 7, ts1: 1, ..Default::default() });
    c.on_mavlink(5_000_001, &AUTOPILOT, &reply); // an answer to someone else: not answered again
    let out = c.drain().messages;
    let answers: Vec<_> = out
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::TIMESYNC(t) => Some((t.tc1, t.ts1)),
            _ => None,
        })
        .collect();
    assert_eq!(answers, vec![(5_000_000_000, 123_456_789)]);
}

#[test]
fn origin_is_requested_then_set_by_command_then_by_message() {
    let origin = GeoOrigin::parse("47.5,-3.25,10").unwrap();
    let mut c = companion(CompanionOptions { origin: Some(origin), ..Default::default() });
    c.on_mavlink(1_000_000, &AUTOPILOT, &heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA));
    for _ in 0..3 {
        c.on_mavlink(1_000_000, &AUTOPILOT, &ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, MavResult::MAV_RESULT_ACCEPTED));
    }
    let out = c.drain().messages;
    let request = out.iter().find_map(|(_, m)| match m {
        MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE => Some(c.param1),
        _ => None,
    });
    assert_eq!(request, Some(49.0), "GPS_GLOBAL_ORIGIN requested first");
    c.on_mavlink(1_100_000, &AUTOPILOT, &ack(MavCmd::MAV_CMD_REQUEST_MESSAGE, MavResult::MAV_RESULT_FAILED));
    let out = c.drain().messages;
    let set = out.iter().find_map(|(_, m)| match m {
        MavMessage::COMMAND_INT(c) if c.command == MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN => Some((c.x, c.y, c.z)),
        _ => None,
    });
    assert_eq!(set, Some((475_000_000, -32_500_000, 10.0)), "then the command, in degE7 and metres");
    c.on_mavlink(1_200_000, &AUTOPILOT, &ack(MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN, MavResult::MAV_RESULT_UNSUPPORTED));
    let out = c.drain().messages;
    #[allow(deprecated)]
    let message = out.iter().find_map(|(_, m)| match m {
        MavMessage::SET_GPS_GLOBAL_ORIGIN(o) => Some((o.latitude, o.longitude, o.altitude)),
        _ => None,
    });
    assert_eq!(message, Some((475_000_000, -32_500_000, 10_000)), "then the message, altitude in mm");
    assert!(GeoOrigin::parse("95,0,0").is_err() && GeoOrigin::parse("1,2").is_err());
}

#[test]
fn estimates_flow_at_the_rate_propagated_smoothly_and_stop_when_stale() {
    let mut c = companion(CompanionOptions::default());
    let sent = drive(&mut c, 0.0, 10.0, true);
    let est = estimates(&sent);
    assert!((195..=201).contains(&est.len()), "{} estimates in 10 s at 20 Hz", est.len());
    for pair in est.windows(2) {
        assert!(pair[1].usec >= pair[0].usec + 20_000, "usec strictly increasing, ≥ 20 ms apart");
        // Propagated between the 5 Hz SLAM updates: each 50 ms step moves ~2.5 cm, no saw-tooth.
        let dx = pair[1].x - pair[0].x;
        assert!((0.0..0.05).contains(&dx), "step {dx} m");
    }
    let last = est.last().unwrap();
    assert!((last.x - 4.9).abs() < 0.2, "0.5 m/s for ~10 s: x = {}", last.x);
    assert!(last.y.abs() < 0.05 && last.yaw.abs() < 1e-3);
    let (sigma, _) = decoded_sigmas(Autopilot::ArduPilot, &last.covariance);
    assert!(sigma > 0.2 && sigma < 1.0, "σ {sigma} m");
    assert_eq!(last.reset_counter, 1, "starts at 1");
    // The DVL stops (bottom lock lost, no messages): estimates continue through the bridge (max_propagation_s,
    // 5 s at 20 Hz), propagated with the last velocity and a growing σ, then stop.
    let sent = drive(&mut c, 10.0, 17.0, false);
    let stale = estimates(&sent);
    assert!((90..=101).contains(&stale.len()), "{} estimates after the DVL stopped", stale.len());
    let (first, last_stale) = (stale.first().unwrap(), stale.last().unwrap());
    assert!(last_stale.x > first.x + 2.0, "propagated through the gap: {} → {}", first.x, last_stale.x);
    let (s0, _) = decoded_sigmas(Autopilot::ArduPilot, &first.covariance);
    let (s1, _) = decoded_sigmas(Autopilot::ArduPilot, &last_stale.covariance);
    assert!(s1 > s0 + 0.3, "σ grows through the gap: {s0} → {s1}");
    assert!(sent
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::STATUSTEXT(s) if s.severity == MavSeverity::MAV_SEVERITY_WARNING)));
    assert_eq!(c.stats.output_stops, 1);
    // It returns: sending resumes with reset_counter + 1, and the dive log's events say what filled the gap (no
    // camera here: 5 s bridged with the held velocity, the rest lost).
    let t_us = 1_000_000_000 + 1_700 * 10_000;
    c.on_mavlink(t_us, &AUTOPILOT, &attitude(17_000, 0.0));
    c.on_mavlink(t_us, &DVL, &dvl_delta(0.1, 200_000));
    let events = c.drain().events;
    let resumed = estimates(&drive(&mut c, 17.01, 18.0, true));
    assert!(resumed.len() > 15);
    assert_eq!(resumed[0].reset_counter, 2);
    let back = events.iter().find(|e| e.text.starts_with("DVL back after")).expect("the gap is announced");
    assert!(
        back.text.contains("0.0 s measured by the camera, 5.0 s bridged") && back.level == Level::Warning,
        "{back:?}"
    );
}

/// A lock loss over a seabed the camera can register: the estimates flow on past the bridge limit, moved by what
/// the camera measured of the gap (here the vehicle stops while the held velocity says 0.5 m/s), σ growing at the
/// camera's rate, and stop `max_propagation_s` after the camera's last measure.
#[test]
fn estimates_flow_through_a_gap_the_camera_measures() {
    let mut c = companion(CompanionOptions::default());
    drive(&mut c, 0.0, 10.0, true);
    // The DVL goes silent at 10 s; the camera registers an image pair every 0.5 s until 22 s: no motion.
    let sent = drive_timed(&mut c, 10.0, 28.0, false, |c, t_us| {
        let k = (t_us - 1_000_000_000) / 10_000;
        if k % 50 == 0 && k <= 2200 {
            c.on_camera_motion(t_us - 500_000, t_us, 0.0, [0.0, 0.0]);
        }
    });
    let est: Vec<(u64, VISION_POSITION_ESTIMATE_DATA)> = sent
        .iter()
        .filter_map(|(t, (_, m))| match m {
            MavMessage::VISION_POSITION_ESTIMATE(v) => Some((*t, v.clone())),
            _ => None,
        })
        .collect();
    let last_t_s = (est.last().unwrap().0 - 1_000_000_000) as f64 / 1e6;
    assert!(
        (26.5..=27.1).contains(&last_t_s),
        "the last estimate at {last_t_s} s: 5 s after the camera's last measure"
    );
    assert!(est.len() > 20 * 16, "{} estimates through the gap", est.len());
    let at = |t_s: f64| est.iter().find(|(t, _)| (*t as f64 - 1e9) / 1e6 >= t_s).map(|(_, v)| v.clone()).unwrap();
    // Held velocity for the first second of the gap, then the camera's: the vehicle stopped.
    let (x11, x21) = (at(11.5).x, at(21.0).x);
    assert!((x21 - x11).abs() < 0.3, "the camera says it stopped: x {x11} → {x21}");
    let sigma = |v: &VISION_POSITION_ESTIMATE_DATA| decoded_sigmas(Autopilot::ArduPilot, &v.covariance).0;
    let growth = (sigma(&at(21.0)) - sigma(&at(11.5))) / 9.5;
    assert!((growth - Params::default().uncertainty.camera_mps).abs() < 0.02, "σ grows {growth} m/s");
}

#[test]
fn px4_gets_variances_and_at_least_30_hz() {
    let mut c = companion(CompanionOptions::default());
    c.on_mavlink(999_000_000, &AUTOPILOT, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4));
    let sent = drive(&mut c, 0.0, 5.0, true);
    let est = estimates(&sent);
    // drive() also sends ArduPilot heartbeats from the same ids: the first autopilot heard (PX4) is kept.
    assert!((140..=151).contains(&est.len()), "{} estimates in 5 s", est.len());
    let last = est.last().unwrap();
    let (sigma_px4, _) = decoded_sigmas(Autopilot::Px4, &last.covariance);
    assert!((last.covariance[0] as f64 - sigma_px4 * sigma_px4).abs() < 1e-6, "variance on the diagonal");
    // Forced to ArduPilot whatever the heartbeat says: the cube-root encoding, 20 Hz.
    let mut c = companion(CompanionOptions { autopilot: AutopilotChoice::ArduPilot, ..Default::default() });
    c.on_mavlink(999_000_000, &AUTOPILOT, &heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4));
    let est = estimates(&drive(&mut c, 0.0, 5.0, true));
    assert!((95..=101).contains(&est.len()));
}

#[test]
fn an_autopilot_reboot_redoes_the_start_up_and_resets_the_ekf_position() {
    let mut c = companion(CompanionOptions::default());
    drive(&mut c, 0.0, 5.0, true);
    let before = c.reset_counter();
    // time_boot_ms goes back to 0.
    c.on_mavlink(1_005_000_000, &AUTOPILOT, &attitude(10, 0.0));
    assert_eq!(c.stats.autopilot_reboots, 1);
    let out = c.drain().messages;
    assert!(out.iter().any(|(_, m)| matches!(m, MavMessage::COMMAND_LONG(l) if l.param1 == 30.0)), "rates again");
    let est = estimates(&drive(&mut c, 5.0, 6.0, true));
    assert_eq!(est[0].reset_counter, before.wrapping_add(1));
}

#[test]
fn garbage_inputs_never_produce_a_non_finite_estimate() {
    let mut c = companion(CompanionOptions::default());
    drive(&mut c, 0.0, 2.0, true);
    let t = 1_002_000_000;
    let bad_attitude = MavMessage::ATTITUDE(ATTITUDE_DATA { roll: f32::NAN, ..Default::default() });
    c.on_mavlink(t, &AUTOPILOT, &bad_attitude);
    c.on_mavlink(t + 1, &DVL, &dvl_delta(f32::INFINITY, 200_000));
    c.on_mavlink(t + 2, &DVL, &dvl_delta(1e6, 200_000));
    c.on_mavlink(t + 3, &DVL, &dvl_delta(0.1, 0));
    let rejected: usize = c.fuser().rejected.values().sum();
    assert!(rejected >= 4, "{:?}", c.fuser().rejected);
    let est = estimates(&drive(&mut c, 2.0, 4.0, true));
    assert!(!est.is_empty());
    for e in est {
        let fields = [e.x, e.y, e.z, e.roll, e.pitch, e.yaw];
        assert!(fields.iter().chain(e.covariance.iter()).all(|v| v.is_finite()));
    }
}
