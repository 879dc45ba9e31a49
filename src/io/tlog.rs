//! Reading .tlog files: each record is an 8-byte big-endian UNIX time in µs followed by one raw MAVLink frame
//! (v1 or v2). A record that does not parse — a bad CRC, an implausible timestamp, a truncated frame — is counted
//! and skipped by resynchronising one byte at a time; reading never panics on bad input.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;

use super::frames::{decode_frame, frame_len};

/// One record.
#[derive(Debug, Clone, PartialEq)]
pub struct TlogRecord {
    /// Record time, UNIX µs.
    pub unix_us: u64,
    /// The frame's header.
    pub header: MavHeader,
    /// The decoded message.
    pub message: MavMessage,
}

/// Timestamps outside [2000-01-01, 2100-01-01] are not record stamps (they are frame bytes).
const MIN_UNIX_US: u64 = 946_684_800_000_000;
const MAX_UNIX_US: u64 = 4_102_444_800_000_000;

/// Iterates the records of a .tlog held in memory.
pub struct TlogReader<'a> {
    bytes: &'a [u8],
    pos: usize,
    in_corruption: bool,
    /// Stretches of bytes that had to be skipped (each counted once).
    pub corrupt_records: usize,
    /// Bytes skipped in all.
    pub skipped_bytes: usize,
}

impl<'a> TlogReader<'a> {
    /// A reader over the whole file's bytes.
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0, in_corruption: false, corrupt_records: 0, skipped_bytes: 0 }
    }

    fn try_record(&self, at: usize) -> Option<(TlogRecord, usize)> {
        let stamp = self.bytes.get(at..at + 8)?;
        let unix_us = u64::from_be_bytes(stamp.try_into().ok()?);
        if !(MIN_UNIX_US..=MAX_UNIX_US).contains(&unix_us) {
            return None;
        }
        let frame = &self.bytes[at + 8..];
        let len = frame_len(frame).filter(|&len| len <= frame.len())?;
        let (header, message) = decode_frame(&frame[..len])?;
        Some((TlogRecord { unix_us, header, message }, 8 + len))
    }
}

impl Iterator for TlogReader<'_> {
    type Item = TlogRecord;

    fn next(&mut self) -> Option<TlogRecord> {
        while self.pos + 8 < self.bytes.len() {
            if let Some((record, len)) = self.try_record(self.pos) {
                self.pos += len;
                self.in_corruption = false;
                return Some(record);
            }
            if !self.in_corruption {
                self.corrupt_records += 1;
                self.in_corruption = true;
            }
            self.pos += 1;
            self.skipped_bytes += 1;
        }
        // A tail too short for a record is a truncated one.
        if self.pos < self.bytes.len() {
            if !self.in_corruption {
                self.corrupt_records += 1;
            }
            self.skipped_bytes += self.bytes.len() - self.pos;
            self.pos = self.bytes.len();
        }
        None
    }
}
