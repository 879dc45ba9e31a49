//! The `hippo3d-sitl` command line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use std::io::IsTerminal;

use hippo3d_sitl::generate::{generate, Options};
use hippo3d_sitl::scenario::Scenario;

#[derive(Parser)]
#[command(name = "hippo3d-sitl", version, about = "Synthetic underwater dives for testing hippo3d")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a recorded dive: DIR/dive.tlog, DIR/truth.tum and DIR/scenario.toml.
    Generate {
        /// The scenario file (sitl/scenarios/*.toml).
        #[arg(long)]
        scenario: PathBuf,
        /// The output directory.
        #[arg(long)]
        out: PathBuf,
        /// Skip the camera frames (MAVLink and truth only).
        #[arg(long)]
        no_frames: bool,
    },
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Generate { scenario, out, no_frames } => {
            let text = std::fs::read_to_string(&scenario).with_context(|| format!("reading {}", scenario.display()))?;
            let parsed = Scenario::from_toml(&text).with_context(|| format!("{}", scenario.display()))?;
            let options = Options { frames: !no_frames, progress: std::io::stderr().is_terminal() };
            let g = generate(&parsed, &text, &out, options)?;
            println!(
                "{}: {:.0} s dive, {} messages → {}, truth → {}, {} frames ({:.1} ms/frame to render)",
                parsed.name,
                g.duration_s,
                g.messages,
                g.tlog.display(),
                g.truth.display(),
                g.frames,
                g.render_ms_per_frame
            );
            Ok(())
        }
    }
}
