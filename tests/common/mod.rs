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
    generate_with(name, tag, frames, &[])
}

/// As [`generate`], with more arguments for `hippo3d-sitl generate` (`--seed`, `--world-seed`, `--start-waypoint`).
pub fn generate_with(name: &str, tag: &str, frames: bool, args: &[&str]) -> PathBuf {
    let out = std::env::temp_dir().join(format!("hippo3d-{tag}-{}", std::process::id()));
    let mut command = Command::new(sitl_binary());
    command.arg("generate").arg("--scenario").arg(scenario(name)).arg("--out").arg(&out).args(args);
    if !frames {
        command.arg("--no-frames");
    }
    let run = command.output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    out
}

/// A UDP port on loopback that was free a moment ago (bound to port 0, read, released), for a listener the test
/// starts next.
pub fn free_udp_port() -> u16 {
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.local_addr().unwrap().port()
}

/// `hippo3d map FILE --json`: what a dive log holds, or a panic saying why it cannot be read.
pub fn dive_log_summary(path: &Path) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_hippo3d")).arg("map").arg(path).arg("--json").output().unwrap();
    assert!(out.status.success(), "hippo3d map {}: {}", path.display(), String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!("hippo3d map {} printed no JSON ({e}): {}", path.display(), String::from_utf8_lossy(&out.stdout))
    })
}
