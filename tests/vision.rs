//! The vision front end on frames the simulator renders (`revisit.toml`: two laps of a small rectangle, 1 Hz).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use hippo3d::io::camera::{list_frames, Camera, CameraSource};
use hippo3d::vision::bow::BowVector;
use hippo3d::vision::features::{read_image, FeatureExtractor};
use hippo3d::vision::frontend::{FrameOdometry, ViewFrontEnd};
use hippo3d::vision::vocabulary::{TrainOptions, Vocabulary};
use hippo3d::vision::{Detector, VisionParams};
use opencv::prelude::*;

mod common;

/// The revisit dive, generated once for all the tests of this file.
fn dive() -> &'static Path {
    static DIVE: OnceLock<PathBuf> = OnceLock::new();
    DIVE.get_or_init(|| common::generate("revisit", "vision", true))
}

/// Truth (t µs, north, east, yaw rad) of the dive.
fn truth() -> Vec<(u64, f64, f64, f64)> {
    truth_of(dive())
}

/// Truth (t µs, north, east, yaw rad) of the dive in `dir`.
fn truth_of(dir: &Path) -> Vec<(u64, f64, f64, f64)> {
    std::fs::read_to_string(dir.join("truth.tum"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[7], v[4], v[5], v[6]));
            ((v[0] * 1e6).round() as u64, v[1], v[2], q.euler_angles().2)
        })
        .collect()
}

/// The true attitude (roll, pitch, yaw, radians) at `t_us`.
fn attitude_at(t_us: u64) -> [f64; 3] {
    let text = std::fs::read_to_string(dive().join("truth.tum")).unwrap();
    let rows: Vec<Vec<f64>> =
        text.lines().map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect()).collect();
    let i = rows.partition_point(|v| ((v[0] * 1e6).round() as u64) < t_us).min(rows.len() - 1);
    let v = &rows[i];
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[7], v[4], v[5], v[6]));
    let (roll, pitch, yaw) = q.euler_angles();
    [roll, pitch, yaw]
}

fn pose_at(truth: &[(u64, f64, f64, f64)], t_us: u64) -> (f64, f64, f64) {
    let i = truth.partition_point(|p| p.0 < t_us).min(truth.len() - 1);
    (truth[i].1, truth[i].2, truth[i].3)
}

#[test]
fn a_vocabulary_trains_saves_and_loads_to_the_same_words() {
    let params = VisionParams { max_features: 300, ..Default::default() };
    let mut extractor = FeatureExtractor::new(&params).unwrap();
    let frames = list_frames(&dive().join("frames")).unwrap();
    let descriptors: Vec<_> =
        frames.iter().step_by(6).map(|(_, p)| extractor.descriptors(&read_image(p).unwrap()).unwrap()).collect();
    let options = TrainOptions {
        words: 40,
        per_image: 100,
        max_descriptors: 3000,
        iterations: 10,
        seed: 7,
        trained_on: vec!["revisit".into()],
    };
    let trained = Vocabulary::train(Detector::Sift, &descriptors, &options, |_| {}).unwrap();
    let path = std::env::temp_dir().join(format!("hippo3d-vocab-{}.json", std::process::id()));
    trained.save(&path).unwrap();
    let loaded = Vocabulary::load(&path).unwrap();
    assert_eq!((loaded.len(), loaded.detector()), (40, Detector::Sift));
    assert_eq!(loaded.idf(), trained.idf());
    assert_eq!(loaded.trained_on(), ["revisit".to_string()]);
    for d in &descriptors[..5] {
        assert_eq!(loaded.words(d).unwrap(), trained.words(d).unwrap());
    }
    assert!(trained.idf().iter().all(|v| v.is_finite() && *v >= 0.0));
    // Training twice with the same seed gives the same vocabulary.
    let again = Vocabulary::train(Detector::Sift, &descriptors, &options, |_| {}).unwrap();
    assert_eq!(again.words(&descriptors[3]).unwrap(), trained.words(&descriptors[3]).unwrap());
    // A damaged file is refused with a message naming it.
    std::fs::write(&path, "{\"format\": \"other\"}").unwrap();
    let err = Vocabulary::load(&path).err().unwrap().to_string();
    assert!(err.contains(&path.display().to_string()), "{err}");
}

#[test]
fn the_same_frame_gives_the_same_histogram() {
    let mut front = ViewFrontEnd::from_params(&VisionParams::default()).unwrap();
    let (_, path) = &list_frames(&dive().join("frames")).unwrap()[20];
    let image = read_image(path).unwrap();
    let a = front.features(&image).unwrap();
    let b = front.features(&image).unwrap();
    assert_eq!(a.histogram, b.histogram);
    assert!(a.features > 50 && !a.histogram.is_empty());
    let norm: f32 = a.histogram.0.iter().map(|(_, v)| v * v).sum();
    assert!((norm - 1.0).abs() < 1e-4, "L2-normalised: {norm}");
    assert!((a.histogram.similarity(&b.histogram) - 1.0).abs() < 1e-4);
    assert_eq!(BowVector::default().similarity(&a.histogram), 0.0);
}

/// A textured first-lap view on the first long side (the seabed here is mostly sand: ORB's corners are sparse on
/// some frames), and the second-lap frame nearest to it in place and heading: (t µs, image file) of each.
fn revisit_pair(front: &mut ViewFrontEnd) -> ((u64, PathBuf), (u64, PathBuf)) {
    let frames = list_frames(&dive().join("frames")).unwrap();
    let truth = truth();
    let t0 = frames[0].0;
    let (ta, pa) = frames[10..40]
        .iter()
        .find(|(_, p)| front.features(&read_image(p).unwrap()).unwrap().features >= 150)
        .expect("a textured frame");
    let a = pose_at(&truth, *ta);
    let (tb, pb) = frames
        .iter()
        .filter(|(t, _)| (t - t0) as f64 * 1e-6 > 50.0)
        .min_by(|x, y| {
            let d = |t: u64| {
                let p = pose_at(&truth, t);
                (p.0 - a.0).hypot(p.1 - a.1) + (p.2 - a.2).abs()
            };
            d(x.0).total_cmp(&d(y.0))
        })
        .unwrap();
    let b = pose_at(&truth, *tb);
    assert!((b.0 - a.0).hypot(b.1 - a.1) < 1.0, "the second lap passes the same place");
    ((*ta, pa.clone()), (*tb, pb.clone()))
}

#[test]
fn a_revisit_matches_its_first_lap_template_and_a_far_place_does_not() {
    let frames = list_frames(&dive().join("frames")).unwrap();
    let (truth, t0) = (truth(), frames[0].0);
    for detector in [Detector::Sift, Detector::Orb] {
        let params = VisionParams { detector, ..Default::default() };
        let mut front = ViewFrontEnd::from_params(&params).unwrap();
        let ((ta, pa), (tb, pb)) = revisit_pair(&mut front);
        let a = pose_at(&truth, ta);
        let first = front.process(ta, &FrameOdometry::at(0.0), &read_image(&pa).unwrap()).unwrap();
        assert!(first.new);
        // What one template holds: at most verify_keypoints keypoints (8 B) with their compact descriptors
        // (SIFT 128 B, ORB 32 B), and its histogram twice (the template's and the inverted index's, 8 B an entry,
        // one entry per distinct word: at most the vocabulary's 1000).
        let descriptor_bytes = if detector == Detector::Sift { 128 } else { 32 };
        let most = params.verify_keypoints * (8 + descriptor_bytes) + 1000 * 2 * 8 + 64;
        let held = front.template_bytes();
        assert!(held > 1000 && held <= most, "{detector:?}: one template holds {held} bytes (at most {most})");
        let revisit = front.process(tb, &FrameOdometry::at(60.0), &read_image(&pb).unwrap()).unwrap();
        assert!(!revisit.new, "{detector:?}: the revisit is recognised: {revisit:?}");
        assert_eq!(revisit.template, first.template);
        assert!(revisit.candidates[0].2 >= params.min_inliers, "{detector:?}: verified: {revisit:?}");
        // The camera sees the seabed: the turn between the two passes is measured from the verified matches.
        let b = pose_at(&truth, tb);
        let turned = (b.2 - a.2 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        let measured = revisit.heading_change_rad.expect("a revisit of the seabed measures the heading change");
        // ORB's keypoints lie on the pyramid's coarser grid.
        let within_deg: f64 = if detector == Detector::Sift { 1.5 } else { 4.0 };
        assert!(
            (measured - turned).abs() < within_deg.to_radians(),
            "{detector:?}: heading change {:.2}°, truth {:.2}°",
            measured.to_degrees(),
            turned.to_degrees()
        );
        // A place at least 5 m away on the other long side.
        let (tc, pc) = frames
            .iter()
            .find(|(t, _)| {
                let p = pose_at(&truth, *t);
                (p.0 - a.0).hypot(p.1 - a.1) > 5.0 && (t - t0) as f64 * 1e-6 < 50.0
            })
            .unwrap();
        let far = front.process(*tc, &FrameOdometry::at(10.0), &read_image(pc).unwrap()).unwrap();
        assert!(far.new || far.template != first.template, "{detector:?}: a far place is not the first: {far:?}");
    }
}

#[test]
fn a_front_end_refuses_a_vocabulary_of_another_detector() {
    let orb = VisionParams { detector: Detector::Orb, ..Default::default() };
    let sift_vocabulary = Vocabulary::load(&VisionParams::default().vocabulary_path()).unwrap();
    let err = ViewFrontEnd::new(&orb, sift_vocabulary).err().unwrap().to_string();
    assert!(err.contains("trained for sift"), "{err}");
}

#[test]
fn every_camera_source_kind_opens_and_a_corrupt_image_is_skipped() {
    assert_eq!(CameraSource::parse("/dev/video0").unwrap(), CameraSource::Device("/dev/video0".into()));
    assert_eq!(CameraSource::parse("2").unwrap(), CameraSource::DeviceIndex(2));
    assert_eq!(
        CameraSource::parse("rtsp://192.168.2.2:8554/cam").unwrap(),
        CameraSource::Url("rtsp://192.168.2.2:8554/cam".into())
    );
    assert!(matches!(CameraSource::parse("gst:videotestsrc ! appsink").unwrap(), CameraSource::Gstreamer(_)));
    let frames = list_frames(&dive().join("frames")).unwrap();
    let tmp = std::env::temp_dir().join(format!("hippo3d-camera-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();

    // A video file, written with OpenCV's own MJPEG encoder.
    let video = tmp.join("dive.avi");
    let first = read_image(&frames[0].1).unwrap();
    let size = first.size().unwrap();
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut writer = opencv::videoio::VideoWriter::new_with_backend(
        video.to_str().unwrap(),
        opencv::videoio::CAP_OPENCV_MJPEG,
        fourcc,
        5.0,
        size,
        true,
    )
    .unwrap();
    for (_, p) in &frames[..6] {
        writer.write(&read_image(p).unwrap()).unwrap();
    }
    drop(writer);
    let mut camera = Camera::new(CameraSource::parse(video.to_str().unwrap()).unwrap());
    let mut read = 0;
    while let Ok(Some(frame)) = camera.read() {
        assert_eq!(frame.image.size().unwrap(), size);
        read += 1;
    }
    assert_eq!(read, 6, "every frame of the video file");
    assert!(camera.is_down(), "the end of the file waits to reopen");

    // A GStreamer pipeline (the Makefile installs the base plugins).
    let mut camera = Camera::new(
        CameraSource::parse(
            "gst:videotestsrc num-buffers=3 ! video/x-raw,width=320,height=240 ! videoconvert ! appsink",
        )
        .unwrap(),
    );
    let frame = camera.read().unwrap().expect("a GStreamer test frame");
    assert_eq!(frame.image.cols(), 320);

    // dir: live, only the images that appear after it starts; a corrupt one is skipped and counted.
    let dir = tmp.join("frames");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(&frames[0].1, dir.join("1000.jpg")).unwrap();
    let mut camera = Camera::new(CameraSource::Dir(dir.clone()));
    camera.skip_existing();
    assert!(camera.read().unwrap().is_none(), "older images are not taken live");
    std::fs::write(dir.join("2000.jpg"), b"not a jpeg at all").unwrap();
    std::fs::copy(&frames[1].1, dir.join("3000.jpg")).unwrap();
    let frame = camera.read().unwrap().expect("the new image");
    assert_eq!(frame.named_us, Some(3000));
    assert_eq!(camera.bad_frames, 1);
    // A source that does not exist fails, and is retried later rather than panicking.
    let mut missing = Camera::new(CameraSource::parse("/nonexistent/video.mp4").unwrap());
    assert!(missing.read().unwrap().is_none() && missing.is_down());
}

#[test]
fn a_replay_with_frames_recognises_places_and_counts_a_corrupt_frame() {
    let tmp = std::env::temp_dir().join(format!("hippo3d-replay-frames-{}", std::process::id()));
    let frames = tmp.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    let all = list_frames(&dive().join("frames")).unwrap();
    for (t, p) in &all {
        std::fs::copy(p, frames.join(p.file_name().unwrap())).unwrap();
        if *t == all[30].0 {
            std::fs::write(frames.join(format!("{}.jpg", t + 500_000)), b"\xff\xd8 truncated").unwrap();
        }
    }
    let run = Command::new(env!("CARGO_BIN_EXE_hippo3d"))
        .arg("replay")
        .arg(dive().join("dive.tlog"))
        .arg("--frames")
        .arg(&frames)
        .arg("--json")
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let s: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(s["frames"].as_u64(), Some(all.len() as u64 + 1), "{s}");
    assert!(s["frames_processed"].as_u64().unwrap() > 40, "{s}");
    assert!(s["views_recognised"].as_u64().unwrap() > 10, "second-lap views recognised: {s}");
    assert!(s["loop_closures"].as_u64().unwrap() >= 1, "{s}");
    assert!(s["frames_bad"].as_u64().unwrap() <= 1, "{s}");
}

#[test]
fn sift_descriptors_kept_for_verification_are_rounded_to_the_step_and_still_verify() {
    let inliers_at = |step: u8| {
        let params = VisionParams { verify_descriptor_step: step, ..Default::default() };
        let mut front = ViewFrontEnd::from_params(&params).unwrap();
        let ((ta, pa), (tb, pb)) = revisit_pair(&mut front);
        let first = front.process(ta, &FrameOdometry::at(0.0), &read_image(&pa).unwrap()).unwrap();
        let saved = front.saved_templates();
        let bytes = saved[first.template as usize].geometry.descriptor_bytes();
        assert!(bytes.len() >= 128 * 100, "step {step}: {} descriptor bytes kept", bytes.len());
        let off_step = bytes.iter().filter(|&&v| v % step != 0).count();
        let revisit = front.process(tb, &FrameOdometry::at(60.0), &read_image(&pb).unwrap()).unwrap();
        assert!(!revisit.new && revisit.template == first.template, "step {step}: recognised: {revisit:?}");
        let inliers = revisit.candidates.iter().find(|c| c.0 == first.template).map_or(0, |c| c.2);
        (off_step, bytes.iter().filter(|&&v| v % 4 != 0).count(), inliers)
    };
    let (off_4, _, inliers_4) = inliers_at(4);
    let (_, not_multiples_of_4, inliers_1) = inliers_at(1);
    assert_eq!(off_4, 0, "every kept value is a multiple of the step");
    assert!(not_multiples_of_4 > 1000, "as extracted, many values are not: {not_multiples_of_4}");
    // Rounding both sides by 4 moves descriptor distances by far less than they differ between keypoints, so a
    // true revisit stays verified. Which matches pass the ratio test does change a little: on this pair the steps
    // 1, 2, 3, 4 and 8 give 31, 29, 33, 26 and 33 inliers (`bench place-recognition` measures it on whole dives).
    let least = VisionParams::default().min_inliers.max(inliers_1 * 6 / 10);
    assert!(inliers_4 >= least, "inliers {inliers_1} as extracted, {inliers_4} rounded to 4 (at least {least})");
}

/// While the DVL reports, the frames that the view gate leaves out are still registered on the last one, and the
/// points they share are triangulated from the DVL's motion; while it is silent, each frame is located on those
/// points, and the camera's motion between them is the vehicle's (the revisit dive flies 2.5 m above a flat seabed
/// at 0.5 m/s, one frame a second).
#[test]
fn frames_tracked_through_a_dvl_gap_measure_the_vehicles_motion() {
    use hippo3d::vision::frontend::FrameUse;
    let frames = list_frames(&dive().join("frames")).unwrap();
    let truth = truth();
    let mut front = ViewFrontEnd::from_params(&VisionParams::default()).unwrap();
    let mut off = ViewFrontEnd::from_params(&VisionParams { motion_from_camera: false, ..Default::default() }).unwrap();
    // The DVL's odometry at a frame: the true position while it reports (silent 0 s), none in a gap.
    let at = |t: u64, dvl_silent_s: f64| FrameOdometry {
        altitude_m: Some(2.5),
        dvl_silent_s,
        attitude_rpy_rad: Some(attitude_at(t)),
        position_m: (dvl_silent_s == 0.0).then(|| {
            let p = pose_at(&truth, t);
            [p.0, p.1, 0.0]
        }),
        ..FrameOdometry::default()
    };
    let take = |front: &mut ViewFrontEnd, t: u64, odometry: &FrameOdometry, path| {
        let image = read_image(path).unwrap();
        match front.frame_use(t, odometry) {
            FrameUse::Track => front.track(t, odometry, &image).unwrap(),
            FrameUse::View => front.process(t, odometry, &image).unwrap().camera_motion,
            FrameUse::Skip => panic!("a frame 1 s after the last is registered"),
        }
    };
    // The first long side, after the start: 5 s of the DVL reporting, then 15 s of it silent, straight north.
    for (t, path) in &frames[3..8] {
        assert_eq!(take(&mut front, *t, &at(*t, 0.0), path), None, "the DVL measures the motion");
    }
    let (t0, p0) = &frames[3];
    off.process(*t0, &at(*t0, 0.0), &read_image(p0).unwrap()).unwrap();
    assert_eq!(off.frame_use(frames[4].0, &at(frames[4].0, 3.0)), FrameUse::Skip, "vision.motion_from_camera off");
    // The camera's motion less the truth's, summed (north, east, metres), and the distance it spans.
    let (mut north, mut east, mut travelled) = (0.0, 0.0, 0.0);
    let (mut worst_m, mut missed): (f64, usize) = (0.0, 0);
    for (t, path) in &frames[8..23] {
        let motion = take(&mut front, *t, &at(*t, 3.0), path);
        let Some(motion) = motion else {
            missed += 1;
            continue;
        };
        let (a, b) = (pose_at(&truth, motion.from_us), pose_at(&truth, motion.to_us));
        let (s, c) = a.2.sin_cos();
        let (dn, de) = (b.0 - a.0, b.1 - a.1);
        let true_offset = [c * dn + s * de, -s * dn + c * de];
        let error = (motion.offset_m[0] - true_offset[0]).hypot(motion.offset_m[1] - true_offset[1]);
        worst_m = worst_m.max(error);
        assert!(
            (motion.heading_change_rad - (b.2 - a.2)).abs() < 0.5f64.to_radians(),
            "turn {:.2}°, truth {:.2}°",
            motion.heading_change_rad.to_degrees(),
            (b.2 - a.2).to_degrees()
        );
        north += c * motion.offset_m[0] - s * motion.offset_m[1] - dn;
        east += s * motion.offset_m[0] + c * motion.offset_m[1] - de;
        travelled += dn.hypot(de);
    }
    // Sparse stretches of seabed give too few matches for some pairs: their time is bridged otherwise.
    assert!(missed <= 3, "{missed} of 15 frames not registered");
    assert!(travelled > 5.0, "the registered frames span {travelled:.2} m");
    assert!(worst_m < 0.1, "the worst image-to-image error is {worst_m:.3} m");
    let drift = north.hypot(east);
    assert!(drift < 0.08 * travelled, "over {travelled:.2} m the camera's motion is {drift:.3} m off");
}

/// A template learned while the DVL reports has the scene's points (triangulated with the images before it): a
/// revisit of a quay wall, which a camera looking ahead sees and the seabed plane cannot measure, is placed from
/// where its template was learned by the camera's pose on those points (the quay-revisit dive strafes 8 m along
/// the wall and back, 0.3 m farther off, at the same heading).
#[test]
fn a_revisit_of_a_wall_is_placed_on_the_templates_points() {
    use hippo3d::vision::frontend::FrameUse;
    static QUAY: OnceLock<PathBuf> = OnceLock::new();
    let quay = QUAY.get_or_init(|| common::generate("quay-revisit", "vision-quay", true));
    let frames = list_frames(&quay.join("frames")).unwrap();
    let truth = truth_of(quay);
    let attitude = |t: u64| [0.0, 0.0, pose_at(&truth, t).2];
    let params = VisionParams { camera_pitch_down_deg: 20.0, ..Default::default() };
    let mut front = ViewFrontEnd::from_params(&params).unwrap();
    let t0 = frames[0].0;
    let (mut learned, mut distance_m) = (std::collections::HashMap::new(), 0.0);
    // The first pass north, the DVL reporting: each image looked at or registered.
    for (t, path) in frames.iter().filter(|(t, _)| *t < t0 + 30_000_000) {
        let p = pose_at(&truth, *t);
        distance_m += 0.26;
        let odometry = FrameOdometry {
            distance_m,
            attitude_rpy_rad: Some(attitude(*t)),
            position_m: Some([p.0, p.1, 0.0]),
            ..FrameOdometry::default()
        };
        let image = read_image(path).unwrap();
        match front.frame_use(*t, &odometry) {
            FrameUse::View => {
                let view = front.process(*t, &odometry, &image).unwrap();
                if view.new {
                    learned.insert(view.template, *t);
                }
            }
            FrameUse::Track => assert_eq!(front.track(*t, &odometry, &image).unwrap(), None),
            FrameUse::Skip => {}
        }
    }
    // The same templates as a map file keeps them, in a front end that saw nothing else.
    let mut restored = ViewFrontEnd::from_params(&params).unwrap();
    restored.restore_templates(front.saved_templates()).unwrap();
    // The pass back south, without odometry: each image looked at.
    let (mut errors, mut turns) = (Vec::new(), Vec::new());
    for (t, path) in frames.iter().filter(|(t, _)| *t > t0 + 33_000_000) {
        let odometry = FrameOdometry { attitude_rpy_rad: Some(attitude(*t)), ..FrameOdometry::default() };
        let image = read_image(path).unwrap();
        let view = front.process(*t, &odometry, &image).unwrap();
        let again = restored.process(*t, &odometry, &image).unwrap();
        assert_eq!(again.offset_from_template_m, view.offset_from_template_m, "restored templates place it alike");
        let (Some(offset), Some(&ta)) = (view.offset_from_template_m, learned.get(&view.template)) else { continue };
        let (a, b) = (pose_at(&truth, ta), pose_at(&truth, *t));
        let (s, c) = a.2.sin_cos();
        let (dn, de) = (b.0 - a.0, b.1 - a.1);
        errors.push((offset[0] - (c * dn + s * de)).hypot(offset[1] - (-s * dn + c * de)));
        turns.push((view.heading_change_rad.unwrap() - (b.2 - a.2)).abs());
    }
    errors.sort_by(f64::total_cmp);
    assert!(errors.len() >= 5, "{} of the revisits placed on the wall's points", errors.len());
    let median = errors[errors.len() / 2];
    assert!(median < 0.15 && errors[errors.len() - 1] < 0.6, "offset errors {errors:.3?} m");
    turns.sort_by(f64::total_cmp);
    let median_turn = turns[turns.len() / 2];
    assert!(median_turn < 1.5f64.to_radians() && turns[turns.len() - 1] < 5f64.to_radians(), "turns {turns:.4?} rad");
}
