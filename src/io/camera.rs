//! Camera sources: a V4L2 device (`/dev/video0` or an index), a video file, an RTSP URL, a GStreamer pipeline
//! (`gst:` prefix, ending in `appsink`; e.g. the BlueROV2's H.264 RTP stream on UDP 5600), and `dir:PATH`
//! (images named by their UNIX µs time: in replay all of them, live the new ones as they appear).
//!
//! A source that fails is reopened with back-off; a frame that cannot be decoded is skipped and counted.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{VideoCapture, CAP_ANY, CAP_FFMPEG, CAP_GSTREAMER, CAP_V4L2};

use crate::vision::features::read_image;
use crate::vision::VisionError;

/// An image as the dive log keeps it (`/camera/image`): scaled down to at most `width_px` wide (0: as it is, never
/// up), JPEG at `quality` (1–100).
pub fn log_jpeg(image: &Mat, width_px: u32, quality: u8) -> Result<Vec<u8>, VisionError> {
    let mut scaled = Mat::default();
    let source = if width_px > 0 && image.cols() > width_px as i32 {
        let f = f64::from(width_px) / f64::from(image.cols());
        opencv::imgproc::resize(image, &mut scaled, opencv::core::Size::new(0, 0), f, f, opencv::imgproc::INTER_AREA)?;
        &scaled
    } else {
        image
    };
    let mut jpeg = opencv::core::Vector::<u8>::new();
    let options = opencv::core::Vector::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, i32::from(quality)]);
    opencv::imgcodecs::imencode(".jpg", source, &mut jpeg, &options)?;
    Ok(jpeg.to_vec())
}

/// Where images come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraSource {
    /// A V4L2 device by index.
    DeviceIndex(i32),
    /// A V4L2 device by path.
    Device(String),
    /// A video file.
    File(String),
    /// An RTSP (or other network) URL.
    Url(String),
    /// A GStreamer pipeline ending in `appsink`.
    Gstreamer(String),
    /// A directory of images named `<UNIX µs>.<ext>`.
    Dir(PathBuf),
}

impl CameraSource {
    /// Parses `--camera SRC`.
    pub fn parse(text: &str) -> Result<Self, VisionError> {
        if let Some(p) = text.strip_prefix("gst:") {
            return Ok(Self::Gstreamer(p.trim().to_string()));
        }
        if let Some(p) = text.strip_prefix("dir:") {
            return Ok(Self::Dir(PathBuf::from(p)));
        }
        if text.contains("://") {
            return Ok(Self::Url(text.to_string()));
        }
        if let Ok(i) = text.parse::<i32>() {
            return Ok(Self::DeviceIndex(i));
        }
        if text.starts_with("/dev/") {
            return Ok(Self::Device(text.to_string()));
        }
        if text.is_empty() {
            return Err(VisionError::Camera(text.into(), "empty source".into()));
        }
        Ok(Self::File(text.to_string()))
    }
}

impl std::fmt::Display for CameraSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::DeviceIndex(i) => write!(f, "device {i}"),
            Self::Device(p) | Self::File(p) | Self::Url(p) => write!(f, "{p}"),
            Self::Gstreamer(p) => write!(f, "gst:{p}"),
            Self::Dir(p) => write!(f, "dir:{}", p.display()),
        }
    }
}

/// The images of a `dir:` source, by time: (UNIX µs, path), sorted. Files not named by a time are ignored.
pub fn list_frames(dir: &Path) -> Result<Vec<(u64, PathBuf)>, VisionError> {
    let entries =
        std::fs::read_dir(dir).map_err(|source| VisionError::Io { path: dir.display().to_string(), source })?;
    let mut frames: Vec<(u64, PathBuf)> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png" | "bmp" | "tif" | "tiff")
            })
        })
        .filter_map(|p| p.file_stem().and_then(|s| s.to_str()).and_then(|s| s.parse::<u64>().ok()).map(|t| (t, p)))
        .collect();
    frames.sort();
    Ok(frames)
}

/// A live camera: reads frames, reopening a failed source with back-off (0.5 s doubling to 10 s).
pub struct Camera {
    source: CameraSource,
    capture: Option<VideoCapture>,
    seen: BTreeSet<u64>,
    retry_at: Option<Instant>,
    backoff: Duration,
    /// Frames that could not be decoded (skipped).
    pub bad_frames: usize,
    /// Times the source was (re)opened.
    pub opens: usize,
}

/// One frame.
pub struct Frame {
    /// The image (BGR or grey).
    pub image: Mat,
    /// For `dir:` sources, the time in the file's name, UNIX µs.
    pub named_us: Option<u64>,
}

impl Camera {
    /// A camera on `source`, opened on the first read.
    pub fn new(source: CameraSource) -> Self {
        Self {
            source,
            capture: None,
            seen: BTreeSet::new(),
            retry_at: None,
            backoff: Duration::from_millis(500),
            bad_frames: 0,
            opens: 0,
        }
    }

    /// Live `dir:` sources take only images that appear from now on.
    pub fn skip_existing(&mut self) {
        if let CameraSource::Dir(dir) = &self.source {
            if let Ok(frames) = list_frames(dir) {
                self.seen.extend(frames.into_iter().map(|(t, _)| t));
            }
        }
    }

    /// Whether the source failed and waits to be reopened.
    pub fn is_down(&self) -> bool {
        self.retry_at.is_some()
    }

    /// The source.
    pub fn source(&self) -> &CameraSource {
        &self.source
    }

    /// Opens the source now (an error says why).
    pub fn open(&mut self) -> Result<(), VisionError> {
        let name = self.source.to_string();
        let fail = |why: String| VisionError::Camera(name.clone(), why);
        let capture = match &self.source {
            CameraSource::Dir(dir) => {
                if !dir.is_dir() {
                    return Err(fail("not a directory".into()));
                }
                self.opens += 1;
                return Ok(());
            }
            CameraSource::DeviceIndex(i) => VideoCapture::new(*i, CAP_V4L2)?,
            CameraSource::Device(p) => VideoCapture::from_file(p, CAP_V4L2)?,
            CameraSource::File(p) => {
                if !Path::new(p).exists() {
                    return Err(fail("no such file".into()));
                }
                VideoCapture::from_file(p, CAP_ANY)?
            }
            CameraSource::Url(u) => VideoCapture::from_file(u, CAP_FFMPEG)?,
            CameraSource::Gstreamer(p) => VideoCapture::from_file(p, CAP_GSTREAMER)?,
        };
        if !capture.is_opened()? {
            return Err(fail("cannot be opened".into()));
        }
        self.capture = Some(capture);
        self.opens += 1;
        Ok(())
    }

    fn failed(&mut self, why: &str) {
        tracing::warn!("camera {}: {why}; reopening in {:.1} s", self.source, self.backoff.as_secs_f64());
        self.capture = None;
        self.retry_at = Some(Instant::now() + self.backoff);
        self.backoff = (self.backoff * 2).min(Duration::from_secs(10));
    }

    /// The next frame, blocking until one comes (a device or stream), or `Ok(None)` when there is none now (a
    /// directory with no new image, a source waiting to be reopened, the end of a file).
    pub fn read(&mut self) -> Result<Option<Frame>, VisionError> {
        if let Some(at) = self.retry_at {
            if Instant::now() < at {
                return Ok(None);
            }
            self.retry_at = None;
        }
        if let CameraSource::Dir(dir) = &self.source {
            let dir = dir.clone();
            let frames = match list_frames(&dir) {
                Ok(f) => f,
                Err(e) => {
                    self.failed(&e.to_string());
                    return Ok(None);
                }
            };
            let newest_seen = self.seen.last().copied();
            for (t, path) in frames.into_iter().filter(|(t, _)| newest_seen.is_none_or(|n| *t > n)) {
                self.seen.insert(t);
                match read_image(&path) {
                    Ok(image) => return Ok(Some(Frame { image, named_us: Some(t) })),
                    Err(e) => {
                        self.bad_frames += 1;
                        tracing::debug!("{e}: skipped");
                    }
                }
            }
            return Ok(None);
        }
        if self.capture.is_none() {
            if let Err(e) = self.open() {
                self.failed(&e.to_string());
                return Ok(None);
            }
            self.backoff = Duration::from_millis(500);
        }
        let capture = self.capture.as_mut().expect("opened above");
        let mut image = Mat::default();
        match capture.read(&mut image) {
            Ok(true) if !image.empty() => Ok(Some(Frame { image, named_us: None })),
            Ok(true) => {
                self.bad_frames += 1;
                Ok(None)
            }
            Ok(false) | Err(_) => {
                self.failed("no frame (ended or lost)");
                Ok(None)
            }
        }
    }
}
