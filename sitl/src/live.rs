//! `hippo3d-sitl vehicle`: a live fake ArduSub on a MAVLink link, in real time.
//!
//! It streams the scenario's sensors, answers MAV_CMD_SET_MESSAGE_INTERVAL (honouring the rates, with COMMAND_ACK),
//! MAV_CMD_REQUEST_MESSAGE, TIMESYNC and the global-origin commands (accepted once per boot, then refused, as
//! ArduPilot does), receives VISION_POSITION_ESTIMATE (and STATUSTEXT) and reports what it got. Faults can be
//! injected: a dropped link, a DVL that stops or loses bottom lock for a while, a camera that is unplugged for a
//! while, an autopilot reboot, malformed frames (now and then, or in one burst), and a Water Linked DVL speaking the
//! old `json_v1` protocol.

use std::collections::BTreeSet;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use mavlink::dialects::ardupilotmega::{
    MavCmd, MavMessage, MavResult, COMMAND_ACK_DATA, GPS_GLOBAL_ORIGIN_DATA, TIMESYNC_DATA,
};
use mavlink::{MavHeader, MavlinkReader};
use serde::Serialize;

use crate::camera::Camera;
use crate::generate::{unix_us, world_area};
use crate::scenario::Scenario;
use crate::sensors::{Streams, SYSTEM_ID};
use crate::vehicle::{self, TruthSample};
use crate::world::World;

/// Where and how to talk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Link {
    /// Bind UDP here and answer whoever sent last.
    UdpIn(String),
    /// Send UDP to this address (bind an ephemeral port).
    UdpOut(String),
    /// Listen for one TCP client at a time.
    TcpIn(String),
    /// Connect to a TCP server.
    TcpOut(String),
}

impl Link {
    /// Parses `udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcpin:HOST:PORT` or `tcpout:HOST:PORT`.
    pub fn parse(text: &str) -> Result<Self> {
        let (kind, addr) = text.split_once(':').with_context(|| format!("link `{text}`: expected KIND:HOST:PORT"))?;
        if addr.rsplit_once(':').is_none_or(|(_, p)| p.parse::<u16>().is_err()) {
            bail!("link `{text}`: expected KIND:HOST:PORT with a numeric port");
        }
        Ok(match kind {
            "udpin" => Self::UdpIn(addr.into()),
            "udpout" => Self::UdpOut(addr.into()),
            "tcpin" => Self::TcpIn(addr.into()),
            "tcpout" => Self::TcpOut(addr.into()),
            other => bail!("link `{text}`: unknown kind `{other}` (udpin, udpout, tcpin, tcpout)"),
        })
    }
}

/// Faults to inject, in seconds from the start.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Drop the link (send nothing, read nothing) from this time for this long.
    pub drop_link: Option<(f64, f64)>,
    /// Stop the DVL at this time.
    pub stop_dvl_at: Option<f64>,
    /// Reboot the autopilot at this time (time_boot_ms restarts, rates and origin are forgotten).
    pub reboot_at: Option<f64>,
    /// Send a malformed frame this often, seconds.
    pub malformed_every: Option<f64>,
    /// The DVL loses bottom lock from this time for this long (T, N), as a real Water Linked DVL and its driver do:
    /// no VISION_POSITION_DELTA at all, and (with `Options::wl_dvl`) `velocity_valid: false` reports; the first delta
    /// after it covers only the last ping interval, so the motion during the loss is lost.
    pub dvl_loss: Option<(f64, f64)>,
    /// The camera is lost from this time for this long (T, N), as a camera that is unplugged: no frame is taken, and
    /// the frames directory (`Options::frames_out`) disappears (it is renamed to `DIR.unplugged` and back at the
    /// end), as a device node does.
    pub camera_loss: Option<(f64, f64)>,
    /// At this time, send this many malformed frames at once (T, N), in one write (one datagram on UDP, up to 60 kB
    /// each): see [`crate::malformed`].
    pub malformed_burst: Option<(f64, usize)>,
}

/// Options of the live vehicle.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Stop after this many seconds (default: the end of the scenario).
    pub duration_s: Option<f64>,
    /// Write camera frames here as they are taken.
    pub frames_out: Option<PathBuf>,
    /// Also serve the Water Linked DVL TCP JSON protocol (`velocity` reports, one JSON object per line) on this
    /// address, e.g. `127.0.0.1:16171` (port 0: ephemeral; announced as `wl-dvl HOST:PORT`).
    pub wl_dvl: Option<String>,
    /// Serve the Water Linked DVL in the old `json_v1` protocol (no `"type"`, `"format": "json_v1"`, no covariance
    /// or times of validity), as a DVL on firmware before 2.0 does.
    pub wl_json_v1: bool,
    /// Faults.
    pub faults: Faults,
}

/// What the vehicle received and did, printed (and written as JSON) at the end.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Report {
    /// Seconds the vehicle ran.
    pub duration_s: f64,
    /// VISION_POSITION_ESTIMATE messages received.
    pub estimates: usize,
    /// Their mean rate over the span between the first and the last, hertz.
    pub estimate_rate_hz: f64,
    /// (system, component) ids that sent estimates.
    pub estimate_senders: Vec<(u32, u8)>,
    /// Times reset_counter changed.
    pub reset_counter_changes: usize,
    /// Estimates with a NaN or infinite position or attitude.
    pub non_finite_estimates: usize,
    /// Estimates whose `usec` did not increase.
    pub non_increasing_usec: usize,
    /// RMS 3-D position error of the estimates against the truth, metres. Positions are taken relative to the first
    /// estimate's (the companion cannot know where the vehicle was before it started); headings are absolute.
    pub rms_error_m: f64,
    /// The same for dead reckoning over the same run and at the same times: the DVL deltas the vehicle sent,
    /// rotated by the attitude it sent, summed; depth taken as exact (so this is horizontal error only), metres.
    pub dead_reckoning_rms_m: f64,
    /// (system, component) ids of companion HEARTBEATs seen.
    pub heartbeat_senders: Vec<(u32, u8)>,
    /// SET_MESSAGE_INTERVAL requests accepted: (message id, interval µs).
    pub intervals_set: Vec<(u32, f32)>,
    /// TIMESYNC requests answered.
    pub timesyncs_answered: usize,
    /// TIMESYNC requests sent (every 5 s, as PX4 does) and answers received (tc1 set, ts1 echoed).
    pub timesync_requests: usize,
    /// See `timesync_requests`.
    pub timesync_replies: usize,
    /// Origin set (once per boot).
    pub origin_sets: usize,
    /// Origin requests refused (already set this boot).
    pub origin_refusals: usize,
    /// Frames that did not parse.
    pub bad_frames: usize,
    /// Messages sent.
    pub messages_sent: usize,
    /// Of those, frames sent with a wrong checksum (`link_noise.bad_crc_fraction`).
    pub bad_crc_frames_sent: usize,
    /// Camera frames written.
    pub frames_written: usize,
    /// The longest time between two estimates received (from the first to the last), seconds.
    pub max_estimate_gap_s: f64,
    /// Vehicle time of the first and of the last estimate received, seconds (0 without estimates).
    pub first_estimate_s: f64,
    /// See `first_estimate_s`.
    pub last_estimate_s: f64,
    /// Texts of the STATUSTEXT messages received, in order (the first 100).
    pub statustexts: Vec<String>,
    /// Malformed frames sent (`malformed_every` and `malformed_burst`).
    pub malformed_sent: usize,
    /// Water Linked DVL reports sent (valid and invalid).
    pub wl_reports_sent: usize,
}

enum Socket {
    Udp { socket: UdpSocket, peer: Option<SocketAddr> },
    Tcp { listener: Option<TcpListener>, stream: Option<TcpStream>, connect: Option<String> },
}

impl Socket {
    fn open(link: &Link) -> Result<(Self, String)> {
        Ok(match link {
            Link::UdpIn(addr) => {
                let socket = UdpSocket::bind(addr).with_context(|| format!("binding UDP {addr}"))?;
                socket.set_nonblocking(true)?;
                let local = socket.local_addr()?;
                (Self::Udp { socket, peer: None }, format!("udpin:{local}"))
            }
            Link::UdpOut(addr) => {
                let peer: SocketAddr = addr.parse().with_context(|| format!("UDP address {addr}"))?;
                let socket = UdpSocket::bind("127.0.0.1:0").context("binding an ephemeral UDP port")?;
                socket.set_nonblocking(true)?;
                let local = socket.local_addr()?;
                (Self::Udp { socket, peer: Some(peer) }, format!("udpout:{peer} from {local}"))
            }
            Link::TcpIn(addr) => {
                let listener = TcpListener::bind(addr).with_context(|| format!("listening on TCP {addr}"))?;
                listener.set_nonblocking(true)?;
                let local = listener.local_addr()?;
                (Self::Tcp { listener: Some(listener), stream: None, connect: None }, format!("tcpin:{local}"))
            }
            Link::TcpOut(addr) => {
                (Self::Tcp { listener: None, stream: None, connect: Some(addr.clone()) }, format!("tcpout:{addr}"))
            }
        })
    }

    /// Accepts or (re)connects a TCP peer when there is none.
    fn service(&mut self) {
        if let Self::Tcp { listener, stream, connect } = self {
            if stream.is_some() {
                return;
            }
            let s = if let Some(l) = listener {
                l.accept().ok().map(|(s, _)| s)
            } else if let Some(addr) = connect {
                addr.parse::<SocketAddr>()
                    .ok()
                    .and_then(|a| TcpStream::connect_timeout(&a, Duration::from_millis(200)).ok())
            } else {
                None
            };
            if let Some(s) = s {
                let _ = s.set_nonblocking(true);
                let _ = s.set_nodelay(true);
                *stream = Some(s);
            }
        }
    }

    fn send(&mut self, bytes: &[u8]) {
        match self {
            Self::Udp { socket, peer } => {
                if let Some(p) = peer {
                    let _ = socket.send_to(bytes, *p);
                }
            }
            Self::Tcp { stream, .. } => {
                if let Some(s) = stream {
                    if s.write_all(bytes).is_err() {
                        *stream = None; // the peer went away: wait for the next one
                    }
                }
            }
        }
    }

    /// Reads what has arrived into `buf`.
    fn receive(&mut self, buf: &mut Vec<u8>) {
        let mut chunk = [0u8; 4096];
        match self {
            Self::Udp { socket, peer } => {
                while let Ok((n, from)) = socket.recv_from(&mut chunk) {
                    buf.extend_from_slice(&chunk[..n]);
                    *peer = Some(from); // answer whoever sent last
                }
            }
            Self::Tcp { stream, .. } => {
                let mut lost = false;
                if let Some(s) = stream {
                    loop {
                        match s.read(&mut chunk) {
                            Ok(0) => {
                                lost = true;
                                break;
                            }
                            Ok(n) => buf.extend_from_slice(&chunk[..n]),
                            Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                            Err(_) => {
                                lost = true;
                                break;
                            }
                        }
                    }
                }
                if lost {
                    *stream = None;
                }
            }
        }
    }
}

/// Splits complete MAVLink frames (v1 or v2) off the front of `buf`, skipping bytes that start no valid frame.
fn take_frames(buf: &mut Vec<u8>, bad: &mut usize) -> Vec<(MavHeader, MavMessage)> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < buf.len() {
        let stx = buf[at];
        let len = match stx {
            0xFD if at + 3 <= buf.len() => 12 + buf[at + 1] as usize + if buf[at + 2] & 1 == 1 { 13 } else { 0 },
            0xFE if at + 2 <= buf.len() => 8 + buf[at + 1] as usize,
            0xFD | 0xFE => break,
            _ => {
                at += 1;
                continue;
            }
        };
        if at + len > buf.len() {
            break;
        }
        let mut reader = MavlinkReader::new(&buf[at..at + len]);
        match reader.read_any_message::<MavMessage>() {
            Ok(frame) => {
                out.push(frame);
                at += len;
            }
            Err(_) => {
                *bad += 1;
                at += 1; // resync
            }
        }
    }
    buf.drain(..at);
    out
}

/// Runs the live vehicle until the duration or the scenario ends; returns the report. `on_listening` gets the
/// bound address first (for tests on ephemeral ports).
pub fn run(scenario: &Scenario, link: &Link, options: &Options, on_listening: impl FnOnce(&str)) -> Result<Report> {
    let truth = vehicle::fly(scenario);
    let mut streams = Streams::new(scenario, &truth);
    let (mut socket, description) = Socket::open(link)?;
    let mut wl = match &options.wl_dvl {
        Some(addr) => Some(WaterLinked::open(addr, options.wl_json_v1)?),
        None => None,
    };
    let description = match &wl {
        Some(w) => format!("{description} wl-dvl {}", w.local),
        None => description,
    };
    on_listening(&description);
    let mut next_wl_invalid_s = 0.0;
    let end_s = options.duration_s.unwrap_or(f64::INFINITY).min(streams.end_s());
    let frames = options.frames_out.as_ref().map(|dir| FrameWriter::start(scenario, dir.clone()));
    let mut next_frame_s = 0.0;
    let mut report = Report::default();
    let mut inbox = Vec::new();
    let mut sequence: [u8; 256] = [0; 256];
    let mut origin_set = false;
    let mut last_reset: Option<u8> = None;
    let mut last_usec: Option<u64> = None;
    let mut senders = BTreeSet::new();
    let mut heartbeats = BTreeSet::new();
    let mut first_last: Option<(f64, f64)> = None;
    let mut square_error = 0.0;
    let mut rebooted = false;
    let mut dvl_stopped = false;
    let mut camera_unplugged = false;
    let mut burst_sent = false;
    let mut next_malformed = options.faults.malformed_every;
    let started = Instant::now();
    let mut dead_reckoning = DeadReckoning::default();
    let mut next_timesync_s = 1.0;
    let mut timesync_sent: Vec<i64> = Vec::new();
    let mut bad_crc = crate::tlog::BadCrc::new(scenario);
    loop {
        let now = started.elapsed().as_secs_f64();
        if now > end_s {
            break;
        }
        let dropped = options.faults.drop_link.is_some_and(|(at, len)| now >= at && now < at + len);
        if let Some(at) = options.faults.reboot_at {
            if !rebooted && now >= at {
                rebooted = true;
                streams.reboot(now);
                origin_set = false;
            }
        }
        dvl_stopped |= options.faults.stop_dvl_at.is_some_and(|at| now >= at);
        streams.dvl_off = dvl_stopped || within(options.faults.dvl_loss, now);
        socket.service();
        let mut out = Vec::new();
        if now >= next_timesync_s {
            next_timesync_s += 5.0;
            let ts1 = (now * 1e9) as i64;
            timesync_sent.push(ts1);
            report.timesync_requests += 1;
            out.push((
                SYSTEM_ID,
                1,
                MavMessage::TIMESYNC(TIMESYNC_DATA { tc1: 0, ts1, target_system: 0, target_component: 0 }),
            ));
        }
        for m in streams.emit_until(now) {
            if let (Some(w), MavMessage::VISION_POSITION_DELTA(d)) = (&mut wl, &m.message) {
                let i = ((m.t_s * scenario.vehicle.truth_rate_hz).round() as usize).min(truth.len() - 1);
                w.velocity_report(scenario, m.t_s, d, scenario.seabed_depth_m - truth[i].position_ned.z, true);
            }
            out.push((m.system, m.component, m.message));
        }
        if let Some(w) = &mut wl {
            w.service();
            // Without bottom lock the DVL still reports, with velocity_valid false.
            let i = ((now * scenario.vehicle.truth_rate_hz).round() as usize).min(truth.len() - 1);
            let altitude = scenario.seabed_depth_m - truth[i].position_ned.z;
            if now >= next_wl_invalid_s {
                next_wl_invalid_s = now + 1.0 / scenario.sensors.dvl.rate_hz;
                if streams.dvl_off || !streams.dvl_locked(now, altitude) {
                    w.velocity_report(scenario, now, &Default::default(), altitude, false);
                }
            }
        }
        if let (Some(frames), Some(dir), true) = (&frames, &options.frames_out, scenario.camera.enabled) {
            let lost = within(options.faults.camera_loss, now);
            if lost != camera_unplugged {
                camera_unplugged = lost;
                plug_camera(dir, !lost);
            }
            while next_frame_s <= now {
                if !within(options.faults.camera_loss, next_frame_s) {
                    let i = ((next_frame_s * scenario.vehicle.truth_rate_hz).round() as usize).min(truth.len() - 1);
                    frames.take(next_frame_s, truth[i]);
                }
                next_frame_s += 1.0 / scenario.camera.rate_hz;
            }
        }
        // What arrived.
        socket.receive(&mut inbox);
        let received = take_frames(&mut inbox, &mut report.bad_frames);
        if !dropped {
            for (header, message) in received {
                handle(
                    &header,
                    &message,
                    now,
                    &mut streams,
                    &mut out,
                    &mut origin_set,
                    &mut report,
                    &mut Estimates {
                        last_reset: &mut last_reset,
                        last_usec: &mut last_usec,
                        senders: &mut senders,
                        first_last: &mut first_last,
                        square_error: &mut square_error,
                        truth: &truth,
                        rate_hz: scenario.vehicle.truth_rate_hz,
                        dead_reckoning: &mut dead_reckoning,
                        timesync_sent: &timesync_sent,
                    },
                    &mut heartbeats,
                );
            }
        }
        if !dropped {
            for (system, component, message) in out {
                let header = MavHeader {
                    system_id: system.into(),
                    component_id: component,
                    sequence: sequence[component as usize],
                };
                sequence[component as usize] = sequence[component as usize].wrapping_add(1);
                let mut frame = Vec::with_capacity(280);
                if mavlink::write_v2_msg(&mut frame, header, &message).is_ok() {
                    if bad_crc.corrupt(&mut frame) {
                        report.bad_crc_frames_sent += 1;
                    } else {
                        dead_reckoning.on_sent(&message);
                    }
                    socket.send(&frame);
                    report.messages_sent += 1;
                }
            }
            if let Some(t) = next_malformed {
                if now >= t {
                    // A MAVLink 2 start, a plausible header and garbage: the CRC cannot match.
                    socket.send(&[0xFD, 9, 0, 0, 0, 1, 1, 30, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 0xAB, 0xCD]);
                    report.malformed_sent += 1;
                    next_malformed = options.faults.malformed_every.map(|p| t + p);
                }
            }
            if let Some((at, n)) = options.faults.malformed_burst {
                if !burst_sent && now >= at {
                    burst_sent = true;
                    let frames = crate::malformed::burst(scenario.seed, n, streams.time_boot_ms(now));
                    for write in crate::malformed::writes(&frames, 60_000) {
                        socket.send(&write);
                    }
                    report.malformed_sent += frames.len();
                }
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    if camera_unplugged {
        if let Some(dir) = &options.frames_out {
            plug_camera(dir, true);
        }
    }
    if let Some(w) = &wl {
        report.wl_reports_sent = w.sent;
    }
    report.duration_s = started.elapsed().as_secs_f64();
    report.estimate_senders = senders.into_iter().collect();
    report.heartbeat_senders = heartbeats.into_iter().collect();
    if let Some((a, b)) = first_last {
        if report.estimates > 1 && b > a {
            report.estimate_rate_hz = (report.estimates - 1) as f64 / (b - a);
        }
    }
    if let Some((a, b)) = first_last {
        (report.first_estimate_s, report.last_estimate_s) = (a, b);
    }
    if report.estimates > 0 {
        report.rms_error_m = (square_error / report.estimates as f64).sqrt();
        report.dead_reckoning_rms_m = (dead_reckoning.square_error / report.estimates as f64).sqrt();
    }
    if let Some(frames) = frames {
        report.frames_written = frames.finish();
    }
    Ok(report)
}

struct Estimates<'a> {
    last_reset: &'a mut Option<u8>,
    last_usec: &'a mut Option<u64>,
    senders: &'a mut BTreeSet<(u32, u8)>,
    first_last: &'a mut Option<(f64, f64)>,
    square_error: &'a mut f64,
    truth: &'a [TruthSample],
    dead_reckoning: &'a mut DeadReckoning,
    timesync_sent: &'a [i64],
    rate_hz: f64,
}

// SET_GPS_GLOBAL_ORIGIN is deprecated in the dialect but ArduSub still takes it: it is the companion's fallback.
#[allow(clippy::too_many_arguments, deprecated)]
fn handle(
    header: &MavHeader,
    message: &MavMessage,
    now: f64,
    streams: &mut Streams,
    out: &mut Vec<(u8, u8, MavMessage)>,
    origin_set: &mut bool,
    report: &mut Report,
    est: &mut Estimates,
    heartbeats: &mut BTreeSet<(u32, u8)>,
) {
    let ack = |command: MavCmd, result: MavResult| {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: header.system_id as u8,
            target_component: header.component_id,
        })
    };
    let origin_message = |lat: i32, lon: i32, alt_mm: i32| {
        MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: lat,
            longitude: lon,
            altitude: alt_mm,
            time_usec: 0,
        })
    };
    match message {
        MavMessage::HEARTBEAT(_) => {
            heartbeats.insert((header.system_id, header.component_id));
        }
        MavMessage::COMMAND_LONG(c) => match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let ok = streams.set_interval(c.param1 as u32, c.param2 as f64, now);
                if ok {
                    report.intervals_set.push((c.param1 as u32, c.param2));
                }
                out.push((
                    SYSTEM_ID,
                    1,
                    ack(c.command, if ok { MavResult::MAV_RESULT_ACCEPTED } else { MavResult::MAV_RESULT_FAILED }),
                ));
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = c.param1 as u32;
                let result = if id == 49 && *origin_set {
                    MavResult::MAV_RESULT_ACCEPTED
                } else if id == 49 {
                    MavResult::MAV_RESULT_FAILED // no origin yet
                } else if streams.period_s(id).is_some() {
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_UNSUPPORTED
                };
                out.push((SYSTEM_ID, 1, ack(c.command, result)));
                if id == 49 && *origin_set {
                    out.push((SYSTEM_ID, 1, origin_message(0, 0, 0)));
                }
            }
            _ => out.push((SYSTEM_ID, 1, ack(c.command, MavResult::MAV_RESULT_UNSUPPORTED))),
        },
        MavMessage::COMMAND_INT(c) => {
            if c.command == MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN {
                if *origin_set {
                    report.origin_refusals += 1;
                    out.push((SYSTEM_ID, 1, ack(c.command, MavResult::MAV_RESULT_DENIED)));
                } else {
                    *origin_set = true;
                    report.origin_sets += 1;
                    out.push((SYSTEM_ID, 1, ack(c.command, MavResult::MAV_RESULT_ACCEPTED)));
                    out.push((SYSTEM_ID, 1, origin_message(c.x, c.y, (c.z * 1000.0) as i32)));
                }
            } else {
                out.push((SYSTEM_ID, 1, ack(c.command, MavResult::MAV_RESULT_UNSUPPORTED)));
            }
        }
        MavMessage::SET_GPS_GLOBAL_ORIGIN(o) => {
            if *origin_set {
                report.origin_refusals += 1; // ArduPilot ignores it once the origin is set
            } else {
                *origin_set = true;
                report.origin_sets += 1;
                out.push((SYSTEM_ID, 1, origin_message(o.latitude, o.longitude, o.altitude)));
            }
        }
        MavMessage::TIMESYNC(t) if t.tc1 != 0 && est.timesync_sent.contains(&t.ts1) => {
            report.timesync_replies += 1;
        }
        MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
            report.timesyncs_answered += 1;
            out.push((
                SYSTEM_ID,
                1,
                MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: (now * 1e9) as i64,
                    ts1: t.ts1,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                }),
            ));
        }
        MavMessage::STATUSTEXT(s) if report.statustexts.len() < 100 => {
            report.statustexts.push(s.text.to_str().unwrap_or("<not UTF-8>").trim_end_matches('\0').to_string());
        }
        MavMessage::VISION_POSITION_ESTIMATE(v) => {
            report.estimates += 1;
            est.senders.insert((header.system_id, header.component_id));
            let fields = [v.x, v.y, v.z, v.roll, v.pitch, v.yaw];
            if fields.iter().any(|f| !f.is_finite()) {
                report.non_finite_estimates += 1;
            }
            if est.last_usec.is_some_and(|u| v.usec <= u) {
                report.non_increasing_usec += 1;
            }
            *est.last_usec = Some(v.usec);
            if est.last_reset.is_some_and(|r| r != v.reset_counter) {
                report.reset_counter_changes += 1;
            }
            *est.last_reset = Some(v.reset_counter);
            if let Some((_, last)) = *est.first_last {
                report.max_estimate_gap_s = report.max_estimate_gap_s.max(now - last);
            }
            *est.first_last = Some(est.first_last.map_or((now, now), |(a, _)| (a, now)));
            let i = ((now * est.rate_hz).round() as usize).min(est.truth.len() - 1);
            let truth = est.truth[i].position_ned;
            let position = nalgebra::Vector3::new(v.x as f64, v.y as f64, v.z as f64);
            let dr = &mut *est.dead_reckoning;
            let mut dr_position = dr.position;
            dr_position.z = truth.z;
            let (origin_truth, origin_estimate, origin_dr) = *dr.origins.get_or_insert((truth, position, dr_position));
            let truth = truth - origin_truth;
            let e = (position - origin_estimate) - truth;
            if e.iter().all(|c| c.is_finite()) {
                *est.square_error += e.norm_squared();
            }
            dr.square_error += ((dr_position - origin_dr) - truth).norm_squared();
        }
        _ => {}
    }
}

/// Whether `t` falls in the window (start, length), seconds.
fn within(window: Option<(f64, f64)>, t: f64) -> bool {
    window.is_some_and(|(at, length)| t >= at && t < at + length)
}

/// Where the frames directory goes while the camera is unplugged: `DIR.unplugged` beside it.
fn unplugged_dir(dir: &Path) -> PathBuf {
    let dir: PathBuf = dir.components().collect(); // no trailing slash
    let mut name = dir.into_os_string();
    name.push(".unplugged");
    PathBuf::from(name)
}

/// Unplugs (`plugged` false) or plugs back the camera: its frames directory is renamed away, or back.
fn plug_camera(dir: &Path, plugged: bool) {
    let away = unplugged_dir(dir);
    let (from, to) = if plugged { (away.as_path(), dir) } else { (dir, away.as_path()) };
    if let Err(e) = std::fs::rename(from, to) {
        eprintln!("camera loss: cannot move {} to {}: {e}", from.display(), to.display());
    }
}

/// Dead reckoning from what the vehicle sent: each DVL delta rotated by the last attitude sent, summed.
#[derive(Default)]
struct DeadReckoning {
    attitude: Option<nalgebra::UnitQuaternion<f64>>,
    position: nalgebra::Vector3<f64>,
    /// Truth, estimate and dead reckoning at the first estimate.
    origins: Option<(nalgebra::Vector3<f64>, nalgebra::Vector3<f64>, nalgebra::Vector3<f64>)>,
    square_error: f64,
}

impl DeadReckoning {
    fn on_sent(&mut self, message: &MavMessage) {
        match message {
            MavMessage::ATTITUDE(a) => {
                self.attitude =
                    Some(nalgebra::UnitQuaternion::from_euler_angles(a.roll as f64, a.pitch as f64, a.yaw as f64));
            }
            MavMessage::VISION_POSITION_DELTA(d) => {
                if let Some(q) = self.attitude {
                    let delta = nalgebra::Vector3::new(
                        d.position_delta[0] as f64,
                        d.position_delta[1] as f64,
                        d.position_delta[2] as f64,
                    );
                    self.position += q * delta;
                }
            }
            _ => {}
        }
    }
}

/// Renders and writes camera frames on a thread of its own, so the link never waits for the renderer; a frame not
/// started before the next is due is skipped.
struct FrameWriter {
    tx: Option<mpsc::SyncSender<(f64, TruthSample)>>,
    done: std::thread::JoinHandle<usize>,
}

impl FrameWriter {
    fn start(scenario: &Scenario, dir: PathBuf) -> Self {
        let (tx, rx) = mpsc::sync_channel::<(f64, TruthSample)>(1);
        let s = scenario.clone();
        let done = std::thread::spawn(move || {
            let _ = std::fs::create_dir_all(&dir);
            let world = World::new(&s.world, s.seabed_depth_m, world_area(&s));
            let camera = Camera::new(&s.camera, &s.water, s.seed);
            let mut written = 0;
            for (k, (t, sample)) in rx.into_iter().enumerate() {
                let image = camera.render(&world, sample.position_ned, &sample.ned_from_body, k as u64);
                let path = dir.join(format!("{}.jpg", unix_us(&s, t)));
                let tmp = path.with_extension("jpg.part");
                let ok = std::fs::File::create(&tmp).ok().is_some_and(|f| {
                    image::codecs::jpeg::JpegEncoder::new_with_quality(
                        std::io::BufWriter::new(f),
                        s.camera.jpeg_quality,
                    )
                    .encode_image(&image)
                    .is_ok()
                });
                // Appear whole: write aside, then rename.
                if ok && std::fs::rename(&tmp, &path).is_ok() {
                    written += 1;
                }
            }
            written
        });
        Self { tx: Some(tx), done }
    }

    fn take(&self, t: f64, sample: TruthSample) {
        if let Some(tx) = &self.tx {
            let _ = tx.try_send((t, sample)); // busy: skip this frame
        }
    }

    fn finish(mut self) -> usize {
        self.tx = None;
        self.done.join().unwrap_or(0)
    }
}

/// The Water Linked DVL TCP JSON protocol: every connected client gets one JSON object per line.
struct WaterLinked {
    listener: TcpListener,
    clients: Vec<TcpStream>,
    local: SocketAddr,
    /// Speak the old `json_v1` protocol.
    json_v1: bool,
    /// Reports sent.
    sent: usize,
}

impl WaterLinked {
    fn open(addr: &str, json_v1: bool) -> Result<Self> {
        let listener = TcpListener::bind(addr).with_context(|| format!("listening for DVL clients on {addr}"))?;
        listener.set_nonblocking(true)?;
        let local = listener.local_addr()?;
        Ok(Self { listener, clients: Vec::new(), local, json_v1, sent: 0 })
    }

    fn service(&mut self) {
        while let Ok((s, _)) = self.listener.accept() {
            let _ = s.set_nodelay(true);
            self.clients.push(s);
        }
    }

    /// A `velocity` report: body-frame velocity (m/s), figure of merit, covariance, altitude, validity, times (µs).
    /// In `json_v1` (firmware before 2.0): no `type`, no covariance and no times of validity or transmission, but
    /// the four beams (`transducers`).
    fn velocity_report(
        &mut self,
        scenario: &Scenario,
        t_s: f64,
        d: &mavlink::dialects::ardupilotmega::VISION_POSITION_DELTA_DATA,
        altitude_m: f64,
        valid: bool,
    ) {
        self.service();
        let dt = (d.time_delta_usec as f64 * 1e-6).max(1e-6);
        let v = if valid { d.position_delta.map(|x| x as f64 / dt) } else { [0.0; 3] };
        let sigma = scenario.sensors.dvl.noise_mps.max(1e-4);
        let var = sigma * sigma;
        let t_us = unix_us(scenario, t_s);
        let report = if self.json_v1 {
            // Each beam looks 22.5° off the vertical: its range is the altitude over cos 22.5°.
            let range = if valid { altitude_m / 22.5f64.to_radians().cos() } else { -1.0 };
            let beam = |id: u8| {
                serde_json::json!({
                    "id": id, "velocity": 0.0, "distance": range, "rssi": -30.0, "nsd": -100.0, "beam_valid": valid,
                })
            };
            serde_json::json!({
                "time": (1000.0 * dt * 100.0).round() / 100.0,
                "vx": v[0], "vy": v[1], "vz": v[2],
                "fom": if valid { sigma } else { 1.0 },
                "altitude": if valid { altitude_m } else { -1.0 },
                "transducers": [beam(0), beam(1), beam(2), beam(3)],
                "velocity_valid": valid,
                "status": 0,
                "format": "json_v1",
            })
        } else {
            serde_json::json!({
                "time": (1000.0 * dt * 100.0).round() / 100.0,
                "vx": v[0], "vy": v[1], "vz": v[2],
                "fom": if valid { sigma } else { 1.0 },
                "covariance": [[var, 0.0, 0.0], [0.0, var, 0.0], [0.0, 0.0, var]],
                "altitude": if valid { altitude_m } else { -1.0 },
                "velocity_valid": valid,
                "status": 0,
                "format": "json_v3.1",
                "type": "velocity",
                "time_of_validity": t_us,
                "time_of_transmission": t_us + 20_000,
            })
        };
        let line = format!("{report}\n");
        self.sent += 1;
        self.clients.retain_mut(|c| c.write_all(line.as_bytes()).is_ok());
    }
}
