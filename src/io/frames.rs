//! Splitting a byte stream (a socket, a serial port) into MAVLink frames.
//!
//! A frame is found by its start byte (0xFD for v2, 0xFE for v1), measured by its own header and decoded with
//! rust-mavlink's CRC check. A frame that does not decode is counted and skipped by resynchronising one byte at a
//! time; a partial frame waits for more bytes. Splitting never panics on any input.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, MavlinkReader};

/// The length of the frame starting at `bytes[0]`, from its header: `None` when it is not a start byte or the
/// header itself is incomplete.
pub fn frame_len(bytes: &[u8]) -> Option<usize> {
    match *bytes.first()? {
        0xFD => Some(12 + *bytes.get(1)? as usize + if *bytes.get(2)? & 1 == 1 { 13 } else { 0 }),
        0xFE => Some(8 + *bytes.get(1)? as usize),
        _ => None,
    }
}

/// Decodes exactly one frame (v1 or v2), checking its CRC.
pub fn decode_frame(frame: &[u8]) -> Option<(MavHeader, MavMessage)> {
    MavlinkReader::new(frame).read_any_message::<MavMessage>().ok()
}

/// Accumulates bytes and yields the frames they complete.
#[derive(Debug, Default)]
pub struct FrameSplitter {
    buffer: Vec<u8>,
    in_garbage: bool,
    /// Stretches of bytes that were not a valid frame (each counted once).
    pub bad_frames: usize,
}

/// The longest frame: a v2 frame with 255 bytes of payload and a signature.
const MAX_FRAME: usize = 12 + 255 + 13;

impl FrameSplitter {
    /// An empty splitter.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends `bytes` and returns every frame now complete, in order.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<(MavHeader, MavMessage)> {
        self.buffer.extend_from_slice(bytes);
        let mut frames = Vec::new();
        let mut pos = 0;
        while pos < self.buffer.len() {
            let rest = &self.buffer[pos..];
            match frame_len(rest) {
                None if matches!(rest[0], 0xFD | 0xFE) => break, // header incomplete
                Some(len) if len > rest.len() => break,          // frame incomplete
                Some(len) => {
                    if let Some(frame) = decode_frame(&rest[..len]) {
                        frames.push(frame);
                        pos += len;
                        self.in_garbage = false;
                        continue;
                    }
                    self.skip_byte(&mut pos);
                }
                None => self.skip_byte(&mut pos),
            }
        }
        self.buffer.drain(..pos);
        debug_assert!(self.buffer.len() < MAX_FRAME);
        frames
    }

    fn skip_byte(&mut self, pos: &mut usize) {
        if !self.in_garbage {
            self.bad_frames += 1;
            self.in_garbage = true;
        }
        *pos += 1;
    }

    /// Drops a partial frame (after a reconnection the stream starts afresh).
    pub fn clear(&mut self) {
        self.buffer.clear();
        self.in_garbage = false;
    }
}

/// Encodes `message` as one MAVLink 2 frame.
pub fn encode_v2(header: MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(64);
    // Writing into a Vec cannot fail.
    let _ = mavlink::write_v2_msg(&mut bytes, header, message);
    bytes
}
