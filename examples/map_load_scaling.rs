//! How long a map file of N experiences takes to load, and how big it is: a synthetic survey (a lawnmower over the
//! site at 0.5 m/s, a new template every 2 m, each with `vision.verify_keypoints` SIFT-like keypoints and a
//! 300-word histogram) is mapped by the real SLAM, saved with `MapFile::save`, and read back with `MapFile::load`
//! (checksum, decoding and the state's checks), as `--map-in` does.
//!
//! `cargo run --release --example map_load_scaling -- [--experiences 1000,10000] [--repeat 3]`

use std::time::Instant;

use hippo3d::core::{BodyMotion, Hippo3d, OdometryInput, Params, ViewInput};
use hippo3d::io::map_file::MapFile;
use hippo3d::vision::bow::BowVector;
use hippo3d::vision::frontend::{Geometry, SavedTemplate};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

fn survey(experiences: usize) -> (Hippo3d, Vec<SavedTemplate>) {
    let mut slam = Hippo3d::new(Params::default()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (speed, dt, lane_m) = (0.5, 1.0, 200.0);
    let mut templates = Vec::new();
    let mut i = 0u64;
    while slam.experience_map().map_or(0, |m| m.experiences().len()) < experiences {
        let t_us = 1_000_000_000 + i * 1_000_000;
        let along = speed * dt * i as f64;
        let lane = (along / lane_m) as u64;
        let yaw = if lane % 2 == 0 { 0.0 } else { std::f64::consts::PI };
        let at_turn = (along % lane_m) < speed * dt;
        let heading = if at_turn { std::f64::consts::FRAC_PI_2 } else { yaw };
        if i % 4 == 0 {
            let template = templates.len() as u64;
            slam.add_view(ViewInput::unmeasured(t_us, template, 1.0)).unwrap();
            templates.push(synthetic_template(&mut rng, t_us));
        }
        let input = OdometryInput {
            t_us,
            motion: BodyMotion::Velocity(Vector3::new(speed, 0.0, 0.0)),
            ned_from_body: UnitQuaternion::from_euler_angles(0.0, 0.0, heading),
            depth_m: Some(8.0),
            bridged_s: 0.0,
            lost_s: 0.0,
            camera_s: 0.0,
        };
        slam.step(&input).unwrap();
        i += 1;
    }
    templates.truncate(slam.view_cells().len().max(templates.len()));
    (slam, templates)
}

/// A template the size of a real SIFT one: `keypoints` 128-byte descriptors (values 0–160, as SIFT's are after
/// clipping) at random image positions, and a 300-word L2-normalised histogram.
fn synthetic_template(rng: &mut impl Rng, t_us: u64) -> SavedTemplate {
    let keypoints = hippo3d::vision::VisionParams::default().verify_keypoints;
    let points: Vec<[f32; 2]> =
        (0..keypoints).map(|_| [rng.gen_range(0.0..640.0), rng.gen_range(0.0..480.0)]).collect();
    let compact: Vec<u8> = (0..keypoints * 128).map(|_| rng.gen_range(0..160u8)).collect();
    let mut words: Vec<u32> = (0..300).map(|_| rng.gen_range(0..10_000)).collect();
    words.sort_unstable();
    words.dedup();
    let w = 1.0 / (words.len() as f32).sqrt();
    let histogram = BowVector(words.into_iter().map(|word| (word, w)).collect());
    SavedTemplate { t_us, histogram, geometry: Geometry::from_parts(points, compact, 128), structure: None }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str, default: &str| {
        args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).cloned().unwrap_or(default.to_string())
    };
    let sizes: Vec<usize> = value("--experiences", "1000,10000").split(',').map(|s| s.parse().unwrap()).collect();
    let repeat: usize = value("--repeat", "3").parse().unwrap();
    println!("| experiences | templates | map file MB | MB per 100 experiences | load s (best of {repeat}) |");
    println!("|---|---|---|---|---|");
    for n in sizes {
        let (slam, templates) = survey(n);
        let experiences = slam.experience_map().map_or(0, |m| m.experiences().len());
        let map = MapFile {
            vocabulary_sha256: "0".repeat(64),
            detector: hippo3d::vision::Detector::Sift,
            dives: Vec::new(),
            slam,
            templates,
        };
        let path = std::env::temp_dir().join(format!("hippo3d-map-load-{n}.h3m"));
        map.save(&path).unwrap();
        let bytes = std::fs::metadata(&path).unwrap().len() as f64;
        let best = (0..repeat)
            .map(|_| {
                let started = Instant::now();
                let loaded = MapFile::load(&path).unwrap();
                let s = started.elapsed().as_secs_f64();
                assert_eq!(loaded.templates.len(), map.templates.len());
                s
            })
            .fold(f64::INFINITY, f64::min);
        println!(
            "| {experiences} | {} | {:.1} | {:.2} | {best:.3} |",
            map.templates.len(),
            bytes * 1e-6,
            bytes * 1e-6 * 100.0 / experiences as f64
        );
        let _ = std::fs::remove_file(&path);
    }
}
