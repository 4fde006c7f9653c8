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

/// Candidate order by score, best first; ties keep the candidates' order.
pub fn ranking(scores: &[f32]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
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
    let order = ranking(&s.scores);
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

/// The zero-shot text baseline, with nothing trained: each candidate scores the cosine between
/// the utterance's MiniLM vector and the MiniLM vector of its category's name. What a text
/// pathway trained on the stand-in must beat to have learned anything MiniLM did not know.
pub fn zero_shot(prep: &Prepared) -> Vec<Scored> {
    const DIM: usize = super::net::TEXT_DIM;
    let unit = |v: &[f32]| -> Vec<f32> {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter()
            .map(|x| if n > 0.0 { x / n } else { 0.0 })
            .collect()
    };
    let categories: Vec<Vec<f32>> = prep.category_vectors.chunks_exact(DIM).map(&unit).collect();
    prep.samples
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let u = unit(&s.utterance);
            let scores = prep.rooms[s.room]
                .candidate_categories
                .iter()
                .map(|&c| {
                    categories.get(c as usize).map_or(f32::NEG_INFINITY, |v| {
                        v.iter().zip(&u).map(|(a, b)| a * b).sum()
                    })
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

/// Whether the target is among the first `k` of the ranking.
pub fn hit(scores: &[f32], target: usize, k: usize) -> bool {
    ranking(scores).iter().take(k).any(|&i| i == target)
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
    fn ranking_and_hits() {
        let s = [0.1f32, 0.9, 0.5, 0.9];
        assert_eq!(ranking(&s), vec![1, 3, 2, 0]);
        assert!(hit(&s, 1, 1) && !hit(&s, 3, 1) && hit(&s, 3, 2));
        assert!((confidence(&[0.0, 0.0]) - 0.5).abs() < 1e-12);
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
