//! Keypoints and descriptors with OpenCV.

use opencv::core::{Mat, Ptr, Size, Vector};
use opencv::features2d::{Feature2D, ORB_ScoreType, ORB, SIFT};
use opencv::imgproc::CLAHE;
use opencv::prelude::*;

use super::{Detector, VisionError, VisionParams};

/// Descriptors of one image: `rows` × the detector's length, row-major floats, with their keypoints.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Descriptors {
    /// Floats per descriptor.
    pub len: usize,
    /// All descriptors, row-major (ORB's bits unpacked to 0/1).
    pub data: Vec<f32>,
    /// Keypoint positions (pixels of the preprocessed image) and responses, one per descriptor.
    pub keypoints: Vec<([f32; 2], f32)>,
    /// Compact descriptors for geometric verification, row-major: SIFT as bytes (128 per keypoint), ORB packed
    /// (32 bytes per keypoint).
    pub compact: Vec<u8>,
    /// Width and height of the preprocessed image, pixels.
    pub image_size_px: [u32; 2],
}

impl Descriptors {
    /// How many.
    pub fn rows(&self) -> usize {
        self.data.len().checked_div(self.len).unwrap_or(0)
    }

    /// Descriptor `i`.
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.len..(i + 1) * self.len]
    }
}

/// A detector with its preprocessing.
pub struct FeatureExtractor {
    detector: Detector,
    feature2d: Ptr<Feature2D>,
    clahe: Option<Ptr<CLAHE>>,
    resize_width_px: u32,
}

impl FeatureExtractor {
    /// The detector the parameters name.
    pub fn new(params: &VisionParams) -> Result<Self, VisionError> {
        let n = params.max_features as i32;
        let feature2d: Ptr<Feature2D> = match params.detector {
            Detector::Sift => SIFT::create(n, 3, params.sift_contrast_threshold, 10.0, 1.6)?.into(),
            Detector::Orb => {
                let fast = params.orb_fast_threshold as i32;
                ORB::create(n, 1.2, 8, 31, 0, 2, ORB_ScoreType::HARRIS_SCORE, 31, fast)?.into()
            }
        };
        let clahe = if params.clahe {
            let t = params.clahe_tiles as i32;
            Some(opencv::imgproc::create_clahe(params.clahe_clip_limit, Size::new(t, t))?)
        } else {
            None
        };
        Ok(Self { detector: params.detector, feature2d, clahe, resize_width_px: params.resize_width_px })
    }

    /// The detector.
    pub fn detector(&self) -> Detector {
        self.detector
    }

    /// Grey, resized and equalised as configured.
    pub fn preprocess(&mut self, image: &Mat) -> Result<Mat, VisionError> {
        let mut grey = if image.channels() == 1 {
            image.clone()
        } else {
            let mut g = Mat::default();
            opencv::imgproc::cvt_color_def(image, &mut g, opencv::imgproc::COLOR_BGR2GRAY)?;
            g
        };
        let width = grey.cols();
        if self.resize_width_px > 0 && width > self.resize_width_px as i32 {
            let scale = self.resize_width_px as f64 / width as f64;
            let mut small = Mat::default();
            opencv::imgproc::resize(&grey, &mut small, Size::new(0, 0), scale, scale, opencv::imgproc::INTER_AREA)?;
            grey = small;
        }
        if let Some(clahe) = &mut self.clahe {
            let mut eq = Mat::default();
            clahe.apply(&grey, &mut eq)?;
            grey = eq;
        }
        Ok(grey)
    }

    /// The descriptors of an image (BGR or grey).
    pub fn descriptors(&mut self, image: &Mat) -> Result<Descriptors, VisionError> {
        let grey = self.preprocess(image)?;
        let mut keypoints = Vector::<opencv::core::KeyPoint>::new();
        let mut raw = Mat::default();
        self.feature2d.detect_and_compute(&grey, &opencv::core::no_array(), &mut keypoints, &mut raw, false)?;
        let len = self.detector.descriptor_len();
        let image_size_px = [grey.cols().max(0) as u32, grey.rows().max(0) as u32];
        if raw.rows() == 0 {
            return Ok(Descriptors { len, image_size_px, ..Default::default() });
        }
        let keypoints = keypoints.iter().map(|k| ([k.pt().x, k.pt().y], k.response())).collect();
        let compact = match self.detector {
            // OpenCV's SIFT values are already in 0..=255.
            Detector::Sift => raw.data_typed::<f32>()?.iter().map(|v| v.round().clamp(0.0, 255.0) as u8).collect(),
            Detector::Orb => raw.data_typed::<u8>()?.to_vec(),
        };
        let data = match self.detector {
            Detector::Sift => raw.data_typed::<f32>()?.to_vec(),
            Detector::Orb => {
                let bytes = raw.data_typed::<u8>()?;
                let mut bits = Vec::with_capacity(bytes.len() * 8);
                for b in bytes {
                    for k in 0..8 {
                        bits.push(((b >> k) & 1) as f32);
                    }
                }
                bits
            }
        };
        Ok(Descriptors { len, data, keypoints, compact, image_size_px })
    }
}

/// Decodes an image file's bytes (JPEG, PNG, …) to BGR.
pub fn decode(bytes: &[u8], name: &str) -> Result<Mat, VisionError> {
    let buf = Vector::<u8>::from_slice(bytes);
    let image = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_COLOR)
        .map_err(|_| VisionError::Decode(name.to_string()))?;
    if image.empty() {
        return Err(VisionError::Decode(name.to_string()));
    }
    Ok(image)
}

/// Reads and decodes an image file.
pub fn read_image(path: &std::path::Path) -> Result<Mat, VisionError> {
    let bytes = std::fs::read(path).map_err(|source| VisionError::Io { path: path.display().to_string(), source })?;
    decode(&bytes, &path.display().to_string())
}
