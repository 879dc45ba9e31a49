//! Splitting a byte stream (a socket, a serial port) into MAVLink frames.
//!
//! A frame is found by its start byte (0xFD for v2, 0xFE for v1), measured by its own header and decoded with
//! rust-mavlink's CRC check. A frame that does not decode is counted and skipped by resynchronising one byte at a
//! time; a partial frame waits for more bytes. Splitting never panics on any input.
//!
//! With MAVLink 2 signing on ([`Signing`]), a frame that is unsigned (or MAVLink 1) or badly signed is refused whole
//! and counted, and the frames we send are signed.

use std::sync::Arc;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, MavlinkReader, SigningConfig, SigningData};
use sha2::Digest;
use thiserror::Error;

/// MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>): a 32-byte secret key shared with
/// the autopilot. Incoming frames must carry a valid signature; outgoing frames are signed.
#[derive(Clone)]
pub struct Signing {
    data: Arc<SigningData>,
}

/// A signing key that cannot be used.
#[derive(Debug, Error)]
pub enum SigningKeyError {
    /// The key file cannot be read.
    #[error("signing key {0}: {1}")]
    Read(String, std::io::Error),
    /// The key file is empty.
    #[error("signing key {0}: the file is empty")]
    Empty(String),
}

impl Signing {
    /// Signing with a 32-byte key, on MAVLink link id `link_id`.
    pub fn new(key: [u8; 32], link_id: u8) -> Self {
        Self { data: Arc::new(SigningData::from_config(SigningConfig::new(key, link_id, true, false))) }
    }

    /// The key from a file: 64 hexadecimal digits are the key itself; any other text is a passphrase, whose SHA-256
    /// is the key (as MAVProxy's and QGroundControl's signing set-up make it).
    pub fn key_from_file(path: &std::path::Path) -> Result<[u8; 32], SigningKeyError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SigningKeyError::Read(name.clone(), e))?;
        let text = text.trim();
        if text.is_empty() {
            return Err(SigningKeyError::Empty(name));
        }
        Ok(Self::key_from_text(text))
    }

    /// See [`Signing::key_from_file`].
    pub fn key_from_text(text: &str) -> [u8; 32] {
        let hex = |i: usize| u8::from_str_radix(text.get(2 * i..2 * i + 2)?, 16).ok();
        if text.len() == 64 {
            let bytes: Option<Vec<u8>> = (0..32).map(hex).collect();
            if let Some(bytes) = bytes {
                let mut key = [0u8; 32];
                key.copy_from_slice(&bytes);
                return key;
            }
        }
        sha2::Sha256::digest(text.as_bytes()).into()
    }
}

impl std::fmt::Debug for Signing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Signing { key: <secret> }")
    }
}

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
    signing: Option<Signing>,
    /// Stretches of bytes that were not a valid frame (each counted once).
    pub bad_frames: usize,
    /// With signing on: valid frames refused because they were unsigned (or MAVLink 1), or badly signed.
    pub unsigned_refused: usize,
    /// See `unsigned_refused`.
    pub bad_signatures: usize,
}

/// The longest frame: a v2 frame with 255 bytes of payload and a signature.
const MAX_FRAME: usize = 12 + 255 + 13;

impl FrameSplitter {
    /// An empty splitter.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty splitter that lets through only frames signed with `signing`'s key.
    pub fn with_signing(signing: Option<Signing>) -> Self {
        Self { signing, ..Self::default() }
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
                        if let Some(signing) = &self.signing {
                            let signed = rest[0] == 0xFD && rest[2] & 1 == 1;
                            let verified = signed
                                && MavlinkReader::new(&rest[..len])
                                    .read_any_message_signed::<MavMessage>(Some(&signing.data))
                                    .is_ok();
                            if !verified {
                                if signed {
                                    self.bad_signatures += 1;
                                } else {
                                    self.unsigned_refused += 1;
                                }
                                pos += len;
                                self.in_garbage = false;
                                continue;
                            }
                        }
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
    encode_v2_signed(header, message, None)
}

/// Encodes `message` as one MAVLink 2 frame, signed when `signing` is given.
pub fn encode_v2_signed(header: MavHeader, message: &MavMessage, signing: Option<&Signing>) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(64);
    // Writing into a Vec cannot fail.
    let _ = mavlink::write_v2_msg_signed(&mut bytes, header, message, signing.map(|s| s.data.as_ref()));
    bytes
}
