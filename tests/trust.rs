//! Trust on the link, driven with hand-made messages (no sockets): attitude, depth and COMMAND_ACK only from the
//! autopilot's own component, DVL deltas only from the vehicle's system (and the configured components), everything
//! ignored counted by source; the depth sensor found on whichever SCALED_PRESSURE instance behaves like water; and
//! the streams needed for navigation named when they are missing.

use hippo3d::companion::inputs::{DepthSource, InputParams};
use hippo3d::companion::{Companion, CompanionOptions, CompanionParams, Level};
use hippo3d::core::Params;
use mavlink::dialects::ardupilotmega::*;
use mavlink::MavHeader;

const AUTOPILOT: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
const DVL: MavHeader = MavHeader { system_id: 1, component_id: 191, sequence: 0 };
const GIMBAL: MavHeader = MavHeader { system_id: 1, component_id: 154, sequence: 0 };
const GCS: MavHeader = MavHeader { system_id: 255, component_id: 190, sequence: 0 };

fn companion_with(inputs: InputParams, params: CompanionParams) -> Companion {
    Companion::new(Params::default(), inputs, params, CompanionOptions::default()).unwrap()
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

fn pressure(instance: u8, hpa: f32) -> MavMessage {
    match instance {
        0 => MavMessage::SCALED_PRESSURE(SCALED_PRESSURE_DATA { press_abs: hpa, ..Default::default() }),
        1 => MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA { press_abs: hpa, ..Default::default() }),
        _ => MavMessage::SCALED_PRESSURE3(SCALED_PRESSURE3_DATA { press_abs: hpa, ..Default::default() }),
    }
}

/// A vehicle going forward at 0.5 m/s, north, for `seconds`: autopilot HEARTBEAT at 1 Hz, attitude at 50 Hz, DVL
/// at 5 Hz, ticks every 10 ms. `extra(k, t_us, companion)` adds messages at each 10 ms step `k`. Returns every
/// message sent.
fn drive(
    c: &mut Companion,
    seconds: f64,
    dvl: bool,
    mut extra: impl FnMut(u64, u64, &mut Companion),
) -> Vec<(MavHeader, MavMessage)> {
    let mut sent = Vec::new();
    for k in 0..(seconds * 100.0).round() as u64 {
        let t_us = 1_000_000_000 + k * 10_000;
        c.tick(t_us);
        if k % 100 == 0 {
            let hb = heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, MavType::MAV_TYPE_SUBMARINE);
            c.on_mavlink(t_us, &AUTOPILOT, &hb);
        }
        if k % 2 == 0 {
            c.on_mavlink(t_us, &AUTOPILOT, &attitude((k * 10) as u32, 0.0));
        }
        if dvl && k % 20 == 0 {
            c.on_mavlink(t_us, &DVL, &dvl_delta(0.1, 200_000));
        }
        extra(k, t_us, c);
        sent.extend(c.drain().messages);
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
fn attitude_and_depth_from_anyone_but_the_autopilot_change_nothing() {
    let defaults = || companion_with(InputParams::default(), CompanionParams::default());
    let mut clean = defaults();
    let clean_sent = drive(&mut clean, 20.0, true, |_, _, _| {});
    let mut spoofed = defaults();
    let spoofed_sent = drive(&mut spoofed, 20.0, true, |k, t_us, c| {
        // A gimbal of the same vehicle and a GCS send attitude rotated by 90° at 50 Hz, a depth of 30 m, a PX4-like
        // heartbeat from the gimbal, and acknowledgements of commands nobody asked them.
        if k % 2 == 1 {
            c.on_mavlink(t_us, &GIMBAL, &attitude((k * 10) as u32, std::f32::consts::FRAC_PI_2));
            c.on_mavlink(t_us, &GCS, &attitude((k * 10) as u32, -std::f32::consts::FRAC_PI_2));
        }
        if k % 10 == 5 {
            c.on_mavlink(t_us, &GIMBAL, &pressure(1, 4000.0));
            let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                result: MavResult::MAV_RESULT_DENIED,
                ..Default::default()
            });
            c.on_mavlink(t_us, &GCS, &ack);
        }
        if k % 100 == 50 {
            let hb = heartbeat(MavAutopilot::MAV_AUTOPILOT_PX4, MavType::MAV_TYPE_SUBMARINE);
            c.on_mavlink(t_us, &GIMBAL, &hb);
        }
    });
    let (a, b) = (estimates(&clean_sent), estimates(&spoofed_sent));
    assert!(a.len() > 300, "{} estimates", a.len());
    assert_eq!(a, b, "the spoofer changed the estimates");
    let ignored = &spoofed.stats.ignored;
    assert_eq!(ignored.get("ATTITUDE from 1/154"), Some(&1000), "{ignored:?}");
    assert_eq!(ignored.get("ATTITUDE from 255/190"), Some(&1000), "{ignored:?}");
    assert_eq!(ignored.get("SCALED_PRESSURE2 from 1/154"), Some(&200), "{ignored:?}");
    assert_eq!(ignored.get("COMMAND_ACK from 255/190"), Some(&200), "{ignored:?}");
    assert_eq!(spoofed.stats.intervals_refused, 0);
    assert_eq!(spoofed.autopilot_id(), Some((1, 1)), "the first autopilot stays the one");
    assert!(clean.stats.ignored.is_empty(), "{:?}", clean.stats.ignored);
}

#[test]
fn dvl_deltas_come_from_the_vehicle_and_from_the_configured_components() {
    // Another system's DVL is ignored by default …
    let mut c = companion_with(InputParams::default(), CompanionParams::default());
    let other = MavHeader { system_id: 2, component_id: 191, sequence: 0 };
    drive(&mut c, 5.0, false, |k, t_us, c| {
        if k % 20 == 0 {
            c.on_mavlink(t_us, &other, &dvl_delta(0.1, 200_000));
        }
    });
    assert_eq!(c.stats.steps, 0);
    assert_eq!(c.stats.ignored.get("VISION_POSITION_DELTA from 2/191"), Some(&25));
    // … and with `dvl_components = [197]`, so is the vehicle's own component 191.
    let params = CompanionParams { dvl_components: vec![197], ..Default::default() };
    let mut c = companion_with(InputParams::default(), params);
    drive(&mut c, 5.0, true, |_, _, _| {});
    assert_eq!(c.stats.steps, 0);
    assert_eq!(c.stats.ignored.get("VISION_POSITION_DELTA from 1/191"), Some(&25));
    let params = CompanionParams { dvl_components: vec![191], ..Default::default() };
    let mut c = companion_with(InputParams::default(), params);
    drive(&mut c, 5.0, true, |_, _, _| {});
    assert!(c.stats.steps >= 24, "{} steps", c.stats.steps);
}

/// Water pressure going from the surface to 1295 hPa (about 2.8 m) on one instance, the hull's barometer flat at
/// 1002 hPa on another.
fn descend(water_instance: u8, hull_instance: u8) -> impl FnMut(u64, u64, &mut Companion) {
    move |k, t_us, c| {
        if k % 10 == 3 {
            let water = 1013.25 + (k as f32 / 2000.0).min(1.0) * 282.0;
            c.on_mavlink(t_us, &AUTOPILOT, &pressure(water_instance, water));
            c.on_mavlink(t_us, &AUTOPILOT, &pressure(hull_instance, 1002.0 + (k % 7) as f32 * 0.1));
        }
    }
}

fn last_depth(sent: &[(MavHeader, MavMessage)]) -> f32 {
    estimates(sent).last().expect("estimates").z
}

#[test]
fn auto_depth_finds_the_water_sensor_on_any_instance() {
    for (water, hull, name) in [(0u8, 1u8, "scaled_pressure"), (1, 0, "scaled_pressure2"), (2, 1, "scaled_pressure3")] {
        let mut c = companion_with(InputParams::default(), CompanionParams::default());
        let sent = drive(&mut c, 30.0, true, descend(water, hull));
        assert_eq!(c.stats.depth_source.as_deref(), Some(name));
        let z = last_depth(&sent);
        assert!((z - 2.8).abs() < 0.1, "{name}: depth {z} m");
    }
    // The choice is told once, and the rate of the chosen instance is requested.
    let mut c = companion_with(InputParams::default(), CompanionParams::default());
    let mut told = Vec::new();
    let mut requested = Vec::new();
    let mut extra = descend(0, 1);
    for k in 0..3000u64 {
        let t_us = 1_000_000_000 + k * 10_000;
        c.tick(t_us);
        if k % 100 == 0 {
            let hb = heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, MavType::MAV_TYPE_SUBMARINE);
            c.on_mavlink(t_us, &AUTOPILOT, &hb);
        }
        extra(k, t_us, &mut c);
        let drained = c.drain();
        told.extend(drained.events.into_iter().filter(|e| e.text.starts_with("depth from")).map(|e| e.text));
        for (_, m) in drained.messages {
            if let MavMessage::COMMAND_LONG(cmd) = m {
                if cmd.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                    requested.push(cmd.param1 as u32);
                    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: cmd.command,
                        result: MavResult::MAV_RESULT_ACCEPTED,
                        ..Default::default()
                    });
                    c.on_mavlink(t_us, &AUTOPILOT, &ack);
                }
            }
        }
    }
    assert_eq!(told.len(), 1, "{told:?}");
    assert!(told[0].contains("SCALED_PRESSURE ") && told[0].contains("hPa"), "{told:?}");
    assert!(requested.contains(&29), "SCALED_PRESSURE's rate requested: {requested:?}");
}

#[test]
fn a_fixed_depth_source_is_used_even_when_it_does_not_vary() {
    let inputs = InputParams { depth_source: DepthSource::ScaledPressure2, ..Default::default() };
    let mut c = companion_with(inputs, CompanionParams::default());
    let sent = drive(&mut c, 30.0, true, descend(0, 1));
    assert_eq!(c.stats.depth_source.as_deref(), Some("scaled_pressure2"));
    assert!(last_depth(&sent).abs() < 0.2, "the hull's barometer reads about the surface");
}

#[test]
fn a_dive_starting_deep_is_recognised_at_once() {
    // A log that starts mid-dive: the water sensor already reads 9 m (and the vehicle goes down by 0.3 m), the hull
    // 1002 hPa. The map's frame starts at the first pose, so the estimate's z is the change of depth.
    let mut c = companion_with(InputParams::default(), CompanionParams::default());
    let sent = drive(&mut c, 5.0, true, |k, t_us, c| {
        if k % 10 == 3 {
            c.on_mavlink(t_us, &AUTOPILOT, &pressure(1, 1002.0));
            c.on_mavlink(t_us, &AUTOPILOT, &pressure(0, 1013.25 + 904.7 + (k as f32 / 500.0) * 30.2));
        }
    });
    assert_eq!(c.stats.depth_source.as_deref(), Some("scaled_pressure"));
    let z = last_depth(&sent);
    assert!((z - 0.3).abs() < 0.05, "depth change {z} m");
}

#[test]
fn missing_streams_are_named_plainly() {
    let mut c = companion_with(InputParams::default(), CompanionParams::default());
    let mut warnings = Vec::new();
    for k in 0..1500u64 {
        let t_us = 1_000_000_000 + k * 10_000;
        c.tick(t_us);
        if k % 100 == 0 {
            let hb = heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, MavType::MAV_TYPE_SUBMARINE);
            c.on_mavlink(t_us, &AUTOPILOT, &hb);
        }
        if k % 2 == 0 {
            c.on_mavlink(t_us, &AUTOPILOT, &attitude((k * 10) as u32, 0.0));
        }
        let drained = c.drain();
        warnings.extend(drained.events.into_iter().filter(|e| e.level == Level::Warning).map(|e| e.text));
    }
    let missing = c.missing_inputs();
    assert_eq!(missing.len(), 2, "{missing:?}");
    assert!(missing.iter().any(|m| m.contains("no DVL velocity (VISION_POSITION_DELTA)")), "{missing:?}");
    assert!(missing.iter().any(|m| m.contains("no depth sensor found")), "{missing:?}");
    let said = warnings.iter().filter(|w| w.starts_with("no depth") || w.starts_with("no DVL")).count();
    assert_eq!(said, 2, "said once each: {warnings:?}");
    assert_eq!(c.stats.missing_inputs, missing);
    // Without any autopilot, that is what is said.
    let mut c = companion_with(InputParams::default(), CompanionParams::default());
    c.tick(1_000_000);
    assert!(c.missing_inputs()[0].contains("no autopilot HEARTBEAT"));
}
