//! The `hippo3d-sitl` command line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use std::io::IsTerminal;

use hippo3d_sitl::generate::{generate, Options};
use hippo3d_sitl::live::{self, Link};
use hippo3d_sitl::scenario::Scenario;
use hippo3d_sitl::spoof;

#[derive(Parser)]
#[command(
    name = "hippo3d-sitl",
    version,
    about = "Synthetic underwater dives for testing hippo3d",
    long_about = "Synthetic underwater dives for testing hippo3d: recorded dives (generate), a live fake ArduSub with \
                  injectable faults (vehicle), and a spoofer sending what a misconfigured driver or an attacker would \
                  on the same link (spoof). Everything is deterministic: the same scenario, seed and options send the \
                  same messages at the same times from the start (live runs only add the host's timing jitter)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once per process: boxing the larger variant would buy nothing.
#[allow(clippy::large_enum_variant)]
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
        /// Start at this waypoint (0 is the first) of the same path: a second dive of the site from elsewhere.
        /// `truth-site.tum` has both dives' truths in the site's frame.
        #[arg(long, value_name = "K")]
        start_waypoint: Option<usize>,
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
        /// Serve the Water Linked DVL (--wl-dvl) in the old json_v1 protocol of firmware before 2.0: no "type",
        /// "format": "json_v1", no covariance or times of validity, the four beams as "transducers".
        #[arg(long, requires = "wl_dvl")]
        wl_json_v1: bool,
        /// Fault: drop the link at T seconds for N seconds (T:N): nothing sent, everything received discarded.
        #[arg(long, value_name = "T:N")]
        drop_link: Option<String>,
        /// Fault: stop the DVL at T seconds (for good).
        #[arg(long, value_name = "T")]
        stop_dvl_at: Option<f64>,
        /// Fault: the DVL loses bottom lock at T seconds for N seconds (T:N): no VISION_POSITION_DELTA (as the
        /// Water Linked driver sends none), velocity_valid false reports on --wl-dvl, and the motion meanwhile is lost
        /// (the first delta after covers only the last ping interval).
        #[arg(long, value_name = "T:N")]
        dvl_loss: Option<String>,
        /// Fault: the camera is unplugged at T seconds for N seconds (T:N): no frame is written, and the
        /// --frames-out directory disappears meanwhile (renamed to DIR.unplugged, then back), as a device node does.
        #[arg(long, value_name = "T:N")]
        camera_loss: Option<String>,
        /// Fault: at T seconds send N malformed frames at once (T:N), in one write (one datagram per 60 kB on UDP):
        /// in turn a NaN ATTITUDE with a bad checksum, a kilometre DVL delta with a bit flipped, a 10 km depth with a
        /// zeroed checksum, an unknown message id, a HEARTBEAT cut short, a MAVLink 1 frame with a bad checksum, and
        /// line noise (the bytes are the same for the same seed).
        #[arg(long, value_name = "T:N")]
        malformed_burst: Option<String>,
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
    /// A second sender on the vehicle's UDP link, sending what a misconfigured driver or an attacker would; prints
    /// what it sent (JSON) at the end. Every stream runs on its own clock from the start: ATTITUDE turned by 90° in
    /// yaw from 1/2 and from 255/190 (at --rate-hz each, time_boot_ms like the autopilot's), a HEARTBEAT from 1/2
    /// claiming to be a PX4 autopilot (1 Hz), SCALED_PRESSURE2 from 1/2 at an absurd depth of about 40 m (10 Hz),
    /// VISION_POSITION_DELTA from 255/190 of 2 m/s to starboard (5 Hz), and COMMAND_ACKs refusing
    /// SET_MESSAGE_INTERVAL from both (1 Hz).
    Spoof {
        /// udpout:HOST:PORT: the UDP port the companion listens on.
        #[arg(long)]
        link: String,
        /// Stop after this many seconds.
        #[arg(long)]
        duration: f64,
        /// Rate of the spoofed ATTITUDE, hertz (from each of the two senders).
        #[arg(long, default_value_t = 50.0)]
        rate_hz: f64,
        /// Turn this scenario's true attitude (at the same time since start) instead of a level, northward one.
        #[arg(long)]
        scenario: Option<PathBuf>,
    },
}

/// Parses a fault window `T:N` (seconds), naming the flag in errors.
fn window(flag: &str, text: Option<String>) -> Result<Option<(f64, f64)>> {
    text.map(|d| -> Result<(f64, f64)> {
        let (t, n) = d.split_once(':').with_context(|| format!("{flag} takes T:N (seconds)"))?;
        let (t, n): (f64, f64) =
            (t.parse().with_context(|| format!("{flag} T"))?, n.parse().with_context(|| format!("{flag} N"))?);
        if !(t.is_finite() && n.is_finite() && t >= 0.0 && n >= 0.0) {
            anyhow::bail!("{flag} {d}: T and N must be seconds, ≥ 0");
        }
        Ok((t, n))
    })
    .transpose()
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Generate { scenario, out, no_frames, seed, world_seed, start_waypoint } => {
            let text = std::fs::read_to_string(&scenario).with_context(|| format!("reading {}", scenario.display()))?;
            let (mut parsed, mut text) =
                Scenario::with_seeds(&text, seed, world_seed).with_context(|| format!("{}", scenario.display()))?;
            if let Some(k) = start_waypoint {
                parsed.start_at_waypoint(k).with_context(|| format!("{}: --start-waypoint", scenario.display()))?;
                let whole = toml::to_string(&parsed).context("writing the scenario's copy")?;
                text = format!(
                    "# `{}` with seed {}, world seed {}, from waypoint {k} (written by hippo3d-sitl)\n{whole}",
                    parsed.name, parsed.seed, parsed.world.seed
                );
            }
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
            wl_json_v1,
            drop_link,
            stop_dvl_at,
            dvl_loss,
            camera_loss,
            malformed_burst,
            reboot_at,
            malformed_every,
            seed,
            world_seed,
        } => {
            let text = std::fs::read_to_string(&scenario).with_context(|| format!("reading {}", scenario.display()))?;
            let (parsed, _) =
                Scenario::with_seeds(&text, seed, world_seed).with_context(|| format!("{}", scenario.display()))?;
            let link = Link::parse(&link)?;
            let malformed_burst = malformed_burst
                .map(|d| -> Result<(f64, usize)> {
                    let (t, n) = d.split_once(':').context("--malformed-burst takes T:N (seconds, frames)")?;
                    let t: f64 = t.parse().context("--malformed-burst T")?;
                    anyhow::ensure!(t.is_finite() && t >= 0.0, "--malformed-burst T: seconds, ≥ 0");
                    Ok((t, n.parse().context("--malformed-burst N (a number of frames)")?))
                })
                .transpose()?;
            let options = live::Options {
                duration_s: duration,
                frames_out,
                wl_dvl,
                wl_json_v1,
                faults: live::Faults {
                    drop_link: window("--drop-link", drop_link)?,
                    stop_dvl_at,
                    reboot_at,
                    malformed_every,
                    dvl_loss: window("--dvl-loss", dvl_loss)?,
                    camera_loss: window("--camera-loss", camera_loss)?,
                    malformed_burst,
                },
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
        Command::Spoof { link, duration, rate_hz, scenario } => {
            let scenario = scenario
                .map(|path| Scenario::load(&path).with_context(|| format!("{}", path.display())))
                .transpose()?;
            let options = spoof::Options { duration_s: duration, rate_hz, scenario };
            let sent = spoof::run(&Link::parse(&link)?, &options)?;
            println!("{}", serde_json::to_string_pretty(&sent)?);
            Ok(())
        }
    }
}
