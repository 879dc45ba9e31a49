//! Malformed MAVLink frames, as a noisy link or a broken driver sends them (`vehicle --malformed-burst T:N`): real
//! messages whose checksum no longer matches (carrying values that would be absurd if they were believed: a NaN
//! attitude, a kilometre-long DVL delta, a 10 km depth), a message id nobody knows, frames cut short, MAVLink 1
//! frames with a bad checksum, and bytes that start no frame. The same seed gives the same bytes.

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, ATTITUDE_DATA, HEARTBEAT_DATA, SCALED_PRESSURE2_DATA,
    VISION_POSITION_DELTA_DATA,
};
use mavlink::MavHeader;
use rand::Rng;

use crate::sensors::{stream_rng, AUTOPILOT_COMPONENT, DVL_COMPONENT, MALFORMED_STREAM, SYSTEM_ID};

/// The kinds of malformed frame, taken in turn.
const KINDS: usize = 7;

fn header(component: u8, sequence: u8) -> MavHeader {
    MavHeader { system_id: SYSTEM_ID.into(), component_id: component, sequence }
}

fn v2(component: u8, sequence: u8, message: &MavMessage) -> Vec<u8> {
    let mut frame = Vec::with_capacity(64);
    // Writing into a Vec cannot fail.
    let _ = mavlink::write_v2_msg(&mut frame, header(component, sequence), message);
    frame
}

/// `n` malformed frames (each its own byte string), deterministic from `seed`; `time_boot_ms` makes the corrupted
/// messages look current.
pub fn burst(seed: u64, n: usize, time_boot_ms: u32) -> Vec<Vec<u8>> {
    let mut rng = stream_rng(seed, MALFORMED_STREAM);
    (0..n)
        .map(|k| {
            let sequence = k as u8;
            let mut frame = match k % KINDS {
                // ATTITUDE with a NaN roll, its checksum's last byte hit by a bit error.
                0 => {
                    let message = MavMessage::ATTITUDE(ATTITUDE_DATA {
                        time_boot_ms,
                        roll: f32::NAN,
                        pitch: 0.1,
                        yaw: 3.0,
                        ..Default::default()
                    });
                    let mut f = v2(AUTOPILOT_COMPONENT, sequence, &message);
                    let last = f.len() - 1;
                    f[last] ^= 1 << rng.gen_range(0..8);
                    f
                }
                // A DVL delta of a kilometre, a payload bit flipped.
                1 => {
                    let message = MavMessage::VISION_POSITION_DELTA(VISION_POSITION_DELTA_DATA {
                        time_usec: 0,
                        time_delta_usec: 200_000,
                        angle_delta: [0.0; 3],
                        position_delta: [1000.0, -1000.0, 50.0],
                        confidence: 100.0,
                    });
                    let mut f = v2(DVL_COMPONENT, sequence, &message);
                    let payload_len = f[1] as usize;
                    f[10 + rng.gen_range(0..payload_len)] ^= 1 << rng.gen_range(0..8);
                    f
                }
                // A depth of 10 km, checksum zeroed.
                2 => {
                    let message = MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA {
                        time_boot_ms,
                        press_abs: 1.0e6,
                        ..Default::default()
                    });
                    let mut f = v2(AUTOPILOT_COMPONENT, sequence, &message);
                    let len = f.len();
                    if f[len - 2..] == [0, 0] {
                        f[len - 1] = 1;
                    } else {
                        f[len - 2..].copy_from_slice(&[0, 0]);
                    }
                    f
                }
                // A MAVLink 2 frame of a message id nobody knows, random payload and checksum.
                3 => {
                    let len: u8 = rng.gen_range(4..40);
                    let mut f = vec![0xFD, len, 0, 0, sequence, SYSTEM_ID, AUTOPILOT_COMPONENT, 0xF0, 0xFF, 0xFF];
                    f.extend((0..len as usize + 2).map(|_| rng.gen::<u8>()));
                    f
                }
                // A HEARTBEAT cut short: its header promises bytes that are the next frames' (resynchronising after
                // it must find them).
                4 => {
                    let message = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                        custom_mode: 19,
                        mavtype: MavType::MAV_TYPE_SUBMARINE,
                        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        system_status: MavState::MAV_STATE_ACTIVE,
                        mavlink_version: 3,
                    });
                    let mut f = v2(AUTOPILOT_COMPONENT, sequence, &message);
                    f.truncate(f.len() / 2);
                    f
                }
                // A MAVLink 1 ATTITUDE with a bad checksum.
                5 => {
                    let message = MavMessage::ATTITUDE(ATTITUDE_DATA { time_boot_ms, yaw: 1.0, ..Default::default() });
                    let mut f = Vec::with_capacity(40);
                    let _ = mavlink::write_v1_msg(&mut f, header(AUTOPILOT_COMPONENT, sequence), &message);
                    let last = f.len() - 1;
                    f[last] = f[last].wrapping_add(1);
                    f
                }
                // Line noise: bytes that start no frame.
                _ => {
                    let len = rng.gen_range(5..40);
                    (0..len).map(|_| rng.gen_range(0..0xFD)).collect()
                }
            };
            frame.shrink_to_fit();
            frame
        })
        .collect()
}

/// The frames joined into writes of at most `max_bytes` each (a frame is never split).
pub fn writes(frames: &[Vec<u8>], max_bytes: usize) -> Vec<Vec<u8>> {
    let mut out: Vec<Vec<u8>> = Vec::new();
    for frame in frames {
        match out.last_mut() {
            Some(w) if w.len() + frame.len() <= max_bytes => w.extend_from_slice(frame),
            _ => out.push(frame.clone()),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavlinkReader;

    #[test]
    fn no_frame_of_a_burst_decodes_and_the_same_seed_gives_the_same_bytes() {
        let frames = burst(7, 70, 12_345);
        assert_eq!(frames.len(), 70);
        assert_eq!(frames, burst(7, 70, 12_345));
        assert_ne!(frames, burst(8, 70, 12_345));
        for (k, f) in frames.iter().enumerate() {
            let parsed = MavlinkReader::new(&f[..]).read_any_message::<MavMessage>();
            assert!(parsed.is_err(), "frame {k} ({:?}) decodes", f);
        }
        let joined = writes(&frames, 200);
        assert!(joined.iter().all(|w| w.len() <= 200));
        assert_eq!(joined.concat(), frames.concat());
    }
}
