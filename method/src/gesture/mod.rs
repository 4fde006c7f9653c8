//! The gesture classifier and the tiers T1-T5.
//!
//! A random forest (the `randomforest` crate) on the 16 kinematic features of [`features`]
//! separates clear pointing from no gesture. It is trained and scored leave-one-room-out: each
//! room's scores come from the forest that never saw that room. Its scores give the tiers with
//! the thresholds of `configs/gesture.toml`; T5 is two-arm pointing. Tiers are for reporting,
//! never model input. Results are cached in the dataset directory, keyed by a hash of
//! everything they depend on.

pub mod features;

use std::num::NonZeroUsize;

use randomforest::criterion::Gini;
use randomforest::table::TableBuilder;
use randomforest::{RandomForestClassifier, RandomForestClassifierOptions};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::dataset::{Dataset, Filtered};
use features::{FEATURES, features};

/// The shipped classifier configuration.
pub const DEFAULT_GESTURE_TOML: &str = include_str!("../../../configs/gesture.toml");

/// Cache file, relative to the dataset directory.
pub const CACHE_FILE: &str = "cache/gesture_tiers.json";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TierConfig {
    pub forest: ForestParams,
    pub tiers: TierThresholds,
    pub two_arm: TwoArm,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForestParams {
    pub trees: usize,
    pub seed: u64,
    pub max_samples: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TierThresholds {
    pub t1: f64,
    pub t2: f64,
    pub t3: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoArm {
    pub reach: f32,
    pub extension: f32,
}

/// A configuration file that does not parse or whose values make no sense.
#[derive(Debug, thiserror::Error)]
#[error("gesture configuration: {0}")]
pub struct TierConfigError(String);

impl TierConfig {
    pub fn from_toml(text: &str) -> Result<Self, TierConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| TierConfigError(e.to_string()))?;
        let t = &cfg.tiers;
        if !(0.0 < t.t3 && t.t3 < t.t2 && t.t2 < t.t1 && t.t1 <= 1.0) {
            return Err(TierConfigError(format!(
                "thresholds must satisfy 0 < t3 < t2 < t1 <= 1, got {t:?}"
            )));
        }
        if cfg.forest.trees == 0 {
            return Err(TierConfigError("forest.trees must be at least 1".into()));
        }
        Ok(cfg)
    }

    pub fn shipped() -> Result<Self, TierConfigError> {
        Self::from_toml(DEFAULT_GESTURE_TOML)
    }
}

/// The gesture tiers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Tier {
    T1,
    T2,
    T3,
    T4,
    T5,
}

impl Tier {
    pub const ALL: [Tier; 5] = [Tier::T1, Tier::T2, Tier::T3, Tier::T4, Tier::T5];

    pub fn name(self) -> &'static str {
        match self {
            Tier::T1 => "T1",
            Tier::T2 => "T2",
            Tier::T3 => "T3",
            Tier::T4 => "T4",
            Tier::T5 => "T5",
        }
    }

    /// Pointing = T1 + T2 + T5; non-pointing = T3 + T4.
    pub fn is_pointing(self) -> bool {
        matches!(self, Tier::T1 | Tier::T2 | Tier::T5)
    }

    /// The tier of a score, and whether both arms meet the pointing criterion.
    pub fn of(score: f64, both_arms: bool, t: &TierThresholds) -> Tier {
        if score >= t.t2 && both_arms {
            Tier::T5
        } else if score >= t.t1 {
            Tier::T1
        } else if score >= t.t2 {
            Tier::T2
        } else if score >= t.t3 {
            Tier::T3
        } else {
            Tier::T4
        }
    }
}

/// Out-of-fold scores and tiers of the references that passed the filter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureTiers {
    /// Reference ids, in the order of the filtered references.
    pub reference_ids: Vec<String>,
    pub scores: Vec<f64>,
    pub tiers: Vec<Tier>,
    /// AUC of the held-out scores, clear pointing against no pointing gesture.
    pub auc_clear_vs_none: Option<f64>,
    /// AUC, any pointing (casual too) against no pointing.
    pub auc_pointing_vs_not: Option<f64>,
    /// Where the labels came from: `truth` (the stand-in) or `sample_table`.
    pub labels: String,
    /// Hash of the inputs this was computed from.
    pub key: String,
}

/// Errors of the classifier.
#[derive(Debug, thiserror::Error)]
pub enum GestureError {
    #[error("{path}: {source}")]
    Cache {
        path: String,
        source: std::io::Error,
    },
}

/// Per reference: a label (true, false) or none (not used).
type Labels = Vec<Option<bool>>;

/// Labels for training (clear pointing true, no pointing gesture false, casual pointing not
/// used), for reporting (any pointing), and where they came from.
fn labels(data: &Dataset, filtered: &Filtered) -> Option<(Labels, Labels, &'static str)> {
    if !data.truth.is_empty() {
        let mut train = Vec::new();
        let mut any = Vec::new();
        for r in &filtered.references {
            let t = data.truth.get(&data.records[r.record].reference_id);
            train.push(t.and_then(|t| {
                if t.is_clear_pointing() {
                    Some(true)
                } else if t.is_pointing() {
                    None
                } else {
                    Some(false)
                }
            }));
            any.push(t.map(|t| t.is_pointing()));
        }
        return Some((train, any.clone(), "truth"));
    }
    if !data.samples.is_empty() {
        // Published data: a reference with a pointing clip in the sample table is pointing.
        let any: Vec<Option<bool>> = filtered
            .references
            .iter()
            .map(|r| {
                let rec = &data.records[r.record];
                Some(data.samples.iter().any(|s| {
                    s.recording_id == rec.recording_id
                        && Some(&s.object_id) == rec.object_id.as_ref()
                }))
            })
            .collect();
        return Some((any.clone(), any, "sample_table"));
    }
    None
}

/// Mann-Whitney AUC of scores for positives against negatives; `None` without both.
pub fn auc(scores: &[f64], labels: &[Option<bool>]) -> Option<f64> {
    let mut pairs: Vec<(f64, bool)> = scores
        .iter()
        .zip(labels)
        .filter_map(|(s, l)| l.map(|l| (*s, l)))
        .collect();
    let pos = pairs.iter().filter(|p| p.1).count();
    let neg = pairs.len() - pos;
    if pos == 0 || neg == 0 {
        return None;
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Average ranks over ties.
    let mut rank_sum_pos = 0.0;
    let mut i = 0;
    while i < pairs.len() {
        let mut j = i;
        while j + 1 < pairs.len() && pairs[j + 1].0 == pairs[i].0 {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        rank_sum_pos += rank * pairs[i..=j].iter().filter(|p| p.1).count() as f64;
        i = j + 1;
    }
    Some((rank_sum_pos - (pos * (pos + 1)) as f64 / 2.0) / (pos * neg) as f64)
}

fn train(rows: &[([f32; FEATURES], bool)], cfg: &ForestParams) -> Option<RandomForestClassifier> {
    let mut table = TableBuilder::new();
    for (x, y) in rows {
        let x: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        table.add_row(&x, if *y { 1.0 } else { 0.0 }).ok()?;
    }
    let table = table.build().ok()?;
    let mut opts = RandomForestClassifierOptions::new();
    opts.seed(cfg.seed)
        .trees(NonZeroUsize::new(cfg.trees)?)
        .parallel();
    if let Some(m) = NonZeroUsize::new(cfg.max_samples) {
        opts.max_samples(m);
    }
    Some(opts.fit(Gini, table))
}

/// Computes the out-of-fold scores and tiers. `None` when the data has no gesture labels.
pub fn compute_tiers(
    data: &Dataset,
    filtered: &Filtered,
    cfg: &TierConfig,
) -> Option<GestureTiers> {
    compute_tiers_from(data, filtered, cfg, &features_of(data, filtered))
}

/// [`compute_tiers`] on features already computed (by [`features_of`]).
fn compute_tiers_from(
    data: &Dataset,
    filtered: &Filtered,
    cfg: &TierConfig,
    feats: &[[f32; FEATURES]],
) -> Option<GestureTiers> {
    let (train_labels, any_labels, source) = labels(data, filtered)?;
    let key = cache_key(feats, &train_labels, cfg);
    let mut scores = vec![0.0f64; feats.len()];
    for room in 0..data.rooms.len() {
        let rows: Vec<([f32; FEATURES], bool)> = filtered
            .references
            .iter()
            .zip(feats)
            .zip(&train_labels)
            .filter(|((r, _), l)| r.room != room && l.is_some())
            .map(|((_, f), l)| (*f, l.unwrap_or(false)))
            .collect();
        let forest = train(&rows, &cfg.forest);
        for (i, r) in filtered.references.iter().enumerate() {
            if r.room == room {
                scores[i] = forest.as_ref().map_or(0.0, |f| {
                    let x: Vec<f64> = feats[i].iter().map(|&v| f64::from(v)).collect();
                    let votes: Vec<f64> = f.predict_individuals(&x).collect();
                    votes.iter().sum::<f64>() / votes.len().max(1) as f64
                });
            }
        }
    }
    let both = |f: &[f32; FEATURES]| {
        let a = &cfg.two_arm;
        f[3] >= a.reach && f[0] >= a.extension && f[11] >= a.reach && f[8] >= a.extension
    };
    let tiers = scores
        .iter()
        .zip(feats)
        .map(|(s, f)| Tier::of(*s, both(f), &cfg.tiers))
        .collect();
    Some(GestureTiers {
        reference_ids: filtered
            .references
            .iter()
            .map(|r| data.records[r.record].reference_id.clone())
            .collect(),
        auc_clear_vs_none: auc(&scores, &train_labels),
        auc_pointing_vs_not: auc(&scores, &any_labels),
        scores,
        tiers,
        labels: source.into(),
        key,
    })
}

/// The features of every filtered reference.
pub fn features_of(data: &Dataset, filtered: &Filtered) -> Vec<[f32; FEATURES]> {
    use rayon::prelude::*;
    filtered
        .references
        .par_iter()
        .map(|r| {
            let rec = &data.records[r.record];
            match &data.recordings[r.recording].motion {
                Some(m) => features(m, rec.timing.phrase_start, rec.timing.phrase_end),
                None => [0.0; FEATURES],
            }
        })
        .collect()
}

fn cache_key(feats: &[[f32; FEATURES]], labels: &[Option<bool>], cfg: &TierConfig) -> String {
    let mut h = Sha256::new();
    h.update(b"gesture-tiers-v1");
    h.update(serde_json::to_vec(cfg).unwrap_or_default());
    for f in feats {
        for v in f {
            h.update(v.to_le_bytes());
        }
    }
    for l in labels {
        h.update([match l {
            None => 2u8,
            Some(true) => 1,
            Some(false) => 0,
        }]);
    }
    hex::encode(h.finalize())
}

/// [`compute_tiers`], through the cache in the dataset directory: a cached result is used when
/// its key matches the inputs; a new one is written atomically (temporary file, then rename),
/// so two processes computing at once leave one whole file.
pub fn tiers_cached(
    data: &Dataset,
    filtered: &Filtered,
    cfg: &TierConfig,
) -> Result<Option<GestureTiers>, GestureError> {
    let Some((train_labels, _, _)) = labels(data, filtered) else {
        return Ok(None);
    };
    let feats = features_of(data, filtered);
    let key = cache_key(&feats, &train_labels, cfg);
    let path = data.root.join(CACHE_FILE);
    if let Ok(text) = std::fs::read_to_string(&path)
        && let Ok(cached) = serde_json::from_str::<GestureTiers>(&text)
        && cached.key == key
    {
        return Ok(Some(cached));
    }
    let Some(tiers) = compute_tiers_from(data, filtered, cfg, &feats) else {
        return Ok(None);
    };
    write_atomic(&path, &serde_json::to_vec(&tiers).unwrap_or_default()).map_err(|source| {
        GestureError::Cache {
            path: path.display().to_string(),
            source,
        }
    })?;
    Ok(Some(tiers))
}

pub use poserefer_minilm::write_atomic;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auc_of_perfect_and_reversed_and_tied_scores() {
        let l = [Some(false), Some(false), Some(true), Some(true), None];
        assert_eq!(auc(&[0.1, 0.2, 0.8, 0.9, 0.5], &l), Some(1.0));
        assert_eq!(auc(&[0.9, 0.8, 0.2, 0.1, 0.5], &l), Some(0.0));
        assert_eq!(auc(&[0.5, 0.5, 0.5, 0.5, 0.5], &l), Some(0.5));
        assert_eq!(auc(&[0.5], &[Some(true)]), None);
    }

    #[test]
    fn tier_thresholds() {
        let t = TierConfig::shipped()
            .map(|c| c.tiers)
            .unwrap_or(TierThresholds {
                t1: 0.75,
                t2: 0.5,
                t3: 0.25,
            });
        assert_eq!(Tier::of(0.9, false, &t), Tier::T1);
        assert_eq!(Tier::of(0.6, false, &t), Tier::T2);
        assert_eq!(Tier::of(0.3, false, &t), Tier::T3);
        assert_eq!(Tier::of(0.1, false, &t), Tier::T4);
        assert_eq!(Tier::of(0.6, true, &t), Tier::T5);
        assert_eq!(
            Tier::of(0.3, true, &t),
            Tier::T3,
            "both arms out but not pointing is not T5"
        );
        assert!(Tier::T5.is_pointing() && !Tier::T3.is_pointing());
    }

    #[test]
    fn bad_thresholds_are_rejected() {
        let text = DEFAULT_GESTURE_TOML.replace("t3 = 0.25", "t3 = 0.6");
        assert!(TierConfig::from_toml(&text).is_err());
    }
}
