//! Decisions, metrics and the statistics of the paper's tables.

use serde::{Deserialize, Serialize};

use super::net::Mode;
use super::prepare::Prepared;
use super::train::Scored;

/// One decision, as `poserefer eval --decisions-out` and the scorer write it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub reference_id: String,
    pub config: String,
    pub mode: String,
    /// Every candidate, best first.
    pub ranked: Vec<String>,
    /// Their scores, in the same order.
    pub scores: Vec<f32>,
    /// Softmax probability of the first.
    pub confidence: f64,
    /// The bundle that decided (the pipeline's decisions carry it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bundle_id: Option<String>,
    /// Why there is no ranking (mode `none`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// The seed of the order in which tied candidates are listed ([`ranking`]).
pub const TIE_SEED: u64 = 0x7469_6573_2d76_3031;

/// Where a candidate goes among those tied with it: the 64-bit FNV-1a hash of [`TIE_SEED`]'s
/// eight little-endian bytes, the reference id, a zero byte and the candidate's id. It depends
/// on nothing else (not the scene file's order, not the process), so the offline evaluator and
/// the fusion stage list ties alike, and which tied candidate comes first is as good as drawn
/// at random for each reference.
pub fn tie_key(reference_id: &str, candidate_id: &str) -> u64 {
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let bytes = TIE_SEED
        .to_le_bytes()
        .into_iter()
        .chain(reference_id.bytes())
        .chain([0u8])
        .chain(candidate_id.bytes());
    for b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(PRIME);
    }
    h
}

/// A score as ranks compare it: `-0.0` is `0.0` (equal scores tie, whatever their sign bit).
fn canonical(s: f32) -> f32 {
    s + 0.0
}

/// Candidate order by score, best first; tied candidates (equal scores) in the order of their
/// [`tie_key`] for this reference, a stated, seeded order. `ids` are the candidates' ids, in
/// the order of `scores`.
pub fn ranking(scores: &[f32], reference_id: &str, ids: &[String]) -> Vec<usize> {
    ranking_by(scores, |i| {
        ids.get(i).map_or(i as u64, |id| tie_key(reference_id, id))
    })
}

/// [`ranking`] with the tie key of each candidate index given by `key`.
pub fn ranking_by(scores: &[f32], key: impl Fn(usize) -> u64) -> Vec<usize> {
    let keys: Vec<u64> = (0..scores.len()).map(key).collect();
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|&a, &b| {
        canonical(scores[b])
            .total_cmp(&canonical(scores[a]))
            .then(keys[a].cmp(&keys[b]))
            .then(a.cmp(&b))
    });
    idx
}

/// Softmax probability of the best candidate.
pub fn confidence(scores: &[f32]) -> f64 {
    let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if !max.is_finite() {
        return 0.0;
    }
    let sum: f64 = scores.iter().map(|&s| f64::from(s - max).exp()).sum();
    1.0 / sum
}

pub fn decision(prep: &Prepared, s: &Scored, config: &str, mode: Mode) -> Decision {
    let sample = &prep.samples[s.sample];
    let ids = &prep.rooms[sample.room].candidate_ids;
    let order = ranking(&s.scores, &sample.reference_id, ids);
    Decision {
        reference_id: sample.reference_id.clone(),
        config: config.to_string(),
        mode: mode.name().to_string(),
        ranked: order.iter().map(|&i| ids[i].clone()).collect(),
        scores: order.iter().map(|&i| s.scores[i]).collect(),
        confidence: confidence(&s.scores),
        bundle_id: None,
        reason: None,
    }
}

/// What a zero-shot baseline compares with each category name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZeroShotText {
    /// The whole utterance (`MiniLM_zero_shot`).
    Utterance,
    /// The referring phrase where the reference has one, else the utterance
    /// (`MiniLM_zero_shot_phrase`; [`super::prepare::anchor_text`]).
    Phrase,
}

impl ZeroShotText {
    /// The name its results and decisions carry.
    pub fn config_name(self) -> &'static str {
        match self {
            ZeroShotText::Utterance => "MiniLM_zero_shot",
            ZeroShotText::Phrase => "MiniLM_zero_shot_phrase",
        }
    }
}

/// The cosine of two vectors (0 where either is zero).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let (mut ab, mut aa, mut bb) = (0f32, 0f32, 0f32);
    for (x, y) in a.iter().zip(b) {
        ab += x * y;
        aa += x * x;
        bb += y * y;
    }
    if aa > 0.0 && bb > 0.0 {
        ab / (aa.sqrt() * bb.sqrt())
    } else {
        0.0
    }
}

/// The zero-shot text baseline, with nothing trained: each candidate scores the cosine between
/// the utterance's (or the phrase's) MiniLM vector and the MiniLM vector of its category's
/// name. What a text pathway trained on the stand-in must beat to have learned anything MiniLM
/// did not know.
pub fn zero_shot(prep: &Prepared) -> Vec<Scored> {
    zero_shot_of(prep, ZeroShotText::Utterance)
}

/// [`zero_shot`] of the utterance or of the phrase.
pub fn zero_shot_of(prep: &Prepared, text: ZeroShotText) -> Vec<Scored> {
    const DIM: usize = super::net::TEXT_DIM;
    let categories: Vec<&[f32]> = prep.category_vectors.chunks_exact(DIM).collect();
    prep.samples
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let u = match text {
                ZeroShotText::Utterance => &s.utterance,
                ZeroShotText::Phrase => &s.phrase,
            };
            let scores = prep.rooms[s.room]
                .candidate_categories
                .iter()
                .map(|&c| {
                    categories
                        .get(c as usize)
                        .map_or(f32::NEG_INFINITY, |v| cosine(u, v))
                })
                .collect();
            Scored {
                sample: i,
                scores,
                alpha: None,
            }
        })
        .collect()
}

/// Top-k with fair ties: the target's share of the first `k` places when the candidates tied
/// with it are ordered uniformly at random, `(k - above) / tied` clamped to [0, 1] (`above`:
/// candidates scoring strictly higher; `tied`: those scoring the same, the target included).
/// The order of `scores` does not matter (a Decision's ranked scores give the same value).
/// 1 or 0 without ties; a text-only pathway that scores every object of a category alike gets
/// the expected value, never what the scene file's order would give it.
pub fn top_k(scores: &[f32], target: usize, k: usize) -> f64 {
    let Some(&t) = scores.get(target) else {
        return 0.0;
    };
    let t = canonical(t);
    let (mut above, mut tied) = (0usize, 0usize);
    for &s in scores {
        match canonical(s).total_cmp(&t) {
            std::cmp::Ordering::Greater => above += 1,
            std::cmp::Ordering::Equal => tied += 1,
            std::cmp::Ordering::Less => {}
        }
    }
    ((k as f64 - above as f64) / tied.max(1) as f64).clamp(0.0, 1.0)
}

/// Chance, computed: top-k = min(k, n) / n.
pub fn random_hit(n: usize, k: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        k.min(n) as f64 / n as f64
    }
}

/// Mean and sample standard deviation (0 for one value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

pub fn mean_std(v: &[f64]) -> MeanStd {
    let n = v.len() as f64;
    if v.is_empty() {
        return MeanStd {
            mean: f64::NAN,
            std: f64::NAN,
        };
    }
    let mean = v.iter().sum::<f64>() / n;
    let std = if v.len() > 1 {
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    MeanStd { mean, std }
}

/// A paired t-test over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TTest {
    pub a: String,
    pub b: String,
    pub t: f64,
    pub df: f64,
    pub p: f64,
}

/// Paired t-test of `a` against `b` (same seeds, in order). With fewer than two pairs, or no
/// variance in the differences, t and p are not defined: NaN (JSON null).
pub fn paired_t(a_name: &str, a: &[f64], b_name: &str, b: &[f64]) -> TTest {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let n = d.len() as f64;
    let ms = mean_std(&d);
    let (t, p) = if d.len() < 2 || ms.std == 0.0 {
        (f64::NAN, f64::NAN)
    } else {
        let t = ms.mean / (ms.std / n.sqrt());
        let p = StudentsT::new(0.0, 1.0, n - 1.0)
            .map(|dist| 2.0 * (1.0 - dist.cdf(t.abs())))
            .unwrap_or(f64::NAN);
        (t, p)
    };
    TTest {
        a: a_name.into(),
        b: b_name.into(),
        t,
        df: (n - 1.0).max(0.0),
        p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranking_and_fair_top_k() {
        let ids: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let s = [0.1f32, 0.9, 0.5, 0.9];
        let r = ranking(&s, "ref", &ids);
        assert_eq!(&r[2..], [2, 0]);
        // The two tied at 0.9 come in the order of their tie keys.
        let first = if tie_key("ref", "b") < tie_key("ref", "d") {
            1
        } else {
            3
        };
        assert_eq!(r[0], first);
        assert_eq!(top_k(&s, 1, 1), 0.5);
        assert_eq!(top_k(&s, 3, 1), 0.5);
        assert_eq!(top_k(&s, 3, 2), 1.0);
        assert_eq!(top_k(&s, 2, 1), 0.0);
        assert_eq!(top_k(&s, 2, 3), 1.0);
        // -0 and +0 tie.
        assert_eq!(top_k(&[0.0, -0.0], 1, 1), 0.5);
        // Three tied for places 2..4 of a top-2: one place among three.
        let t = [1.0f32, 0.5, 0.5, 0.5];
        assert!((top_k(&t, 2, 2) - 1.0 / 3.0).abs() < 1e-12);
        assert!((confidence(&[0.0, 0.0]) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_ranking_of_equal_scores_follows_the_ids_not_their_order() {
        let ids: Vec<String> = (0..20).map(|i| format!("Chair_{i}")).collect();
        let flat = vec![0.3f32; 20];
        let a = ranking(&flat, "hsi_1_r001", &ids);
        let mut rev_ids = ids.clone();
        rev_ids.reverse();
        let b: Vec<String> = ranking(&flat, "hsi_1_r001", &rev_ids)
            .into_iter()
            .map(|i| rev_ids[i].clone())
            .collect();
        let a: Vec<String> = a.into_iter().map(|i| ids[i].clone()).collect();
        assert_eq!(a, b, "the scene's order decided the ranking");
        assert_ne!(a, ids, "ties listed in the scene's order");
        // Another reference lists them in another order.
        let c: Vec<String> = ranking(&flat, "hsi_1_r002", &ids)
            .into_iter()
            .map(|i| ids[i].clone())
            .collect();
        assert_ne!(a, c);
        // Chance is what fair ties give a pathway that cannot tell candidates apart.
        assert_eq!(top_k(&flat, 7, 1), random_hit(20, 1));
        assert_eq!(top_k(&flat, 7, 5), random_hit(20, 5));
    }

    #[test]
    fn random_is_computed() {
        assert_eq!(random_hit(50, 1), 0.02);
        assert_eq!(random_hit(4, 5), 1.0);
    }

    #[test]
    fn paired_t_matches_a_hand_computation() {
        // d = [1, 2, 3]: mean 2, sd 1, t = 2 / (1 / sqrt 3) = 3.4641, df 2, p = 0.0742.
        let t = paired_t("a", &[2.0, 4.0, 6.0], "b", &[1.0, 2.0, 3.0]);
        assert!((t.t - 3.4641016).abs() < 1e-6 && t.df == 2.0, "{t:?}");
        assert!((t.p - 0.07417).abs() < 1e-4, "{t:?}");
        assert!(paired_t("a", &[1.0], "b", &[0.0]).t.is_nan());
    }

    #[test]
    fn mean_std_is_the_sample_std() {
        let m = mean_std(&[1.0, 2.0, 3.0]);
        assert_eq!(m.mean, 2.0);
        assert!((m.std - 1.0).abs() < 1e-12);
    }
}
