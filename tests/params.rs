//! The parameter files: defaults in code equal `params/default.toml`; bad files get errors naming the key.

use hippo3d::companion::inputs::InputParams;
use hippo3d::companion::CompanionParams;
use hippo3d::config::ProgramParams;
use hippo3d::core::{Params, ParamsError};
use hippo3d::tools::case_study_one;

fn repo_file(name: &str) -> String {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn default_toml_equals_the_defaults_in_code() {
    let from_file = ProgramParams::from_toml_str(&repo_file("params/default.toml")).expect("default.toml parses");
    assert_eq!(from_file, ProgramParams::default());
    // Every key of the defaults is written in the file (not merely defaulted).
    let mut file: toml::Table = toml::from_str(&repo_file("params/default.toml")).unwrap();
    let inputs = file.remove("inputs").expect("an [inputs] section");
    let companion = file.remove("companion").expect("a [companion] section");
    let vision = file.remove("vision").expect("a [vision] section");
    let log = file.remove("log").expect("a [log] section");
    let map = file.remove("map").expect("a [map] section");
    assert_eq!(map, toml::Value::try_from(hippo3d::companion::MapParams::default()).unwrap());
    assert_eq!(log, toml::Value::try_from(hippo3d::io::dive_log::LogParams::default()).unwrap());
    assert_eq!(vision, toml::Value::try_from(hippo3d::vision::VisionParams::default()).unwrap());
    assert_eq!(toml::Value::Table(file), toml::Value::try_from(Params::default()).unwrap());
    assert_eq!(inputs, toml::Value::try_from(InputParams::default()).unwrap());
    assert_eq!(companion, toml::Value::try_from(CompanionParams::default()).unwrap());
}

#[test]
fn input_settings_are_checked_too() {
    let err = ProgramParams::from_toml_str(
        "[inputs]
surface_presure_hpa = 1000.0
",
    )
    .unwrap_err();
    assert!(err.to_string().contains("surface_presure_hpa"), "{err}");
    let err = ProgramParams::from_toml_str(
        "[pose_cells]
n_yaw = 0
[inputs]
",
    )
    .unwrap_err();
    assert!(err.to_string().contains("pose_cells.n_yaw"), "{err}");
}

#[test]
fn case_study_one_toml_parses() {
    let config: case_study_one::Config = toml::from_str(&repo_file("params/case-study-one.toml")).unwrap();
    config.slam.validate().unwrap();
    let file: toml::Value = toml::from_str(&repo_file("params/case-study-one.toml")).unwrap();
    let scenario = toml::Value::try_from(case_study_one::Scenario::default()).unwrap();
    assert_eq!(file["scenario"], scenario, "the scenario defaults in code equal the shipped file");
}

#[test]
fn unknown_key_is_an_error_naming_it() {
    let err = Params::from_toml_str("[pose_cells]\nn_xx = 3\n").unwrap_err();
    assert!(matches!(err, ParamsError::Parse(_)));
    assert!(err.to_string().contains("n_xx"), "{err}");
    let err = Params::from_toml_str("[posecells]\n").unwrap_err();
    assert!(err.to_string().contains("posecells"), "{err}");
}

#[test]
fn out_of_range_values_are_errors_naming_the_key() {
    for (text, key) in [
        ("[pose_cells]\nn_x = 0\n", "pose_cells.n_x"),
        ("[pose_cells]\nexcite_taps = 4\n", "pose_cells.excite_taps"),
        ("[pose_cells]\ncell_size_xy_m = -1.0\n", "pose_cells.cell_size_xy_m"),
        ("[pose_cells]\nglobal_inhibition = 1.5\n", "pose_cells.global_inhibition"),
        ("[view_cells]\nmax_energy = 0.01\n", "view_cells.max_energy"),
        ("[experience_map]\nview_confirmations = 0\n", "experience_map.view_confirmations"),
        ("[uncertainty]\nbase_m = nan\n", "uncertainty.base_m"),
        ("[odometry]\nmax_speed_mps = inf\n", "odometry.max_speed_mps"),
    ] {
        let err = Params::from_toml_str(text).unwrap_err();
        assert!(matches!(err, ParamsError::OutOfRange { .. }), "{text}: {err}");
        assert!(err.to_string().contains(key), "{text}: {err}");
    }
}

#[test]
fn a_wrong_type_is_an_error_naming_the_key() {
    let err = Params::from_toml_str("[pose_cells]\nn_x = \"many\"\n").unwrap_err();
    assert!(err.to_string().contains("n_x"), "{err}");
}

#[test]
fn companion_settings_are_checked_too() {
    let err = ProgramParams::from_toml_str("[companion]\noutput_rate_hz = 100.0\n").unwrap_err();
    assert!(err.to_string().contains("companion.output_rate_hz"), "{err}");
    let err = ProgramParams::from_toml_str("[companion]\nreset_jump = 1.0\n").unwrap_err();
    assert!(err.to_string().contains("reset_jump"), "{err}");
}
