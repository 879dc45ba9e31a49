//! The Case Study One benchmark's own runs: Hippo 3D beats dead reckoning with the paper's noise, and with perfect
//! odometry and perfect views the map does no harm.

use hippo3d::tools::case_study_one::{self, Config, Variant};

fn shipped_config() -> Config {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("params/case-study-one.toml");
    hippo3d::config::load_toml(&path).unwrap()
}

#[test]
fn two_seeds_beat_dead_reckoning() {
    let (config, r) = Variant::Uniform.apply(&shipped_config(), 0.2);
    for seed in [1, 2] {
        let (result, trace) = case_study_one::run(&config, seed, r).unwrap();
        assert!(result.ratio < 1.0, "seed {seed}: map/DR ATE ratio {:.3}", result.ratio);
        assert!(result.final_map_ratio < 1.0, "seed {seed}: final map/DR ATE ratio {:.3}", result.final_map_ratio);
        assert!(result.loop_closures > 0, "seed {seed}: no loop closure");
        assert!(trace.published.iter().all(|p| p.iter().all(|v| v.is_finite())));
        assert_eq!(trace.truth.len(), trace.published.len());
    }
}

/// First, do no harm: with perfect odometry and perfect views, loop closures (placed by the estimate fused with
/// the recognition, weighed by the estimate's σ) keep the published pose and the final map within 0.2 m of the truth.
/// Closures placed by the pose cells' offset put them 1.4 m off.
#[test]
fn perfect_odometry_and_views_keep_the_map_within_20_cm() {
    let (config, r) = Variant::Perfect.apply(&shipped_config(), 0.2);
    assert_eq!(r, 0.0, "perfect views");
    let (result, trace) = case_study_one::run(&config, 1, r).unwrap();
    assert!(result.loop_closures > 0, "the laps close loops");
    assert!(result.map_ate_rmse_m <= 0.2, "published pose {:.3} m RMS from the truth", result.map_ate_rmse_m);
    assert!(result.final_map_rmse_m <= 0.2, "final map {:.3} m RMS from the truth", result.final_map_rmse_m);
    let worst = trace.published.iter().zip(&trace.truth).map(|(p, t)| (p - t).norm()).fold(0.0, f64::max);
    assert!(worst <= 0.6, "published pose at most {worst:.3} m from the truth");
}

#[test]
fn wrong_templates_of_a_seed_are_paired_across_rates() {
    // Separate random streams: the odometry of a seed is the same at every R (dead reckoning identical).
    let mut config = shipped_config();
    config.scenario.laps = 1;
    let (a, _) = case_study_one::run(&config, 3, 0.0).unwrap();
    let (b, _) = case_study_one::run(&config, 3, 0.5).unwrap();
    assert_eq!(a.dr_ate_rmse_m, b.dr_ate_rmse_m);
    assert_ne!(a.map_ate_rmse_m, b.map_ate_rmse_m, "the views differ");
}

#[test]
fn variants_parse() {
    assert_eq!(Variant::parse_list("all").unwrap().len(), 5);
    assert_eq!(Variant::parse_list("paper, per-visit").unwrap(), vec![Variant::Paper, Variant::PerVisit]);
    assert!(Variant::parse_list("papr").unwrap_err().contains("gyro-bias"));
}

#[test]
fn seed_lists_parse() {
    assert_eq!(case_study_one::parse_seeds("3").unwrap(), vec![1, 2, 3]);
    assert_eq!(case_study_one::parse_seeds("4-6").unwrap(), vec![4, 5, 6]);
    assert_eq!(case_study_one::parse_seeds("3,7,9").unwrap(), vec![3, 7, 9]);
    for bad in ["", "0", "5-2", "a", "1,x"] {
        assert!(case_study_one::parse_seeds(bad).is_err(), "{bad:?}");
    }
}
