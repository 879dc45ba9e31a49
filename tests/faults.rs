//! The fault matrix (issue 13, "Reliability and trust"): `hippo3d run` against the simulator's live vehicle
//! (`hippo3d-sitl vehicle`, and `hippo3d-sitl spoof` beside it) on loopback, one row per fault or combination of
//! faults, ~20 s each. The rows run one after the other: they are real time, and side by side on a small machine
//! they would starve each other's camera and vision. Every row checks the invariants (the companion exits cleanly,
//! nothing non-finite reaches the autopilot, `usec` never decreases, the dive log reads back finished), then its own
//! expectations, and prints its figures (`eprintln!`, so `--nocapture` shows them). A failing row does not stop the
//! others: the test fails at the end, naming every failed row. `HIPPO3D_FAULT_ROWS=a,e` runs only those rows.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::panic::AssertUnwindSafe;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::sitl_binary;

/// How the link is laid out.
#[derive(Clone, Copy)]
enum Topology {
    /// The vehicle listens on `vehicle` (port 0) and the companion connects to it with `companion` (`udpout`,
    /// `tcpout`).
    VehicleListens { vehicle: &'static str, companion: &'static str },
    /// The companion listens on a free loopback UDP port (`udpin`), the vehicle sends to it (`udpout`), and with
    /// `spoofer` a `hippo3d-sitl spoof` sends to it too, once the real autopilot has been heard.
    CompanionListens { spoofer: bool },
}

/// How the companion stops.
#[derive(Clone, Copy)]
enum Stop {
    /// By itself, a second after the vehicle (`--duration`).
    Duration,
    /// With SIGTERM this long after it started (no `--duration`).
    Sigterm { after_s: f64 },
}

/// One row of the matrix. In the arguments, `FRAMES` is the row's camera directory, `CAMERA` is `dir:FRAMES`, and
/// `WL` is the Water Linked DVL address the vehicle announced (`wl:HOST:PORT`).
struct Row {
    name: &'static str,
    /// A scenario of sitl/scenarios.
    scenario: &'static str,
    /// The vehicle's run, seconds.
    vehicle_s: f64,
    topology: Topology,
    vehicle_args: &'static [&'static str],
    run_args: &'static [&'static str],
    stop: Stop,
    /// What the companion must have done.
    check: fn(&Outcome),
}

/// What a row produced.
struct Outcome {
    /// The vehicle's report.
    vehicle: Value,
    /// The companion's summary (`hippo3d run --json`).
    companion: Value,
    /// `hippo3d map` of the dive log.
    log: Value,
    /// The companion's log lines (RUST_LOG=info): its events and warnings.
    stderr: String,
    /// With `Stop::Sigterm`: seconds from the signal to the exit.
    stopped_in_s: Option<f64>,
    /// The spoofer's report, when there was one.
    spoofer: Option<Value>,
    /// `hippo3d map` of the map file, when the row wrote one (`MAP` in its arguments).
    map: Option<Value>,
}

fn f(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} missing in {v}"))
}

fn requested(vehicle: &Value, id: u64) -> usize {
    vehicle["intervals_set"].as_array().unwrap().iter().filter(|p| p[0].as_u64() == Some(id)).count()
}

/// The companion's log lines containing every one of `words`.
fn lines_with<'a>(stderr: &'a str, words: &[&str]) -> Vec<&'a str> {
    stderr.lines().filter(|l| words.iter().all(|w| l.contains(w))).collect()
}

/// Seconds since the companion's first log line of each line containing `words` (log lines start with an RFC 3339
/// UTC time; the first is written at start-up).
fn times_of(stderr: &str, words: &[&str]) -> Vec<f64> {
    let seconds = |line: &str| -> Option<f64> {
        let time = line.split_whitespace().next()?.split_once('T')?.1.trim_end_matches('Z');
        let mut hms = time.split(':').map(|x| x.parse::<f64>().ok());
        Some(hms.next()?? * 3600.0 + hms.next()?? * 60.0 + hms.next()??)
    };
    let Some(first) = stderr.lines().find_map(seconds) else { return Vec::new() };
    lines_with(stderr, words).into_iter().filter_map(seconds).map(|t| ((t - first) * 10.0).round() / 10.0).collect()
}

/// Waits for a child, killing it after `limit` (a test never hangs).
fn wait(mut child: Child, limit: Duration, what: &str) -> (ExitStatus, Vec<u8>) {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not stop within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    (out.status, out.stdout)
}

/// A row's processes; those still running when a row panics half-way are killed.
#[derive(Default)]
struct Children {
    vehicle: Option<Child>,
    companion: Option<Child>,
    spoofer: Option<Child>,
}

impl Drop for Children {
    fn drop(&mut self) {
        for child in [&mut self.vehicle, &mut self.companion, &mut self.spoofer].into_iter().flatten() {
            if child.try_wait().ok().flatten().is_none() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
}

/// The first line of the vehicle: `listening KIND:HOST:PORT[ …][ wl-dvl HOST:PORT]`; returns (HOST:PORT, wl).
fn announced(vehicle: &mut Child) -> (String, Option<String>) {
    let mut line = String::new();
    BufReader::new(vehicle.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    let addr = line.split_whitespace().nth(1).and_then(|a| a.split_once(':')).map(|(_, a)| a.to_string());
    let addr = addr.unwrap_or_else(|| panic!("vehicle said {line:?}"));
    let wl = line.split_whitespace().skip_while(|w| *w != "wl-dvl").nth(1).map(|a| format!("wl:{a}"));
    (addr, wl)
}

fn run_row(row: &Row, dir: &Path) -> Outcome {
    let frames = dir.join("frames");
    let report = dir.join("vehicle.json");
    let mcap = dir.join("dive.mcap");
    let stderr_path = dir.join("companion.log");
    let frames_text = frames.to_str().unwrap().to_string();
    let vehicle_args: Vec<String> = row.vehicle_args.iter().map(|a| a.replace("FRAMES", &frames_text)).collect();
    if row.vehicle_args.contains(&"FRAMES") {
        std::fs::create_dir_all(&frames).unwrap();
    }
    let mut children = Children::default();
    let vehicle = |link: &str| {
        Command::new(sitl_binary())
            .args(["vehicle", "--duration", &row.vehicle_s.to_string(), "--link", link, "--scenario"])
            .arg(common::scenario(row.scenario))
            .arg("--report")
            .arg(&report)
            .args(&vehicle_args)
            .stdout(Stdio::piped())
            .stderr(File::create(dir.join("vehicle.log")).unwrap())
            .spawn()
            .unwrap()
    };
    let companion = |link: &str, wl: Option<&str>| {
        let args: Vec<String> = row
            .run_args
            .iter()
            .map(|a| match *a {
                "CAMERA" => format!("dir:{frames_text}"),
                "MAP" => dir.join("map.h3m").display().to_string(),
                "WL" => wl.expect("the vehicle serves no Water Linked DVL").to_string(),
                other => other.to_string(),
            })
            .collect();
        let mut command = Command::new(env!("CARGO_BIN_EXE_hippo3d"));
        command.args(["run", "--json", "--link", link, "--mcap"]).arg(&mcap).args(args);
        if let Stop::Duration = row.stop {
            // A little longer than the vehicle, which started first (or, listening, starts half a second later).
            command.args(["--duration", &(row.vehicle_s + 1.5).to_string()]);
        }
        command
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdout(Stdio::piped())
            .stderr(File::create(&stderr_path).unwrap())
            .spawn()
            .unwrap()
    };
    match row.topology {
        Topology::VehicleListens { vehicle: listen, companion: kind } => {
            let v = children.vehicle.insert(vehicle(listen));
            let (addr, wl) = announced(v);
            children.companion = Some(companion(&format!("{kind}:{addr}"), wl.as_deref()));
        }
        Topology::CompanionListens { spoofer: with_spoofer } => {
            let port = common::free_udp_port();
            children.companion = Some(companion(&format!("udpin:127.0.0.1:{port}"), None));
            std::thread::sleep(Duration::from_millis(500));
            let v = children.vehicle.insert(vehicle(&format!("udpout:127.0.0.1:{port}")));
            let _ = announced(v);
            if with_spoofer {
                // After the autopilot's first HEARTBEAT (at once, then 1 Hz): the companion takes the first autopilot
                // it hears, so a spoofer heard first would be taken for it (see the reply to issue 13).
                std::thread::sleep(Duration::from_millis(1500));
                let s = Command::new(sitl_binary())
                    .args(["spoof", "--link", &format!("udpout:127.0.0.1:{port}")])
                    .args(["--duration", &(row.vehicle_s - 2.0).to_string(), "--rate-hz", "50", "--scenario"])
                    .arg(common::scenario(row.scenario))
                    .stdout(Stdio::piped())
                    .stderr(Stdio::null())
                    .spawn()
                    .unwrap();
                children.spoofer = Some(s);
            }
        }
    }
    let started = Instant::now();
    let mut stopped_in_s = None;
    let limit = Duration::from_secs_f64(row.vehicle_s + 30.0);
    let (status, stdout) = match row.stop {
        Stop::Duration => wait(children.companion.take().unwrap(), limit, "hippo3d run"),
        Stop::Sigterm { after_s } => {
            std::thread::sleep(Duration::from_secs_f64(after_s).saturating_sub(started.elapsed()));
            let pid = children.companion.as_ref().unwrap().id().to_string();
            let kill = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
            assert!(kill.success(), "kill -TERM {pid}");
            let signalled = Instant::now();
            let out = wait(children.companion.take().unwrap(), Duration::from_secs(10), "hippo3d run after SIGTERM");
            stopped_in_s = Some(signalled.elapsed().as_secs_f64());
            out
        }
    };
    let stderr = std::fs::read_to_string(&stderr_path).unwrap_or_default();
    let (vehicle_status, _) = wait(children.vehicle.take().unwrap(), limit, "hippo3d-sitl vehicle");
    let spoofer = children.spoofer.take().map(|s| {
        let (spoof_status, out) = wait(s, limit, "hippo3d-sitl spoof");
        assert!(spoof_status.success(), "spoof failed");
        serde_json::from_slice::<Value>(&out).expect("the spoofer's JSON report")
    });
    let tail: String =
        stderr.lines().rev().take(30).collect::<Vec<_>>().into_iter().rev().collect::<Vec<_>>().join("\n");
    assert!(status.success(), "hippo3d run exited with {status}:\n{tail}");
    assert!(vehicle_status.success(), "the vehicle exited with {vehicle_status}");
    let vehicle: Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let companion: Value = serde_json::from_slice(&stdout)
        .unwrap_or_else(|e| panic!("hippo3d run printed no JSON summary ({e}):\n{tail}"));
    let log = common::dive_log_summary(&mcap);
    let map = row.run_args.contains(&"MAP").then(|| common::dive_log_summary(&dir.join("map.h3m")));
    Outcome { vehicle, companion, log, stderr, stopped_in_s, spoofer, map }
}

/// What every row must hold, whatever its faults.
fn invariants(o: &Outcome) {
    let v = &o.vehicle;
    assert!(f(v, "estimates") > 0.0, "no estimate reached the vehicle: {v}");
    assert_eq!(f(v, "non_finite_estimates"), 0.0, "a non-finite estimate was sent");
    assert_eq!(f(v, "non_increasing_usec"), 0.0, "usec went back");
    assert_eq!(v["estimate_senders"], serde_json::json!([[1, 197]]), "{v}");
    // The dive log reads back whole, finished on the way out.
    assert_eq!(o.log["finished"], Value::Bool(true), "dive log: {}", o.log);
    assert_eq!(f(&o.log, "undecodable"), 0.0, "dive log: {}", o.log);
    let pose = &o.log["topics"]["/hippo3d/pose"];
    assert!(pose["messages"].as_u64().unwrap_or(0) > 0 && pose["monotonic"] == Value::Bool(true), "{}", o.log);
}

/// The figures every row prints.
fn common_figures(o: &Outcome) -> String {
    let (v, c) = (&o.vehicle, &o.companion);
    format!(
        "estimates {} (companion {}), {:.1} Hz, longest gap {:.2} s, last at {:.1} s, rms {:.3} m (dead reckoning \
         {:.3} m), steps {}, bad frames {}, output stops {}, resets seen {}",
        v["estimates"],
        c["companion"]["estimates"],
        f(v, "estimate_rate_hz"),
        f(v, "max_estimate_gap_s"),
        f(v, "last_estimate_s"),
        f(v, "rms_error_m"),
        f(v, "dead_reckoning_rms_m"),
        c["companion"]["steps"],
        c["bad_frames"],
        c["companion"]["output_stops"],
        v["reset_counter_changes"],
    )
}

fn rows() -> Vec<Row> {
    vec![
        Row {
            // The camera is unplugged for 7 s, and for the last 4 s of it the DVL loses bottom lock too: the 4 s
            // without DVL are bridged (companion.max_propagation_s = 5 s), so the estimates never stop.
            name: "a_camera_and_dvl_loss_overlapping",
            scenario: "short",
            vehicle_s: 20.0,
            topology: Topology::VehicleListens { vehicle: "udpin:127.0.0.1:0", companion: "udpout" },
            vehicle_args: &["--frames-out", "FRAMES", "--camera-loss", "5:7", "--dvl-loss", "8:4"],
            run_args: &["--camera", "CAMERA"],
            stop: Stop::Duration,
            check: |o| {
                let (v, c) = (&o.vehicle, &o.companion);
                let lost = lines_with(&o.stderr, &["camera", "lost"]);
                let back = lines_with(&o.stderr, &["camera", "back"]);
                eprintln!(
                    "  camera frames written {}, read {}, views {}; camera lost at {:?} s, back at {:?} s of the \
                     companion's run; rejected inputs {}",
                    v["frames_written"],
                    c["camera_frames"],
                    c["views"],
                    times_of(&o.stderr, &["camera", "lost"]),
                    times_of(&o.stderr, &["camera", "back"]),
                    c["rejected_inputs"]
                );
                assert!(f(v, "max_estimate_gap_s") < 1.0, "the estimates stopped in the DVL gap: {v}");
                assert_eq!(f(&c["companion"], "output_stops"), 0.0, "{c}");
                assert!(f(v, "last_estimate_s") > 18.0, "{v}");
                assert!(!lost.is_empty(), "no \"camera … lost\" event");
                assert!(!back.is_empty(), "no \"camera … back\" event");
                assert!(f(c, "camera_frames") > 10.0 && f(c, "views") >= 3.0, "{c}");
                // The vehicle's own sum of its DVL deltas loses the 4 s of motion; the bridge keeps most of it.
                let (rms, dr) = (f(v, "rms_error_m"), f(v, "dead_reckoning_rms_m"));
                assert!(rms < dr + 0.1 && rms < 0.5, "rms {rms} m vs dead reckoning {dr} m");
            },
        },
        Row {
            // On TCP: the link goes silent for 4 s, the autopilot reboots in the middle of that (so the companion
            // learns of the reboot only from time_boot_ms when the link comes back), and the DVL loses bottom lock
            // for 3 s right after: 7 s without DVL, past the bridge, so the output stops and resumes with a reset.
            name: "b_link_loss_with_reboot_inside_then_dvl_loss",
            scenario: "short",
            vehicle_s: 20.0,
            topology: Topology::VehicleListens { vehicle: "tcpin:127.0.0.1:0", companion: "tcpout" },
            vehicle_args: &["--drop-link", "5:4", "--reboot-at", "7", "--dvl-loss", "9:3"],
            run_args: &[],
            stop: Stop::Duration,
            check: |o| {
                let (v, c) = (&o.vehicle, &o.companion);
                let s = &c["companion"];
                eprintln!(
                    "  autopilot lost {} / regained {} / rebooted {}; rates requested {}/{}/{} times; link downs {}",
                    s["autopilot_lost"],
                    s["autopilot_regained"],
                    s["autopilot_reboots"],
                    requested(v, 30),
                    requested(v, 137),
                    requested(v, 132),
                    c["link_downs"]
                );
                assert!(f(s, "autopilot_lost") >= 1.0 && f(s, "autopilot_regained") >= 1.0, "{c}");
                assert_eq!(f(s, "autopilot_reboots"), 1.0, "the reboot during the silence: {c}");
                // Start-up redone after the silence and the reboot (which forgot the rates).
                for id in [30, 137, 132] {
                    assert!(requested(v, id) >= 2, "message {id} requested at start and again after: {v}");
                }
                assert!(f(s, "output_stops") >= 1.0, "{c}");
                assert!(f(v, "reset_counter_changes") >= 1.0, "{v}");
                // The estimates came back once the DVL did (12 s) and went on to the end.
                assert!(f(v, "last_estimate_s") > 18.0, "{v}");
                assert!(f(v, "rms_error_m") < 1.5, "{v}");
            },
        },
        Row {
            // 500 malformed frames at once 11 s in, as the vehicle comes back along its line (it turns at 8.3 s):
            // the views of the way out are recognised and close loops from about 10 s on, as the burst arrives.
            name: "c_malformed_burst_at_the_loop_closure",
            scenario: "out-and-back",
            vehicle_s: 20.0,
            topology: Topology::VehicleListens { vehicle: "udpin:127.0.0.1:0", companion: "udpout" },
            vehicle_args: &["--frames-out", "FRAMES", "--malformed-burst", "11:500"],
            run_args: &["--camera", "CAMERA"],
            stop: Stop::Duration,
            check: |o| {
                let (v, c) = (&o.vehicle, &o.companion);
                eprintln!(
                    "  malformed sent {}, companion bad frames {} (runs of bad bytes); loop closures {} (log events \
                     {}, at {:?} s of the companion's run); views {} recognised {} templates {}",
                    v["malformed_sent"],
                    c["bad_frames"],
                    c["companion"]["loop_closures"],
                    o.log["loop_closure_events"],
                    times_of(&o.stderr, &["loop closure"]),
                    c["views"],
                    c["views_recognised"],
                    c["templates"]
                );
                assert_eq!(f(v, "malformed_sent"), 500.0, "{v}");
                // Consecutive bad frames are one run of bad bytes to the splitter (src/io/frames.rs): ≥ 1.
                assert!(f(c, "bad_frames") >= 1.0, "{c}");
                assert!(f(v, "max_estimate_gap_s") < 0.5 && f(v, "last_estimate_s") > 18.0, "{v}");
                assert!(f(&c["companion"], "loop_closures") >= 1.0, "no loop closed on the way back: {c}");
                assert!(f(v, "rms_error_m") < 0.5, "{v}");
            },
        },
        Row {
            // SIGTERM 9 s into a session writing its dive log and, at the end, its map: both are written whole.
            name: "d_sigterm_while_writing_the_dive_log",
            scenario: "short",
            vehicle_s: 13.0,
            topology: Topology::VehicleListens { vehicle: "udpin:127.0.0.1:0", companion: "udpout" },
            vehicle_args: &[],
            run_args: &["--map-out", "MAP"],
            stop: Stop::Sigterm { after_s: 9.0 },
            check: |o| {
                let (v, c) = (&o.vehicle, &o.companion);
                let stopped_in = o.stopped_in_s.unwrap();
                eprintln!(
                    "  exited {stopped_in:.2} s after SIGTERM; statustexts {}; dive log {:.1} s, {} poses",
                    v["statustexts"], o.log["duration_s"], o.log["topics"]["/hippo3d/pose"]["messages"]
                );
                assert!(stopped_in < 3.0, "took {stopped_in:.2} s to stop");
                let texts: Vec<&str> = v["statustexts"].as_array().unwrap().iter().filter_map(Value::as_str).collect();
                assert!(texts.contains(&"Hippo3D stopped"), "{texts:?}");
                assert!(f(&c["companion"], "estimates") > 100.0, "{c}");
                assert!(f(v, "last_estimate_s") < 10.0, "estimates after the stop: {v}");
                assert!(o.log["topics"]["/hippo3d/pose"]["messages"].as_u64().unwrap() > 100, "{}", o.log);
                // The map file reads back: the experiences of the session, one dive.
                let map = o.map.as_ref().expect("the map was written");
                assert!(map["experiences"].as_u64().unwrap() >= 1, "{map}");
                assert_eq!(map["dives"].as_array().unwrap().len(), 1, "{map}");
                assert_eq!(map["experiences"], c["experiences"], "{map}");
            },
        },
        Row {
            // A spoofer on the companion's UDP port: attitude turned by 90° from 1/2 and 255/190, a PX4-looking
            // HEARTBEAT from 1/2, an absurd depth from 1/2, another system's DVL deltas, refusals of our commands.
            name: "e_spoofer_on_the_udp_link",
            scenario: "short",
            vehicle_s: 20.0,
            topology: Topology::CompanionListens { spoofer: true },
            vehicle_args: &[],
            run_args: &[],
            stop: Stop::Duration,
            check: |o| {
                let (v, c) = (&o.vehicle, &o.companion);
                let s = &c["companion"];
                let ignored = &s["ignored"];
                let found = lines_with(&o.stderr, &["autopilot found"]);
                eprintln!(
                    "  spoofer sent {}; ignored {ignored}; depth from {}; {found:?}",
                    o.spoofer.as_ref().map_or(Value::Null, |s| s["messages_sent"].clone()),
                    s["depth_source"]
                );
                // The estimates went to the autopilot, not to the spoofer: nearly all of them arrive, at 20 Hz.
                let (got, sent) = (f(v, "estimates"), f(s, "estimates"));
                assert!(got >= 0.9 * sent && sent > 300.0, "{got} of {sent} estimates reached the vehicle");
                let rate = f(v, "estimate_rate_hz");
                assert!((18.0..=22.0).contains(&rate), "estimate rate {rate} Hz");
                // As good as a clean run (tests/live.rs): nothing of the spoofer's was believed.
                let (rms, dr) = (f(v, "rms_error_m"), f(v, "dead_reckoning_rms_m"));
                assert!(rms < 0.3 && rms < dr + 0.1, "rms {rms} m vs dead reckoning {dr} m");
                for key in [
                    "ATTITUDE from 1/2",
                    "ATTITUDE from 255/190",
                    "SCALED_PRESSURE2 from 1/2",
                    "VISION_POSITION_DELTA from 255/190",
                    "COMMAND_ACK from 255/190",
                ] {
                    assert!(ignored[key].as_u64().unwrap_or(0) > 0, "{key} not counted as ignored: {ignored}");
                }
                assert!(ignored["ATTITUDE from 1/2"].as_u64().unwrap() > 500, "{ignored}");
                // The autopilot is still the real one (ArduPilot, 1/1); its depth sensor too.
                assert_eq!(found.len(), 1, "{found:?}");
                assert!(found[0].contains("ArduPilot, system 1 component 1"), "{found:?}");
                assert_eq!(s["depth_source"], "scaled_pressure2", "{c}");
                assert_eq!(f(s, "intervals_refused"), 0.0, "a spoofed refusal was believed: {c}");
                assert_eq!(f(s, "autopilot_lost"), 0.0, "{c}");
            },
        },
        Row {
            // A Water Linked DVL on the old json_v1 protocol, with a 2 s loss of bottom lock (json_v1 reports with
            // velocity_valid false).
            name: "f_water_linked_dvl_on_json_v1",
            scenario: "short",
            vehicle_s: 20.0,
            topology: Topology::VehicleListens { vehicle: "tcpin:127.0.0.1:0", companion: "tcpout" },
            vehicle_args: &["--wl-dvl", "127.0.0.1:0", "--wl-json-v1", "--dvl-loss", "10:2"],
            run_args: &["--dvl", "WL"],
            stop: Stop::Duration,
            check: |o| {
                let (v, c) = (&o.vehicle, &o.companion);
                let warned = lines_with(&o.stderr, &["json_v1"]);
                eprintln!(
                    "  DVL reports sent {}, read {} ({} bad lines); rejected {}; json_v1 warnings {}",
                    v["wl_reports_sent"],
                    c["dvl_reports"],
                    c["dvl_bad_lines"],
                    c["rejected_inputs"],
                    warned.len()
                );
                assert!(f(&c["companion"], "steps") > 60.0, "{c}");
                assert!(f(c, "dvl_reports") > 60.0 && f(c, "dvl_bad_lines") == 0.0, "{c}");
                assert!(c["rejected_inputs"]["dvl velocity invalid"].as_u64().unwrap_or(0) >= 5, "{c}");
                assert_eq!(warned.len(), 1, "warned once: {warned:?}");
                assert!(f(v, "rms_error_m") < 0.3, "{v}");
            },
        },
    ]
}

#[test]
fn fault_matrix() {
    let only: Option<Vec<String>> =
        std::env::var("HIPPO3D_FAULT_ROWS").ok().map(|s| s.split(',').map(|r| r.trim().to_string()).collect());
    let mut failed = Vec::new();
    let started = Instant::now();
    for row in rows() {
        let letter = &row.name[..1];
        if only.as_ref().is_some_and(|o| !o.iter().any(|r| r == letter || r == row.name)) {
            continue;
        }
        let dir = std::env::temp_dir().join(format!("hippo3d-faults-{}-{}", row.name, std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let row_started = Instant::now();
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
            let o = run_row(&row, &dir);
            eprintln!("{} ({:.1} s): {}", row.name, row_started.elapsed().as_secs_f64(), common_figures(&o));
            invariants(&o);
            (row.check)(&o);
        }));
        match result {
            Ok(()) => {
                let _ = std::fs::remove_dir_all(&dir);
            }
            Err(e) => {
                let why = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                eprintln!("{} FAILED: {why} (files kept in {})", row.name, dir.display());
                failed.push(row.name);
            }
        }
    }
    eprintln!("fault matrix: {:.0} s", started.elapsed().as_secs_f64());
    assert!(failed.is_empty(), "failed rows: {failed:?}");
}
