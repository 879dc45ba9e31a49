//! A map from an earlier dive, loaded for the next one: the vehicle starts elsewhere on the site, is found by views
//! of mapped places that agree, and continues on the map; look-alike places alone never give a fix.

use hippo3d_core::{BodyMotion, Hippo3d, MapEvent, OdometryInput, Params, StepOutput, ViewInput};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One sample of a dive around a 6 m-radius circle of the site at 0.4 m/s (10 Hz odometry, views at 5 Hz): the
/// inputs, and the true position in the site frame (dive 1 starts at its origin, heading north, at 4 m depth).
struct Sample {
    odometry: OdometryInput,
    view: Option<ViewInput>,
    truth: Vector3<f64>,
}

/// `laps` laps starting at angle `start_rad` on the circle, at `t0_us`; views name the place of the circle the
/// vehicle is at (one of 25, 1.5 m apart along it; 5 % of them another template), or always `stuck_template` when
/// given. As the real front end does (`bench place-recognition`: right matches lie around where their template was
/// learned, a mean of under 0.1 m along the stretch it was kept over): the first time round on a site that
/// `mapped_before` says is new, a place's template is learned where the vehicle reaches it and kept until the next
/// one's; after that, each place is recognised from half the spacing before to half after where it was learned.
fn dive(
    seed: u64,
    start_rad: f64,
    laps: f64,
    t0_us: u64,
    stuck_template: Option<u64>,
    mapped_before: bool,
) -> Vec<Sample> {
    dive_measured(seed, start_rad, laps, t0_us, stuck_template, mapped_before, false)
}

/// [`dive`], and with `measured` each recognised view of a mapped place carries what a registration on the seabed
/// measures: the turn from where its template was learned (where the vehicle first reached the place) and the
/// offset from it, exactly.
fn dive_measured(
    seed: u64,
    start_rad: f64,
    laps: f64,
    t0_us: u64,
    stuck_template: Option<u64>,
    mapped_before: bool,
    measured: bool,
) -> Vec<Sample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (radius, speed, dt) = (6.0, 0.4, 0.1);
    let rate = speed / radius;
    let steps = (laps * std::f64::consts::TAU / rate / dt) as usize;
    let places = 25;
    (0..steps)
        .map(|i| {
            let t_us = t0_us + i as u64 * 100_000;
            let angle = start_rad + rate * i as f64 * dt;
            let truth = Vector3::new(radius * angle.sin(), radius * (1.0 - angle.cos()), 0.0);
            let odometry = OdometryInput {
                t_us,
                motion: BodyMotion::Velocity(Vector3::new(speed + rng.gen_range(-0.02..0.02), 0.0, 0.0)),
                ned_from_body: UnitQuaternion::from_euler_angles(0.0, 0.0, angle + rng.gen_range(-0.005..0.005)),
                depth_m: Some(4.0 + truth.z),
                bridged_s: 0.0,
                lost_s: 0.0,
                camera_s: 0.0,
            };
            let view = (i % 2 == 0).then(|| {
                let spacings = angle.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * places as f64;
                let first_time = !mapped_before && angle - start_rad < std::f64::consts::TAU;
                let place = if first_time { spacings.floor() } else { spacings.round() } as u64 % places;
                let template = stuck_template.unwrap_or(if rng.gen_bool(0.05) { 500_000 + i as u64 } else { place });
                let (mut heading_change_rad, mut offset_from_template_m) = (None, None);
                if measured && !first_time && template == place {
                    let learned = place as f64 / places as f64 * std::f64::consts::TAU;
                    let at = Vector3::new(radius * learned.sin(), radius * (1.0 - learned.cos()), 0.0);
                    let d = truth - at;
                    let (s, c) = learned.sin_cos();
                    let turn = (angle - learned + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
                    heading_change_rad = Some(turn - std::f64::consts::PI);
                    offset_from_template_m = Some([c * d.x + s * d.y, -s * d.x + c * d.y]);
                }
                ViewInput { t_us, template, score: 1.0, heading_change_rad, offset_from_template_m }
            });
            Sample { odometry, view, truth }
        })
        .collect()
}

fn run(slam: &mut Hippo3d, samples: &[Sample]) -> Vec<StepOutput> {
    samples
        .iter()
        .map(|s| {
            if let Some(v) = s.view {
                slam.add_view(v).unwrap();
            }
            slam.step(&s.odometry).unwrap()
        })
        .collect()
}

/// Dive 1 (two laps from the site's origin), saved and loaded as a new dive would load it.
fn mapped_site() -> Hippo3d {
    let mut slam = Hippo3d::new(Params::default()).unwrap();
    let outputs = run(&mut slam, &dive(1, 0.0, 2.0, 1_000_000_000, None, false));
    let closures = outputs.iter().flat_map(|o| &o.events).filter(|e| matches!(e, MapEvent::LoopClosure { .. }));
    assert!(closures.count() > 0, "dive 1 closes its loop");
    let mut slam = Hippo3d::load_state(&slam.save_state().unwrap()).unwrap();
    slam.begin_dive();
    slam
}

#[test]
fn a_dive_starting_elsewhere_on_the_site_is_found_on_the_map_and_stays_on_it() {
    found_and_kept(false);
    // With what a registration on the seabed measures, the recognitions are placed where their templates were
    // learned (here the recognitions are symmetric about those places, so that both are about the map's own error).
    found_and_kept(true);
}

/// Dive 2 on dive 1's map, its views measured or not.
fn found_and_kept(measured: bool) {
    let mut slam = mapped_site();
    assert!(slam.seeking_fix());
    let experiences_before = slam.experience_map().unwrap().experiences().len();
    // Dive 2 starts a quarter of the circle away, an hour later.
    let samples = dive_measured(2, std::f64::consts::FRAC_PI_2, 1.5, 4_600_000_000, None, true, measured);
    let outputs = run(&mut slam, &samples);
    let found = outputs
        .iter()
        .position(|o| o.events.iter().any(|e| matches!(e, MapEvent::Relocalised { .. })))
        .expect("the vehicle is found on the map");
    assert_eq!(outputs.iter().flat_map(|o| &o.events).filter(|e| matches!(e, MapEvent::Relocalised { .. })).count(), 1);
    assert!(outputs[..found].iter().all(|o| !o.on_map) && outputs[found..].iter().all(|o| o.on_map));
    // Before the fix: the provisional frame, this dive's odometry from its start, and the map does not grow.
    assert!(outputs[0].map_from_body.translation.vector.norm() < 1e-9);
    let path_m = 0.4 * found as f64 * 0.1;
    assert!(path_m < 20.0, "found after {path_m:.1} m");
    // After it: the site frame, within a metre, and the map grows with the new dive.
    let errors: Vec<f64> = outputs[found..]
        .iter()
        .zip(&samples[found..])
        .map(|(o, s)| (o.map_from_body.translation.vector - s.truth).norm())
        .collect();
    let worst = errors.iter().cloned().fold(0.0, f64::max);
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    eprintln!("measured {measured}: found after {path_m:.1} m of path; on the map: mean error {mean:.2} m, worst {worst:.2} m");
    assert!(mean < 0.6 && worst < 1.5, "error on the map: mean {mean:.2} m, worst {worst:.2} m");
    assert!(slam.experience_map().unwrap().experiences().len() >= experiences_before);
    assert!(!slam.seeking_fix());
}

#[test]
fn one_look_alike_place_seen_again_and_again_is_not_a_fix() {
    let mut slam = mapped_site();
    // Every view names one mapped template, wherever the vehicle is.
    let mapped = 0u64; // the place at the site's origin, seen on dive 1
    let outputs = run(&mut slam, &dive(3, std::f64::consts::PI, 1.0, 4_600_000_000, Some(mapped), true));
    assert!(outputs.iter().all(|o| !o.on_map && o.events.is_empty()));
    assert!(slam.seeking_fix());
}

#[test]
fn a_saved_search_continues_bit_identically() {
    let samples = dive(4, std::f64::consts::FRAC_PI_2, 1.0, 4_600_000_000, None, true);
    let (first, second) = samples.split_at(8);
    let mut slam = mapped_site();
    run(&mut slam, first);
    assert!(slam.seeking_fix());
    let mut reloaded = Hippo3d::load_state(&slam.save_state().unwrap()).unwrap();
    assert_eq!(run(&mut slam, second), run(&mut reloaded, second));
}

#[test]
fn without_a_map_a_new_dive_starts_one() {
    let mut slam = Hippo3d::new(Params::default()).unwrap();
    slam.begin_dive();
    assert!(!slam.seeking_fix());
    let outputs = run(&mut slam, &dive(5, 0.0, 0.2, 1_000_000_000, None, false));
    assert!(outputs.iter().all(|o| o.on_map));
}

/// A loss of bottom lock whose motion is lost (8 s at 0.4 m/s, as a real DVL driver loses it): 3.2 m of motion are
/// never measured. Once the recognitions of mapped places agree on where the vehicle is they re-anchor it there,
/// without waiting for the view injections to drag the pose-cell packet 6 cells back; the visits of mapped places
/// then keep it there (each placed by the estimate's σ, which the lost motion has grown). Within a couple of metres
/// of travel, more than three quarters of the lost motion is recovered.
#[test]
fn after_a_lost_stretch_recognitions_re_anchor_the_estimate() {
    let run_with = |reanchor_sigma_m: f64| {
        let mut params = Params::default();
        params.relocalisation.reanchor_sigma_m = reanchor_sigma_m;
        let mut slam = Hippo3d::new(params).unwrap();
        let mut samples = dive(7, 0.0, 3.0, 1_000_000_000, None, false);
        let lap_steps = samples.len() / 3;
        let loss = lap_steps + lap_steps / 4..lap_steps + lap_steps / 4 + 80;
        for s in &mut samples[loss.clone()] {
            s.odometry.motion = BodyMotion::Velocity(Vector3::zeros());
            s.odometry.lost_s = 0.1;
        }
        let outputs = run(&mut slam, &samples);
        let error = |i: usize| (outputs[i].map_from_body.translation.vector - samples[i].truth).norm();
        // Just after the loss, and 2 m of travel later.
        (error(loss.end), error(loss.end + 50))
    };
    let (just_after, later) = run_with(Params::default().relocalisation.reanchor_sigma_m);
    let (just_after_without, later_without) = run_with(0.0);
    eprintln!(
        "after the loss {just_after:.2} m; 2 m later {later:.2} m (without re-anchoring {just_after_without:.2} m, \
         {later_without:.2} m)"
    );
    assert!(just_after_without > 1.5, "the loss puts the estimate {just_after_without:.2} m off");
    let lost_m = 8.0 * 0.4;
    assert!(later < 0.25 * lost_m, "2 m of travel later the estimate is still {later:.2} m off");
    assert!(
        just_after < just_after_without - 1.0,
        "re-anchoring helps: {just_after:.2} m against {just_after_without:.2} m just after the loss"
    );
}

/// A new SLAM with the default parameters, its search for a displaced estimate on or off.
fn searching_when_displaced(on: bool) -> Hippo3d {
    let mut params = Params::default();
    params.relocalisation.reanchor_when_displaced = on;
    Hippo3d::new(params).unwrap()
}

/// A jump odometry does not know about (a DVL glitch: one second of deltas reports 3 m of sideways motion that did
/// not happen, not flagged as lost, so σ does not grow and no lock-loss search starts): the estimate is 3 m off,
/// farther from the mapped places than the map's visits match. Registered recognitions of places mapped a lap ago
/// that agree on where the vehicle is re-anchor it there within a few metres of travel; without that search it
/// stays off until the view injections drag the pose-cell packet back.
#[test]
fn recognitions_of_places_mapped_long_ago_re_anchor_a_displaced_estimate() {
    let run_with = |when_displaced: bool| {
        let mut slam = searching_when_displaced(when_displaced);
        let mut samples = dive_measured(8, 0.0, 2.0, 1_000_000_000, None, false, true);
        let lap_steps = samples.len() / 2;
        let glitch = lap_steps + lap_steps / 4..lap_steps + lap_steps / 4 + 10;
        for s in &mut samples[glitch.clone()] {
            s.odometry.motion = BodyMotion::Velocity(Vector3::new(0.4, 3.0, 0.0));
        }
        let outputs = run(&mut slam, &samples);
        let error = |i: usize| (outputs[i].map_from_body.translation.vector - samples[i].truth).norm();
        // Just after the glitch, and 5 m of travel later.
        (error(glitch.end), error(glitch.end + 125))
    };
    let (just_after, later) = run_with(true);
    let (just_after_without, later_without) = run_with(false);
    eprintln!(
        "after the glitch {just_after:.2} m; 5 m later {later:.2} m (without the search {just_after_without:.2} m, \
         {later_without:.2} m)"
    );
    assert!(just_after_without > 2.5, "the glitch puts the estimate {just_after_without:.2} m off");
    assert!(later < 1.0, "5 m of travel later the estimate is still {later:.2} m off");
    assert!(later_without > 2.0, "without the search it stays off: {later_without:.2} m");
}

/// Where the estimate is right, the search for a displaced estimate does nothing, even when one view in twenty
/// names another mapped place, registered as if the vehicle were there (a front end's wrong matches are stored
/// places): their offsets do not agree, and the right recognitions, which the map can take, end each search.
#[test]
fn wrong_matches_of_mapped_places_do_not_re_anchor_a_good_estimate() {
    let run_with = |when_displaced: bool| {
        let mut slam = searching_when_displaced(when_displaced);
        let mut samples = dive_measured(9, 0.0, 3.0, 1_000_000_000, None, false, true);
        let lap_steps = samples.len() / 3;
        let mut rng = ChaCha8Rng::seed_from_u64(90);
        for s in &mut samples[lap_steps..] {
            if let Some(view) = s.view.as_mut().filter(|v| v.template < 25) {
                if rng.gen_bool(0.05) {
                    // Registered as if the vehicle were where that place's template was learned.
                    view.template = (view.template + rng.gen_range(3..22)) % 25;
                    view.heading_change_rad = Some(0.0);
                    view.offset_from_template_m = Some([0.0, 0.0]);
                }
            }
        }
        let outputs = run(&mut slam, &samples);
        let jumps = outputs
            .iter()
            .flat_map(|o| &o.events)
            .filter(|e| matches!(e, MapEvent::LoopClosure { jump_m, .. } if *jump_m > 1.5))
            .count();
        let errors: Vec<f64> =
            outputs.iter().zip(&samples).map(|(o, s)| (o.map_from_body.translation.vector - s.truth).norm()).collect();
        (outputs, jumps, errors.iter().cloned().fold(0.0, f64::max))
    };
    let (outputs, jumps, worst) = run_with(true);
    let (outputs_without, _, worst_without) = run_with(false);
    eprintln!("worst error {worst:.2} m (without the search {worst_without:.2} m), {jumps} jumps over 1.5 m");
    assert_eq!(jumps, 0);
    assert_eq!(outputs, outputs_without, "the search changed nothing");
}
