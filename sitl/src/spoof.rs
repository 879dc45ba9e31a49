//! `hippo3d-sitl spoof`: a second sender on the vehicle's UDP link, sending what a misconfigured driver or an
//! attacker would, to check that the companion believes only the autopilot. It sends, each on its own clock from its
//! start:
//!
//! - ATTITUDE turned by 90° in yaw, at `rate_hz`, from another component of the vehicle's system (1/2) and from a
//!   ground station (255/190), with a time_boot_ms like the autopilot's;
//! - a HEARTBEAT from 1/2 claiming to be a PX4 autopilot (an armed submarine), 1 Hz;
//! - SCALED_PRESSURE2 from 1/2 with an absurd depth (about 40 m, below any seabed of the scenarios, yet varying like
//!   water), 10 Hz;
//! - VISION_POSITION_DELTA from 255/190 (another system's DVL: 2 m/s to starboard), 5 Hz;
//! - COMMAND_ACK refusing MAV_CMD_SET_MESSAGE_INTERVAL to the companion (1/197), from 1/2 and from 255/190, 1 Hz.
//!
//! With a scenario, the attitude is the scenario's truth at the same time since start (the vehicle's, if both
//! started together) turned by 90°; without one, level and heading east (90°). Nothing is random: the same options
//! send the same messages.

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType, ATTITUDE_DATA, COMMAND_ACK_DATA,
    HEARTBEAT_DATA, SCALED_PRESSURE2_DATA, VISION_POSITION_DELTA_DATA,
};
use mavlink::{MavHeader, Message};
use serde::Serialize;

use crate::live::Link;
use crate::scenario::Scenario;
use crate::sensors::{GCS_COMPONENT, GCS_SYSTEM_ID, SYSTEM_ID};
use crate::vehicle::{self, wrap_pi, TruthSample};

/// The component the spoofer impersonates on the vehicle's system (MAV_COMP_ID_AUTOPILOT1 + 1).
pub const SPOOF_COMPONENT: u8 = 2;
/// The companion's component id (the spoofer's COMMAND_ACKs go to it).
const COMPANION_COMPONENT: u8 = 197;

/// How to spoof.
#[derive(Debug, Clone)]
pub struct Options {
    /// Stop after this many seconds.
    pub duration_s: f64,
    /// Rate of the spoofed ATTITUDE, hertz (per sender).
    pub rate_hz: f64,
    /// The scenario whose truth the spoofed attitude turns (see the module's documentation).
    pub scenario: Option<Scenario>,
}

/// What was sent, printed as JSON at the end.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Report {
    /// Seconds the spoofer ran.
    pub duration_s: f64,
    /// Messages sent.
    pub messages_sent: usize,
    /// Of those, by message and source, as the companion names them (`ATTITUDE from 1/2`).
    pub sent: BTreeMap<String, usize>,
    /// Sends that failed (no one listening yet).
    pub send_errors: usize,
}

/// One message stream on its own clock.
struct Clock {
    period_s: f64,
    next_s: f64,
}

impl Clock {
    fn new(hz: f64) -> Self {
        Self { period_s: 1.0 / hz, next_s: 0.0 }
    }

    /// The times due up to `t_s`.
    fn due(&mut self, t_s: f64) -> Vec<f64> {
        let mut out = Vec::new();
        while self.next_s <= t_s {
            out.push(self.next_s);
            self.next_s += self.period_s;
        }
        out
    }
}

/// The messages due at time `t_s` since start from each clock, with their sender.
struct Spoofer {
    truth: Vec<TruthSample>,
    truth_rate_hz: f64,
    boot_offset_s: f64,
    attitude: Clock,
    heartbeat: Clock,
    pressure: Clock,
    dvl: Clock,
    ack: Clock,
}

impl Spoofer {
    fn new(options: &Options) -> Self {
        let (truth, truth_rate_hz, boot_offset_s) = match &options.scenario {
            Some(s) => (vehicle::fly(s), s.vehicle.truth_rate_hz, s.vehicle.boot_offset_s),
            None => (Vec::new(), 50.0, 30.0),
        };
        Self {
            truth,
            truth_rate_hz,
            boot_offset_s,
            attitude: Clock::new(options.rate_hz),
            heartbeat: Clock::new(1.0),
            pressure: Clock::new(10.0),
            dvl: Clock::new(5.0),
            ack: Clock::new(1.0),
        }
    }

    /// Roll, pitch and yaw of the truth at `t_s` (level, north, without a scenario).
    fn euler(&self, t_s: f64) -> (f64, f64, f64) {
        if self.truth.is_empty() {
            return (0.0, 0.0, 0.0);
        }
        let i = ((t_s * self.truth_rate_hz).round() as usize).min(self.truth.len() - 1);
        self.truth[i].euler()
    }

    fn due(&mut self, t_s: f64) -> Vec<((u8, u8), MavMessage)> {
        let mut out = Vec::new();
        let gimbal = (SYSTEM_ID, SPOOF_COMPONENT);
        let gcs = (GCS_SYSTEM_ID, GCS_COMPONENT);
        let boot_ms = |t: f64| ((self.boot_offset_s + t) * 1000.0).round() as u32;
        for _ in self.heartbeat.due(t_s) {
            out.push((
                gimbal,
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_SUBMARINE,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                    base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }),
            ));
        }
        for t in self.attitude.due(t_s) {
            let (roll, pitch, yaw) = self.euler(t);
            let turned = wrap_pi(yaw + std::f64::consts::FRAC_PI_2);
            for from in [gimbal, gcs] {
                out.push((
                    from,
                    MavMessage::ATTITUDE(ATTITUDE_DATA {
                        time_boot_ms: boot_ms(t),
                        roll: roll as f32,
                        pitch: pitch as f32,
                        yaw: turned as f32,
                        ..Default::default()
                    }),
                ));
            }
        }
        for t in self.pressure.due(t_s) {
            // About 40 m deep (1013 hPa at the surface, ~100 hPa a metre), swaying by half a metre.
            let press_abs = 1013.25 + 100.5 * (40.0 + 0.5 * (0.5 * t).sin());
            out.push((
                gimbal,
                MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA {
                    time_boot_ms: boot_ms(t),
                    press_abs: press_abs as f32,
                    press_diff: 0.0,
                    temperature: 1200,
                    temperature_press_diff: 0,
                }),
            ));
        }
        for _ in self.dvl.due(t_s) {
            out.push((
                gcs,
                MavMessage::VISION_POSITION_DELTA(VISION_POSITION_DELTA_DATA {
                    time_usec: 0,
                    time_delta_usec: 200_000,
                    angle_delta: [0.0; 3],
                    position_delta: [0.0, 0.4, 0.0],
                    confidence: 100.0,
                }),
            ));
        }
        for _ in self.ack.due(t_s) {
            for from in [gimbal, gcs] {
                out.push((
                    from,
                    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                        result: MavResult::MAV_RESULT_DENIED,
                        progress: 0,
                        result_param2: 0,
                        target_system: SYSTEM_ID,
                        target_component: COMPANION_COMPONENT,
                    }),
                ));
            }
        }
        out
    }
}

/// Spoofs on `link` (`udpout:HOST:PORT`: the companion's UDP port) until the duration ends; returns what was sent.
pub fn run(link: &Link, options: &Options) -> Result<Report> {
    let Link::UdpOut(addr) = link else {
        bail!("spoof sends on UDP: give --link udpout:HOST:PORT (the port the companion listens on)");
    };
    if !(options.rate_hz.is_finite() && options.rate_hz > 0.0 && options.rate_hz <= 1000.0) {
        bail!("--rate-hz {}: must be in (0, 1000]", options.rate_hz);
    }
    if !(options.duration_s.is_finite() && options.duration_s >= 0.0) {
        bail!("--duration {}: must be a number of seconds", options.duration_s);
    }
    let peer: SocketAddr = addr.parse().with_context(|| format!("UDP address {addr}"))?;
    let local = match peer {
        SocketAddr::V4(a) if a.ip().is_loopback() => "127.0.0.1:0",
        SocketAddr::V4(_) => "0.0.0.0:0",
        SocketAddr::V6(_) => "[::]:0",
    };
    let socket = UdpSocket::bind(local).context("binding an ephemeral UDP port")?;
    let mut spoofer = Spoofer::new(options);
    let mut report = Report::default();
    let mut sequence: BTreeMap<(u8, u8), u8> = BTreeMap::new();
    let started = Instant::now();
    loop {
        let t = started.elapsed().as_secs_f64();
        if t > options.duration_s {
            break;
        }
        for ((system, component), message) in spoofer.due(t) {
            let seq = sequence.entry((system, component)).or_default();
            let header = MavHeader { system_id: system.into(), component_id: component, sequence: *seq };
            *seq = seq.wrapping_add(1);
            let mut frame = Vec::with_capacity(64);
            if mavlink::write_v2_msg(&mut frame, header, &message).is_err() {
                continue;
            }
            if socket.send_to(&frame, peer).is_err() {
                report.send_errors += 1;
            }
            report.messages_sent += 1;
            *report.sent.entry(format!("{} from {system}/{component}", message.message_name())).or_default() += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    report.duration_s = started.elapsed().as_secs_f64();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spoofer_sends_the_same_messages_at_its_rates() {
        let options = Options { duration_s: 2.0, rate_hz: 50.0, scenario: None };
        let mut a = Spoofer::new(&options);
        let sent = a.due(1.999);
        let count =
            |name: &str, from: (u8, u8)| sent.iter().filter(|(f, m)| *f == from && m.message_name() == name).count();
        assert_eq!(count("ATTITUDE", (1, 2)), 100);
        assert_eq!(count("ATTITUDE", (255, 190)), 100);
        assert_eq!(count("HEARTBEAT", (1, 2)), 2);
        assert_eq!(count("SCALED_PRESSURE2", (1, 2)), 20);
        assert_eq!(count("VISION_POSITION_DELTA", (255, 190)), 10);
        assert_eq!(count("COMMAND_ACK", (255, 190)), 2);
        let yaw = sent.iter().find_map(|(_, m)| match m {
            MavMessage::ATTITUDE(a) => Some(a.yaw),
            _ => None,
        });
        assert!((yaw.unwrap() - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        let mut b = Spoofer::new(&options);
        assert_eq!(b.due(1.999), sent, "deterministic");
    }
}
