//! The Hippo 3D step: determinism, save/load, input checks, published pose.

use hippo3d_core::{BodyMotion, Hippo3d, InputError, MapEvent, OdometryInput, Params, StepOutput, ViewInput};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Two laps of a 6 m-radius circle at 0.4 m/s with a descent, noisy odometry at 10 Hz and place views at 5 Hz
/// (10 % wrong).
fn inputs(seed: u64) -> Vec<(OdometryInput, Option<ViewInput>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (radius, speed, dt) = (6.0, 0.4, 0.1);
    let rate = speed / radius;
    let steps = (2.0 * std::f64::consts::TAU / rate / dt) as usize;
    let mut yaw = 0.0f64;
    (0..steps)
        .map(|i| {
            let t_us = 5_000_000 + i as u64 * 100_000;
            let true_yaw = rate * i as f64 * dt;
            yaw += (rate + 0.002 + rng.gen_range(-0.01..0.01)) * dt;
            let pos = Vector3::new(radius * true_yaw.sin(), radius * (1.0 - true_yaw.cos()), 0.0);
            let odometry = OdometryInput {
                t_us,
                motion: BodyMotion::Velocity(Vector3::new(speed + rng.gen_range(-0.04..0.04), 0.0, 0.0)),
                ned_from_body: UnitQuaternion::from_euler_angles(0.02, -0.03, yaw),
                depth_m: Some(3.0 + 0.001 * i as f64),
                bridged_s: 0.0,
                lost_s: 0.0,
                camera_s: 0.0,
            };
            let view = (i % 2 == 0).then(|| {
                let place = ((pos.x / 1.5).floor() as i64 * 1000 + (pos.y / 1.5).floor() as i64) as u64;
                let template = if rng.gen_bool(0.1) { rng.gen_range(0..2000) } else { place };
                ViewInput::unmeasured(t_us, template, 1.0)
            });
            (odometry, view)
        })
        .collect()
}

fn run(slam: &mut Hippo3d, inputs: &[(OdometryInput, Option<ViewInput>)]) -> Vec<StepOutput> {
    inputs
        .iter()
        .map(|(odometry, view)| {
            if let Some(v) = view {
                slam.add_view(*v).unwrap();
            }
            slam.step(odometry).unwrap()
        })
        .collect()
}

#[test]
fn the_same_inputs_give_bit_identical_outputs() {
    let inputs = inputs(7);
    let a = run(&mut Hippo3d::new(Params::default()).unwrap(), &inputs);
    let b = run(&mut Hippo3d::new(Params::default()).unwrap(), &inputs);
    assert_eq!(a, b);
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    let closures = a.iter().flat_map(|o| &o.events).filter(|e| matches!(e, MapEvent::LoopClosure { .. })).count();
    assert!(closures > 0, "the second lap closes loops");
}

#[test]
fn a_reloaded_state_continues_bit_identically() {
    let inputs = inputs(3);
    let (first, second) = inputs.split_at(inputs.len() / 2 + 17);
    let mut slam = Hippo3d::new(Params::default()).unwrap();
    run(&mut slam, first);
    let saved = slam.save_state().unwrap();
    let mut reloaded = Hippo3d::load_state(&saved).unwrap();
    assert_eq!(reloaded, slam);
    let a = run(&mut slam, second);
    let b = run(&mut reloaded, second);
    assert_eq!(a, b);
    assert_eq!(slam.save_state().unwrap(), reloaded.save_state().unwrap());
}

#[test]
fn a_corrupt_state_is_an_error() {
    assert!(Hippo3d::load_state("{}").is_err());
    assert!(Hippo3d::load_state("not json").is_err());
    let mut slam = Hippo3d::new(Params::default()).unwrap();
    run(&mut slam, &inputs(1)[..20]);
    let saved = slam.save_state().unwrap().replace("\"n_x\":21", "\"n_x\":0");
    assert!(Hippo3d::load_state(&saved).is_err(), "invalid parameters inside a state are refused");
    let saved = slam.save_state().unwrap();
    let at = saved.find("\"agreed\":").expect("a view is being visited") + "\"agreed\":".len();
    let end = at + saved[at..].find([',', '}']).unwrap();
    let saved = format!("{}999999{}", &saved[..at], &saved[end..]);
    assert!(Hippo3d::load_state(&saved).is_err(), "a visit of an experience beyond the map is refused");
}

#[test]
fn bad_inputs_are_refused_and_change_nothing() {
    let inputs = inputs(1);
    let mut slam = Hippo3d::new(Params::default()).unwrap();
    run(&mut slam, &inputs[..10]);
    let before = slam.clone();
    let good = inputs[10].0;
    let nan = OdometryInput { motion: BodyMotion::Velocity(Vector3::new(f64::NAN, 0.0, 0.0)), ..good };
    assert_eq!(slam.step(&nan), Err(InputError::NonFinite("body motion")));
    let depth = OdometryInput { depth_m: Some(f64::INFINITY), ..good };
    assert_eq!(slam.step(&depth), Err(InputError::NonFinite("depth")));
    let fast = OdometryInput { motion: BodyMotion::Velocity(Vector3::new(40.0, 0.0, 0.0)), ..good };
    assert!(matches!(slam.step(&fast), Err(InputError::AbsurdSpeed { .. })));
    let old = OdometryInput { t_us: inputs[3].0.t_us, ..good };
    assert!(matches!(slam.step(&old), Err(InputError::OutOfOrder { .. })));
    let lost = OdometryInput { lost_s: f64::NAN, ..good };
    assert!(matches!(slam.step(&lost), Err(InputError::BadSeconds("lost", _))));
    let camera = OdometryInput { camera_s: -1.0, ..good };
    assert_eq!(slam.step(&camera), Err(InputError::BadSeconds("camera", -1.0)));
    assert_eq!(slam.add_view(ViewInput::unmeasured(good.t_us, 1, f64::NAN)), Err(InputError::NonFinite("view score")));
    assert_eq!(slam.add_view(ViewInput::unmeasured(good.t_us, 1, 1.5)), Err(InputError::BadScore(1.5)));
    assert_eq!(slam, before, "refused inputs leave the state as it was");
    let out = slam.step(&good).unwrap();
    assert!(out.map_from_body.translation.vector.iter().all(|v| v.is_finite()));
}

#[test]
fn the_published_pose_is_the_experience_pose_composed_with_odometry_and_keeps_roll_and_pitch() {
    let inputs = inputs(5);
    // Template-id views as in Case Study One: the map waits for 3 observations of a view, so no experience is
    // re-used (which would place the body by the pose-cell offset, a millimetre away) in this stretch.
    let mut params = Params::default();
    params.experience_map.view_confirmations = 3;
    let mut slam = Hippo3d::new(params).unwrap();
    let outputs = run(&mut slam, &inputs[..60]);
    // Before any loop closure the published pose is the dead reckoning.
    for (o, (i, _)) in outputs.iter().zip(&inputs) {
        let d = (o.map_from_body.translation.vector - o.odom_from_body.translation.vector).norm();
        assert!(d < 1e-9, "published and dead reckoning differ by {d} m before any closure");
        let (roll, pitch, _) = o.map_from_body.rotation.euler_angles();
        let (r0, p0, _) = i.ned_from_body.euler_angles();
        assert!((roll - r0).abs() < 1e-9 && (pitch - p0).abs() < 1e-9);
        assert!(o.position_sigma_m > 0.0 && o.position_sigma_m.is_finite());
    }
    // Depth from the pressure sensor drives z.
    let last = outputs.last().unwrap();
    assert!((last.odom_from_body.translation.z - 0.059).abs() < 1e-6, "z = {}", last.odom_from_body.translation.z);
}

#[test]
fn a_view_seen_before_motion_was_lost_is_dropped_and_one_seen_after_is_kept() {
    let mut slam = Hippo3d::new(Params::default()).unwrap();
    let sample = |t_us: u64, lost_s: f64| OdometryInput {
        t_us,
        motion: BodyMotion::Delta(Vector3::new(0.04, 0.0, 0.0)),
        ned_from_body: UnitQuaternion::identity(),
        depth_m: Some(3.0),
        bridged_s: 0.0,
        lost_s,
        camera_s: 0.0,
    };
    slam.step(&sample(1_000_000, 0.0)).unwrap();
    let out = slam.step(&sample(1_100_000, 0.0)).unwrap();
    assert_eq!(out.dropped_views, 0);
    // A DVL gap of 6 s, the motion of its last 5.9 s lost; the first delta after it measures the last 0.1 s.
    // A view seen during the gap was seen somewhere odometry cannot relate to the body now; one seen in the
    // measured interval can be.
    slam.add_view(ViewInput::unmeasured(3_000_000, 1, 1.0)).unwrap();
    slam.add_view(ViewInput::unmeasured(7_050_000, 2, 1.0)).unwrap();
    let out = slam.step(&sample(7_100_000, 5.9)).unwrap();
    assert_eq!(out.dropped_views, 1, "the view seen during the gap is dropped");
    assert_eq!(out.views.len(), 1, "the view seen after it is applied");
    assert!(out.events.iter().any(|e| matches!(e, MapEvent::NewViewCell { template: 2, .. })));
}

/// A gap's seconds grow the position σ at the rate of how their motion was had: the camera's registrations are
/// trusted more than a held velocity, and that more than nothing.
#[test]
fn the_position_sigma_grows_by_each_unmeasured_second_at_its_rate() {
    let sample = |t_us: u64, unmeasured: [f64; 3]| OdometryInput {
        t_us,
        motion: BodyMotion::Delta(Vector3::new(0.04, 0.0, 0.0)),
        ned_from_body: UnitQuaternion::identity(),
        depth_m: Some(3.0),
        bridged_s: unmeasured[0],
        lost_s: unmeasured[1],
        camera_s: unmeasured[2],
    };
    // Without the velocity noise's random walk, which grows σ over the measured seconds only, in quadrature.
    let mut params = Params::default();
    params.uncertainty.random_walk_m_per_sqrt_s = 0.0;
    let sigma_after = |unmeasured: [f64; 3]| {
        let mut slam = Hippo3d::new(params.clone()).unwrap();
        slam.step(&sample(1_000_000, [0.0; 3])).unwrap();
        slam.step(&sample(1_100_000, [0.0; 3])).unwrap();
        slam.step(&sample(5_100_000, unmeasured)).unwrap().position_sigma_m
    };
    let u = Params::default().uncertainty;
    let measured = sigma_after([0.0; 3]);
    for (unmeasured, rate) in
        [([3.9, 0.0, 0.0], u.bridged_mps), ([0.0, 3.9, 0.0], u.lost_mps), ([0.0, 0.0, 3.9], u.camera_mps)]
    {
        let grown = sigma_after(unmeasured) - measured;
        assert!((grown - 3.9 * rate).abs() < 1e-9, "{unmeasured:?}: σ grew {grown} m, {} m expected", 3.9 * rate);
    }
    assert!(u.camera_mps < u.bridged_mps && u.bridged_mps < u.lost_mps);
}

/// A level sample `forward_m` ahead at `t_us` (µs), of which `lost_s` seconds of motion were lost.
fn ahead(t_us: u64, forward_m: f64, lost_s: f64) -> OdometryInput {
    OdometryInput {
        t_us,
        motion: BodyMotion::Delta(Vector3::new(forward_m, 0.0, 0.0)),
        ned_from_body: UnitQuaternion::identity(),
        depth_m: Some(3.0),
        bridged_s: 0.0,
        lost_s,
        camera_s: 0.0,
    }
}

/// The time of step `k` of [`view_confirmed_late`], µs.
fn t_of(k: u64) -> u64 {
    1_000_000 + k * 100_000
}

/// Ten steps of 0.1 m north at 10 Hz with a new view observed at steps 5, 6 and 7 and taken after three
/// observations; `lost_s` of motion lost at step `lost.0`. Returns the SLAM, the step at which the view's experience
/// was made and its id, and the published north at the end, metres.
fn view_confirmed_late(lost: Option<(u64, f64)>) -> (Hippo3d, u64, usize, f64) {
    let mut params = Params::default();
    params.experience_map.view_confirmations = 3;
    let mut slam = Hippo3d::new(params).unwrap();
    let (mut made, mut published_x) = (None, 0.0);
    for k in 0..10u64 {
        if (5..8).contains(&k) {
            slam.add_view(ViewInput::unmeasured(t_of(k), 42, 1.0)).unwrap();
        }
        let lost_s = lost.filter(|&(at, _)| at == k).map_or(0.0, |(_, s)| s);
        let out = slam.step(&ahead(t_of(k), if k == 0 { 0.0 } else { 0.1 }, lost_s)).unwrap();
        for e in &out.events {
            if let MapEvent::NewExperience { id, view: Some(_) } = e {
                made = Some((k, *id));
            }
        }
        published_x = out.map_from_body.translation.vector.x;
    }
    let (k, id) = made.expect("the view's experience");
    (slam, k, id, published_x)
}

/// A view that the map takes only after several observations (`view_confirmations`) is learned at its first one:
/// its experience is made where and when the view was first seen, so that a later visit's placement compares with
/// the place the template shows, not with where the confirmations came in.
#[test]
fn the_experience_of_a_view_confirmed_late_is_made_where_the_view_was_first_seen() {
    let (slam, k, id, published_x) = view_confirmed_late(None);
    assert_eq!(k, 7, "made when the third observation confirmed the view");
    let e = &slam.experience_map().unwrap().experiences()[id];
    let x = e.map_from_experience.translation.vector.x;
    assert!((x - 0.5).abs() < 1e-9, "made at 0.5 m, where the view was first seen, not at {x} m");
    assert_eq!(e.t_us, t_of(5));
    // The estimate goes on from it by the odometry since: no jump, 0.9 m after nine steps.
    assert!((published_x - 0.9).abs() < 1e-9, "published at {published_x} m");
}

/// Motion lost between a view's first observation and its confirmation: odometry cannot relate where the view
/// was first seen to the body now, so its experience is made where the confirmation came in.
#[test]
fn a_view_learned_before_lost_motion_has_its_experience_made_at_its_confirmation() {
    // Half of the interval before the second observation was lost.
    let (slam, _, id, _) = view_confirmed_late(Some((6, 0.05)));
    let e = &slam.experience_map().unwrap().experiences()[id];
    assert_eq!(e.t_us, t_of(7), "made at the confirmation, after the loss");
}

/// A view injects into the pose cells only once the map would take it (`view_confirmations` observations in a
/// row): a single wrong match of a place learned elsewhere does not pull the packet there.
#[test]
fn a_view_injects_only_once_confirmed() {
    let mut params = Params::default();
    params.experience_map.view_confirmations = 3;
    params.view_cells.recent_templates_skip = 0;
    let mut slam = Hippo3d::new(params).unwrap();
    // Twenty steps north, each with a new template; then template 3 (learned 1.8 m back) once, between two new
    // ones, and three times in a row.
    let shown: Vec<u64> = (0..20).chain([100, 3, 101]).chain([3, 3, 3]).collect();
    slam.step(&ahead(t_of(0), 0.0, 0.0)).unwrap();
    let mut injected = Vec::new();
    for (k, &template) in shown.iter().enumerate() {
        let t_us = t_of(k as u64 + 1);
        slam.add_view(ViewInput::unmeasured(t_us, template, 1.0)).unwrap();
        let out = slam.step(&ahead(t_us, 0.1, 0.0)).unwrap();
        let [view] = out.views.as_slice() else { panic!("one view a step") };
        injected.push(view.injection_scale > 0.0);
    }
    assert!(injected[..21].iter().all(|&i| !i), "new templates inject nothing");
    assert!(!injected[21], "a known template seen once (a wrong match) does not inject");
    assert_eq!(&injected[23..], &[false, false, true], "it injects at its third observation in a row");
    // With one confirmation (the camera front end's default) the single observation injects.
    let mut params = Params::default();
    params.view_cells.recent_templates_skip = 0;
    let mut slam = Hippo3d::new(params).unwrap();
    slam.step(&ahead(t_of(0), 0.0, 0.0)).unwrap();
    let mut last = None;
    for (k, &template) in shown[..22].iter().enumerate() {
        let t_us = t_of(k as u64 + 1);
        slam.add_view(ViewInput::unmeasured(t_us, template, 1.0)).unwrap();
        last = Some(slam.step(&ahead(t_us, 0.1, 0.0)).unwrap());
    }
    assert!(last.unwrap().views[0].injection_scale > 0.0);
}

/// White noise on the velocity averages out: alone, it grows the position σ as a random walk, σ² by its square
/// per second, not with the path.
#[test]
fn the_velocity_noise_grows_the_position_sigma_as_a_random_walk() {
    let mut params = Params::default();
    params.uncertainty.per_metre = 0.0;
    params.uncertainty.random_walk_m_per_sqrt_s = 0.05;
    let mut slam = Hippo3d::new(params.clone()).unwrap();
    let mut sigma = 0.0;
    for k in 0..=1000u64 {
        sigma = slam.step(&ahead(t_of(k), 0.05, 0.0)).unwrap().position_sigma_m;
    }
    let expected = (0.2f64.powi(2) + 0.05f64.powi(2) * 100.0).sqrt();
    assert!((sigma - expected).abs() < 1e-6, "after 100 s: σ {sigma} m, √(0.2² + 0.05² × 100) = {expected} m expected");
}

/// A loop closure places the estimate on a place of the map, which the map itself knows only so well: the published
/// σ after it is not the fused σ relative to the map alone but includes the place's σ from the map's origin.
#[test]
fn after_a_loop_closure_the_published_sigma_includes_how_well_the_map_knows_the_place() {
    // A σ growing by 1 % of the path (twice the default), so that these short runs have places the map knows
    // clearly less well than its origin.
    let mut params = Params::default();
    params.uncertainty.per_metre = 0.01;
    let u = params.uncertainty.clone();
    let mut checked = 0;
    for seed in 1..=4 {
        let mut slam = Hippo3d::new(params.clone()).unwrap();
        for (odometry, view) in inputs(seed) {
            if let Some(v) = view {
                slam.add_view(v).unwrap();
            }
            let out = slam.step(&odometry).unwrap();
            if out.events.iter().any(|e| matches!(e, MapEvent::LoopClosure { .. })) {
                let map = slam.experience_map().unwrap();
                let place_m = map.sigma_from_origin_m(out.experience, &u);
                assert!(
                    out.position_sigma_m >= place_m - 1e-12,
                    "seed {seed}: σ {} m after a closure on a place the map knows to {place_m} m",
                    out.position_sigma_m
                );
                checked += usize::from(place_m > 2.0 * u.base_m);
            }
        }
    }
    assert!(checked > 0, "some closures are on places the map knows less well than its origin");
}
