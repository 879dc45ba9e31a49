//! Wiring of the commands: the benchmarks (and, later, live `run` and deterministic `replay`).

pub mod case_study_one;
pub mod companion;
pub mod demo;
pub mod dvl;
pub mod eval;
pub mod inputs;
pub mod map_summary;
pub mod plot;
pub mod replay;
pub mod run;
pub mod vision_tools;
