//! The bounded map correction: it converges to the map the full Eq. 10 sweeps converge to, does not depend on the
//! budget, copes with a map that changes while it runs, and leaves a small map to exactly the sweeps of old (with
//! no holds: their experiences are made without a σ). The holds where experiences were made: their fixed point,
//! what they do to a certain and a less certain pass, and a σ of almost nothing.

use hippo3d_core::experience_map::{level_pose, yaw_of, ExperienceMap};
use hippo3d_core::params::ExperienceMapParams;
use hippo3d_core::pose_cells::{wrapped_delta, CellCoord};
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const CELL: CellCoord = CellCoord { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 };

/// The old correction run to convergence: whole sweeps only, until nothing moves.
fn sweeps_to_convergence() -> ExperienceMapParams {
    ExperienceMapParams {
        max_sweeps_per_step: 10_000,
        full_sweeps_max_links: 1_000_000_000,
        correction_tolerance_m: 1e-11,
        correction_tolerance_rad: 1e-13,
        ..ExperienceMapParams::default()
    }
}

/// The bounded solve with `budget` link relaxations a step, for a map of any size; default tolerances.
fn bounded(budget: usize) -> ExperienceMapParams {
    ExperienceMapParams {
        full_sweeps_max_links: 0,
        correction_budget_links_per_step: budget,
        ..ExperienceMapParams::default()
    }
}

/// A graph to build: each experience after the anchor made from an older one by a measured step; then loop
/// closures with their measured transforms. `unmeasured_m`: the σ of the motion the DVL did not measure in the
/// step that made experience i + 1 (none when missing).
struct Graph {
    made_from: Vec<(usize, Isometry3<f64>)>,
    closures: Vec<(usize, usize, Isometry3<f64>)>,
    unmeasured_m: Vec<f64>,
}

impl Graph {
    fn build(&self, params: &ExperienceMapParams) -> ExperienceMap {
        let mut map = ExperienceMap::new(
            params,
            [21, 21, 11, 36],
            [0.5, 0.25, 10f64.to_radians()],
            level_pose(Vector3::new(1.0, -2.0, 3.0), 0.3),
            CELL,
            None,
            0,
        );
        for (i, &(from, step)) in self.made_from.iter().enumerate() {
            map.extend(from, step, CELL, None, 0, self.unmeasured_m.get(i).copied().unwrap_or(0.0));
        }
        for &(from, to, from_to) in &self.closures {
            map.close_loop(from, to, from_to, 0, 0.0);
        }
        map
    }
}

/// A ring of `n` experiences a metre apart, dead-reckoned 2 % long with 0.4° of yaw drift a step, closed from the
/// last experience to `to`.
fn ring(n: usize, to: usize) -> Graph {
    let turn = std::f64::consts::TAU / n as f64;
    let measured = level_pose(Vector3::new(1.02, 0.0, 0.01), turn + 0.4f64.to_radians());
    let made_from = (0..n - 1).map(|i| (i, measured)).collect();
    // The true pose of `to` seen from the last experience.
    let step = level_pose(Vector3::new(1.0, 0.0, 0.0), turn);
    let mut last_to_anchor = step;
    for _ in 0..to {
        last_to_anchor *= step;
    }
    Graph { made_from, closures: vec![(n - 1, to, last_to_anchor)], unmeasured_m: vec![] }
}

/// A random tree (each experience made from a random one of the last ten) with `closures` random loop closures
/// whose transforms are the true ones with noise.
fn random_graph(seed: u64, n: usize, closures: usize) -> Graph {
    random_graph_with_gaps(seed, n, closures, 0.0)
}

/// The same, with a fraction `gaps` of the steps across a DVL gap (unmeasured σ 0.5–3 m; the steps' noise is the
/// same, so the weights change the fixed point, not the truth).
fn random_graph_with_gaps(seed: u64, n: usize, closures: usize, gaps: f64) -> Graph {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut truth = vec![Isometry3::identity()];
    let mut made_from = Vec::new();
    let mut unmeasured_m = Vec::new();
    for i in 1..n {
        let gap = gaps > 0.0 && rng.gen_bool(gaps);
        let from = rng.gen_range(i.saturating_sub(10)..i);
        let step = level_pose(
            Vector3::new(rng.gen_range(0.5..1.5), rng.gen_range(-0.5..0.5), rng.gen_range(-0.1..0.1)),
            rng.gen_range(-0.6..0.6),
        );
        truth.push(truth[from] * step);
        let noise = level_pose(
            Vector3::new(rng.gen_range(-0.05..0.05), rng.gen_range(-0.05..0.05), rng.gen_range(-0.02..0.02)),
            rng.gen_range(-2.0f64..2.0).to_radians(),
        );
        made_from.push((from, step * noise));
        unmeasured_m.push(if gap { rng.gen_range(0.5..3.0) } else { 0.0 });
    }
    let closures = (0..closures)
        .map(|_| {
            let from = rng.gen_range(1..n);
            let mut to = rng.gen_range(0..n);
            while to == from {
                to = rng.gen_range(0..n);
            }
            let noise = level_pose(Vector3::new(rng.gen_range(-0.1..0.1), rng.gen_range(-0.1..0.1), 0.0), 0.01);
            (from, to, truth[from].inverse() * truth[to] * noise)
        })
        .collect();
    Graph { made_from, closures, unmeasured_m }
}

fn settle(map: &mut ExperienceMap, max_steps: usize) -> usize {
    let mut steps = 0;
    while map.is_correcting() {
        map.correct();
        steps += 1;
        assert!(steps <= max_steps, "the correction did not finish in {max_steps} steps");
    }
    steps
}

/// Largest position (metres) and yaw (radians) difference between two maps of the same graph.
fn difference(a: &ExperienceMap, b: &ExperienceMap) -> (f64, f64) {
    a.experiences().iter().zip(b.experiences()).fold((0.0f64, 0.0f64), |(dm, dr), (ea, eb)| {
        let (pa, pb) = (&ea.map_from_experience, &eb.map_from_experience);
        let yaw = wrapped_delta(yaw_of(&pa.rotation), yaw_of(&pb.rotation), std::f64::consts::TAU).abs();
        (dm.max((pa.translation.vector - pb.translation.vector).norm()), dr.max(yaw))
    })
}

/// Bounded and full-sweep corrections of `graph` agree within 1 mm and 0.1 mrad (the issue asks for 1 cm and
/// 0.01 rad).
fn assert_same_fixed_point(graph: &Graph, what: &str) {
    let mut reference = graph.build(&sweeps_to_convergence());
    settle(&mut reference, 1_000);
    for budget in [10, 97] {
        let mut map = graph.build(&bounded(budget));
        assert!(map.correct().0 == 0 && map.correction().is_some(), "{what}: the bounded solver runs");
        settle(&mut map, 1_000_000);
        let (dm, dr) = difference(&map, &reference);
        eprintln!("DIAG {what} budget {budget}: {dm:.2e} m {dr:.2e} rad");
        assert!(dm < 1e-3 && dr < 1e-4, "{what}, budget {budget}: {dm:.2e} m, {dr:.2e} rad from the full sweeps");
        assert_eq!(map.experiences()[0], reference.experiences()[0], "{what}: the anchor moved");
    }
}

#[test]
fn a_ring_closed_at_the_anchor_converges_to_the_full_sweeps_map() {
    assert_same_fixed_point(&ring(60, 0), "ring closed at the anchor");
}

#[test]
fn a_ring_closed_past_the_anchor_converges_to_the_full_sweeps_map() {
    assert_same_fixed_point(&ring(60, 3), "ring closed past the anchor");
}

#[test]
fn random_graphs_converge_to_the_full_sweeps_map() {
    for seed in 1..=6 {
        let closures = 1 + seed as usize * 2;
        assert_same_fixed_point(&random_graph(seed, 80, closures), &format!("random graph {seed}"));
    }
}

#[test]
fn the_result_does_not_depend_on_the_budget() {
    let graph = random_graph(11, 120, 6);
    let mut a = graph.build(&bounded(1));
    let mut b = graph.build(&bounded(150));
    settle(&mut a, 10_000_000);
    settle(&mut b, 100_000);
    assert_eq!(a.experiences(), b.experiences(), "the same map, bit for bit, whatever the chunks");
    // And with the experiences held where they were made.
    let sigma_m = |id: usize| 0.2 + 0.02 * id as f64;
    let mut a = made_with_sigmas(&graph.build(&bounded(1)), sigma_m);
    let mut b = made_with_sigmas(&graph.build(&bounded(150)), sigma_m);
    settle(&mut a, 10_000_000);
    settle(&mut b, 100_000);
    assert_eq!(a.experiences(), b.experiences(), "held: the same map, bit for bit, whatever the chunks");
    let built = made_with_sigmas(&graph.build(&bounded(1)), sigma_m);
    assert_eq!(a.experiences()[0], built.experiences()[0], "held: the anchor does not move");
    assert_ne!(a.experiences(), built.experiences(), "the correction moved the rest");
}

#[test]
fn a_small_map_is_corrected_by_exactly_the_sweeps_of_old() {
    // The drifted ring is a small map: each step runs the old sweeps, bit for bit.
    let graph = ring(40, 0);
    let params = ExperienceMapParams::default();
    assert!(40 <= params.full_sweeps_max_links);
    let mut map = graph.build(&params);
    let mut poses: Vec<Isometry3<f64>> = map.experiences().iter().map(|e| e.map_from_experience).collect();
    let mut steps = 0;
    while map.is_correcting() {
        let (sweeps, last_move) = map.correct();
        assert!(map.correction().is_none(), "no solver for a small map");
        let (expected_sweeps, expected_move) = old_correct(&map, &mut poses, &params);
        assert_eq!((sweeps, last_move), (expected_sweeps, expected_move));
        let now: Vec<Isometry3<f64>> = map.experiences().iter().map(|e| e.map_from_experience).collect();
        assert_eq!(now, poses, "step {steps}: the map differs from the old correction's");
        steps += 1;
    }
    assert!(steps > 1, "the correction took several steps ({steps})");
}

/// The correction as it was before the bound (`ExperienceMap::correct` of old), on `poses`, with the links of `map`.
fn old_correct(map: &ExperienceMap, poses: &mut [Isometry3<f64>], params: &ExperienceMapParams) -> (usize, f64) {
    let links = map.links();
    let mut last_move = 0.0;
    for sweep in 0..params.max_sweeps_per_step {
        let (mut max_move, mut max_turn) = (0.0f64, 0.0f64);
        for i in 1..poses.len() {
            let own = poses[i];
            let own_yaw = yaw_of(&own.rotation);
            let mut sum = own.translation.vector;
            let (mut sin_sum, mut cos_sum) = own_yaw.sin_cos();
            let mut n = 1.0;
            let mut add = |est: Isometry3<f64>| {
                sum += est.translation.vector;
                let (s, c) = yaw_of(&est.rotation).sin_cos();
                sin_sum += s;
                cos_sum += c;
                n += 1.0;
            };
            for link in links.iter().filter(|l| l.to == i) {
                add(poses[link.from] * link.from_to);
            }
            for link in links.iter().filter(|l| l.from == i) {
                add(poses[link.to] * link.from_to.inverse());
            }
            let t = sum / n;
            let yaw = if sin_sum.hypot(cos_sum) < 1e-12 { own_yaw } else { sin_sum.atan2(cos_sum) };
            max_move = max_move.max((t - own.translation.vector).norm());
            max_turn = max_turn.max(wrapped_delta(yaw, own_yaw, std::f64::consts::TAU).abs());
            poses[i] = level_pose(t, yaw);
        }
        last_move = max_move;
        if max_move < params.correction_tolerance_m && max_turn < params.correction_tolerance_rad {
            return (sweep + 1, last_move);
        }
    }
    (params.max_sweeps_per_step, last_move)
}

#[test]
fn a_map_that_grows_and_closes_loops_during_a_solve_ends_at_the_fixed_point() {
    let graph = random_graph(5, 150, 3);
    let mut map = graph.build(&bounded(20));
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut closures = graph.closures.clone();
    let mut made_from = graph.made_from.clone();
    // While the solve runs: new experiences every step, and two more loop closures.
    for step in 0..120 {
        map.correct();
        let n = map.experiences().len();
        let from = n - 1;
        let to_step = level_pose(Vector3::new(1.0, 0.1, 0.0), rng.gen_range(-0.2..0.2));
        map.extend(from, to_step, CELL, None, 0, 0.0);
        made_from.push((from, to_step));
        if step == 20 || step == 70 {
            let from_to = level_pose(Vector3::new(0.3, -0.2, 0.0), 0.05);
            let to = rng.gen_range(0..100);
            map.close_loop(n, to, from_to, 0, 0.0);
            closures.push((n, to, from_to));
        }
    }
    settle(&mut map, 1_000_000);
    let mut reference = Graph { made_from, closures, unmeasured_m: vec![] }.build(&sweeps_to_convergence());
    settle(&mut reference, 10_000);
    let (dm, dr) = difference(&map, &reference);
    eprintln!("DIAG grow {dm:.2e} {dr:.2e}");
    assert!(dm < 1e-3 && dr < 1e-4, "{dm:.2e} m, {dr:.2e} rad from the full sweeps of the final map");
}

#[test]
fn an_experience_made_during_a_solve_is_re_placed_on_its_corrected_parent() {
    let graph = ring(60, 0);
    let mut map = graph.build(&bounded(5));
    map.correct();
    assert!(map.correction().is_some());
    let step = level_pose(Vector3::new(0.5, 0.0, 0.0), 0.1);
    let (leaf, _) = map.extend(30, step, CELL, None, 0, 0.0);
    let made_at = map.experiences()[leaf].made_at;
    assert_eq!(made_at, map.experiences()[leaf].map_from_experience.translation.vector, "made where it was put");
    settle(&mut map, 1_000_000);
    let expected = map.experiences()[30].map_from_experience * step;
    let re_placed = &map.experiences()[leaf];
    let (dm, dr) = difference_of(&re_placed.map_from_experience, &expected);
    assert!(dm < 1e-12 && dr < 1e-12, "the new experience hangs from its parent ({dm:.1e} m, {dr:.1e} rad)");
    // It was made by an estimate based on the uncorrected parent: where it was made moves with it.
    let moved = re_placed.made_at - re_placed.map_from_experience.translation.vector;
    assert!(moved.norm() < 1e-12, "where it was made did not move with it ({:.1e} m)", moved.norm());
    assert!((re_placed.made_at - made_at).norm() > 0.01, "the correction moved its parent");
}

fn difference_of(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let yaw = wrapped_delta(yaw_of(&a.rotation), yaw_of(&b.rotation), std::f64::consts::TAU).abs();
    ((a.translation.vector - b.translation.vector).norm(), yaw)
}

#[test]
fn a_map_saved_during_a_solve_continues_bit_identically() {
    let graph = random_graph(3, 100, 4);
    let mut map = graph.build(&bounded(40));
    for _ in 0..30 {
        map.correct();
    }
    assert!(map.correction().is_some(), "saved during the solve");
    let text = serde_json::to_string(&map).unwrap();
    let mut reloaded: ExperienceMap = serde_json::from_str(&text).unwrap();
    assert_eq!(reloaded, map);
    settle(&mut map, 1_000_000);
    settle(&mut reloaded, 1_000_000);
    assert_eq!(reloaded, map);
}

#[test]
fn a_corrupt_map_is_an_error_not_a_panic() {
    let graph = random_graph(4, 30, 2);
    let mut map = graph.build(&bounded(10));
    map.correct();
    let good = serde_json::to_value(&map).unwrap();
    assert!(serde_json::from_value::<ExperienceMap>(good.clone()).is_ok());
    type Corruption = (&'static str, fn(&mut serde_json::Value));
    let corruptions: [Corruption; 9] = [
        ("a link to a missing experience", |v| v["links"][3]["to"] = 999.into()),
        ("a self link", |v| v["links"][3]["to"] = v["links"][3]["from"].clone()),
        ("a missing link listed", |v| v["experiences"][2]["links_in"][0] = 999.into()),
        ("a link not listed", |v| v["experiences"][2]["links_out"] = serde_json::json!([])),
        ("no odometry link", |v| v["experiences"][5]["links_in"] = serde_json::json!([])),
        ("a current experience that does not exist", |v| v["current"] = 30.into()),
        ("a chosen experience that does not exist", |v| v["associated"] = 30.into()),
        ("an invalid budget", |v| v["params"]["correction_budget_links_per_step"] = 0.into()),
        ("a solver larger than the map", |v| v["correction"]["n"] = 31.into()),
    ];
    for (what, corrupt) in corruptions {
        let mut bad = good.clone();
        corrupt(&mut bad);
        let err = serde_json::from_value::<ExperienceMap>(bad).expect_err(what);
        assert!(err.to_string().contains("experience map"), "{what}: {err}");
    }
}

/// Out along x and back, a metre a step, with exact odometry but for a DVL gap at the turn whose 2 m of motion
/// were lost (the σ of that step's unmeasured motion is `unmeasured_m`); the way back is closed to the way out
/// where it meets it. Returns the graph and the true position of each experience relative to the anchor.
fn out_and_back_across_a_lock_loss(unmeasured_m: f64) -> (Graph, Vec<f64>) {
    let step = |dx: f64| level_pose(Vector3::new(dx, 0.0, 0.0), 0.0);
    let mut truth: Vec<f64> = (0..=10).map(f64::from).collect();
    let mut made_from: Vec<(usize, Isometry3<f64>)> = (0..10).map(|i| (i, step(1.0))).collect();
    let mut unmeasured = vec![0.0; 10];
    // The gap: the vehicle came back 2 m, odometry saw nothing.
    made_from.push((10, step(0.0)));
    unmeasured.push(unmeasured_m);
    truth.push(8.0);
    for i in 11..14 {
        made_from.push((i, step(-1.0)));
        unmeasured.push(0.0);
        truth.push(truth[i] - 1.0);
    }
    // Experience 14 is truly at 5 m, where experience 5 is: a recognition closes the loop.
    (Graph { made_from, closures: vec![(14, 5, Isometry3::identity())], unmeasured_m: unmeasured }, truth)
}

/// Largest distance of an experience from its true position (relative to the anchor), metres.
fn largest_error(map: &ExperienceMap, truth: &[f64]) -> f64 {
    let anchor = map.experiences()[0].map_from_experience;
    map.experiences()
        .iter()
        .zip(truth)
        .map(|(e, &x)| {
            ((anchor.inverse() * e.map_from_experience).translation.vector - Vector3::new(x, 0.0, 0.0)).norm()
        })
        .fold(0.0, f64::max)
}

#[test]
fn a_loop_closed_after_a_lock_loss_puts_the_disagreement_in_the_lost_motion() {
    // σ of 5 m: 20 s of motion lost at uncertainty.lost_mps = 0.25 m/s; with the default link_sigma_m (0.5 m) the
    // lost link is as weak as about a hundred measured ones in series, against the ten of the rest of the loop.
    for (params, how) in [(bounded(97), "bounded solve"), (ExperienceMapParams::default(), "default settings")] {
        let (graph, truth) = out_and_back_across_a_lock_loss(5.0);
        let mut map = graph.build(&params);
        settle(&mut map, 100_000);
        let weighted = largest_error(&map, &truth);
        let (graph, truth) = out_and_back_across_a_lock_loss(0.0);
        let mut map = graph.build(&params);
        settle(&mut map, 100_000);
        let unweighted = largest_error(&map, &truth);
        eprintln!("DIAG {how}: largest error {weighted:.3} m with the gap's σ, {unweighted:.3} m without");
        assert!(weighted < 0.15, "{how}: the map bent by {weighted:.3} m around a link of lost motion");
        assert!(unweighted > 0.5, "{how}: a link not known to be lost spreads the 2 m ({unweighted:.3} m)");
    }
}

/// Largest residual of the weighted fixed point over the experiences but the anchor: the distance from each
/// experience to the weighted mean of its links' position estimates (metres), and from its yaw to their circular
/// mean (radians).
fn fixed_point_residual(map: &ExperienceMap) -> (f64, f64) {
    let link_sigma_m = ExperienceMapParams::default().link_sigma_m;
    let poses: Vec<Isometry3<f64>> = map.experiences().iter().map(|e| e.map_from_experience).collect();
    let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
    for (i, own) in poses.iter().enumerate().skip(1) {
        let (mut sum, mut weight, mut sin_sum, mut cos_sum) = (Vector3::zeros(), 0.0, 0.0, 0.0);
        for link in map.links() {
            let estimate = if link.to == i {
                poses[link.from] * link.from_to
            } else if link.from == i {
                poses[link.to] * link.from_to.inverse()
            } else {
                continue;
            };
            let w = link.position_weight(link_sigma_m);
            sum += estimate.translation.vector * w;
            weight += w;
            let (s, c) = yaw_of(&estimate.rotation).sin_cos();
            sin_sum += s;
            cos_sum += c;
        }
        worst_m = worst_m.max((sum / weight - own.translation.vector).norm());
        let yaw = sin_sum.atan2(cos_sum);
        worst_rad = worst_rad.max(wrapped_delta(yaw, yaw_of(&own.rotation), std::f64::consts::TAU).abs());
    }
    (worst_m, worst_rad)
}

#[test]
fn a_map_with_weak_links_is_solved_to_the_weighted_fixed_point() {
    for seed in 1..=4 {
        let graph = random_graph_with_gaps(seed, 80, 1 + 2 * seed as usize, 0.1);
        assert!(graph.unmeasured_m.iter().any(|&u| u > 0.0), "seed {seed} has a gap");
        for (params, how) in [(bounded(97), "bounded"), (ExperienceMapParams::default(), "default settings")] {
            let mut map = graph.build(&params);
            settle(&mut map, 1_000_000);
            let (m, rad) = fixed_point_residual(&map);
            eprintln!("DIAG seed {seed} {how}: {m:.2e} m, {rad:.2e} rad from the weighted fixed point");
            assert!(m < 1e-3 && rad < 1e-4, "seed {seed}, {how}: {m:.2e} m, {rad:.2e} rad from the fixed point");
        }
    }
}

/// `map` with each experience made with the estimate's σ `sigma_m(id)` (metres; relative to the map and to its
/// origin alike, as before any placement), as an estimate that knew it would have made it.
fn made_with_sigmas(map: &ExperienceMap, sigma_m: impl Fn(usize) -> f64) -> ExperienceMap {
    let mut state = serde_json::to_value(map).expect("a map serialises");
    for (id, e) in state["experiences"].as_array_mut().expect("experiences").iter_mut().enumerate() {
        e["sigma_m"] = serde_json::json!(sigma_m(id));
        e["world_sigma_m"] = serde_json::json!(sigma_m(id));
    }
    serde_json::from_value(state).expect("the map is still whole")
}

/// Out along x for 10 m, a metre a step, with exact odometry and a σ that grows from 0.2 m by 2 % of the path;
/// back along the same line with odometry 10 % long and a σ that has grown to 1.5 m. Experience 19, truly at 1 m
/// but dead-reckoned at 0.1 m, is recognised as experience 1. Returns the graph and the true position of each
/// experience relative to the anchor.
fn out_and_back_with_a_worse_way_back() -> (Graph, Vec<f64>) {
    let step = |dx: f64| level_pose(Vector3::new(dx, 0.0, 0.0), 0.0);
    let mut made_from: Vec<(usize, Isometry3<f64>)> = (0..10).map(|i| (i, step(1.0))).collect();
    made_from.extend((10..19).map(|i| (i, step(-1.1))));
    let truth = (0..=10).map(f64::from).chain((1..=9).map(|k| 10.0 - f64::from(k))).collect();
    (Graph { made_from, closures: vec![(19, 1, Isometry3::identity())], unmeasured_m: vec![] }, truth)
}

/// Largest and RMS distance of experiences `ids` from their true positions (relative to the anchor), metres.
fn errors_of(map: &ExperienceMap, truth: &[f64], ids: std::ops::Range<usize>) -> (f64, f64) {
    let anchor = map.experiences()[0].map_from_experience;
    let n = ids.len() as f64;
    let (largest, squares) = ids.fold((0.0f64, 0.0), |(largest, squares), i| {
        let at = (anchor.inverse() * map.experiences()[i].map_from_experience).translation.vector;
        let error = (at - Vector3::new(truth[i], 0.0, 0.0)).norm();
        (largest.max(error), squares + error * error)
    });
    (largest, (squares / n).sqrt())
}

#[test]
fn a_certain_pass_keeps_its_place_where_a_less_certain_one_disagrees() {
    // The σ of each experience when it was made, about as the calibrated σ model grows it (per_metre 0.005).
    let sigma_m = |id: usize| {
        let uncalibrated = if id <= 10 { 0.2 + 0.02 * id as f64 } else { 0.4 + 0.11 * (id - 10) as f64 };
        uncalibrated * std::f64::consts::FRAC_1_SQRT_2
    };
    let held = ExperienceMapParams::default().made_position_weight;
    assert!(held > 0.0, "the default holds experiences where they were made");
    for (params, how) in [(bounded(97), "bounded solve"), (ExperienceMapParams::default(), "sweeps")] {
        let (graph, truth) = out_and_back_with_a_worse_way_back();
        let errors = |made_position_weight: f64| {
            let params = ExperienceMapParams { made_position_weight, ..params.clone() };
            let mut map = made_with_sigmas(&graph.build(&params), sigma_m);
            settle(&mut map, 100_000);
            (errors_of(&map, &truth, 1..11).0, errors_of(&map, &truth, 19..20).0, errors_of(&map, &truth, 1..20).1)
        };
        let (out_free, recognised_free, rms_free) = errors(0.0);
        let (out_default, _, rms_default) = errors(held);
        let (out_held, recognised_held, rms_held) = errors(0.05);
        eprintln!(
            "DIAG {how}: largest error out {out_free:.3} -> {out_default:.3} (default) / {out_held:.3} m (0.05), at \
             the recognised place {recognised_free:.3} -> {recognised_held:.3} m, RMS {rms_free:.3} -> \
             {rms_default:.3} / {rms_held:.3} m"
        );
        // Unheld, the 0.9 m the way back overran is spread over both ways alike.
        assert!(out_free > 0.3, "{how}: unheld, the way out moved only {out_free:.3} m");
        // The default hold (small: the dead reckoning is in the links too) keeps the certain way out nearer.
        assert!(out_default < 0.6 * out_free, "{how}: by default the way out moved {out_default:.3} m");
        assert!(rms_default < 0.6 * rms_free, "{how}: {rms_default:.3} m RMS by default, {rms_free:.3} m unheld");
        // Held at 0.05 (five times the default), it hardly moves.
        assert!(out_held < 0.25 * out_free, "{how}: the certain way out moved {out_held:.3} m (unheld {out_free:.3})");
        // The way back takes the disagreement; each experience is also held at its own dead reckoning, weakly, so
        // the recognised place keeps a little of the 0.9 m.
        assert!(recognised_held < 0.25, "{how}: the recognised place is {recognised_held:.3} m off");
        assert!(rms_held < 0.8 * rms_free, "{how}: {rms_held:.3} m RMS held, {rms_free:.3} m unheld");
        // Held fifty times as firmly as the default (about the σ at its word), the dead reckoning is counted twice
        // (in the links and in the holds): the way back stays near its own, and the map is no better than unheld.
        let (_, recognised_firm, rms_firm) = errors(0.5);
        assert!(recognised_firm > recognised_held && rms_firm > rms_held, "{how}: held firmly");
    }
}

#[test]
fn held_experiences_are_solved_to_the_same_fixed_point_as_by_sweeps() {
    for seed in 1..=3 {
        let graph = random_graph(seed, 80, 2 + seed as usize);
        let sigma_m = |id: usize| 0.2 + 0.03 * id as f64;
        let held = |params: ExperienceMapParams| {
            made_with_sigmas(&graph.build(&ExperienceMapParams { made_position_weight: 0.5, ..params }), sigma_m)
        };
        let mut reference = held(sweeps_to_convergence());
        settle(&mut reference, 1_000);
        let mut free = graph.build(&sweeps_to_convergence());
        settle(&mut free, 1_000);
        let (held_apart, _) = difference(&reference, &free);
        assert!(held_apart > 0.05, "seed {seed}: holding moved the fixed point only {held_apart:.3} m");
        for budget in [10, 97] {
            let mut map = held(bounded(budget));
            settle(&mut map, 1_000_000);
            let (dm, dr) = difference(&map, &reference);
            eprintln!("DIAG seed {seed} budget {budget}: {dm:.2e} m {dr:.2e} rad from the held sweeps");
            assert!(dm < 1e-3 && dr < 1e-4, "seed {seed}, budget {budget}: {dm:.2e} m, {dr:.2e} rad from the sweeps");
        }
    }
}

#[test]
fn an_experience_made_with_almost_no_sigma_is_held_but_keeps_the_map_finite() {
    // A corrupt map may say any finite σ; 1e-200 m would make the hold infinite.
    let graph = ring(60, 0);
    for (params, how) in [(bounded(97), "bounded solve"), (ExperienceMapParams::default(), "sweeps")] {
        let mut map = made_with_sigmas(&graph.build(&params), |id| if id == 30 { 1e-200 } else { 0.5 });
        settle(&mut map, 1_000_000);
        let e = &map.experiences()[30];
        assert!(map.experiences().iter().all(|e| e
            .map_from_experience
            .translation
            .vector
            .iter()
            .all(|c| c.is_finite())));
        assert!((e.map_from_experience.translation.vector - e.made_at).norm() < 1e-3, "{how}: held where it was made");
    }
}
