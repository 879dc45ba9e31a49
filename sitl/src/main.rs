//! The `hippo3d-sitl` command line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use std::io::IsTerminal;

use hippo3d_sitl::generate::{generate, Options};
use hippo3d_sitl::live::{self, Link};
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
        /// Replace the scenario's `seed` (sensor noise, faults, path randomness) and, unless --world-seed is given,
        /// its `world.seed`; the seeds used are written into DIR/scenario.toml.
        #[arg(long, value_name = "N")]
        seed: Option<u64>,
        /// Replace only the world's seed (the site's look: texture, rocks, boulders).
        #[arg(long, value_name = "M")]
        world_seed: Option<u64>,
    },
    /// A live fake ArduSub on a MAVLink link, in real time; prints (and writes) a report at the end.
    Vehicle {
        /// The scenario file.
        #[arg(long)]
        scenario: PathBuf,
        /// udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT or tcpout:HOST:PORT (port 0: ephemeral).
        #[arg(long)]
        link: String,
        /// Write camera frames here as they are taken (named by UNIX µs).
        #[arg(long)]
        frames_out: Option<PathBuf>,
        /// Stop after this many seconds (default: the scenario's end).
        #[arg(long)]
        duration: Option<f64>,
        /// Write the report as JSON here too.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Also serve the Water Linked DVL TCP JSON protocol here (e.g. 127.0.0.1:16171; port 0: ephemeral).
        #[arg(long, value_name = "HOST:PORT")]
        wl_dvl: Option<String>,
        /// Fault: drop the link at T seconds for N seconds (T:N).
        #[arg(long, value_name = "T:N")]
        drop_link: Option<String>,
        /// Fault: stop the DVL at T seconds.
        #[arg(long, value_name = "T")]
        stop_dvl_at: Option<f64>,
        /// Fault: reboot the autopilot at T seconds.
        #[arg(long, value_name = "T")]
        reboot_at: Option<f64>,
        /// Fault: send a malformed frame every S seconds.
        #[arg(long, value_name = "S")]
        malformed_every: Option<f64>,
        /// Replace the scenario's `seed` (and `world.seed`, unless --world-seed is given).
        #[arg(long, value_name = "N")]
        seed: Option<u64>,
        /// Replace only the world's seed.
        #[arg(long, value_name = "M")]
        world_seed: Option<u64>,
    },
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Generate { scenario, out, no_frames, seed, world_seed } => {
            let text = std::fs::read_to_string(&scenario).with_context(|| format!("reading {}", scenario.display()))?;
            let (parsed, text) =
                Scenario::with_seeds(&text, seed, world_seed).with_context(|| format!("{}", scenario.display()))?;
            let options = Options { frames: !no_frames, progress: std::io::stderr().is_terminal() };
            let g = generate(&parsed, &text, &out, options)?;
            let losses = g.dvl_dropouts.iter().fold(0.0, |sum, d| sum + d[1] - d[0]);
            println!(
                "{} (seed {}, world seed {}): {:.0} s dive, {} messages → {}, truth → {}, {} frames ({:.1} ms/frame to \
                 render), {} DVL lock losses ({:.0} s)",
                parsed.name,
                parsed.seed,
                parsed.world.seed,
                g.duration_s,
                g.messages,
                g.tlog.display(),
                g.truth.display(),
                g.frames,
                g.render_ms_per_frame,
                g.dvl_dropouts.len(),
                losses
            );
            if g.bad_crc_frames > 0 {
                println!("{} frames written with a bad checksum", g.bad_crc_frames);
            }
            Ok(())
        }
        Command::Vehicle {
            scenario,
            link,
            frames_out,
            duration,
            report,
            wl_dvl,
            drop_link,
            stop_dvl_at,
            reboot_at,
            malformed_every,
            seed,
            world_seed,
        } => {
            let text = std::fs::read_to_string(&scenario).with_context(|| format!("reading {}", scenario.display()))?;
            let (parsed, _) =
                Scenario::with_seeds(&text, seed, world_seed).with_context(|| format!("{}", scenario.display()))?;
            let link = Link::parse(&link)?;
            let drop_link = drop_link
                .map(|d| -> Result<(f64, f64)> {
                    let (t, n) = d.split_once(':').context("--drop-link takes T:N (seconds)")?;
                    Ok((t.parse().context("--drop-link T")?, n.parse().context("--drop-link N")?))
                })
                .transpose()?;
            let options = live::Options {
                duration_s: duration,
                frames_out,
                wl_dvl,
                faults: live::Faults { drop_link, stop_dvl_at, reboot_at, malformed_every },
            };
            let result = live::run(&parsed, &link, &options, |addr| {
                println!("listening {addr}");
                let _ = std::io::Write::flush(&mut std::io::stdout());
            })?;
            let json = serde_json::to_string_pretty(&result)?;
            println!("{json}");
            if let Some(path) = report {
                std::fs::write(&path, &json).with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(())
        }
    }
}
