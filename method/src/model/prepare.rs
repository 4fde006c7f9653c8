//! Turning a dataset into model inputs: per reference, the affordance features of every
//! candidate, the utterance embedding, the target, the gesture score; per room, the candidates'
//! categories; per category, the frozen MiniLM vector of its name.

use std::collections::BTreeSet;

use rayon::prelude::*;

use crate::affordance;
use crate::dataset::{Dataset, Filtered, RefType};
use crate::geometry::Vec3;
use crate::gesture::{GestureTiers, Tier};

/// A room's candidates.
#[derive(Debug, Clone)]
pub struct PreparedRoom {
    pub room_id: String,
    pub candidate_ids: Vec<String>,
    /// Index of each candidate's category into [`Prepared::categories`].
    pub candidate_categories: Vec<u32>,
}

/// One reference, ready for the model.
#[derive(Debug, Clone)]
pub struct Sample {
    pub reference_id: String,
    /// Index into [`Prepared::rooms`].
    pub room: usize,
    /// `n_candidates x 6` affordance features, row-major.
    pub features: Vec<f32>,
    /// The utterance's MiniLM embedding.
    pub utterance: Vec<f32>,
    /// The MiniLM embedding of the referring phrase ("that lamp") where the reference has one,
    /// else the utterance's: what the anchored text pathway's zero-shot cosine reads
    /// ([`anchor_text`]).
    pub phrase: Vec<f32>,
    /// Index of the target among the room's candidates.
    pub target: usize,
    pub ref_type: RefType,
    pub tier: Option<Tier>,
    /// The gesture classifier's out-of-fold pointing score (0 where there is none).
    pub gesture_score: f32,
    /// Whether its recording has motion. Without, `features` are zeros and only a
    /// configuration without a pose pathway may score it (the text-only validity filter).
    pub has_motion: bool,
}

#[derive(Debug, Clone)]
pub struct Prepared {
    /// The dataset's categories, sorted (the rows of every category table).
    pub categories: Vec<String>,
    /// MiniLM vectors of the category names, `categories.len() x 384`.
    pub category_vectors: Vec<f32>,
    pub rooms: Vec<PreparedRoom>,
    pub samples: Vec<Sample>,
}

/// The text the anchored text pathway's cosine reads: the referring phrase where the reference
/// has one (MM-Conv's records and the stand-in's carry it), else the utterance. The same rule
/// offline and online (the cue carries both).
pub fn anchor_text<'a>(phrase: &'a str, utterance: &'a str) -> &'a str {
    if phrase.trim().is_empty() {
        utterance
    } else {
        phrase
    }
}

/// Something that embeds texts with the frozen MiniLM (a cache in front of the model).
pub trait TextEmbedder {
    fn embed(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, String>;
}

/// Errors of preparation.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error("embedding texts: {0}")]
    Embedding(String),
}

impl Prepared {
    pub fn new(
        data: &Dataset,
        filtered: &Filtered,
        tiers: Option<&GestureTiers>,
        embedder: &dyn TextEmbedder,
    ) -> Result<Self, PrepareError> {
        let categories: Vec<String> = data
            .rooms
            .iter()
            .flat_map(|r| r.candidates().map(|o| o.category.clone()))
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let cat_index = |c: &str| {
            categories
                .binary_search_by(|x| x.as_str().cmp(c))
                .map_or(0, |i| i as u32)
        };
        let rooms: Vec<PreparedRoom> = data
            .rooms
            .iter()
            .map(|r| PreparedRoom {
                room_id: r.room_id.clone(),
                candidate_ids: r.candidates().map(|o| o.id.clone()).collect(),
                candidate_categories: r.candidates().map(|o| cat_index(&o.category)).collect(),
            })
            .collect();
        let cat_refs: Vec<&str> = categories.iter().map(String::as_str).collect();
        let category_vectors: Vec<f32> = embedder
            .embed(&cat_refs)
            .map_err(PrepareError::Embedding)?
            .concat();
        let texts: Vec<&str> = filtered
            .references
            .iter()
            .map(|r| data.records[r.record].utterance.as_str())
            .collect();
        let utterances = embedder.embed(&texts).map_err(PrepareError::Embedding)?;
        let anchors: Vec<&str> = filtered
            .references
            .iter()
            .map(|r| {
                let rec = &data.records[r.record];
                anchor_text(&rec.phrase, &rec.utterance)
            })
            .collect();
        let phrases = embedder.embed(&anchors).map_err(PrepareError::Embedding)?;
        let samples = filtered
            .references
            .par_iter()
            .zip(utterances.into_par_iter().zip(phrases))
            .enumerate()
            .map(|(i, (r, (utterance, phrase)))| {
                let rec = &data.records[r.record];
                let room = &data.rooms[r.room];
                let motion = data.recordings[r.recording].motion.as_ref();
                let centres: Vec<Vec3> = room
                    .candidates()
                    .map(|o| Vec3::new(o.center[0] as f32, o.center[1] as f32, o.center[2] as f32))
                    .collect();
                let features = match motion {
                    Some(m) => affordance::features(
                        m,
                        data.metadata.joint_layout,
                        r.hold_frame,
                        rec.timing.phrase_start,
                        rec.timing.phrase_end,
                        &centres,
                    )
                    .concat(),
                    None => vec![0.0; centres.len() * affordance::FEATURES],
                };
                let target_id = &room.objects[r.target].id;
                let target = room
                    .candidates()
                    .position(|o| &o.id == target_id)
                    .unwrap_or(0);
                Sample {
                    reference_id: rec.reference_id.clone(),
                    room: r.room,
                    features,
                    utterance,
                    phrase,
                    target,
                    ref_type: rec.ref_type,
                    tier: tiers.and_then(|t| t.tiers.get(i).copied()),
                    gesture_score: tiers
                        .and_then(|t| t.scores.get(i))
                        .map_or(0.0, |s| *s as f32),
                    has_motion: motion.is_some(),
                }
            })
            .collect();
        Ok(Self {
            categories,
            category_vectors,
            rooms,
            samples,
        })
    }

    /// Recomputes the affordance features with Gaussian noise of `sd_m` metres added to every
    /// joint coordinate (estimated rather than captured pose), from a seeded generator.
    pub fn with_joint_noise(
        &self,
        data: &Dataset,
        filtered: &Filtered,
        sd_m: f32,
        seed: u64,
    ) -> Self {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut noisy = data.clone();
        if sd_m > 0.0 {
            for (i, rec) in noisy.recordings.iter_mut().enumerate() {
                if let (Some(m), Ok(normal)) = (rec.motion.as_mut(), Normal::new(0.0f32, sd_m)) {
                    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                        seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                    );
                    m.data
                        .iter_mut()
                        .for_each(|v| *v += normal.sample(&mut rng));
                }
            }
        }
        let mut out = self.clone();
        for (s, r) in out.samples.iter_mut().zip(&filtered.references) {
            let rec = &noisy.records[r.record];
            let room = &noisy.rooms[r.room];
            if let Some(m) = noisy.recordings[r.recording].motion.as_ref() {
                let centres: Vec<Vec3> = room
                    .candidates()
                    .map(|o| Vec3::new(o.center[0] as f32, o.center[1] as f32, o.center[2] as f32))
                    .collect();
                s.features = affordance::features(
                    m,
                    noisy.metadata.joint_layout,
                    r.hold_frame,
                    rec.timing.phrase_start,
                    rec.timing.phrase_end,
                    &centres,
                )
                .concat();
            }
        }
        out
    }

    pub fn candidates(&self, sample: &Sample) -> usize {
        self.rooms[sample.room].candidate_ids.len()
    }
}
