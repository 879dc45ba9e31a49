//! Parameter files: the one place that gathers every section's parameters (the core's, `[inputs]`, `[companion]`,
//! `[vision]`, `[log]`) from one TOML file. It sits above the modules that own those sections and is imported only
//! by the drivers and the tools (the core itself reads no files).

use std::path::Path;

use serde::de::DeserializeOwned;
use thiserror::Error;

/// A parameter file that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The TOML is invalid or has an unknown key (the message names the key).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

/// Reads a TOML file strictly into `T` (unknown keys are errors).
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
    toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.display().to_string(), message: e.to_string() })
}

/// The program's parameters: the core's sections and the input settings (`[inputs]`), from one file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ProgramParams {
    /// The SLAM core's parameters.
    pub slam: crate::core::Params,
    /// How autopilot messages become core inputs.
    pub inputs: crate::companion::inputs::InputParams,
    /// The companion's link behaviour and output.
    pub companion: crate::companion::CompanionParams,
    /// The camera front end.
    pub vision: crate::vision::VisionParams,
    /// The MCAP dive log.
    pub log: crate::io::dive_log::LogParams,
    /// Maps from earlier dives.
    pub map: crate::companion::MapParams,
}

/// Removes `[name]` from `table` and parses it (defaults when absent).
fn take_section<T: DeserializeOwned + Default>(
    table: &mut toml::Table,
    name: &str,
) -> Result<T, crate::core::ParamsError> {
    match table.remove(name) {
        Some(v) => v.try_into().map_err(|e: toml::de::Error| crate::core::ParamsError::Parse(format!("[{name}]: {e}"))),
        None => Ok(T::default()),
    }
}

impl ProgramParams {
    /// Parses a parameter file: `[inputs]` for the input settings, `[companion]` for the link and output, `[vision]`
    /// for the camera front end, `[log]` for the MCAP dive log, `[map]` for maps from earlier dives, every
    /// other section for the core. Unknown keys and out-of-range values are errors naming the key.
    pub fn from_toml_str(text: &str) -> Result<Self, crate::core::ParamsError> {
        use crate::core::ParamsError;
        let mut table: toml::Table = toml::from_str(text).map_err(|e| ParamsError::Parse(e.to_string()))?;
        let inputs: crate::companion::inputs::InputParams = take_section(&mut table, "inputs")?;
        inputs.validate()?;
        let companion: crate::companion::CompanionParams = take_section(&mut table, "companion")?;
        companion.validate()?;
        let vision: crate::vision::VisionParams = take_section(&mut table, "vision")?;
        vision.validate()?;
        let log: crate::io::dive_log::LogParams = take_section(&mut table, "log")?;
        log.validate()?;
        let map: crate::companion::MapParams = take_section(&mut table, "map")?;
        let rest = toml::to_string(&table).map_err(|e| ParamsError::Parse(e.to_string()))?;
        Ok(Self { slam: crate::core::Params::from_toml_str(&rest)?, inputs, companion, vision, log, map })
    }

    /// Reads a parameter file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::from_toml_str(&text).with_context(|| format!("{}", path.display()))
    }
}
