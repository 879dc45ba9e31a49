//! The dives to measure on: seed overrides, random DVL lock losses, the path's imperfections, the new sites, the
//! real-vehicle-shaped link traffic, and the existing scenarios' bytes kept as they were.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use hippo3d_sitl::generate::{generate, world_area, Generated, Options};
use hippo3d_sitl::scenario::Scenario;
use hippo3d_sitl::sensors::{self, Streams};
use hippo3d_sitl::vehicle;
use hippo3d_sitl::world::{Object, World};
use mavlink::dialects::ardupilotmega::{MavMessage, MavType};
use mavlink::{MavHeader, MavlinkReader, Message};
use nalgebra::Vector3;

fn scenario_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios").join(name)
}

fn text_of(name: &str) -> String {
    std::fs::read_to_string(scenario_path(name)).unwrap()
}

fn out_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hippo3d-sitl-scenarios-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn dive(text: &str, tag: &str) -> (Scenario, Generated, PathBuf) {
    let scenario = Scenario::from_toml(text).unwrap();
    let dir = out_dir(tag);
    let g = generate(&scenario, text, &dir, Options { frames: false, progress: false }).unwrap();
    (scenario, g, dir)
}

/// One .tlog record: its stamp, and the frame's header and message, or `None` when the frame does not parse (a bad
/// checksum).
type Record = (u64, Option<(MavHeader, MavMessage)>);

/// Reads a .tlog record by record (8-byte big-endian µs, then one MAVLink 2 frame, its length from its header).
fn read_tlog(path: &Path) -> Vec<Record> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let t = u64::from_be_bytes(bytes[at..at + 8].try_into().unwrap());
        let frame = &bytes[at + 8..];
        assert_eq!(frame[0], 0xFD, "MAVLink 2 frame at byte {}", at + 8);
        let len = 12 + frame[1] as usize + if frame[2] & 1 == 1 { 13 } else { 0 };
        let parsed = MavlinkReader::new(&frame[..len]).read_any_message::<MavMessage>().ok();
        out.push((t, parsed));
        at += 8 + len;
    }
    out
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3))
}

#[test]
fn existing_scenarios_give_the_same_bytes_as_before() {
    // Recorded from the simulator before the new options existed: every new key defaults to "off", so these dives
    // must not change. (If a change to short.toml's dive is intended, record the new values here.)
    for (name, tlog, truth) in [
        ("short.toml", (358_755, 0x0c1c_96c2_3e2c_34a0), (488_517, 0xba90_e861_bc33_04b4)),
        ("revisit.toml", (467_258, 0x3182_cf9a_b6b5_b837), (633_925, 0x827a_0ee9_0da2_d7d2)),
    ] {
        let (_, _, dir) = dive(&text_of(name), &format!("golden-{name}"));
        for (file, (len, hash)) in [("dive.tlog", tlog), ("truth.tum", truth)] {
            let bytes = std::fs::read(dir.join(file)).unwrap();
            assert_eq!((bytes.len(), fnv1a(&bytes)), (len, hash), "{name}: {file} changed");
        }
        assert_eq!(std::fs::read_to_string(dir.join("scenario.toml")).unwrap(), text_of(name));
    }
}

#[test]
fn a_seed_override_replaces_both_seeds_and_is_written_into_the_copy() {
    let text = text_of("short.toml");
    let (plain, same) = Scenario::with_seeds(&text, None, None).unwrap();
    assert_eq!(same, text, "no override: the text is copied as it is");
    let (s, copy) = Scenario::with_seeds(&text, Some(9), None).unwrap();
    assert_eq!((s.seed, s.world.seed), (9, 9));
    assert_eq!(Scenario::from_toml(&copy).unwrap(), s, "the copy regenerates the same dive");
    assert_eq!(s.path, plain.path);
    let (w, copy) = Scenario::with_seeds(&text, None, Some(4)).unwrap();
    assert_eq!((w.seed, w.world.seed), (plain.seed, 4));
    assert_eq!(Scenario::from_toml(&copy).unwrap(), w);
    let (both, copy) = Scenario::with_seeds(&text_of("pipeline.toml"), Some(12), Some(3)).unwrap();
    assert_eq!((both.seed, both.world.seed), (12, 3));
    assert_eq!(Scenario::from_toml(&copy).unwrap(), both);
    // A layout the line editor does not know (the seed in an inline table) falls back to writing the scenario out.
    let inline = text.replace("name = \"short\"", "name = \"short\"\nworld = { seed = 2 }");
    let (s, copy) = Scenario::with_seeds(&inline, Some(5), None).unwrap();
    assert_eq!((s.seed, s.world.seed), (5, 5));
    assert_eq!(Scenario::from_toml(&copy).unwrap(), s);
}

#[test]
fn the_same_seed_gives_the_same_bytes_and_another_seed_another_dive() {
    let text = text_of("short.toml").replace("laps = 1", "laps = 1\nwander_m = 0.3\nspeed_variation = 0.1");
    let run = |seed: u64, tag: &str| {
        let (s, copy) = Scenario::with_seeds(&text, Some(seed), None).unwrap();
        let dir = out_dir(tag);
        generate(&s, &copy, &dir, Options { frames: false, progress: false }).unwrap();
        dir
    };
    let (a, b, c) = (run(9, "seed-a"), run(9, "seed-b"), run(10, "seed-c"));
    for f in ["dive.tlog", "truth.tum", "scenario.toml"] {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{f} differs");
    }
    for f in ["dive.tlog", "truth.tum"] {
        assert_ne!(std::fs::read(a.join(f)).unwrap(), std::fs::read(c.join(f)).unwrap(), "{f} is the same");
    }
    // The written copy, generated again, gives the same dive.
    let copy = std::fs::read_to_string(a.join("scenario.toml")).unwrap();
    let (_, _, again) = dive(&copy, "seed-again");
    for f in ["dive.tlog", "truth.tum"] {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(again.join(f)).unwrap(), "{f} differs");
    }
}

#[test]
fn the_cli_takes_seed_and_world_seed() {
    let out = out_dir("cli-seeds");
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d-sitl"))
        .args(["generate", "--no-frames", "--seed", "9", "--world-seed", "4", "--scenario"])
        .arg(scenario_path("short.toml"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(String::from_utf8_lossy(&run.stdout).contains("seed 9, world seed 4"));
    let copy = Scenario::load(&out.join("scenario.toml")).unwrap();
    assert_eq!((copy.seed, copy.world.seed), (9, 4));
}

#[test]
fn random_lock_losses_stay_in_their_bounds_and_leave_the_start_alone() {
    let text = text_of("sand.toml");
    let mut counts = Vec::new();
    for seed in 1..=300 {
        let (s, _) = Scenario::with_seeds(&text, Some(seed), None).unwrap();
        let r = s.sensors.dvl.random_dropouts.clone().unwrap();
        let losses = sensors::random_dvl_dropouts(&s, 480.0);
        for w in &losses {
            assert!(w[0] >= 30.0 && w[0] >= r.after_s, "seed {seed}: a loss at {:.1} s", w[0]);
            let length = w[1] - w[0];
            assert!(length >= r.min_s && length <= r.max_s, "seed {seed}: a loss of {length:.1} s");
        }
        for p in losses.windows(2) {
            let gap = p[1][0] - p[0][0];
            assert!(gap >= 0.5 * r.every_s && gap <= 1.5 * r.every_s, "seed {seed}: {gap:.0} s between losses");
        }
        // A longer horizon only adds later losses.
        assert!(sensors::random_dvl_dropouts(&s, 900.0).starts_with(&losses));
        counts.push(losses.len());
    }
    let mean = counts.iter().sum::<usize>() as f64 / counts.len() as f64;
    assert!((2.5..4.5).contains(&mean), "{mean:.2} losses per 480 s dive (one every 130 s)");
    assert!(counts.iter().all(|&n| n >= 1));
}

#[test]
fn the_dvl_says_nothing_during_a_random_loss_and_restarts_with_one_ping_interval() {
    let text = text_of("short.toml")
        .replace("dropouts_s = [[60.0, 63.0]]", "random_dropouts = { every_s = 30.0, min_s = 4.0, max_s = 12.0 }");
    let (scenario, g, dir) = dive(&text, "random-dvl");
    assert!(g.dvl_dropouts.len() >= 2, "{:?}", g.dvl_dropouts);
    let start = (scenario.vehicle.start_unix_s * 1e6).round() as u64;
    let deltas: Vec<(f64, u64)> = read_tlog(&dir.join("dive.tlog"))
        .into_iter()
        .filter_map(|(t, m)| match m {
            Some((_, MavMessage::VISION_POSITION_DELTA(d))) => Some(((t - start) as f64 * 1e-6, d.time_delta_usec)),
            _ => None,
        })
        .collect();
    for w in &g.dvl_dropouts {
        assert!(w[0] >= 30.0 && w[1] - w[0] >= 4.0 && w[1] - w[0] <= 12.0, "{w:?}");
        assert!(deltas.iter().all(|(t, _)| *t < w[0] || *t >= w[1]), "a DVL message during the loss {w:?}");
        let Some(after) = deltas.iter().find(|(t, _)| *t >= w[1]) else { continue };
        assert_eq!(after.1, 200_000, "after the loss {w:?} the first delta covers one ping interval");
        assert!(after.0 - w[1] < 0.2 + 1e-6, "the DVL is back within a ping of the loss's end");
    }
    // Outside the losses it runs at 5 Hz: every other delta covers one ping interval too.
    assert!(deltas.iter().all(|(_, dt)| *dt == 200_000));
}

#[test]
fn wander_and_speed_variation_change_the_path_from_seed_to_seed_within_bounds() {
    let base = text_of("short.toml").replace("laps = 1", "laps = 2");
    let plain = vehicle::fly(&Scenario::from_toml(&base).unwrap());
    let wander = base.replace("laps = 2", "laps = 2\nwander_m = 0.5");
    let fly = |text: &str, seed: u64| vehicle::fly(&Scenario::with_seeds(text, Some(seed), None).unwrap().0);
    // Off the exact path by decimetres, not metres; another seed, another path.
    let off_path = |truth: &[vehicle::TruthSample]| {
        truth
            .iter()
            .step_by(10)
            .map(|t| {
                plain.iter().step_by(2).map(|p| (p.position_ned - t.position_ned).norm()).fold(f64::INFINITY, f64::min)
            })
            .fold(0.0f64, f64::max)
    };
    for seed in 1..=3 {
        let worst = off_path(&fly(&wander, seed));
        assert!((0.15..2.5).contains(&worst), "seed {seed}: {worst:.2} m off the path at most");
    }
    assert_ne!(fly(&wander, 1).last().unwrap().position_ned, fly(&wander, 2).last().unwrap().position_ned);
    // Speeds stay within [0.5, 1.5] × cruise, and vary.
    let varied = base.replace("laps = 2", "laps = 2\nspeed_variation = 0.3\nspeed_variation_period_s = 20.0");
    let a = fly(&varied, 1);
    let off = off_path(&a);
    assert!(off < 0.5, "speed variation alone keeps the path (but for the turns): {off:.2} m");
    let speeds: Vec<f64> =
        a.windows(2).map(|w| (w[1].position_ned - w[0].position_ned).xy().norm() / (w[1].t_s - w[0].t_s)).collect();
    assert!(speeds.iter().all(|v| *v <= 1.5 * 0.4 + 1e-9));
    let cruising: Vec<f64> = speeds.iter().copied().filter(|v| *v > 0.1).collect();
    let (lo, hi) = cruising.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    assert!(hi - lo > 0.1, "speeds {lo:.2}–{hi:.2} m/s");
    assert_ne!(a.len(), fly(&varied, 2).len(), "another seed, another pace");
}

#[test]
fn a_held_heading_strafes() {
    let text = text_of("short.toml").replace("laps = 1", "laps = 1\nheading_deg = 90.0")
        + "\n[vehicle]\nstart_yaw_rad = 1.5707963267948966\n";
    let s = Scenario::from_toml(&text).unwrap();
    let truth = vehicle::fly(&s);
    for t in &truth {
        let yaw = t.euler().2;
        assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-6, "yaw {yaw} at {:.1} s", t.t_s);
    }
    // On the first leg (north) the vehicle, facing east, moves to its left: body velocity −y.
    let leg = &truth[500];
    assert!(leg.velocity_body.y < -0.3 && leg.velocity_body.x.abs() < 0.05, "{:?}", leg.velocity_body);
    assert!((truth.last().unwrap().position_ned.xy()).norm() < 1.0, "it still flies the loop");
}

#[test]
fn every_shipped_scenario_loads_and_the_new_dives_are_about_eight_minutes() {
    let mut names: Vec<String> = std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    names.sort();
    assert!(names.len() >= 9, "{names:?}");
    for name in &names {
        Scenario::load(&scenario_path(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    for name in ["quay.toml", "reef.toml", "sand.toml", "pipeline-dives.toml"] {
        let s = Scenario::load(&scenario_path(name)).unwrap();
        let truth = vehicle::fly(&s);
        let duration = truth.last().unwrap().t_s;
        assert!((440.0..=540.0).contains(&duration), "{name}: {duration:.0} s");
        assert_eq!(s.camera.rate_hz, 1.0, "{name}");
        let r = s.sensors.dvl.random_dropouts.as_ref().unwrap_or_else(|| panic!("{name}: random lock losses"));
        assert!((120.0..=160.0).contains(&r.every_s) && r.min_s == 4.0 && r.max_s == 15.0, "{name}");
        assert!(s.path.wander_m > 0.0 && s.path.speed_variation > 0.0, "{name}");
        assert!(s.sensors.attitude.yaw_rate_bias_radps.abs() > 0.0, "{name}: gyro heading drift");
        assert!((0.005..=0.011).contains(&s.sensors.dvl.scale_error.abs()), "{name}");
    }
}

#[test]
fn the_quay_camera_looks_at_the_wall_on_every_pass_in_both_directions() {
    let s = Scenario::load(&scenario_path("quay.toml")).unwrap();
    let world = World::new(&s.world, s.seabed_depth_m, world_area(&s));
    let truth = vehicle::fly(&s);
    let pitch = s.camera.pitch_down_deg.to_radians();
    let axis_body = Vector3::new(pitch.cos(), 0.0, pitch.sin());
    let (mut northward, mut southward, mut on_wall, mut looked) = (0, 0, 0, 0);
    for t in truth.iter().step_by(250) {
        let v = t.ned_from_body * t.velocity_body;
        if v.xy().norm() < 0.1 {
            continue;
        }
        looked += 1;
        if v.x > 0.0 {
            northward += 1;
        } else {
            southward += 1;
        }
        let hit = world.trace(t.position_ned, t.ned_from_body * axis_body, 30.0);
        if hit.is_some_and(|h| h.object == Object::Wall && h.range_m < 6.0) {
            on_wall += 1;
        }
    }
    assert!(northward > 20 && southward > 10, "{northward} looks going north, {southward} going south");
    assert!(on_wall as f64 >= 0.95 * looked as f64, "the wall at the image centre {on_wall} times of {looked}");
}

#[test]
fn the_reef_is_flown_over_never_into() {
    let s = Scenario::load(&scenario_path("reef.toml")).unwrap();
    let world = World::new(&s.world, s.seabed_depth_m, world_area(&s));
    let truth = vehicle::fly(&s);
    let (mut lowest, mut highest) = (f64::INFINITY, 0.0f64);
    for t in truth.iter().step_by(5) {
        let p = t.position_ned;
        let clearance = world.seabed_depth(p.x, p.y) - p.z;
        lowest = lowest.min(clearance);
        highest = highest.max(clearance);
    }
    assert!(lowest > 1.0, "{lowest:.2} m above the rock at the lowest");
    assert!(highest - lowest > 1.5, "relief under the path: {lowest:.2}–{highest:.2} m");
    // The floor's relief over the site: strong.
    let depths: Vec<f64> =
        (0..1600).map(|k| world.seabed_depth(-5.0 + (k % 40) as f64, -10.0 + (k / 40) as f64 * 0.5)).collect();
    let (lo, hi) = depths.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), d| (lo.min(*d), hi.max(*d)));
    assert!(hi - lo > 1.5, "{:.2} m of relief", hi - lo);
}

#[test]
fn the_qgc_like_link_carries_other_components_bad_checksums_and_millisecond_stamps() {
    let (s, g, dir) = dive(&text_of("qgc-like.toml"), "qgc");
    assert!((60.0..=90.0).contains(&g.duration_s), "{:.0} s", g.duration_s);
    let records = read_tlog(&dir.join("dive.tlog"));
    let bad = records.iter().filter(|(_, m)| m.is_none()).count();
    assert_eq!(bad, g.bad_crc_frames, "every corrupted frame fails its checksum, and only those");
    let fraction = bad as f64 / records.len() as f64;
    assert!(bad > 0 && (0.002..0.01).contains(&fraction), "{bad} of {} frames bad", records.len());
    assert!(records.iter().all(|(t, _)| t % 1000 == 0), "QGroundControl stamps are whole milliseconds");
    assert!(records.windows(2).all(|w| w[0].0 <= w[1].0));
    let mut heartbeats: BTreeMap<(u32, u8), (MavType, usize)> = BTreeMap::new();
    let mut counts: BTreeMap<&'static str, usize> = BTreeMap::new();
    let d = &s.sensors.depth;
    let start_depth = s.path.waypoints[0][2];
    for (_, m) in records.iter().filter_map(|(t, m)| m.as_ref().map(|m| (t, m))) {
        let (header, message) = m;
        *counts.entry(message.message_name()).or_default() += 1;
        match message {
            MavMessage::HEARTBEAT(h) => {
                let e = heartbeats.entry((header.system_id, header.component_id)).or_insert((h.mavtype, 0));
                e.1 += 1;
            }
            MavMessage::SCALED_PRESSURE(p) => {
                let depth = (p.press_abs as f64 - d.surface_pressure_hpa) * 100.0 / (d.water_density_kgpm3 * 9.80665);
                assert!((depth - start_depth).abs() < 1.5, "SCALED_PRESSURE is the water's: {depth:.2} m");
            }
            MavMessage::SCALED_PRESSURE2(p) => {
                assert!((p.press_abs - 1002.0).abs() < 0.5, "SCALED_PRESSURE2 is the enclosure's: {}", p.press_abs);
                assert_eq!(p.temperature, 3100);
            }
            _ => {}
        }
    }
    let expect = |ids: (u32, u8), mavtype: MavType| {
        let (t, n) = heartbeats.get(&ids).unwrap_or_else(|| panic!("no HEARTBEAT from {ids:?}: {heartbeats:?}"));
        assert_eq!(*t, mavtype, "{ids:?}");
        let rate = *n as f64 / g.duration_s;
        assert!((0.9..1.1).contains(&rate), "{ids:?}: {rate:.2} Hz");
    };
    expect((1, 1), MavType::MAV_TYPE_SUBMARINE);
    expect((255, 190), MavType::MAV_TYPE_GCS);
    expect((1, 100), MavType::MAV_TYPE_CAMERA);
    expect((1, 194), MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    let rate = |name: &str| counts.get(name).copied().unwrap_or(0) as f64 / g.duration_s;
    assert!((rate("SCALED_PRESSURE") - 10.0).abs() < 0.6, "{counts:?}");
    assert!((rate("SCALED_PRESSURE2") - 10.0).abs() < 0.6, "{counts:?}");
    assert_eq!(rate("SCALED_PRESSURE3"), 0.0);
}

#[test]
fn the_depth_sensor_can_be_any_instance_and_the_autopilot_takes_rates_for_its_own() {
    let text = text_of("short.toml").replace("[sensors.dvl]", "[sensors.depth]\ninstance = 3\n\n[sensors.dvl]");
    let (_, _, dir) = dive(&text, "instance-3");
    let names: Vec<&'static str> =
        read_tlog(&dir.join("dive.tlog")).into_iter().filter_map(|(_, m)| m.map(|m| m.1.message_name())).collect();
    assert!(names.contains(&"SCALED_PRESSURE3"));
    assert!(!names.contains(&"SCALED_PRESSURE2") && !names.contains(&"SCALED_PRESSURE"));
    // The live autopilot: rates for the streams it has, by their message ids; none for the other components'.
    let s = Scenario::load(&scenario_path("qgc-like.toml")).unwrap();
    let truth = vehicle::fly(&s);
    let mut streams = Streams::new(&s, &truth);
    assert!(streams.set_interval(29, 50_000.0, 0.0), "SCALED_PRESSURE (the depth)");
    assert!(streams.period_s(29).is_some_and(|p| (p - 0.05).abs() < 1e-9));
    assert!(streams.set_interval(137, 200_000.0, 0.0), "SCALED_PRESSURE2 (the enclosure)");
    assert!(!streams.set_interval(143, 100_000.0, 0.0), "no SCALED_PRESSURE3 here");
    assert!(!streams.set_interval(0, 100_000.0, 0.0), "heartbeats are not the autopilot's to change");
    let first = streams.emit_until(2.0);
    assert!(first.iter().any(|m| (m.system, m.component) == (255, 190)));
    // Bad checksums are the tlog's and the link's, not the streams'.
    assert!(first.iter().all(|m| m.message.message_id() != 0 || m.system == 1 || m.system == 255));
    // Validation: the two barometers on one instance is refused.
    let clash = text_of("qgc-like.toml").replace("enclosure_instance = 2", "enclosure_instance = 1");
    assert!(Scenario::from_toml(&clash).unwrap_err().to_string().contains("enclosure_instance"));
}
