//! The live view (`replay --realtime --foxglove 127.0.0.1:0`) spoken to as the Foxglove app does (WebSocket,
//! subprotocol `foxglove.sdk.v1`), on loopback: the topics advertised with their schemas, subscriptions answered
//! with decodable messages (the map's whole scene first), and a second client that never reads delaying neither
//! the first one nor the estimates sent to the autopilot. About 20 s.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use foxglove::messages::{scene_entity_deletion, PoseInFrame, SceneUpdate};
use hippo3d::io::dive_log::hippo3d_msgs::Status;
use prost::Message as _;
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

mod common;

type Ws = WebSocket<TcpStream>;

/// Opens a Foxglove WebSocket session on `stream` (already connected to `addr`).
fn handshake(addr: SocketAddr, stream: TcpStream) -> Ws {
    let mut request = format!("ws://{addr}").into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (ws, response) = tungstenite::client(request, stream).unwrap();
    assert_eq!(response.headers()["Sec-WebSocket-Protocol"], "foxglove.sdk.v1");
    ws
}

/// The next message, or None after `timeout`.
fn next(ws: &mut Ws, timeout: Duration) -> Option<Message> {
    ws.get_ref().set_read_timeout(Some(timeout)).unwrap();
    match ws.read() {
        Ok(m) => Some(m),
        Err(tungstenite::Error::Io(e))
            if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
        {
            None
        }
        Err(e) => panic!("websocket: {e}"),
    }
}

/// Reads until every topic of the dive log is advertised: topic → (channel id, schema name, schema encoding).
fn advertised(ws: &mut Ws) -> BTreeMap<String, (u64, String, String)> {
    let mut channels = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while channels.len() < hippo3d::io::dive_log::topics().len() && Instant::now() < deadline {
        if let Some(Message::Text(text)) = next(ws, Duration::from_millis(200)) {
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    let entry = (
                        c["id"].as_u64().unwrap(),
                        c["schemaName"].as_str().unwrap().to_string(),
                        c["schemaEncoding"].as_str().unwrap_or_default().to_string(),
                    );
                    channels.insert(c["topic"].as_str().unwrap().to_string(), entry);
                }
            }
        }
    }
    channels
}

fn subscribe(ws: &mut Ws, channel_ids: &[u64]) {
    let subscriptions: Vec<serde_json::Value> =
        channel_ids.iter().map(|id| serde_json::json!({ "id": id, "channelId": id })).collect();
    let message = serde_json::json!({ "op": "subscribe", "subscriptions": subscriptions });
    ws.send(Message::Text(message.to_string().into())).unwrap();
}

/// A message data frame: (subscription id, log time ns, payload).
fn data(message: &Message) -> Option<(u64, u64, &[u8])> {
    let Message::Binary(b) = message else { return None };
    (b.len() >= 13 && b[0] == 1).then(|| {
        let id = u32::from_le_bytes(b[1..5].try_into().unwrap());
        let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
        (u64::from(id), t, &b[13..])
    })
}

/// What client A saw on a topic during a window.
#[derive(Default, Debug)]
struct Seen {
    poses: usize,
    maps: Vec<SceneUpdate>,
    statuses: usize,
    /// (wall, log time) of the first and last pose, seconds.
    first: Option<(f64, f64)>,
    last: Option<(f64, f64)>,
}

fn watch(ws: &mut Ws, ids: &BTreeMap<u64, String>, for_: Duration, t0: Instant) -> Seen {
    let mut seen = Seen::default();
    let end = Instant::now() + for_;
    while Instant::now() < end {
        let Some(message) = next(ws, Duration::from_millis(50)) else { continue };
        let Some((id, log_time, payload)) = data(&message) else { continue };
        match ids.get(&id).map(String::as_str) {
            Some("/hippo3d/pose") => {
                let pose = PoseInFrame::decode(payload).unwrap();
                assert_eq!(pose.timestamp.unwrap().total_nanos(), log_time);
                let at = (t0.elapsed().as_secs_f64(), log_time as f64 * 1e-9);
                seen.first.get_or_insert(at);
                seen.last = Some(at);
                seen.poses += 1;
            }
            Some("/hippo3d/experience_map") => seen.maps.push(SceneUpdate::decode(payload).unwrap()),
            Some("/hippo3d/status") => {
                let status = Status::decode(payload).unwrap();
                assert!(status.position_sigma_m.is_finite());
                seen.statuses += 1;
            }
            _ => {}
        }
    }
    seen
}

/// Counts the VISION_POSITION_ESTIMATEs arriving on `socket`, with their arrival times, until `stop`.
fn estimates(socket: UdpSocket, stop: Arc<AtomicBool>, t0: Instant) -> std::thread::JoinHandle<Vec<f64>> {
    socket.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
    std::thread::spawn(move || {
        let mut splitter = hippo3d::io::frames::FrameSplitter::new();
        let mut arrivals = Vec::new();
        let mut buf = [0u8; 2048];
        while !stop.load(Ordering::Relaxed) {
            if let Ok(n) = socket.recv(&mut buf) {
                for (_, m) in splitter.push(&buf[..n]) {
                    if mavlink::Message::message_id(&m) == 102 {
                        arrivals.push(t0.elapsed().as_secs_f64());
                    }
                }
            }
        }
        arrivals
    })
}

fn in_window(arrivals: &[f64], from: f64, to: f64) -> (usize, f64) {
    let inside: Vec<f64> = arrivals.iter().copied().filter(|t| (from..to).contains(t)).collect();
    let gap = inside.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    (inside.len(), gap)
}

/// Kills the replay if the test fails before stopping it.
struct Guard(Option<Child>);

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

#[test]
fn a_live_view_serves_the_topics_and_a_stuck_client_delays_nothing() {
    let dive = common::generate("short", "foxglove-live", false);
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    let udp_addr = udp.local_addr().unwrap();
    let t0 = Instant::now();
    let stop_udp = Arc::new(AtomicBool::new(false));
    let arrivals = estimates(udp, stop_udp.clone(), t0);
    let mut child = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("replay")
        .arg(dive.join("dive.tlog"))
        .args(["--realtime", "--json", "--foxglove", "127.0.0.1:0", "--send"])
        .arg(format!("udpout:{udp_addr}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // "foxglove: serving on ws://127.0.0.1:PORT"
    let stderr = child.stderr.take().unwrap();
    let mut guard = Guard(Some(child));
    let mut lines = BufReader::new(stderr).lines();
    let addr: SocketAddr = loop {
        let line = lines.next().expect("the replay said where it serves").unwrap();
        if let Some(a) = line.strip_prefix("foxglove: serving on ws://") {
            break a.trim().parse().unwrap();
        }
    };
    assert!(addr.ip().is_loopback() && addr.port() != 0, "{addr}");
    // Keep reading the replay's stderr so that it never blocks on it.
    let stderr_text = Arc::new(Mutex::new(String::new()));
    let sink = stderr_text.clone();
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            sink.lock().unwrap().push_str(&(line + "\n"));
        }
    });

    // Client A: every topic advertised with its schema; subscribes to the pose, the map and the status.
    let mut a = handshake(addr, TcpStream::connect(addr).unwrap());
    let channels = advertised(&mut a);
    for (topic, schema) in hippo3d::io::dive_log::topics() {
        let (_, name, encoding) =
            channels.get(*topic).unwrap_or_else(|| panic!("{topic} not advertised: {channels:?}"));
        assert_eq!((name.as_str(), encoding.as_str()), (*schema, "protobuf"), "{topic}");
    }
    let wanted = ["/hippo3d/pose", "/hippo3d/experience_map", "/hippo3d/status"];
    let ids: BTreeMap<u64, String> = wanted.iter().map(|t| (channels[*t].0, t.to_string())).collect();
    subscribe(&mut a, &ids.keys().copied().collect::<Vec<_>>());
    let before = watch(&mut a, &ids, Duration::from_secs(5), t0);
    assert!(before.poses > 50, "{before:?}");
    assert!(before.statuses > 3, "{before:?}");
    // The map's first message is its whole scene (a snapshot for the new subscriber), then increments follow.
    let first = before.maps.first().expect("the experience map arrived");
    assert!(first.deletions.iter().any(|d| d.r#type == scene_entity_deletion::Type::All as i32), "{first:?}");
    assert!(first.entities.iter().any(|e| e.id == "experiences" && !e.spheres.is_empty()), "{first:?}");

    // Client B: a tiny receive buffer, subscribes to everything, never reads again.
    let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    socket.connect(&addr.into()).unwrap();
    let mut b = handshake(addr, socket.into());
    let all = advertised(&mut b);
    subscribe(&mut b, &all.values().map(|c| c.0).collect::<Vec<_>>());
    let b_at = t0.elapsed().as_secs_f64();
    // Let B's buffers fill, then watch A.
    let _ = watch(&mut a, &ids, Duration::from_secs(3), t0);
    let window_from = t0.elapsed().as_secs_f64();
    let during = watch(&mut a, &ids, Duration::from_secs(6), t0);
    let window_to = t0.elapsed().as_secs_f64();

    // Stop the replay (SIGTERM: it finishes as at the end of the log).
    let child = guard.0.take().unwrap();
    let status = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status().unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    stop_udp.store(true, Ordering::Relaxed);
    let arrivals = arrivals.join().unwrap();
    assert!(out.status.success(), "{}", stderr_text.lock().unwrap());
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["interrupted"], true, "{summary}");
    drop(b);

    // A went on at the dive's pace (estimates at 20 Hz): no fewer poses, no growing lag behind the data.
    let seconds = window_to - window_from;
    let rate = during.poses as f64 / seconds;
    let (first, last) = (during.first.unwrap(), during.last.unwrap());
    let lag_growth = (last.0 - first.0) - (last.1 - first.1);
    eprintln!(
        "live: A {} poses before B, {} in {seconds:.1} s with B stuck ({rate:.1}/s), lag growth {lag_growth:.3} s",
        before.poses, during.poses
    );
    assert!(rate > 16.0, "{rate} poses/s with a stuck client");
    assert!(lag_growth.abs() < 0.5, "{lag_growth} s");
    // The estimates to the autopilot kept their pace while B was stuck.
    let (n_before, gap_before) = in_window(&arrivals, 1.0, b_at);
    let (n_during, gap_during) = in_window(&arrivals, window_from, window_to);
    eprintln!(
        "live: estimates {n_before} before B (max gap {gap_before:.3} s), {n_during} during (max gap {gap_during:.3} s)"
    );
    assert!(n_during as f64 / seconds > 16.0, "{n_during} estimates in {seconds} s");
    assert!(gap_during < 0.5, "estimates paused {gap_during} s");
}
