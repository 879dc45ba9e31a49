//! The Case Study One benchmark's own run, as a smoke test: Hippo 3D beats dead reckoning.

use hippo3d::tools::case_study_one::{self, Config};

#[test]
fn two_seeds_beat_dead_reckoning() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("params/case-study-one.toml");
    let config: Config = hippo3d::config::load_toml(&path).unwrap();
    for seed in [1, 2] {
        let (result, trace) = case_study_one::run(&config, seed, 0.2).unwrap();
        assert!(result.ratio < 1.0, "seed {seed}: map/DR ATE ratio {:.3}", result.ratio);
        assert!(result.loop_closures > 0, "seed {seed}: no loop closure");
        assert!(trace.published.iter().all(|p| p.iter().all(|v| v.is_finite())));
        assert_eq!(trace.truth.len(), trace.published.len());
    }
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
