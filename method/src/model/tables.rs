//! The paper's tables from held-out scores: Table 1 (top-1, top-5, gate), Table 2 (top-1 by
//! gesture tier), Table 3 (top-1 by reference type), the singleton oracle, and paired t-tests.
//!
//! Statistics as DESIGN.md defines them: per seed, top-1 pooled over all held-out references;
//! mean and sample standard deviation over seeds; the per-fold gate averaged over seeds; paired
//! t-tests over seeds.

use std::collections::BTreeMap;

use serde_json::{Value, json};

use super::eval::{MeanStd, mean_std, paired_t, random_hit, top_k};
use super::prepare::Prepared;
use super::train::Scored;
use crate::dataset::RefType;
use crate::gesture::Tier;

/// One seed's held-out scores, by configuration (every sample, in sample order).
#[derive(Debug, Clone)]
pub struct SeedScores {
    pub seed: u64,
    pub by_config: BTreeMap<String, Vec<Scored>>,
}

/// Per-sample top-k credit for a configuration, with fair ties ([`top_k`]: a candidate tied
/// with others counts at its expected value under uniform tie-breaking); chance for `Random`
/// (the same value: all its candidates tie).
fn hits(prep: &Prepared, config: &str, scored: &[Scored], k: usize) -> Vec<f64> {
    scored
        .iter()
        .map(|s| {
            let sample = &prep.samples[s.sample];
            if config == "Random" {
                random_hit(s.scores.len(), k)
            } else {
                top_k(&s.scores, sample.target, k)
            }
        })
        .collect()
}

fn pct(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        100.0 * v.iter().sum::<f64>() / v.len() as f64
    }
}

fn ms(m: MeanStd) -> Value {
    json!({"mean": m.mean, "std": m.std})
}

/// Top-1 (%) per seed over the samples `keep` selects.
fn top1_per_seed(
    prep: &Prepared,
    seeds: &[SeedScores],
    config: &str,
    keep: &dyn Fn(usize) -> bool,
) -> Vec<f64> {
    seeds
        .iter()
        .filter_map(|s| s.by_config.get(config))
        .map(|scored| {
            let h = hits(prep, config, scored, 1);
            let kept: Vec<f64> = scored
                .iter()
                .zip(h)
                .filter(|(s, _)| keep(s.sample))
                .map(|(_, h)| h)
                .collect();
            pct(&kept)
        })
        .collect()
}

/// Table 1 as JSON.
pub fn table1(
    prep: &Prepared,
    seeds: &[SeedScores],
    configs: &[String],
    epochs: usize,
    dataset: Value,
) -> Value {
    let mut rows = serde_json::Map::new();
    for c in configs {
        let top1: Vec<f64> = seeds
            .iter()
            .filter_map(|s| s.by_config.get(c))
            .map(|sc| pct(&hits(prep, c, sc, 1)))
            .collect();
        let top5: Vec<f64> = seeds
            .iter()
            .filter_map(|s| s.by_config.get(c))
            .map(|sc| pct(&hits(prep, c, sc, 5)))
            .collect();
        let mut row = json!({"top1": ms(mean_std(&top1)), "top5": ms(mean_std(&top5))});
        let has_alpha = seeds
            .iter()
            .filter_map(|s| s.by_config.get(c))
            .any(|sc| sc.iter().any(|x| x.alpha.is_some()));
        if has_alpha {
            // Per fold (held-out room): the mean gate over that fold's references, per seed.
            let mut per_fold = Vec::new();
            let mut per_seed = Vec::new();
            for s in seeds {
                let Some(sc) = s.by_config.get(c) else {
                    continue;
                };
                let mut folds = Vec::new();
                for room in 0..prep.rooms.len() {
                    let a: Vec<f64> = sc
                        .iter()
                        .filter(|x| prep.samples[x.sample].room == room)
                        .filter_map(|x| x.alpha.map(f64::from))
                        .collect();
                    folds.push(if a.is_empty() {
                        f64::NAN
                    } else {
                        a.iter().sum::<f64>() / a.len() as f64
                    });
                }
                per_seed.push(folds.iter().sum::<f64>() / folds.len() as f64);
                per_fold.push(folds);
            }
            let folds: Vec<f64> = (0..prep.rooms.len())
                .map(|r| per_fold.iter().map(|f| f[r]).sum::<f64>() / per_fold.len() as f64)
                .collect();
            let m = mean_std(&per_seed);
            row["alpha"] = json!({"mean": m.mean, "std": m.std, "per_fold": folds});
        }
        rows.insert(c.clone(), row);
    }
    json!({"rows": rows, "n_references": prep.samples.len(), "seeds": seeds.len(), "epochs": epochs, "dataset": dataset,
           "fold_rooms": prep.rooms.iter().map(|r| r.room_id.clone()).collect::<Vec<_>>()})
}

/// A named group of samples (a tier, a reference type) and who is in it.
type Group<'a> = (String, Box<dyn Fn(usize) -> bool + 'a>);

/// A table of top-1 by group (tiers or reference types).
fn grouped(
    prep: &Prepared,
    seeds: &[SeedScores],
    configs: &[String],
    groups: &[Group<'_>],
    key: &str,
) -> Value {
    let mut out = serde_json::Map::new();
    for (name, keep) in groups {
        let n = (0..prep.samples.len()).filter(|&i| keep(i)).count();
        let mut rows = serde_json::Map::new();
        for c in configs {
            rows.insert(
                c.clone(),
                ms(mean_std(&top1_per_seed(prep, seeds, c, keep.as_ref()))),
            );
        }
        out.insert(name.clone(), json!({"n": n, "rows": rows}));
    }
    json!({ key: out })
}

pub fn table2(prep: &Prepared, seeds: &[SeedScores], configs: &[String]) -> Value {
    let groups: Vec<Group<'_>> = Tier::ALL
        .iter()
        .map(|&t| {
            (
                t.name().to_string(),
                Box::new(move |i: usize| prep.samples[i].tier == Some(t))
                    as Box<dyn Fn(usize) -> bool>,
            )
        })
        .collect();
    grouped(prep, seeds, configs, &groups, "tiers")
}

pub fn table3(prep: &Prepared, seeds: &[SeedScores], configs: &[String]) -> Value {
    let groups: Vec<Group<'_>> = [RefType::Exact, RefType::Pronominal, RefType::Part]
        .iter()
        .map(|&t| {
            (
                t.name().to_string(),
                Box::new(move |i: usize| prep.samples[i].ref_type == t)
                    as Box<dyn Fn(usize) -> bool>,
            )
        })
        .collect();
    grouped(prep, seeds, configs, &groups, "types")
}

/// The singleton oracle's top-1 (%) per seed: the pose model (`P`) on pointing references
/// (T1, T2, T5), the text model (`T_minilm`) on the others.
fn oracle_per_seed(prep: &Prepared, seeds: &[SeedScores]) -> Vec<f64> {
    seeds
        .iter()
        .filter_map(|s| Some((s.by_config.get("P")?, s.by_config.get("T_minilm")?)))
        .map(|(p, t)| {
            let hp = hits(prep, "P", p, 1);
            let ht = hits(prep, "T_minilm", t, 1);
            let v: Vec<f64> = (0..p.len())
                .map(|i| {
                    if prep.samples[p[i].sample]
                        .tier
                        .is_some_and(Tier::is_pointing)
                    {
                        hp[i]
                    } else {
                        ht[i]
                    }
                })
                .collect();
            pct(&v)
        })
        .collect()
}

/// The singleton oracle: the pose model (`P`) on pointing references (T1, T2, T5), the text
/// model (`T_minilm`) on the others.
pub fn oracle(prep: &Prepared, seeds: &[SeedScores]) -> Value {
    let per_seed = oracle_per_seed(prep, seeds);
    json!({"pose_model": "P", "text_model": "T_minilm", "pointing_tiers": ["T1", "T2", "T5"], "top1": ms(mean_std(&per_seed)), "per_seed": per_seed})
}

/// Top-1 when ties go to the candidate listed first in the scene file: the rule before fair
/// ties (issue 29), kept only to say what fair ties changed.
fn scene_order_top1(scores: &[f32], target: usize) -> f64 {
    let Some(&t) = scores.get(target) else {
        return 0.0;
    };
    let beaten = scores
        .iter()
        .enumerate()
        .any(|(i, &s)| s > t || (s == t && i < target));
    f64::from(u8::from(!beaten))
}

/// What fair ties changed: per configuration, top-1 (%, mean ± sd over seeds) with ties
/// counted at their expected value (what every table counts) and with ties going to the
/// candidate the scene file lists first (the rule before), and the share of references whose
/// target ties with another candidate at the top.
pub fn ties(prep: &Prepared, seeds: &[SeedScores], configs: &[String]) -> Value {
    let mut rows = serde_json::Map::new();
    for c in configs {
        let (mut fair, mut first, mut tied) = (Vec::new(), Vec::new(), Vec::new());
        for sc in seeds.iter().filter_map(|s| s.by_config.get(c)) {
            let mut f = Vec::new();
            let mut o = Vec::new();
            let mut t = Vec::new();
            for s in sc {
                let target = prep.samples[s.sample].target;
                f.push(if c == "Random" {
                    random_hit(s.scores.len(), 1)
                } else {
                    top_k(&s.scores, target, 1)
                });
                o.push(if c == "Random" {
                    random_hit(s.scores.len(), 1)
                } else {
                    scene_order_top1(&s.scores, target)
                });
                let best = s.scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let at_top = s.scores.get(target).is_some_and(|&x| x == best)
                    && s.scores.iter().filter(|&&x| x == best).count() > 1;
                t.push(f64::from(u8::from(at_top && c != "Random")));
            }
            fair.push(pct(&f));
            first.push(pct(&o));
            tied.push(pct(&t));
        }
        rows.insert(
            c.clone(),
            json!({"fair": ms(mean_std(&fair)), "scene_order": ms(mean_std(&first)),
                   "target_tied_at_top": ms(mean_std(&tied))}),
        );
    }
    json!({"rows": rows, "rule": "fair: a target tied with others counts (k - above) / tied, clamped to [0, 1]; scene_order: the first tied candidate in the scene file's order wins (the rule before issue 29)"})
}

/// Markdown of [`ties`].
pub fn ties_md(t: &Value) -> String {
    let mut s = String::from(
        "| configuration | top-1, fair ties (%) | top-1, ties to the scene file's first (%) | change | target tied at the top (% of references) |\n|---|---|---|---|---|\n",
    );
    if let Some(rows) = t["rows"].as_object() {
        for (name, r) in rows {
            let d = r["fair"]["mean"]
                .as_f64()
                .zip(r["scene_order"]["mean"].as_f64());
            s += &format!(
                "| {name} | {} | {} | {} | {} |\n",
                fmt(&r["fair"]),
                fmt(&r["scene_order"]),
                d.map_or("–".into(), |(a, b)| format!("{:+.1}", a - b)),
                r["target_tied_at_top"]["mean"]
                    .as_f64()
                    .map_or("–".into(), |x| format!("{x:.1}"))
            );
        }
    }
    s
}

/// The name the singleton oracle takes in the t-tests.
pub const ORACLE: &str = "oracle";

/// The paired t-tests over seeds, on top-1: the paper's, those its findings need
/// (PT_minilm_both against PT_minilm, PT_minilm against the singleton oracle), and the
/// anchored configurations' against what they replace (T_minilm, PT_minilm), the zero-shot
/// phrase baseline and pose alone. Against a baseline that is the same for every seed, the
/// test is of the seeds' differences from it.
pub fn ttests(prep: &Prepared, seeds: &[SeedScores]) -> Value {
    let all = |_: usize| true;
    let pairs = [
        ("PT_minilm", "P"),
        ("PT_minilm", "T_minilm"),
        ("PT", "PT_minilm"),
        ("T", "T_minilm"),
        ("PT_minilm_both", "PT_minilm"),
        ("PT_minilm", ORACLE),
        // Beyond the paper (issue 29).
        ("T_anchored", "T_minilm"),
        ("T_anchored", "MiniLM_zero_shot_phrase"),
        ("PT_anchored", "PT_minilm"),
        ("PT_anchored", "P"),
    ];
    let per_seed = |c: &str| {
        if c == ORACLE {
            oracle_per_seed(prep, seeds)
        } else {
            top1_per_seed(prep, seeds, c, &all)
        }
    };
    let tests: Vec<Value> = pairs
        .iter()
        .filter(|(a, b)| {
            [a, b]
                .iter()
                .all(|c| **c == ORACLE || seeds.iter().any(|s| s.by_config.contains_key(**c)))
        })
        .map(|(a, b)| {
            let t = paired_t(a, &per_seed(a), b, &per_seed(b));
            serde_json::to_value(t).unwrap_or(Value::Null)
        })
        .collect();
    json!({"tests": tests})
}

fn fmt(m: &Value) -> String {
    match (m["mean"].as_f64(), m["std"].as_f64()) {
        (Some(a), Some(b)) => format!("{a:.1} ± {b:.1}"),
        _ => "–".into(),
    }
}

/// Markdown of Table 1.
pub fn table1_md(t: &Value) -> String {
    let mut s = String::from(
        "| configuration | top-1 (%) | top-5 (%) | gate α | α per fold |\n|---|---|---|---|---|\n",
    );
    if let Some(rows) = t["rows"].as_object() {
        for (name, r) in rows {
            let (alpha, folds) = match r.get("alpha") {
                Some(a) => (
                    format!(
                        "{:.3} ± {:.3}",
                        a["mean"].as_f64().unwrap_or(f64::NAN),
                        a["std"].as_f64().unwrap_or(f64::NAN)
                    ),
                    a["per_fold"]
                        .as_array()
                        .map(|v| {
                            v.iter()
                                .map(|x| format!("{:.3}", x.as_f64().unwrap_or(f64::NAN)))
                                .collect::<Vec<_>>()
                                .join(" / ")
                        })
                        .unwrap_or_default(),
                ),
                None => ("–".into(), "–".into()),
            };
            s += &format!(
                "| {name} | {} | {} | {alpha} | {folds} |\n",
                fmt(&r["top1"]),
                fmt(&r["top5"])
            );
        }
    }
    s
}

/// The configurations (rows) of a grouped table (Table 2 or 3), in order.
pub fn grouped_configs(t: &Value, key: &str) -> Vec<String> {
    t[key]
        .as_object()
        .and_then(|groups| groups.values().next())
        .and_then(|g| g["rows"].as_object())
        .map(|r| r.keys().cloned().collect())
        .unwrap_or_default()
}

/// Markdown of a grouped table (Table 2 or 3).
pub fn grouped_md(t: &Value, key: &str) -> String {
    let Some(groups) = t[key].as_object() else {
        return String::new();
    };
    let names: Vec<&String> = groups.keys().collect();
    let mut s = format!(
        "| configuration | {} |\n|---|{}\n",
        names
            .iter()
            .map(|n| format!("{n} (n={})", groups[*n]["n"]))
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(names.len())
    );
    for c in grouped_configs(t, key) {
        s += &format!(
            "| {c} | {} |\n",
            names
                .iter()
                .map(|n| fmt(&groups[*n]["rows"][&c]))
                .collect::<Vec<_>>()
                .join(" | ")
        );
    }
    s
}
