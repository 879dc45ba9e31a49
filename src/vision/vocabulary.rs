//! Visual words: k-means centres over sampled descriptors (OpenCV's k-means, k-means++ seeding, fixed seed) with
//! the inverse document frequency of each word over the training images.

use opencv::core::{Mat, TermCriteria, TermCriteria_Type, Vector, CV_32F};
use opencv::features2d::BFMatcher;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use super::bow::BowVector;
use super::features::Descriptors;
use super::{Detector, VisionError};

/// What a vocabulary file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct VocabularyFile {
    format: String,
    detector: Detector,
    descriptor: String,
    descriptor_len: usize,
    words: usize,
    trained_on: Vec<String>,
    training_images: usize,
    training_descriptors: usize,
    seed: u64,
    idf: Vec<f32>,
    centres: Vec<f32>,
}

const FORMAT: &str = "hippo3d-vocabulary-1";

/// A vocabulary ready to quantise descriptors.
pub struct Vocabulary {
    file: VocabularyFile,
    centres: Mat,
    matcher: BFMatcher,
}

/// How to train.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Words (k).
    pub words: usize,
    /// Descriptors sampled from each image at most.
    pub per_image: usize,
    /// Descriptors used for k-means at most (sampled evenly over all images).
    pub max_descriptors: usize,
    /// k-means iterations.
    pub iterations: u32,
    /// Seed of the sampling and of OpenCV's RNG (k-means++).
    pub seed: u64,
    /// Where the images came from (recorded in the file).
    pub trained_on: Vec<String>,
}

fn descriptor_name(detector: Detector) -> &'static str {
    match detector {
        Detector::Sift => "SIFT, 128 floats",
        Detector::Orb => "ORB, 256 bits unpacked to 0/1 floats",
    }
}

fn to_mat(rows: usize, len: usize, data: &[f32]) -> Result<Mat, VisionError> {
    let mut mat = Mat::new_rows_cols_with_default(rows as i32, len as i32, CV_32F, opencv::core::Scalar::all(0.0))?;
    mat.data_typed_mut::<f32>()?.copy_from_slice(data);
    Ok(mat)
}

impl Vocabulary {
    fn from_file(file: VocabularyFile, path: &str) -> Result<Self, VisionError> {
        let bad = |why: String| VisionError::Vocabulary { path: path.to_string(), why };
        if file.format != FORMAT {
            return Err(bad(format!("format `{}`, expected `{FORMAT}`", file.format)));
        }
        if file.descriptor_len != file.detector.descriptor_len()
            || file.centres.len() != file.words * file.descriptor_len
            || file.idf.len() != file.words
            || file.words == 0
        {
            return Err(bad("sizes do not agree (words, descriptor length, centres, idf)".into()));
        }
        if !file.centres.iter().chain(&file.idf).all(|v| v.is_finite()) {
            return Err(bad("non-finite values".into()));
        }
        let centres = to_mat(file.words, file.descriptor_len, &file.centres)?;
        let matcher = BFMatcher::new(opencv::core::NORM_L2, false)?;
        Ok(Self { file, centres, matcher })
    }

    /// Trains on the descriptors of `images` (one `Descriptors` per image); `progress` is called per image.
    pub fn train(
        detector: Detector,
        images: &[Descriptors],
        options: &TrainOptions,
        mut progress: impl FnMut(&str),
    ) -> Result<Self, VisionError> {
        let len = detector.descriptor_len();
        let bad = |why: String| VisionError::Vocabulary { path: "(training)".into(), why };
        // Sample: at most per_image from each image, then at most max_descriptors in all, with a fixed seed.
        use rand::seq::SliceRandom;
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(options.seed);
        let mut rows: Vec<&[f32]> = Vec::new();
        for d in images {
            let mut idx: Vec<usize> = (0..d.rows()).collect();
            idx.shuffle(&mut rng);
            rows.extend(idx.into_iter().take(options.per_image).map(|i| d.row(i)));
        }
        rows.shuffle(&mut rng);
        rows.truncate(options.max_descriptors);
        if rows.len() < options.words {
            return Err(bad(format!("{} descriptors for {} words: give more images", rows.len(), options.words)));
        }
        let data: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
        let samples = to_mat(rows.len(), len, &data)?;
        progress(&format!("k-means: {} words over {} descriptors", options.words, rows.len()));
        opencv::core::set_rng_seed(options.seed as i32)?;
        let criteria = TermCriteria::new(
            (TermCriteria_Type::COUNT as i32) | (TermCriteria_Type::EPS as i32),
            options.iterations as i32,
            1e-4,
        )?;
        let mut labels = Mat::default();
        let mut centres = Mat::default();
        opencv::core::kmeans(
            &samples,
            options.words as i32,
            &mut labels,
            criteria,
            1,
            opencv::core::KMEANS_PP_CENTERS,
            &mut centres,
        )?;
        // Four decimals are plenty for the centres and keep the file small; rounded here so that the vocabulary in
        // memory is the one saved.
        let centres_flat = centres.data_typed::<f32>()?.iter().map(|v| (v * 1e4).round() / 1e4).collect();
        let mut vocabulary = Self::from_file(
            VocabularyFile {
                format: FORMAT.into(),
                detector,
                descriptor: descriptor_name(detector).into(),
                descriptor_len: len,
                words: options.words,
                trained_on: options.trained_on.clone(),
                training_images: images.len(),
                training_descriptors: rows.len(),
                seed: options.seed,
                idf: vec![1.0; options.words],
                centres: centres_flat,
            },
            "(training)",
        )?;
        // Inverse document frequency over the training images: ln(N / n_w), n_w the images containing word w.
        progress("inverse document frequencies");
        let mut containing = vec![0usize; options.words];
        for d in images {
            let mut words = vocabulary.words(d)?;
            words.sort_unstable();
            words.dedup();
            for w in words {
                containing[w as usize] += 1;
            }
        }
        let n = images.len().max(1) as f32;
        vocabulary.file.idf =
            containing.iter().map(|&c| ((n / c.max(1) as f32).ln().max(0.0) * 1e4).round() / 1e4).collect();
        Ok(vocabulary)
    }

    /// Saves as JSON.
    pub fn save(&self, path: &std::path::Path) -> Result<(), VisionError> {
        let text = serde_json::to_string(&self.file)
            .map_err(|e| VisionError::Vocabulary { path: path.display().to_string(), why: e.to_string() })?;
        std::fs::write(path, text).map_err(|source| VisionError::Io { path: path.display().to_string(), source })
    }

    /// Loads a saved vocabulary, checking that it is whole.
    pub fn load(path: &std::path::Path) -> Result<Self, VisionError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| VisionError::Io { path: name.clone(), source })?;
        let file: VocabularyFile = serde_json::from_str(&text)
            .map_err(|e| VisionError::Vocabulary { path: name.clone(), why: e.to_string() })?;
        Self::from_file(file, &name)
    }

    /// Its identity: SHA-256 of its words (centres, idf, detector and descriptor layout), hex. A map is recognised
    /// only with the vocabulary it was made with.
    pub fn fingerprint(&self) -> String {
        use sha2::Digest;
        let f = &self.file;
        let mut hash = sha2::Sha256::new();
        hash.update(f.detector.name().as_bytes());
        hash.update((f.descriptor_len as u64).to_le_bytes());
        hash.update((f.words as u64).to_le_bytes());
        for v in f.idf.iter().chain(&f.centres) {
            hash.update(v.to_le_bytes());
        }
        hash.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The detector it was trained for.
    pub fn detector(&self) -> Detector {
        self.file.detector
    }

    /// Words.
    pub fn len(&self) -> usize {
        self.file.words
    }

    /// Never true for a loaded vocabulary.
    pub fn is_empty(&self) -> bool {
        self.file.words == 0
    }

    /// The inverse document frequencies.
    pub fn idf(&self) -> &[f32] {
        &self.file.idf
    }

    /// Where it was trained.
    pub fn trained_on(&self) -> &[String] {
        &self.file.trained_on
    }

    /// The nearest word of each descriptor.
    pub fn words(&self, descriptors: &Descriptors) -> Result<Vec<u32>, VisionError> {
        if descriptors.rows() == 0 {
            return Ok(Vec::new());
        }
        if descriptors.len != self.file.descriptor_len {
            return Err(VisionError::Vocabulary {
                path: "(in use)".into(),
                why: format!(
                    "descriptors of {} floats for a vocabulary of {}",
                    descriptors.len, self.file.descriptor_len
                ),
            });
        }
        let query = to_mat(descriptors.rows(), descriptors.len, &descriptors.data)?;
        let mut matches = Vector::<opencv::core::DMatch>::new();
        self.matcher.train_match(&query, &self.centres, &mut matches, &opencv::core::no_array())?;
        Ok(matches.iter().map(|m| m.train_idx as u32).collect())
    }

    /// The tf-idf histogram of an image's descriptors.
    pub fn histogram(&self, descriptors: &Descriptors) -> Result<BowVector, VisionError> {
        Ok(BowVector::from_words(&self.words(descriptors)?, &self.file.idf))
    }
}
