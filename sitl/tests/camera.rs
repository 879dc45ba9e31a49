//! The rendered camera: deterministic, sees the pipeline when the vehicle is above it, frames on the tlog's clock.

use std::path::Path;

use hippo3d_sitl::camera::Camera;
use hippo3d_sitl::generate::{generate, world_area, Options};
use hippo3d_sitl::scenario::Scenario;
use hippo3d_sitl::world::World;
use image::RgbImage;
use nalgebra::{UnitQuaternion, Vector3};

fn pipeline() -> Scenario {
    Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/pipeline.toml")).unwrap()
}

fn render(s: &Scenario, world: &World, north: f64, east: f64, yaw_deg: f64) -> RgbImage {
    let camera = Camera::new(&s.camera, &s.water, s.seed);
    let position = Vector3::new(north, east, s.seabed_depth_m - 2.5);
    let attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians());
    camera.render(world, position, &attitude, 0)
}

/// Mean brightness difference between the image's central column band and the bands beside it, over the lower half
/// (near enough that the lamps light them alike).
fn centre_contrast(img: &RgbImage) -> f64 {
    let (w, h) = img.dimensions();
    let mean = |x0: f64, x1: f64| {
        let (mut sum, mut n) = (0.0, 0.0);
        for y in h / 2..h {
            for x in (x0 * w as f64) as u32..(x1 * w as f64) as u32 {
                let p = img.get_pixel(x, y).0;
                sum += (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0;
                n += 1.0;
            }
        }
        sum / n
    };
    let centre = mean(0.48, 0.52);
    let sides = 0.5 * (mean(0.36, 0.42) + mean(0.58, 0.64));
    (centre - sides).abs()
}

#[test]
fn a_frame_rendered_twice_is_identical() {
    let s = pipeline();
    let world = World::new(&s.world, s.seabed_depth_m, world_area(&s));
    let a = render(&s, &world, 20.0, 0.0, 0.0);
    let b = render(&s, &world, 20.0, 0.0, 0.0);
    assert_eq!(a.dimensions(), (640, 480));
    assert_eq!(a.as_raw(), b.as_raw());
    let other = render(&s, &world, 20.5, 0.0, 0.0);
    assert_ne!(a.as_raw(), other.as_raw(), "a different pose gives a different image");
}

#[test]
fn the_camera_sees_the_pipeline_when_the_vehicle_is_above_it() {
    let s = pipeline();
    let world = World::new(&s.world, s.seabed_depth_m, world_area(&s));
    // Above the trunk line (east = 0), looking along it; and between the lines, looking across open seabed.
    let above = centre_contrast(&render(&s, &world, 15.0, 0.0, 0.0));
    let away = centre_contrast(&render(&s, &world, 20.0, 12.5, 0.0));
    assert!(above > 8.0, "above the pipe the centre stands out by {above:.1} levels");
    assert!(away < 0.3 * above, "away from it only by {away:.1} levels (above: {above:.1})");
}

#[test]
fn frames_are_named_by_their_time_on_the_tlog_clock() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/short.toml");
    let text =
        std::fs::read_to_string(&path).unwrap().replace("[sensors.dvl]", "[camera]\nrate_hz = 0.2\n\n[sensors.dvl]");
    let s = Scenario::from_toml(&text).unwrap();
    let dir = std::env::temp_dir().join(format!("hippo3d-sitl-frames-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let g = generate(&s, &text, &dir, Options { frames: true, progress: false }).unwrap();
    assert!(g.frames >= 20, "{} frames", g.frames);
    assert!(g.render_ms_per_frame > 0.0);
    let start_us = (s.vehicle.start_unix_s * 1e6).round() as u64;
    let mut names: Vec<u64> = std::fs::read_dir(dir.join("frames"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().trim_end_matches(".jpg").parse().unwrap())
        .collect();
    names.sort();
    assert_eq!(names.len(), g.frames);
    for (k, t) in names.iter().enumerate() {
        assert_eq!(*t, start_us + k as u64 * 5_000_000, "frame {k} at 0.2 Hz");
    }
    let img = image::open(dir.join("frames").join(format!("{}.jpg", names[3]))).unwrap();
    assert_eq!((img.width(), img.height()), (640, 480));
}
