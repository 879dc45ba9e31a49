//! The .tlog format: each record is an 8-byte big-endian UNIX time in µs followed by one raw MAVLink frame.

use std::collections::BTreeMap;
use std::io::Write;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::scenario::Scenario;
use crate::sensors::{stream_rng, LINK_STREAM};

/// Writes records, keeping one sequence counter per component.
pub struct TlogWriter<W: Write> {
    out: W,
    sequence: BTreeMap<u8, u8>,
}

impl<W: Write> TlogWriter<W> {
    /// A writer onto `out`.
    pub fn new(out: W) -> Self {
        Self { out, sequence: BTreeMap::new() }
    }

    /// Writes one record: `unix_us`, then `message` as a MAVLink 2 frame from `system`/`component`.
    pub fn write(&mut self, unix_us: u64, system: u8, component: u8, message: &MavMessage) -> std::io::Result<()> {
        self.write_with(unix_us, system, component, message, |_| ())
    }

    /// As [`write`](Self::write), letting `tamper` change the encoded frame first (link faults).
    pub fn write_with(
        &mut self,
        unix_us: u64,
        system: u8,
        component: u8,
        message: &MavMessage,
        tamper: impl FnOnce(&mut Vec<u8>),
    ) -> std::io::Result<()> {
        let seq = self.sequence.entry(component).or_insert(0);
        let header = MavHeader { system_id: system.into(), component_id: component, sequence: *seq };
        *seq = seq.wrapping_add(1);
        let mut frame = Vec::with_capacity(300);
        mavlink::write_v2_msg(&mut frame, header, message).map_err(std::io::Error::other)?;
        tamper(&mut frame);
        self.out.write_all(&unix_us.to_be_bytes())?;
        self.out.write_all(&frame)
    }

    /// Flushes and returns the sink.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Picks frames to corrupt (`link_noise.bad_crc_fraction`), from the scenario's seed.
pub struct BadCrc {
    fraction: f64,
    rng: ChaCha8Rng,
}

impl BadCrc {
    /// The picker of a scenario (picks nothing when the fraction is 0).
    pub fn new(scenario: &Scenario) -> Self {
        Self { fraction: scenario.link_noise.bad_crc_fraction, rng: stream_rng(scenario.seed, LINK_STREAM) }
    }

    /// Maybe corrupts a MAVLink frame's checksum (its last two bytes, unsigned frames); true when it did.
    pub fn corrupt(&mut self, frame: &mut [u8]) -> bool {
        if self.fraction <= 0.0 || frame.len() < 2 || self.rng.gen::<f64>() >= self.fraction {
            return false;
        }
        let flip = self.rng.gen_range(1..=u16::MAX);
        let at = frame.len() - 2;
        let crc = u16::from_le_bytes([frame[at], frame[at + 1]]) ^ flip;
        frame[at..].copy_from_slice(&crc.to_le_bytes());
        true
    }
}
