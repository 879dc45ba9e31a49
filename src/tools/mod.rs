//! The tools: benchmarks, eval, plots, the demo, vocabulary training and map summaries. They use the product (the
//! core, vision, the edges and the drivers); nothing in the product uses them.
//!
//! - [`bench_dives`]: simulated dives generated, replayed with their frames and scored (development and held-out seeds).
//! - [`case_study_one`]: the paper's Case Study One as a benchmark (template-id views, noisy odometry, truth).
//! - [`eval`]: ATE (unaligned and SE(3)-aligned), RPE per 10 m, final error.
//! - [`plot`]: PNG figures (trajectories, errors, Case Study One).
//! - [`demo`]: a simulated dive end to end.
//! - [`vision_tools`]: vocabulary training and the place-recognition benchmark.
//! - [`map_summary`]: reading dive logs back (summary, final map, trajectory).
//! - [`soak`]: hours of dive replayed: memory and step time per hour.
//! - [`fuzz`]: the fuzz harnesses (parsers, parameter files, the companion), shared by the cargo-fuzz targets in
//!   `fuzz/` and the corpus replay test `tests/fuzz_corpus.rs`.

pub mod bench_dives;
pub mod bench_multi_dive;
pub mod case_study_one;
pub mod demo;
pub mod eval;
pub mod fuzz;
pub mod map_summary;
pub mod plot;
pub mod soak;
pub mod vision_tools;
