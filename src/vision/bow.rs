//! Bags of visual words: tf-idf weighted, L2-normalised sparse histograms, and the template store that compares a
//! histogram with every stored template through an inverted index (the cost follows the words of the image, not
//! the number of templates). Pure Rust, no OpenCV: it is unit-tested and benchmarked on its own.

use serde::{Deserialize, Serialize};

/// A sparse, L2-normalised tf-idf histogram: (word, weight) sorted by word.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BowVector(pub Vec<(u32, f32)>);

impl BowVector {
    /// The histogram of `words` (one entry per descriptor) weighted by `idf` (one per word of the vocabulary):
    /// tf = count / descriptors, weight = tf · idf, then L2-normalised. Words outside the vocabulary are ignored.
    pub fn from_words(words: &[u32], idf: &[f32]) -> Self {
        let mut sorted: Vec<u32> = words.iter().copied().filter(|w| (*w as usize) < idf.len()).collect();
        sorted.sort_unstable();
        let total = sorted.len().max(1) as f32;
        let mut entries: Vec<(u32, f32)> = Vec::new();
        for w in sorted {
            match entries.last_mut() {
                Some((last, count)) if *last == w => *count += 1.0,
                _ => entries.push((w, 1.0)),
            }
        }
        for (w, v) in &mut entries {
            *v = *v / total * idf[*w as usize];
        }
        entries.retain(|(_, v)| *v > 0.0);
        let norm = entries.iter().map(|(_, v)| v * v).sum::<f32>().sqrt();
        if norm > 0.0 {
            for (_, v) in &mut entries {
                *v /= norm;
            }
        }
        Self(entries)
    }

    /// Cosine similarity with another normalised histogram, in [0, 1].
    pub fn similarity(&self, other: &Self) -> f32 {
        let (mut i, mut j, mut sum) = (0, 0, 0.0);
        while i < self.0.len() && j < other.0.len() {
            match self.0[i].0.cmp(&other.0[j].0) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    sum += self.0[i].1 * other.0[j].1;
                    i += 1;
                    j += 1;
                }
            }
        }
        sum.clamp(0.0, 1.0)
    }

    /// Distinct words.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// No words (an image without features).
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// A stored template.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Template {
    /// When it was made, µs.
    pub t_us: u64,
    /// Its histogram.
    pub histogram: BowVector,
}

/// Templates with an inverted index: word → (template, weight).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct TemplateStore {
    templates: Vec<Template>,
    postings: Vec<Vec<(u32, f32)>>,
    #[serde(skip)]
    scores: Vec<f32>,
    #[serde(skip)]
    touched: Vec<u32>,
}

impl TemplateStore {
    /// An empty store for a vocabulary of `words` words.
    pub fn new(words: usize) -> Self {
        Self { postings: vec![Vec::new(); words], ..Default::default() }
    }

    /// Templates stored.
    pub fn len(&self) -> usize {
        self.templates.len()
    }

    /// No template yet.
    pub fn is_empty(&self) -> bool {
        self.templates.is_empty()
    }

    /// Bytes the templates' histograms and their inverted-index entries hold (the payload, not the allocator's
    /// slack).
    pub fn template_bytes(&self) -> usize {
        let entry = std::mem::size_of::<(u32, f32)>();
        let histograms: usize = self.templates.iter().map(|t| t.histogram.0.len() * entry).sum();
        let postings: usize = self.postings.iter().map(|p| p.len() * entry).sum();
        self.templates.len() * std::mem::size_of::<Template>() + histograms + postings
    }

    /// Template `id`.
    pub fn get(&self, id: u32) -> Option<&Template> {
        self.templates.get(id as usize)
    }

    /// Stores a template; returns its id (0, 1, 2, … in order).
    pub fn insert(&mut self, t_us: u64, histogram: BowVector) -> u32 {
        let id = self.templates.len() as u32;
        for &(w, v) in &histogram.0 {
            if let Some(list) = self.postings.get_mut(w as usize) {
                list.push((id, v));
            }
        }
        self.templates.push(Template { t_us, histogram });
        id
    }

    /// The `top` most similar templates (id, cosine similarity), best first; ties go to the older template.
    pub fn query(&mut self, histogram: &BowVector, top: usize) -> Vec<(u32, f32)> {
        if self.scores.len() < self.templates.len() {
            self.scores.resize(self.templates.len(), 0.0);
        }
        for &(w, q) in &histogram.0 {
            let Some(list) = self.postings.get(w as usize) else { continue };
            for &(id, v) in list {
                let s = &mut self.scores[id as usize];
                if *s == 0.0 {
                    self.touched.push(id);
                }
                *s += q * v;
            }
        }
        let mut best: Vec<(u32, f32)> = Vec::with_capacity(top + 1);
        for &id in &self.touched {
            let s = self.scores[id as usize].clamp(0.0, 1.0);
            self.scores[id as usize] = 0.0;
            let pos = best.partition_point(|&(bid, bs)| bs > s || (bs == s && bid < id));
            if pos < top {
                best.insert(pos, (id, s));
                best.truncate(top);
            }
        }
        self.touched.clear();
        best
    }
}
