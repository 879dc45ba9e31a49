//! The .tlog format: each record is an 8-byte big-endian UNIX time in µs followed by one raw MAVLink frame.

use std::collections::BTreeMap;
use std::io::Write;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;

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
        let seq = self.sequence.entry(component).or_insert(0);
        let header = MavHeader { system_id: system.into(), component_id: component, sequence: *seq };
        *seq = seq.wrapping_add(1);
        let mut frame = Vec::with_capacity(300);
        mavlink::write_v2_msg(&mut frame, header, message).map_err(std::io::Error::other)?;
        self.out.write_all(&unix_us.to_be_bytes())?;
        self.out.write_all(&frame)
    }

    /// Flushes and returns the sink.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
