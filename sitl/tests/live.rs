//! The live vehicle over loopback (ephemeral ports, bounded in time): handshake, rates, commands, estimates, faults.

use std::io::{Read, Write};
use std::net::{TcpStream, UdpSocket};
use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use hippo3d_sitl::live::{self, Faults, Link, Report};
use hippo3d_sitl::scenario::Scenario;
use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavState, MavType, COMMAND_INT_DATA,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, TIMESYNC_DATA, VISION_POSITION_ESTIMATE_DATA,
};
use mavlink::{MavHeader, MavlinkReader};

fn scenario() -> Scenario {
    Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/short.toml")).unwrap()
}

/// A companion's side of the link: UDP or TCP.
enum Peer {
    Udp(UdpSocket, std::net::SocketAddr),
    Tcp(TcpStream),
}

impl Peer {
    fn send(&mut self, seq: &mut u8, message: &MavMessage) {
        let header = MavHeader { system_id: 1, component_id: 197, sequence: *seq };
        *seq = seq.wrapping_add(1);
        let mut frame = Vec::new();
        mavlink::write_v2_msg(&mut frame, header, message).unwrap();
        match self {
            Peer::Udp(s, to) => {
                s.send_to(&frame, *to).unwrap();
            }
            Peer::Tcp(s) => s.write_all(&frame).unwrap(),
        }
    }

    fn receive(&mut self, buf: &mut Vec<u8>) -> Vec<(MavHeader, MavMessage)> {
        let mut chunk = [0u8; 8192];
        loop {
            let n = match self {
                Peer::Udp(s, _) => s.recv(&mut chunk).unwrap_or(0),
                Peer::Tcp(s) => s.read(&mut chunk).unwrap_or(0),
            };
            if n == 0 {
                break;
            }
            buf.extend_from_slice(&chunk[..n]);
        }
        let mut out = Vec::new();
        let mut at = 0;
        while at + 3 <= buf.len() {
            if buf[at] != 0xFD {
                at += 1;
                continue;
            }
            let len = 12 + buf[at + 1] as usize;
            if at + len > buf.len() {
                break;
            }
            match MavlinkReader::new(&buf[at..at + len]).read_any_message::<MavMessage>() {
                Ok(m) => {
                    out.push(m);
                    at += len;
                }
                Err(_) => at += 1,
            }
        }
        buf.drain(..at);
        out
    }
}

fn command_long(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    })
}

fn set_origin() -> MavMessage {
    MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        x: 473_977_420,
        y: 85_455_940,
        z: 0.0,
        command: MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        current: 0,
        autocontinue: 0,
    })
}

struct Seen {
    attitude_after_rate_change: usize,
    acks: Vec<(MavCmd, MavResult)>,
    timesync_replies: usize,
    heartbeat_from_autopilot: bool,
    malformed_survived: bool,
}

/// Drives a companion for `seconds`: heartbeat, ATTITUDE at 10 Hz, TIMESYNC, origin twice, estimates at 20 Hz.
fn companion(mut peer: Peer, seconds: f64) -> Seen {
    let mut seq = 0;
    let mut buf = Vec::new();
    let started = Instant::now();
    let mut seen = Seen {
        attitude_after_rate_change: 0,
        acks: Vec::new(),
        timesync_replies: 0,
        heartbeat_from_autopilot: false,
        malformed_survived: false,
    };
    let mut rate_set_at: Option<f64> = None;
    let mut next_estimate = 0.0;
    let mut sent_origin = 0;
    while started.elapsed().as_secs_f64() < seconds {
        let now = started.elapsed().as_secs_f64();
        if rate_set_at.is_none() && now > 0.2 {
            peer.send(
                &mut seq,
                &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    base_mode: MavModeFlag::empty(),
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }),
            );
            peer.send(&mut seq, &command_long(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 100_000.0));
            peer.send(
                &mut seq,
                &MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1: 12345, target_system: 1, target_component: 1 }),
            );
            rate_set_at = Some(now);
        }
        if sent_origin < 2 && now > 0.5 + sent_origin as f64 * 0.3 {
            peer.send(&mut seq, &set_origin());
            sent_origin += 1;
        }
        if now >= next_estimate && now > 0.5 {
            peer.send(
                &mut seq,
                &MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
                    usec: (now * 1e6) as u64 + 1,
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    roll: 0.0,
                    pitch: 0.0,
                    yaw: 0.0,
                    covariance: [0.0; 21],
                    reset_counter: if now > 1.5 { 2 } else { 1 },
                }),
            );
            next_estimate = now + 0.05;
        }
        for (header, m) in peer.receive(&mut buf) {
            match m {
                MavMessage::COMMAND_ACK(a) => seen.acks.push((a.command, a.result)),
                MavMessage::TIMESYNC(t) if t.ts1 == 12345 && t.tc1 != 0 => seen.timesync_replies += 1,
                MavMessage::HEARTBEAT(h) if header.component_id == 1 => {
                    seen.heartbeat_from_autopilot = h.mavtype == MavType::MAV_TYPE_SUBMARINE;
                    seen.malformed_survived = now > 1.2;
                }
                MavMessage::ATTITUDE(_) if rate_set_at.is_some_and(|t| now > t + 0.5) => {
                    seen.attitude_after_rate_change += 1
                }
                _ => {}
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    seen
}

fn start_vehicle(link: &str, seconds: f64, faults: Faults) -> (String, std::thread::JoinHandle<Report>) {
    let (tx, rx) = mpsc::channel();
    let link = Link::parse(link).unwrap();
    let handle = std::thread::spawn(move || {
        let options = live::Options { duration_s: Some(seconds), faults, ..live::Options::default() };
        live::run(&scenario(), &link, &options, |addr| tx.send(addr.to_string()).unwrap()).unwrap()
    });
    (rx.recv_timeout(Duration::from_secs(10)).unwrap(), handle)
}

fn check(seen: &Seen, report: &Report, attitude_window_s: f64) {
    assert!(seen.heartbeat_from_autopilot, "the vehicle's HEARTBEAT says submarine");
    assert!(seen.acks.contains(&(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, MavResult::MAV_RESULT_ACCEPTED)));
    let origin: Vec<_> =
        seen.acks.iter().filter(|a| a.0 == MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN).map(|a| a.1).collect();
    assert_eq!(origin, vec![MavResult::MAV_RESULT_ACCEPTED, MavResult::MAV_RESULT_DENIED], "origin once per boot");
    assert_eq!(seen.timesync_replies, 1);
    let rate = seen.attitude_after_rate_change as f64 / attitude_window_s;
    assert!((rate - 10.0).abs() < 2.5, "ATTITUDE at {rate:.1} Hz after asking for 10 Hz");
    assert!(report.estimates > 30, "{} estimates", report.estimates);
    assert!((report.estimate_rate_hz - 20.0).abs() < 4.0, "estimates at {:.1} Hz", report.estimate_rate_hz);
    assert_eq!(report.estimate_senders, vec![(1, 197)]);
    assert_eq!(report.heartbeat_senders, vec![(1, 197)]);
    assert_eq!(report.reset_counter_changes, 1);
    assert_eq!(report.non_finite_estimates, 0);
    assert_eq!(report.non_increasing_usec, 0);
    assert!(report.rms_error_m.is_finite() && report.rms_error_m < 2.0, "rms {}", report.rms_error_m);
    assert_eq!(report.intervals_set, vec![(30, 100_000.0)]);
}

#[test]
fn handshake_rates_commands_and_estimates_over_udp() {
    let (addr, vehicle) = start_vehicle("udpin:127.0.0.1:0", 3.0, Faults::default());
    let port = addr.rsplit(':').next().unwrap().to_string();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.set_nonblocking(true).unwrap();
    let seen = companion(Peer::Udp(socket, format!("127.0.0.1:{port}").parse().unwrap()), 2.8);
    let report = vehicle.join().unwrap();
    check(&seen, &report, 2.8 - 0.2 - 0.5);
}

#[test]
fn handshake_rates_commands_and_estimates_over_tcp_with_malformed_frames() {
    let faults = Faults { malformed_every: Some(0.5), ..Faults::default() };
    let (addr, vehicle) = start_vehicle("tcpin:127.0.0.1:0", 3.0, faults);
    let port = addr.rsplit(':').next().unwrap().to_string();
    let stream = TcpStream::connect(format!("127.0.0.1:{port}")).unwrap();
    stream.set_nonblocking(true).unwrap();
    let seen = companion(Peer::Tcp(stream), 2.8);
    let report = vehicle.join().unwrap();
    check(&seen, &report, 2.8 - 0.2 - 0.5);
    assert!(seen.malformed_survived, "the link still carries frames after malformed ones");
}

#[test]
fn a_dropped_link_and_a_reboot() {
    let faults =
        Faults { drop_link: Some((1.0, 1.0)), reboot_at: Some(2.2), stop_dvl_at: Some(0.5), ..Faults::default() };
    let (addr, vehicle) = start_vehicle("udpin:127.0.0.1:0", 3.0, faults);
    let port = addr.rsplit(':').next().unwrap().to_string();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.set_nonblocking(true).unwrap();
    let to: std::net::SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let mut peer = Peer::Udp(socket, to);
    let mut seq = 0;
    let mut buf = Vec::new();
    let started = Instant::now();
    let mut heartbeat_times = Vec::new();
    let mut boot_ms = Vec::new();
    let mut dvl_after_stop = 0;
    while started.elapsed().as_secs_f64() < 2.9 {
        let now = started.elapsed().as_secs_f64();
        peer.send(&mut seq, &command_long(MavCmd::MAV_CMD_REQUEST_MESSAGE, 30.0, 0.0));
        for (_, m) in peer.receive(&mut buf) {
            match m {
                MavMessage::HEARTBEAT(_) => heartbeat_times.push(now),
                MavMessage::ATTITUDE(a) => boot_ms.push((now, a.time_boot_ms)),
                MavMessage::VISION_POSITION_DELTA(_) if now > 0.7 => dvl_after_stop += 1,
                _ => {}
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let report = vehicle.join().unwrap();
    assert!(report.messages_sent > 0);
    assert!(
        heartbeat_times.iter().all(|t| !(*t > 1.1 && *t < 1.95)),
        "silent while the link is down: {heartbeat_times:?}"
    );
    assert!(heartbeat_times.iter().any(|t| *t > 2.0), "back after the drop");
    assert_eq!(dvl_after_stop, 0, "the DVL stopped");
    let back = boot_ms.windows(2).any(|w| w[1].1 < w[0].1);
    assert!(back, "time_boot_ms restarts at the reboot");
}

#[test]
fn the_water_linked_dvl_protocol_serves_velocity_reports() {
    use std::io::{BufRead, BufReader};
    let (tx, rx) = mpsc::channel();
    let vehicle = std::thread::spawn(move || {
        let options = live::Options {
            duration_s: Some(2.5),
            frames_out: None,
            wl_dvl: Some("127.0.0.1:0".into()),
            faults: Faults { stop_dvl_at: Some(1.6), ..Faults::default() },
            ..live::Options::default()
        };
        live::run(&scenario(), &Link::parse("udpin:127.0.0.1:0").unwrap(), &options, |a| {
            tx.send(a.to_string()).unwrap()
        })
        .unwrap()
    });
    let announced = rx.recv_timeout(Duration::from_secs(10)).unwrap();
    let wl = announced.split("wl-dvl ").nth(1).expect("the DVL address is announced");
    let stream = TcpStream::connect(wl).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let mut valid = Vec::new();
    let mut invalid = 0;
    for line in BufReader::new(stream).lines() {
        let Ok(line) = line else { break };
        let v: serde_json::Value = serde_json::from_str(&line).expect("one JSON object per line");
        assert_eq!(v["type"], "velocity");
        assert!(v["time_of_validity"].as_u64().unwrap() > 1_700_000_000_000_000, "UNIX µs");
        if v["velocity_valid"].as_bool().unwrap() {
            let speed = ["vx", "vy", "vz"].iter().map(|k| v[k].as_f64().unwrap().powi(2)).sum::<f64>().sqrt();
            valid.push(speed);
            assert!(v["altitude"].as_f64().unwrap() > 2.0);
        } else {
            invalid += 1;
        }
    }
    vehicle.join().unwrap();
    assert!(valid.len() >= 5, "{} valid reports at 5 Hz", valid.len());
    let last = *valid.last().unwrap();
    assert!((last - 0.4).abs() < 0.08, "the vehicle cruises at 0.4 m/s: {last:.3}");
    assert!(invalid >= 2, "invalid reports after the DVL stops: {invalid}");
}
