//! Helpers shared by the integration tests: the simulator's binary and the dives it generates.
#![allow(dead_code)] // each test file uses some of these

use std::path::{Path, PathBuf};
use std::process::Command;

/// The `hippo3d-sitl` binary built alongside the tests (target/<profile>/deps/<test> → target/<profile>/).
pub fn sitl_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap();
    let bin = dir.join("hippo3d-sitl");
    assert!(bin.exists(), "{} is missing: build the workspace first (`make test` does)", bin.display());
    bin
}

/// A scenario file of the repository (`sitl/scenarios/NAME.toml`).
pub fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("sitl/scenarios/{name}.toml"))
}

/// Generates the dive of scenario `name` into a fresh temporary directory named by `tag`; `frames` renders the
/// camera too.
pub fn generate(name: &str, tag: &str, frames: bool) -> PathBuf {
    let out = std::env::temp_dir().join(format!("hippo3d-{tag}-{}", std::process::id()));
    let mut command = Command::new(sitl_binary());
    command.arg("generate").arg("--scenario").arg(scenario(name)).arg("--out").arg(&out);
    if !frames {
        command.arg("--no-frames");
    }
    let run = command.output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    out
}
