//! Maps that outlive a dive: `--map-out` after dive 1 of a site, `--map-in` for dive 2 starting elsewhere on it
//! (found on the map, then navigating in the map's frame), the same bytes on every save, and a clear refusal of every
//! map that does not fit.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use hippo3d::config::ProgramParams;
use hippo3d::io::map_file::{MapFile, MapFileError, FORMAT_VERSION};
use hippo3d::vision::frontend::ViewFrontEnd;
use serde_json::Value;

mod common;

/// Dive 1 of the `revisit` site, and dive 2: another seed's path noise, the same world, from waypoint 2.
fn dives() -> &'static (PathBuf, PathBuf) {
    static DIVES: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    DIVES.get_or_init(|| {
        let first = common::generate("revisit", "map-dive1", true);
        // revisit.toml has no [world] seed: its world is seed 1's.
        let args = ["--seed", "12", "--world-seed", "1", "--start-waypoint", "2"];
        let second = common::generate_with("revisit", "map-dive2", true, &args);
        (first, second)
    })
}

fn replay(dive: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("replay")
        .arg(dive.join("dive.tlog"))
        .arg("--frames")
        .arg(dive.join("frames"))
        .args(args)
        .arg("--json")
        .output()
        .unwrap()
}

fn ok(out: &Output) -> Value {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Dive 1's map (written once for the tests that read it).
fn first_map() -> &'static PathBuf {
    static MAP: OnceLock<PathBuf> = OnceLock::new();
    MAP.get_or_init(|| {
        let map = dives().0.join("site.h3m");
        let summary = ok(&replay(&dives().0, &["--map-out", map.to_str().unwrap()]));
        assert_eq!(summary["map"]["written"], map.to_str().unwrap());
        map
    })
}

/// TUM lines: (UNIX s, [x, y, z]).
fn tum(path: &Path) -> Vec<(f64, [f64; 3])> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            (v[0], [v[1], v[2], v[3]])
        })
        .collect()
}

#[test]
fn a_second_dive_from_elsewhere_is_found_on_the_first_dives_map() {
    let (first, second) = dives();
    let estimate = second.join("on-map.tum");
    let grown = second.join("grown.h3m");
    let args = ["--map-in", first_map().to_str().unwrap(), "--map-out", grown.to_str().unwrap()];
    let summary = ok(&replay(second, &[&args[..], &["--trajectory", estimate.to_str().unwrap()]].concat()));
    let map = &summary["map"];
    eprintln!("{map}");
    let found_after_m = map["relocalised_after_m"].as_f64().expect("found on the map");
    assert!(found_after_m < 20.0, "found after {found_after_m:.1} m");
    assert_eq!(summary["resets"].as_u64().unwrap(), 1, "one reset: the move onto the map");
    // In the site frame: the estimate is in dive 1's map frame, whose origin is dive 1's start.
    let start1 = tum(&first.join("truth-site.tum"))[0].1;
    let truth = tum(&second.join("truth-site.tum"));
    let found_at = tum(&estimate)[0].0 + map["relocalised_after_s"].as_f64().unwrap() + 1.0;
    let errors: Vec<f64> = tum(&estimate)
        .iter()
        .filter(|(t, _)| *t > found_at)
        .filter_map(|(t, p)| {
            let i = truth.partition_point(|(s, _)| s < t);
            let (s, q) = truth.get(i)?;
            ((s - t).abs() < 0.05).then(|| ((0..3).map(|k| (p[k] + start1[k] - q[k]).powi(2)).sum::<f64>()).sqrt())
        })
        .collect();
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    eprintln!("found after {found_after_m:.1} m; on the map: RMS error {rms:.2} m over {} estimates", errors.len());
    assert!(errors.len() > 1000 && rms < 1.0, "RMS {rms:.2} m in the site frame");
    // The map grew with dive 2 and knows both dives.
    let grown = common::dive_log_summary(&grown);
    assert_eq!(grown["dives"].as_array().unwrap().len(), 2, "{grown}");
    assert!(grown["experiences"].as_u64() >= Some(map["loaded_experiences"].as_u64().unwrap()));
}

#[test]
fn nothing_is_sent_before_the_fix_when_so_configured() {
    let (_, second) = dives();
    let params = second.join("nothing-before-fix.toml");
    std::fs::write(&params, "[map]\npublish_before_fix = \"nothing\"\n").unwrap();
    let estimate = second.join("after-fix.tum");
    let args = ["--params", params.to_str().unwrap(), "--map-in", first_map().to_str().unwrap()];
    let summary = ok(&replay(second, &[&args[..], &["--trajectory", estimate.to_str().unwrap()]].concat()));
    let dead_reckoning_start = tum(&second.join("truth.tum"))[0].0;
    let found_after_s = summary["map"]["relocalised_after_s"].as_f64().expect("found");
    let first_sent = tum(&estimate)[0].0;
    assert!(first_sent >= dead_reckoning_start + found_after_s - 0.05, "{first_sent} vs found after {found_after_s}");
}

#[test]
fn save_load_and_save_again_give_the_same_bytes() {
    let bytes = std::fs::read(first_map()).unwrap();
    let map = MapFile::from_bytes(&bytes, "site.h3m").unwrap();
    assert_eq!(map.to_bytes().unwrap(), bytes);
    let again = MapFile::from_bytes(&map.to_bytes().unwrap(), "again").unwrap();
    assert_eq!(again, map, "the whole state, templates and dives come back as they were");
    let summary = common::dive_log_summary(first_map());
    assert_eq!(summary["templates"].as_u64().unwrap() as usize, map.templates.len());
    assert!(summary["experiences"].as_u64().unwrap() > 10, "{summary}");
    let per_100 = bytes.len() as f64 * 1e-6 * 100.0 / summary["experiences"].as_f64().unwrap();
    let compressed = |v: Vec<u8>| zstd::bulk::compress(&v, 9).unwrap().len() as f64 * 1e-6;
    let slam = compressed(postcard::to_stdvec(&map.slam).unwrap());
    let cells = compressed(postcard::to_stdvec(map.slam.pose_cells()).unwrap());
    let templates = compressed(postcard::to_stdvec(&map.templates).unwrap());
    eprintln!(
        "map: {} bytes, {per_100:.2} MB per 100 experiences; compressed alone: SLAM state {slam:.2} MB (pose cells \
         {cells:.2} MB), templates {templates:.2} MB ({} of them)",
        bytes.len(),
        map.templates.len()
    );
}

#[test]
fn every_broken_map_is_refused_naming_its_cause() {
    let bytes = std::fs::read(first_map()).unwrap();
    let refused = |b: &[u8]| MapFile::from_bytes(b, "m").unwrap_err();
    assert!(matches!(refused(b"{\"experiences\": []}"), MapFileError::NotAMap(_)));
    assert!(matches!(refused(&bytes[..bytes.len() / 2]), MapFileError::Truncated { .. }));
    assert!(matches!(refused(&bytes[..20]), MapFileError::Truncated { .. }));
    let mut corrupt = bytes.clone();
    let at = bytes.len() - 100;
    corrupt[at] ^= 0x40;
    assert!(matches!(refused(&corrupt), MapFileError::Corrupt(_)));
    let mut newer = bytes.clone();
    let version = FORMAT_VERSION + 1;
    newer[12..16].copy_from_slice(&version.to_le_bytes());
    let e = refused(&newer);
    assert!(matches!(e, MapFileError::Version { found, .. } if found == version), "{e}");
    assert!(e.to_string().contains(&format!("format version {version}")), "{e}");
}

#[test]
fn a_map_of_another_vocabulary_or_network_does_not_fit() {
    let map = MapFile::load(first_map()).unwrap();
    let fits = |toml: &str| {
        let params = ProgramParams::from_toml_str(toml).unwrap();
        let mut vision = params.vision.clone();
        vision.vocabulary = Path::new(env!("CARGO_MANIFEST_DIR")).join(vision.vocabulary_path()).display().to_string();
        let front = ViewFrontEnd::from_params(&vision).unwrap();
        map.check_fits("m", &params.slam, &front)
    };
    fits("").unwrap();
    let e = fits("[vision]\ndetector = \"orb\"\n").unwrap_err();
    assert!(matches!(e, MapFileError::Vocabulary { .. }), "{e}");
    let e = fits("[pose_cells]\nn_x = 31\n").unwrap_err();
    assert!(matches!(e, MapFileError::Incompatible { what: "pose-cell parameters", .. }), "{e}");
    assert!(e.to_string().contains("n_x = 21 in the map (this run: 31)"), "{e}");
    // Settings that do not shape the network are this run's own.
    fits("[relocalisation]\nfix_recognitions = 4\n[uncertainty]\nper_metre = 0.03\n").unwrap();
}

#[test]
fn a_map_that_does_not_load_warns_and_starts_empty_unless_required() {
    let (first, _) = dives();
    let broken = first.join("broken.h3m");
    std::fs::write(&broken, &std::fs::read(first_map()).unwrap()[..1000]).unwrap();
    let summary = ok(&replay(first, &["--map-in", broken.to_str().unwrap()]));
    assert!(summary["map"]["refused"].as_str().unwrap().contains("truncated"), "{summary}");
    assert!(summary["estimates"].as_u64().unwrap() > 1000, "it navigated on an empty map");
    let out = replay(first, &["--map-in", broken.to_str().unwrap(), "--require-map"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("truncated") && stderr.contains("--require-map"), "{stderr}");
}
