//! The experience map: Eq. 10 correction, the anchor, yaw averaging.

use hippo3d_core::experience_map::{circular_mean, level_pose, mean_yaw, yaw_of, ExperienceMap};
use hippo3d_core::params::{ExperienceMapParams, UncertaintyParams};
use hippo3d_core::pose_cells::CellCoord;
use nalgebra::{Isometry3, Quaternion, UnitQuaternion, Vector3};

const CELL: CellCoord = CellCoord { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 };

fn params() -> ExperienceMapParams {
    ExperienceMapParams { max_sweeps_per_step: 10_000, ..ExperienceMapParams::default() }
}

/// An empty map of 21×21×11×36 pose cells of 0.5 m × 0.25 m × 10°, its first experience at the origin.
fn map_at_origin(params: &ExperienceMapParams) -> ExperienceMap {
    ExperienceMap::new(params, [21, 21, 11, 36], [0.5, 0.25, 10f64.to_radians()], Isometry3::identity(), CELL, None, 0)
}

/// A 10 m square flown with a yaw drift of 1.5° per experience and a 2 % scale error, as dead reckoning
/// measures it; returns the map with the true positions of its experiences.
fn drifted_square(per_side: usize) -> (ExperienceMap, Vec<Vector3<f64>>) {
    let mut map = map_at_origin(&params());
    let step = 10.0 / per_side as f64;
    let mut truth = vec![Vector3::zeros()];
    let mut true_pose = Isometry3::identity();
    let mut current = 0;
    for side in 0..4 {
        for i in 0..per_side {
            let turn = if i == per_side - 1 { std::f64::consts::FRAC_PI_2 } else { 0.0 };
            let true_step = level_pose(Vector3::new(step, 0.0, 0.0), turn);
            true_pose *= true_step;
            let measured = level_pose(Vector3::new(step * 1.02, 0.0, 0.05), turn + 1.5f64.to_radians());
            let last = side == 3 && i == per_side - 1;
            if last {
                // Back at the start: the view recognises the anchor, one true step ahead of the current experience.
                map.close_loop(current, 0, true_step, 0, 0.0);
            } else {
                let (id, _) = map.extend(current, measured, CELL, None, 0, 0.0);
                current = id;
                truth.push(true_pose.translation.vector);
            }
        }
    }
    (map, truth)
}

fn rms_error(map: &ExperienceMap, truth: &[Vector3<f64>]) -> f64 {
    let sum: f64 = map
        .experiences()
        .iter()
        .zip(truth)
        .map(|(e, t)| (e.map_from_experience.translation.vector - t).norm_squared())
        .sum();
    (sum / truth.len() as f64).sqrt()
}

#[test]
fn a_drifted_square_loop_with_one_closure_converges() {
    let (mut map, truth) = drifted_square(10);
    let before = rms_error(&map, &truth);
    let anchor = map.experiences()[0].map_from_experience;
    let mut sweeps = 0;
    while map.is_correcting() {
        sweeps += map.correct().0;
        assert!(sweeps < 200_000, "the correction does not converge");
    }
    let after = rms_error(&map, &truth);
    assert!(before > 1.0, "the square really drifted ({before:.2} m)");
    assert!(after < 0.35 * before, "RMS error {before:.2} m → {after:.2} m");
    // The loop residual is spread over the links: the closure is nearly consistent now.
    let closure = map.links().iter().find(|l| l.loop_closure).unwrap();
    let last = &map.experiences()[closure.from].map_from_experience;
    let residual =
        (last * closure.from_to).translation.vector - map.experiences()[0].map_from_experience.translation.vector;
    assert!(residual.norm() < 0.5, "closure residual {:.2} m", residual.norm());
    assert_eq!(map.experiences()[0].map_from_experience, anchor, "the anchor moved");
}

#[test]
fn the_anchor_never_moves() {
    let (mut map, _) = drifted_square(5);
    let anchor = map.experiences()[0].map_from_experience;
    for _ in 0..100 {
        map.correct();
        assert_eq!(map.experiences()[0].map_from_experience, anchor);
    }
}

#[test]
fn correction_stops_when_moves_are_tiny_and_a_sweep_cap_bounds_a_step() {
    let capped = ExperienceMapParams { max_sweeps_per_step: 3, ..ExperienceMapParams::default() };
    let mut map = map_at_origin(&capped);
    let (a, _) = map.extend(0, level_pose(Vector3::new(1.0, 0.0, 0.0), 0.0), CELL, None, 0, 0.0);
    map.close_loop(a, 0, level_pose(Vector3::new(-1.5, 0.0, 0.0), 0.0), 0, 0.0);
    let (sweeps, _) = map.correct();
    assert_eq!(sweeps, 3, "a step runs at most max_sweeps_per_step");
    assert!(map.is_correcting());
    while map.is_correcting() {
        map.correct();
    }
    // Fixed point of Eq. 10 for two nodes: the average of the two link estimates, 1.25 m.
    let x = map.experiences()[a].map_from_experience.translation.x;
    assert!((x - 1.25).abs() < 0.01, "x = {x}");
    assert_eq!(map.correct(), (0, 0.0), "a converged map does no work");
}

#[test]
fn quaternion_yaw_averaging_is_sign_flip_invariant() {
    let q = |yaw_deg: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
    let flip = |u: UnitQuaternion<f64>| UnitQuaternion::new_unchecked(Quaternion::from(-u.into_inner().coords));
    let a = [q(170.0), flip(q(-170.0)), q(180.0), flip(q(175.0))];
    let m = mean_yaw(&a).unwrap();
    // 170°, 190°, 180°, 175° average to 178.75° (across the ±180° seam, whatever the quaternions' signs).
    assert!((m.to_degrees().rem_euclid(360.0) - 178.75).abs() < 0.1, "mean {}°", m.to_degrees());
    for deg in [-179.0, -90.0, 0.0, 45.0, 179.0] {
        assert!((yaw_of(&flip(q(deg))) - deg.to_radians()).abs() < 1e-12);
    }
    // With roll and pitch the yaw is still the heading.
    let tilted = UnitQuaternion::from_euler_angles(0.2, -0.1, 1.0);
    assert!((yaw_of(&tilted) - 1.0).abs() < 1e-12);
    assert!((yaw_of(&flip(tilted)) - 1.0).abs() < 1e-12);
    assert_eq!(circular_mean(&[0.0, std::f64::consts::PI]), None);
}

/// A view's template learned at x = 0 m and kept as the newest template for 5 m (six experiences of view cell 0,
/// 1 m apart on x, made at 10–15 s with a σ 0.1 m below the estimate's), and, 20 m on, a look-alike place where the
/// same view was recognised (two experiences at x = 20 and 21 m, made at 30–31 s). The estimate, σ `sigma_m`, is
/// elsewhere (its own view cell); with `same_path`, its σ last started again before the experiences were made (at
/// 1 s: they were placed by its own dead reckoning), otherwise after (at 40 s: they are independent of it).
struct Stretch {
    map: ExperienceMap,
    /// The experiences at x = 0…5 m, then the look-alike's.
    run: Vec<usize>,
    look_alike: Vec<usize>,
    gate: hippo3d_core::experience_map::ClosureGate,
}

fn stretch(sigma_m: f64, same_path: bool) -> Stretch {
    use hippo3d_core::experience_map::{ClosureGate, MapChange};
    let cell = |x_m: f64| CellCoord { x: 2.0 * x_m, ..CELL };
    let mut map = ExperienceMap::new(
        &params(),
        [81, 41, 11, 36],
        [0.5, 0.25, 10f64.to_radians()],
        level_pose(Vector3::new(-1.0, 0.0, 0.0), 0.0),
        cell(-1.0),
        None,
        0,
    );
    let gate = |sigma_m: f64| ClosureGate {
        path_m: 0.0,
        sigma_m,
        world_sigma_m: sigma_m,
        yaw_sigma_rad: 0.0,
        depth_measured: true,
        base_m: 0.2,
        sigmas: 4.0,
        unmeasured_m: 0.0,
        chain_start_us: if same_path { 1_000_000 } else { 40_000_000 },
    };
    // An update that changes nothing sets the σ that experiences are made with.
    assert_eq!(
        map.update(cell(-1.0), None, &Isometry3::identity(), 0, gate((sigma_m - 0.1).max(0.0))),
        MapChange::None
    );
    let mut run = Vec::new();
    let mut current = 0;
    for k in 0..6 {
        let t_us = (10 + k) * 1_000_000;
        let from_to = Isometry3::translation(1.0, 0.0, 0.0);
        let (id, _) = map.extend(current, from_to, cell(k as f64), Some(0), t_us, 0.0);
        run.push(id);
        current = id;
    }
    let (between, _) = map.extend(current, Isometry3::translation(7.5, 0.0, 0.0), cell(12.5), Some(1), 20, 0.0);
    let mut look_alike = Vec::new();
    current = between;
    for k in 0..2 {
        let t_us = (30 + k) * 1_000_000;
        let from_to = Isometry3::translation(if k == 0 { 7.5 } else { 1.0 }, 0.0, 0.0);
        let (id, _) = map.extend(current, from_to, cell(20.0 + k as f64), Some(0), t_us, 0.0);
        look_alike.push(id);
        current = id;
    }
    // The estimate is on another branch (its own view), with nothing measured of the loop between.
    let (elsewhere, _) = map.extend(0, Isometry3::translation(4.0, 3.0, 0.0), cell(3.0), Some(2), 0, 0.0);
    map.set_current(elsewhere);
    Stretch { map, run, look_alike, gate: gate(sigma_m) }
}

/// Ends a visit whose middle the estimate puts at (`middle_x`, 3 m) and the body 0.5 m further on x, after the
/// pose cells chose experience `chosen`; returns the experience the body is placed at, its x (metres) and its σ.
fn place(s: &mut Stretch, chosen: usize, middle_x: f64) -> Option<(usize, f64, f64)> {
    let unmeasured = hippo3d_core::experience_map::VisitGeometry {
        turn_rad: 0.0,
        current_from_learned_yaw_rad: None,
        position_measured: false,
    };
    place_with(s, chosen, middle_x, unmeasured)
}

/// [`place`] with what the visit measured (`geometry`).
fn place_with(
    s: &mut Stretch,
    chosen: usize,
    middle_x: f64,
    geometry: hippo3d_core::experience_map::VisitGeometry,
) -> Option<(usize, f64, f64)> {
    use hippo3d_core::experience_map::MapChange;
    let current = s.map.current_experience().map_from_experience;
    let middle = current.inverse() * level_pose(Vector3::new(middle_x, 3.0, 0.0), 0.0);
    let body = current.inverse() * level_pose(Vector3::new(middle_x + 0.5, 3.0, 0.0), 0.0);
    match s.map.place_visit(chosen, &middle, geometry, &body, 50_000_000, s.gate)? {
        MapChange::Moved { to, body_in_to, sigma_m, .. } => {
            let at = s.map.experiences()[to].map_from_experience * body_in_to;
            Some((to, at.translation.vector.x, sigma_m))
        }
        other => panic!("expected a move to the visited view, got {other:?}"),
    }
}

/// Where the front end measured the offset from the template (registration on the seabed), the visit's
/// `current_from_middle` is where the template was learned, known to `closure_image_sigma_m` rather than the
/// middle's `closure_view_sigma_m`: an uncertain estimate is moved almost all the way, and made about as certain.
#[test]
fn a_visit_that_measured_its_offset_from_the_template_is_placed_by_the_images_sigma() {
    let p = ExperienceMapParams::default();
    let measured = hippo3d_core::experience_map::VisitGeometry {
        turn_rad: 0.0,
        current_from_learned_yaw_rad: None,
        position_measured: true,
    };
    let mut uncertain = stretch(3.0, false);
    let chosen = uncertain.run[5];
    let (to, x, sigma) = place_with(&mut uncertain, chosen, 2.0, measured).expect("a plausible visit is placed");
    assert_eq!(to, uncertain.run[0]);
    let v2 = p.closure_image_sigma_m.powi(2);
    let w = v2 / (v2 + 3.0f64.powi(2));
    assert!((x - (2.5 - 2.0 * (1.0 - w))).abs() < 1e-6, "measured: body x {x:.3} m");
    assert!(x < 0.6, "measured: moved almost onto where the template was learned (x {x:.2} m)");
    assert!(sigma < 1.1 * p.closure_image_sigma_m, "measured: σ {sigma:.2} m, about the image's");
}

/// A template is recognised around where it was learned, not anywhere along the stretch it stayed the newest
/// over: whichever experience of the stretch the pose cells chose, the visit's middle is matched with the
/// experience made where it was learned. A certain estimate is hardly moved; one made uncertain by lost motion
/// is moved by the middle's offset from that place, and the body with it, to a σ near the view's.
#[test]
fn a_visit_is_placed_where_its_view_was_learned_whichever_experience_the_pose_cells_chose() {
    let mut certain = stretch(0.2, false);
    let chosen = certain.run[4];
    let (to, x, sigma) = place(&mut certain, chosen, 1.0).expect("a plausible visit is placed");
    assert_eq!(to, certain.run[0], "placed at the experience made where the view was learned");
    let w = 1.0 / (1.0 + 0.2f64.powi(2));
    assert!((x - (1.5 - (1.0 - w))).abs() < 1e-6, "certain: body x {x:.3} m");
    assert!(sigma < 0.2, "certain: σ {sigma:.3} m");

    let mut uncertain = stretch(3.0, false);
    let chosen = uncertain.run[5];
    let (to, x, sigma) = place(&mut uncertain, chosen, 2.0).expect("a plausible visit is placed");
    assert_eq!(to, uncertain.run[0]);
    let w = 1.0 / (1.0 + 3.0f64.powi(2));
    assert!((x - (2.5 - 2.0 * (1.0 - w))).abs() < 1e-6, "uncertain: body x {x:.3} m, not pulled onto x = 5 m");
    assert!(sigma > 0.8 && sigma < 1.0, "uncertain: σ {sigma:.2} m, the view's (1 m) fused with 3 m");
}

/// Experiences made moments ago by the estimate's own dead reckoning share its error: a visit of their view says
/// almost nothing new, so the estimate is neither pulled back along the path nor made certain.
#[test]
fn a_visit_to_a_view_learned_moments_ago_on_the_same_path_does_not_pull_the_estimate_back() {
    let mut s = stretch(5.0, true);
    let chosen = s.run[3];
    let (_, x, sigma) = place(&mut s, chosen, 4.0).expect("a plausible visit is placed");
    assert!(x > 4.4, "x {x:.2} m: pulled back toward the place its own odometry placed");
    assert!(sigma > 4.5, "σ {sigma:.2} m: the visit made the estimate certain of what it already knew");
}

/// Ends a visit at x = 2 m with the estimate's heading `yaw_rad` (at the middle and now) and `heading`, after the
/// pose cells chose the run's fifth experience (learned at heading 0); returns the placed body's heading.
fn placed_heading(yaw_rad: f64, heading: hippo3d_core::experience_map::VisitGeometry) -> f64 {
    use hippo3d_core::experience_map::MapChange;
    let mut s = stretch(1.0, false);
    s.gate.yaw_sigma_rad = 0.2;
    let current = s.map.current_experience().map_from_experience;
    let middle = current.inverse() * level_pose(Vector3::new(2.0, 3.0, 0.0), yaw_rad);
    let body = current.inverse() * level_pose(Vector3::new(2.5, 3.0, 0.0), yaw_rad);
    let chosen = s.run[4];
    match s.map.place_visit(chosen, &middle, heading, &body, 50_000_000, s.gate) {
        Some(MapChange::Moved { to, body_in_to, .. }) => {
            yaw_of(&(s.map.experiences()[to].map_from_experience * body_in_to).rotation)
        }
        other => panic!("expected a move to the visited view, got {other:?}"),
    }
}

/// A visit's heading: where the front end measured the heading change from the template, the heading error it
/// measures is fused by the image's σ, at any turn; otherwise the middle's heading offset from where the template
/// was learned is taken as the error (by the view's wider σ), but not over a visit seen while turning, whose
/// middle's heading is not the one the template was learned at.
#[test]
fn a_visit_fuses_the_heading_it_measured_at_any_turn_and_an_unmeasured_one_only_when_straight() {
    use hippo3d_core::experience_map::VisitGeometry;
    let p = ExperienceMapParams::default();
    let keep = |sigma: f64, view: f64| view * view / (sigma * sigma + view * view);
    // Straight, not measured: the heading offset (0.3 rad) is the error.
    let straight = placed_heading(
        0.3,
        VisitGeometry { turn_rad: 0.0, current_from_learned_yaw_rad: None, position_measured: false },
    );
    let expected = 0.3 - (1.0 - keep(0.2, p.closure_view_sigma_yaw_rad)) * 0.3;
    assert!((straight - expected).abs() < 1e-9, "straight: heading {straight:.4} rad, expected {expected:.4}");
    // Turning, not measured: the heading is kept.
    let turn_rad = p.closure_view_max_turn_rad + 0.1;
    let turning =
        placed_heading(0.3, VisitGeometry { turn_rad, current_from_learned_yaw_rad: None, position_measured: false });
    assert!((turning - 0.3).abs() < 1e-9, "turning: heading {turning:.4} rad moved");
    // Turning, measured: the template was learned, by this estimate, at 0.25 rad (the anchor says 0): that error
    // is fused by the image's σ, whatever the visit's own heading.
    let measured = placed_heading(
        0.3,
        VisitGeometry { turn_rad, current_from_learned_yaw_rad: Some(0.25), position_measured: false },
    );
    let expected = 0.3 - (1.0 - keep(0.2, p.closure_image_sigma_yaw_rad)) * 0.25;
    assert!((measured - expected).abs() < 1e-9, "measured: heading {measured:.4} rad, expected {expected:.4}");
    assert!(measured < 0.07, "measured: the heading error is mostly corrected ({measured:.3} rad)");
    // A measured error the gate finds implausible (beyond 4σ and match_yaw_rad) is not fused.
    let wild = placed_heading(
        0.3,
        VisitGeometry { turn_rad: 0.0, current_from_learned_yaw_rad: Some(0.9), position_measured: false },
    );
    assert!((wild - 0.3).abs() < 1e-9, "implausible: heading {wild:.4} rad moved");
}

/// A view recognised at a look-alike place too has a run of experiences there: the pose cells' choice says which
/// place the visit was, and a visit farther from it than the gate allows is not placed at all.
#[test]
fn a_visit_of_a_look_alike_place_is_placed_at_that_place_and_an_implausible_one_not_at_all() {
    let mut s = stretch(1.0, false);
    let chosen = s.look_alike[1];
    let (to, x, _) = place(&mut s, chosen, 20.5).expect("a plausible visit is placed");
    assert_eq!(to, s.look_alike[0], "placed at the look-alike place the pose cells chose, not where it was learned");
    assert!((x - 20.5).abs() < 0.5, "x {x:.2} m");

    let mut s = stretch(0.5, false);
    let chosen = s.look_alike[0];
    assert_eq!(place(&mut s, chosen, 2.0), None, "18 m from the chosen place with σ 0.5 m");
}

/// A visit's placement is a recognition, not a measured motion: its loop closure's link weighs as a link across
/// `closure_view_sigma_m` of unmeasured motion (with the motion since the current experience that odometry did
/// not measure), so where it disagrees with the links the DVL measured, the correction bends it rather than them.
/// Here the placement closes a loop of two measured links (the anchor to where the view was learned, and to the
/// estimate's branch) and itself: weighed as a measured link, it would take a third of the disagreement and the
/// correction would move the learned place by a third; weighed as the recognition it is (a fifth of a measured
/// link's weight), it takes 5/7 and the learned place moves by 1/7.
#[test]
fn a_visits_loop_closure_weighs_as_the_recognition_and_gives_way_to_measured_motion() {
    let p = params();
    let mut s = stretch(3.0, false);
    let learned_at = |s: &Stretch| s.map.experiences()[s.run[0]].map_from_experience.translation.vector;
    assert!(learned_at(&s).norm() < 1e-12);
    let links = s.map.links().len();
    let chosen = s.run[5];
    place(&mut s, chosen, 2.0).expect("a plausible visit is placed");
    let closure = s.map.links()[links].clone();
    assert!(closure.loop_closure && closure.to == s.run[0], "{closure:?}");
    assert_eq!(closure.unmeasured_m, p.closure_view_sigma_m, "the link carries the recognition's σ");
    let weight = closure.position_weight(p.link_sigma_m);
    assert!((weight - 0.2).abs() < 1e-12, "weight {weight}: 0.5² / (0.5² + 1²) of a measured link");
    let placed_at = s.map.experiences()[closure.from].map_from_experience * closure.from_to;
    let disagreement = placed_at.translation.vector - learned_at(&s);
    assert!(disagreement.norm() > 3.0, "the placement disagrees with the measured links by {disagreement:?}");
    let mut steps = 0;
    while s.map.is_correcting() {
        s.map.correct();
        steps += 1;
        assert!(steps < 10_000, "the correction does not settle");
    }
    let moved = learned_at(&s);
    let share = moved.norm() / disagreement.norm();
    assert!((share - 1.0 / 7.0).abs() < 0.02, "the learned place moved by {share:.3} of the disagreement, not 1/7");
    assert!(moved.angle(&disagreement) < 0.02, "moved {moved:?}, towards the placement {disagreement:?}");

    // Motion since the current experience that odometry did not measure weakens the link further.
    let mut s = stretch(3.0, false);
    s.gate.unmeasured_m = 2.0;
    let links = s.map.links().len();
    place(&mut s, chosen, 2.0).expect("a plausible visit is placed");
    assert_eq!(s.map.links()[links].unmeasured_m, 2.0f64.hypot(p.closure_view_sigma_m));
}

/// The stretch of [`stretch`] with σ 3 m, its map set to link the pose cells' choices or not
/// (`link_pose_cell_choices`).
fn stretch_with_linked_choices(linked: bool) -> Stretch {
    let mut s = stretch(3.0, false);
    let mut p = s.map.params().clone();
    p.link_pose_cell_choices = linked;
    s.map.set_params(p);
    s
}

/// The pose cells' choice of an existing experience measures nothing: it is an association, with no link and no
/// re-basing, so the estimate and the experience it is measured from stay; the recognition's measurement is the
/// visit's ([`ExperienceMap::place_visit`]). The next choice compares with the chosen experience, and a new one is
/// made from the current experience by the odometry alone.
#[test]
fn the_pose_cells_choice_links_nothing_and_keeps_the_estimate() {
    use hippo3d_core::experience_map::MapChange;
    let mut s = stretch_with_linked_choices(false);
    let current = s.map.current();
    let links = s.map.links().len();
    let body = s.map.current_experience().map_from_experience.inverse() * level_pose(Vector3::new(2.6, 0.1, 0.0), 0.0);
    let cell = CellCoord { x: 2.0 * 3.0, ..CELL };
    match s.map.update(cell, Some(0), &body, 50_000_000, s.gate) {
        MapChange::Associated { to, .. } => assert_eq!(to, s.run[3], "the pose cells' choice"),
        other => panic!("expected an association, got {other:?}"),
    }
    assert_eq!(s.map.current(), current, "the odometry is still measured from the current experience");
    assert_eq!(s.map.links().len(), links, "no link");
    // The same choice again changes nothing.
    assert!(matches!(s.map.update(cell, Some(0), &body, 50_100_000, s.gate), MapChange::None));
    // Leaving the chosen experience's cell makes a new experience from the current one, where the estimate is.
    let body = s.map.current_experience().map_from_experience.inverse() * level_pose(Vector3::new(5.0, 0.1, 0.0), 0.0);
    let cell = CellCoord { x: 2.0 * 3.0 + 20.0, ..CELL };
    match s.map.update(cell, Some(0), &body, 50_200_000, s.gate) {
        MapChange::Created { id, link } => {
            assert_eq!(s.map.links()[link].from, current, "linked from the current experience by odometry");
            let at = s.map.experiences()[id].map_from_experience.translation.vector;
            assert!((at - Vector3::new(5.0, 0.1, 0.0)).norm() < 1e-9, "made where the estimate is: {at:?}");
        }
        other => panic!("expected a new experience, got {other:?}"),
    }
}

/// With `link_pose_cell_choices` (RatSLAM's loop closure; not the default), the choice moves the current experience to
/// the chosen one with a link that carries the estimate, and the estimate stays where it was.
#[test]
fn a_linked_pose_cells_choice_moves_to_it_and_keeps_the_estimate() {
    use hippo3d_core::experience_map::MapChange;
    let mut s = stretch_with_linked_choices(true);
    let links = s.map.links().len();
    let body = s.map.current_experience().map_from_experience.inverse() * level_pose(Vector3::new(2.6, 0.1, 0.0), 0.0);
    let cell = CellCoord { x: 2.0 * 3.0, ..CELL };
    match s.map.update(cell, Some(0), &body, 50_000_000, s.gate) {
        MapChange::Moved { to, body_in_to, sigma_m, new_link, .. } => {
            assert_eq!(to, s.run[3], "the pose cells' choice");
            assert_eq!(s.map.current(), to);
            assert!(new_link.is_some() && s.map.links().len() == links + 1, "a loop closure");
            let at = s.map.experiences()[to].map_from_experience * body_in_to;
            assert!((at.translation.vector - Vector3::new(2.6, 0.1, 0.0)).norm() < 1e-9, "the estimate moved");
            assert_eq!(sigma_m, 3.0);
        }
        other => panic!("expected a move, got {other:?}"),
    }
}

/// Whether a view recognised with the pose cells at `offset` (horizontal m, depth m, yaw rad) from where its
/// experience was made re-uses that experience (a loop closure) or makes a new one, with cells of `cell_xy_m`.
fn recognised_at(offset: (f64, f64, f64), cell_xy_m: f64) -> bool {
    use hippo3d_core::experience_map::{ClosureGate, MapChange};
    let cell_size = [cell_xy_m, 0.25, 10f64.to_radians()];
    let at = |x_m: f64, z_m: f64, yaw_rad: f64| CellCoord {
        x: 10.0 + x_m / cell_size[0],
        y: 10.0,
        z: 5.0 + z_m / cell_size[1],
        yaw: 5.0 + yaw_rad / cell_size[2],
    };
    let mut map = ExperienceMap::new(&params(), [81, 81, 21, 36], cell_size, Isometry3::identity(), CELL, None, 0);
    let (seen, _) = map.extend(0, Isometry3::translation(5.0, 0.0, 0.0), at(0.0, 0.0, 0.0), Some(0), 0, 0.0);
    let (elsewhere, _) = map.extend(seen, Isometry3::translation(9.0, 0.0, 0.0), at(15.0, 0.0, 0.0), Some(1), 0, 0.0);
    map.set_current(elsewhere);
    let gate = ClosureGate {
        path_m: 0.0,
        sigma_m: 1.0,
        world_sigma_m: 1.0,
        yaw_sigma_rad: 0.1,
        depth_measured: true,
        base_m: 0.2,
        sigmas: 0.0,
        unmeasured_m: 0.0,
        chain_start_us: 0,
    };
    let (d, z, yaw) = offset;
    match map.update(at(d, z, yaw), Some(0), &Isometry3::identity(), 1, gate) {
        MapChange::Associated { to, .. } | MapChange::Moved { to, .. } => {
            assert_eq!(to, seen);
            true
        }
        MapChange::Created { .. } => false,
        other => panic!("unexpected {other:?}"),
    }
}

/// The pose cells match an experience within per-axis thresholds in metres and radians (the defaults: 1.5 m
/// horizontally, 0.75 m in depth, 30° in yaw, combined as an ellipsoid), whatever the size of a cell.
#[test]
fn an_experience_is_matched_within_per_axis_thresholds_in_metres_and_radians() {
    for cell_xy_m in [0.5, 0.25] {
        let cases = [
            ((1.4, 0.0, 0.0), true),
            ((1.6, 0.0, 0.0), false),
            ((0.0, 0.7, 0.0), true),
            ((0.0, 0.8, 0.0), false),
            ((0.0, -0.7, 0.0), true),
            ((0.0, 0.0, 25f64.to_radians()), true),
            ((0.0, 0.0, 35f64.to_radians()), false),
            // Within each threshold alone, but together outside the ellipsoid: (1.2/1.5)² + (0.6/0.75)² = 1.28.
            ((1.0, 0.5, 0.0), true),
            ((1.2, 0.6, 0.0), false),
        ];
        for (offset, matched) in cases {
            assert_eq!(recognised_at(offset, cell_xy_m), matched, "offset {offset:?}, cells of {cell_xy_m} m");
        }
    }
}

#[test]
fn an_experience_is_as_certain_as_its_least_uncertain_chain_of_links_from_the_origin() {
    // A 40 m loop of four 10 m links back to the start: σ grows by 2 % of each link, which adds up along the
    // chain, and a lock loss on the third adds 0.5 m, independent of it (in quadrature).
    let mut map = map_at_origin(&params());
    let side = |turn: f64| level_pose(Vector3::new(10.0, 0.0, 0.0), turn);
    let half_pi = std::f64::consts::FRAC_PI_2;
    let (a, _) = map.extend(0, side(half_pi), CELL, None, 1, 0.0);
    let (b, _) = map.extend(a, side(half_pi), CELL, None, 2, 0.0);
    let (c, _) = map.extend(b, side(half_pi), CELL, None, 3, 0.5);
    let u = UncertaintyParams { base_m: 0.2, per_metre: 0.02, random_walk_m_per_sqrt_s: 0.0, ..Default::default() };
    let sigma = |map: &ExperienceMap, id| map.sigma_from_origin_m(id, &u);
    assert!((sigma(&map, 0) - 0.2).abs() < 1e-12, "the origin is known to the floor");
    assert!((sigma(&map, b) - 0.6).abs() < 1e-9, "two 10 m links: 0.2 + 2 × 0.2");
    assert!((sigma(&map, c) - 0.8f64.hypot(0.5)).abs() < 1e-9, "and the lock loss: √((0.6 + 0.2)² + 0.5²)");
    // The loop closed from the last corner to the start, by a recognition known to 0.3 m.
    map.close_loop(c, 0, side(half_pi), 4, 0.3);
    assert!((sigma(&map, c) - 0.5).abs() < 1e-9, "the last corner is now known through the closure: √(0.4² + 0.3²)");
    assert!((sigma(&map, b) - 0.6).abs() < 1e-9, "the corner halfway round is the least certain, either way");
    assert!((sigma(&map, a) - 0.4).abs() < 1e-9);
}

/// White noise on the velocity averages out: along a chain of links its random walk adds in quadrature over the
/// time the links span (σ_v·√t), while the errors that persist (per metre, unmeasured) add up to the floor.
#[test]
fn the_velocity_noise_of_a_chain_of_links_adds_in_quadrature_over_its_time() {
    let mut map = map_at_origin(&params());
    let ahead = level_pose(Vector3::new(10.0, 0.0, 0.0), 0.0);
    // Four links of 25 s each (the origin was made at t = 0).
    let mut last = 0;
    for k in 1..=4u64 {
        last = map.extend(last, ahead, CELL, None, k * 25_000_000, 0.0).0;
    }
    let noise_only =
        UncertaintyParams { base_m: 0.2, per_metre: 0.0, random_walk_m_per_sqrt_s: 0.05, ..Default::default() };
    let noise_m2 = 0.05f64.powi(2) * 100.0;
    let expected = (0.2f64.powi(2) + noise_m2).sqrt();
    assert!((map.sigma_from_origin_m(last, &noise_only) - expected).abs() < 1e-9, "√(0.2² + 0.05² × 100 s)");
    let both = UncertaintyParams { per_metre: 0.01, ..noise_only };
    let expected = ((0.2f64 + 0.4).powi(2) + noise_m2).sqrt();
    assert!((map.sigma_from_origin_m(last, &both) - expected).abs() < 1e-9, "with 1 % of 40 m added to the floor");
}

/// An experience made just after the estimate was placed on a place the map knew only so well is held where it was
/// made by that σ, not by the small σ relative to the map: a later, better closure can still move it.
#[test]
fn an_experience_is_held_where_it_was_made_by_its_sigma_from_the_origin() {
    use hippo3d_core::experience_map::{ClosureGate, MapChange};
    let mut map = map_at_origin(&params());
    let gate = ClosureGate {
        path_m: 0.0,
        sigma_m: 0.3,
        world_sigma_m: 1.5,
        yaw_sigma_rad: 0.02,
        depth_measured: true,
        base_m: 0.2,
        sigmas: 4.0,
        unmeasured_m: 0.0,
        chain_start_us: 0,
    };
    assert_eq!(map.update(CELL, None, &Isometry3::identity(), 1, gate), MapChange::None);
    let (id, _) = map.extend(0, level_pose(Vector3::new(1.0, 0.0, 0.0), 0.0), CELL, None, 2, 0.0);
    let made = &map.experiences()[id];
    assert_eq!((made.sigma_m, made.world_sigma_m), (0.3, 1.5));
    let p = params();
    let hold = made.made_position_weight(p.link_sigma_m, p.made_position_weight);
    let expected = p.made_position_weight * (p.link_sigma_m / 1.5f64).powi(2);
    assert!((hold - expected).abs() < 1e-12, "held by σ 1.5 m: {hold} (expected {expected})");
}
