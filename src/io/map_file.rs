//! Map files (`--map-out`, `--map-in`): everything a later dive needs to recognise the site and navigate on it — the
//! SLAM's whole state (experience map, view cells with their Hebbian links, pose cells), the vision templates with
//! their keypoints and descriptors, the vocabulary's identity and the dives that built the map.
//!
//! Layout: the magic `HIPPO3D-MAP\n` (12 bytes), the format version (u32 little-endian), the body's length (u64) and
//! CRC-32 (u32), then the body: postcard-encoded, zstd-compressed. The same map gives the same bytes (nothing in it
//! depends on the clock or on a hash order), and a file is written whole or not at all (a temporary file, synced,
//! then renamed over the target). Reading checks, in order: the magic, the version, the length (truncation), the
//! CRC (corruption), the decoding and the state's own consistency, then whether it fits this run's vocabulary and
//! pose-cell and view-cell parameters; each refusal is a [`MapFileError`] naming its cause.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::core::hippo::StateError;
use crate::core::{Hippo3d, Params};
use crate::vision::frontend::{SavedTemplate, ViewFrontEnd};
use crate::vision::Detector;

/// The first bytes of every map file.
pub const MAGIC: &[u8; 12] = b"HIPPO3D-MAP\n";
/// The format this build writes and reads (2: the core's state holds the search that re-anchors after a DVL gap;
/// 3: links carry the motion the DVL did not measure, and the correction's state their weights; 4: the map's
/// creation and matching thresholds are per axis, in metres and radians; 5: the state holds the visit of the view
/// being recognised; 6: the map holds the experience the pose cells chose, and its parameters whether that choice
/// is linked; 7: experiences hold where they were made, and the correction's state and the parameters how firmly
/// it holds them there; 8: templates hold their points of the scene; 9: the state holds how well the map knows the
/// place the estimate was last placed on; 10: the σ model holds the velocity noise's random walk, and the state the
/// view cell being learned; 11: the parameters say whether a displaced estimate is re-anchored, and the state
/// which re-anchoring search its recognitions were gathered for).
pub const FORMAT_VERSION: u32 = 11;
const HEADER_BYTES: usize = 12 + 4 + 8 + 4;
/// zstd level: maps are written once a dive, read once a dive.
const ZSTD_LEVEL: i32 = 19;

/// A map file that cannot be written or used.
#[derive(Debug, Error)]
pub enum MapFileError {
    /// The file cannot be read or written.
    #[error("map {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not a map file at all.
    #[error("map {0}: not a hippo3d map file (no HIPPO3D-MAP header)")]
    NotAMap(String),
    /// A format this build does not read.
    #[error("map {path}: format version {found}, this hippo3d reads version {FORMAT_VERSION}")]
    Version {
        /// The file.
        path: String,
        /// Its version.
        found: u32,
    },
    /// Shorter than its header says.
    #[error("map {path}: truncated ({found} of {expected} bytes)")]
    Truncated {
        /// The file.
        path: String,
        /// Bytes it should have.
        expected: u64,
        /// Bytes it has.
        found: u64,
    },
    /// Its checksum does not match.
    #[error("map {0}: corrupted (checksum mismatch)")]
    Corrupt(String),
    /// The body does not decode, or its state does not hold together.
    #[error("map {path}: corrupted: {why}")]
    Decode {
        /// The file.
        path: String,
        /// What is wrong.
        why: String,
    },
    /// Made with another vocabulary.
    #[error(
        "map {path}: made with another vocabulary (sha256 {map}…; this run's vocabulary is {ours}…): \
         use the vocabulary the map was made with (vision.vocabulary)"
    )]
    Vocabulary {
        /// The file.
        path: String,
        /// The map's vocabulary fingerprint (shortened).
        map: String,
        /// This run's (shortened).
        ours: String,
    },
    /// Made with parameters that shape the map differently.
    #[error("map {path}: made with other {what} than this run's: {detail}")]
    Incompatible {
        /// The file.
        path: String,
        /// Which parameters.
        what: &'static str,
        /// The first difference.
        detail: String,
    },
}

/// One dive that built (or grew) the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiveRecord {
    /// Where its data came from (the log replayed, or the link of a live run).
    pub source: String,
    /// Its first and last data time, UNIX µs.
    pub start_us: u64,
    /// See `start_us`.
    pub end_us: u64,
    /// Experiences in the map at its end.
    pub experiences: usize,
    /// Templates in the map at its end.
    pub templates: usize,
}

/// What a map file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapFile {
    /// The vocabulary's fingerprint ([`crate::vision::vocabulary::Vocabulary::fingerprint`]).
    pub vocabulary_sha256: String,
    /// The detector of the templates' descriptors.
    pub detector: Detector,
    /// The dives that built it, oldest first.
    pub dives: Vec<DiveRecord>,
    /// The SLAM's whole state at the end of the last dive.
    pub slam: Hippo3d,
    /// The vision templates, by id.
    pub templates: Vec<SavedTemplate>,
}

impl MapFile {
    /// The map as it stands: `slam` and the templates of `vision`, with the dives before this one (`earlier`) and
    /// this one.
    pub fn of(slam: &Hippo3d, vision: &ViewFrontEnd, earlier: &[DiveRecord], this_dive: DiveRecord) -> Self {
        let mut dives = earlier.to_vec();
        dives.push(this_dive);
        Self {
            vocabulary_sha256: vision.vocabulary().fingerprint(),
            detector: vision.vocabulary().detector(),
            dives,
            slam: slam.clone(),
            templates: vision.saved_templates(),
        }
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, MapFileError> {
        let encoding = |why: String| MapFileError::Decode { path: "(writing)".into(), why };
        let body = postcard::to_stdvec(self).map_err(|e| encoding(e.to_string()))?;
        let compressed = zstd::bulk::compress(&body, ZSTD_LEVEL).map_err(|e| encoding(e.to_string()))?;
        let mut out = Vec::with_capacity(HEADER_BYTES + compressed.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
        out.extend_from_slice(&crc32fast::hash(&compressed).to_le_bytes());
        out.extend_from_slice(&compressed);
        Ok(out)
    }

    /// Reads a map from its bytes (`path` names it in errors), checking the header, the checksum and the state.
    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<Self, MapFileError> {
        if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
            return Err(MapFileError::NotAMap(path.into()));
        }
        if bytes.len() < HEADER_BYTES {
            let found = bytes.len() as u64;
            return Err(MapFileError::Truncated { path: path.into(), expected: HEADER_BYTES as u64, found });
        }
        let word = |at: usize, n: usize| -> u64 {
            bytes[at..at + n].iter().rev().fold(0u64, |acc, &b| (acc << 8) | u64::from(b))
        };
        let version = word(12, 4) as u32;
        if version != FORMAT_VERSION {
            return Err(MapFileError::Version { path: path.into(), found: version });
        }
        let (length, crc) = (word(16, 8), word(24, 4) as u32);
        let body = &bytes[HEADER_BYTES..];
        if (body.len() as u64) < length {
            let expected = (HEADER_BYTES as u64).saturating_add(length);
            return Err(MapFileError::Truncated { path: path.into(), expected, found: bytes.len() as u64 });
        }
        let body = &body[..length as usize];
        if crc32fast::hash(body) != crc {
            return Err(MapFileError::Corrupt(path.into()));
        }
        let decode = |why: String| MapFileError::Decode { path: path.into(), why };
        // A map of 100 000 experiences is well under this; a corrupt length cannot ask for more.
        const MAX_BODY_BYTES: usize = 4 << 30;
        let mut raw = Vec::new();
        zstd::stream::read::Decoder::new(body)
            .map_err(|e| decode(e.to_string()))?
            .take(MAX_BODY_BYTES as u64)
            .read_to_end(&mut raw)
            .map_err(|e| decode(e.to_string()))?;
        let map: MapFile = postcard::from_bytes(&raw).map_err(|e| decode(e.to_string()))?;
        map.slam.validate().map_err(|e: StateError| decode(e.to_string()))?;
        if map.slam.view_cells().len() > map.templates.len() {
            return Err(decode("view cells stand for templates the map does not hold".into()));
        }
        Ok(map)
    }

    /// Writes the map to `path` whole: a temporary file beside it, synced, then renamed over it.
    pub fn save(&self, path: &Path) -> Result<(), MapFileError> {
        let bytes = self.to_bytes()?;
        let io = |source| MapFileError::Io { path: path.display().to_string(), source };
        let tmp = temporary_beside(path);
        let mut file = std::fs::File::create(&tmp).map_err(io)?;
        file.write_all(&bytes).and_then(|()| file.sync_all()).map_err(io)?;
        drop(file);
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads the map file at `path`.
    pub fn load(path: &Path) -> Result<Self, MapFileError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| MapFileError::Io { path: name.clone(), source })?;
        Self::from_bytes(&bytes, &name)
    }

    /// Checks that the map fits this run: the same vocabulary and detector, the same pose-cell and view-cell
    /// parameters (they shape the network the map's cells and links live in). The other sections (the map's
    /// matching, uncertainty, odometry and relocalisation settings) are this run's own.
    pub fn check_fits(&self, path: &str, params: &Params, vision: &ViewFrontEnd) -> Result<(), MapFileError> {
        let ours = vision.vocabulary().fingerprint();
        if ours != self.vocabulary_sha256 || vision.vocabulary().detector() != self.detector {
            let short = |s: &str| s.chars().take(12).collect::<String>();
            return Err(MapFileError::Vocabulary {
                path: path.into(),
                map: short(&self.vocabulary_sha256),
                ours: short(&ours),
            });
        }
        let theirs = self.slam.params();
        let incompatible = |what, a: String, b: String| {
            let detail = first_difference(&a, &b);
            Err(MapFileError::Incompatible { path: path.into(), what, detail })
        };
        if theirs.pose_cells != params.pose_cells {
            return incompatible("pose-cell parameters", toml_of(&theirs.pose_cells), toml_of(&params.pose_cells));
        }
        if theirs.view_cells != params.view_cells {
            return incompatible("view-cell parameters", toml_of(&theirs.view_cells), toml_of(&params.view_cells));
        }
        Ok(())
    }

    /// The map ready for a new dive with this run's parameters: the SLAM, whose `begin_dive` has been called, and
    /// the templates restored into `vision`.
    pub fn into_new_dive(
        self,
        path: &str,
        params: &Params,
        vision: Option<&mut ViewFrontEnd>,
    ) -> Result<(Hippo3d, Vec<DiveRecord>), MapFileError> {
        let mut slam = self.slam;
        slam.retune(params.clone()).map_err(|e| MapFileError::Decode { path: path.into(), why: e.to_string() })?;
        if let Some(vision) = vision {
            vision
                .restore_templates(self.templates)
                .map_err(|e| MapFileError::Decode { path: path.into(), why: e.to_string() })?;
        }
        slam.begin_dive();
        Ok((slam, self.dives))
    }
}

fn temporary_beside(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(format!(".tmp-{}", std::process::id()));
    path.with_file_name(name)
}

fn toml_of<T: Serialize>(value: &T) -> String {
    toml::to_string(value).unwrap_or_default()
}

/// The first line that differs between two TOML renderings: "key = theirs (this run: ours)".
fn first_difference(theirs: &str, ours: &str) -> String {
    for (a, b) in theirs.lines().zip(ours.lines()) {
        if a != b {
            let value = b.split_once('=').map_or(b, |(_, v)| v.trim());
            return format!("{a} in the map (this run: {value})");
        }
    }
    "they differ".into()
}
