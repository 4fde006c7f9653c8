//! The realism check of `poserefer reproduce --realism FILE` (issues 14 and 29): the text
//! pathways trained only on the stand-in, on real MM-Conv speech.
//!
//! On the published evaluation records in FILE (the 40 of room 209 the repository ships), the
//! zero-shot MiniLM baselines (of the utterance and of the phrase: nothing trained) beside
//! T_minilm and T_anchored trained on the stand-in (each seed's model trained on every room).
//! The records are real; the scene is made from the ids they name (the challenge's scene file
//! is not in the repository), so the candidates are those ids, fewer than the real room holds,
//! and chance is higher. Nothing is fitted to the records: they are read here, after training,
//! and only to report.

use std::path::{Path, PathBuf};

use anyhow::Context;
use poserefer_method::dataset::MotionNeed;
use poserefer_method::model::bundle::{Manifest, ModelChoice};
use poserefer_method::model::eval::{ZeroShotText, mean_std, top_k, zero_shot_of};
use poserefer_method::model::runner::{Scoring, align_categories, evaluate_with};
use poserefer_method::model::train::Scored;
use poserefer_method::model::{Mode, Prepared};
use serde_json::{Value, json};

/// The trained text pathways the check reports, in its table's order.
pub const CONFIGS: [&str; 2] = ["T_minilm", "T_anchored"];

/// The published records unchanged, a scene of the ids they name (made-up boxes in a row:
/// text-only scoring never reads them; categories from the ids, as the reader derives them),
/// no motion; written under `work`. Returns the dataset's directory.
pub fn real_dataset(records_file: &Path, work: &Path) -> anyhow::Result<PathBuf> {
    let text = std::fs::read_to_string(records_file)
        .with_context(|| format!("reading the real records {}", records_file.display()))?;
    let records: serde_json::Map<String, Value> =
        serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not MM-Conv's evaluation records (a JSON object keyed by record index)",
                records_file.display()
            )
        })?;
    let name = records_file
        .file_name()
        .map_or("records.json".into(), |n| n.to_string_lossy().into_owned());
    let out = work.join("mmconv-real");
    for d in ["annotations", "scenes"] {
        std::fs::create_dir_all(out.join(d))
            .with_context(|| format!("creating {}", out.join(d).display()))?;
    }
    std::fs::write(out.join("annotations").join(&name), &text)?;
    let mut rooms = std::collections::BTreeMap::<String, serde_json::Map<String, Value>>::new();
    for (i, r) in records.values().enumerate() {
        let (Some(id), Some(rec)) = (r["object_id"].as_str(), r["recording_id"].as_str()) else {
            continue;
        };
        let room = rec
            .split('_')
            .nth(3)
            .map_or("FloorPlan209".into(), |n| format!("FloorPlan{n}"));
        rooms
            .entry(room)
            .or_default()
            .entry(id.to_string())
            .or_insert_with(|| {
                json!({"bbox_center": [0.5 * i as f64, 0.5, 1.0], "bbox_size": [0.4, 0.4, 0.4],
                   "volume_total": 0.064, "category": ""})
            });
    }
    let mut meta_rooms = Vec::new();
    for (room, scene) in &rooms {
        let path = format!("scenes/{room}.json");
        std::fs::write(out.join(&path), Value::Object(scene.clone()).to_string())?;
        meta_rooms.push(json!({"room_id": room, "scene": path}));
    }
    let meta = json!({
        "dataset": "mmconv-eval-records",
        "description": "published MM-Conv evaluation records; scenes made from the object ids they name; no motion",
        "fps": 30.0,
        "joint_layout": "smplx55",
        "rooms": meta_rooms,
        "annotations": [{"format": "mmconv_eval", "path": format!("annotations/{name}")}],
    });
    std::fs::write(out.join("metadata.json"), meta.to_string())?;
    Ok(out)
}

/// Percent top-k of `scored` (fair ties).
fn pct(prep: &Prepared, scored: &[Scored], k: usize) -> f64 {
    let s: f64 = scored
        .iter()
        .map(|s| top_k(&s.scores, prep.samples[s.sample].target, k))
        .sum();
    100.0 * s / scored.len().max(1) as f64
}

fn cell(v: &[f64]) -> Value {
    let m = mean_std(v);
    json!({"mean": m.mean, "std": m.std, "per_seed": v})
}

/// What the check needs of the run: each seed's bundle (with the all-rooms models of
/// [`CONFIGS`]) and its manifest.
pub struct Bundles<'a> {
    pub dirs: &'a [PathBuf],
    pub manifests: &'a [Manifest],
    pub epochs: usize,
    pub trained_on: &'a Path,
}

/// Runs the check and writes `realism.json` and `realism.md` in `out`; returns the Markdown.
pub fn check(
    records_file: &Path,
    bundles: &Bundles<'_>,
    model_dir: Option<PathBuf>,
    out: &Path,
) -> anyhow::Result<String> {
    let real = real_dataset(records_file, &out.join("realism-data"))?;
    let mut loaded = super::common::load_with(&real, model_dir, MotionNeed::Optional)
        .with_context(|| format!("reading the real records laid out in {}", real.display()))?;
    let Some(first) = bundles.manifests.first() else {
        anyhow::bail!("the realism check needs at least one seed's bundle");
    };
    // Every seed's bundle has the same vocabulary (the same data).
    align_categories(&mut loaded.prep, &first.categories, &loaded.embedder)?;
    let prep = &loaded.prep;
    let scoring = Scoring {
        model: ModelChoice::All,
        unseen_fallback: false,
    };
    let mut rows = serde_json::Map::new();
    for z in [ZeroShotText::Utterance, ZeroShotText::Phrase] {
        let scored = zero_shot_of(prep, z);
        rows.insert(
            z.config_name().into(),
            json!({"top1": cell(&[pct(prep, &scored, 1)]), "top5": cell(&[pct(prep, &scored, 5)]),
                   "model": "none: nothing trained"}),
        );
    }
    let mut n = prep.samples.len();
    for c in CONFIGS {
        let (mut t1, mut t5) = (Vec::new(), Vec::new());
        for (dir, m) in bundles.dirs.iter().zip(bundles.manifests) {
            if !m.configs.contains_key(c) {
                continue;
            }
            let scored = evaluate_with(dir, m, prep, c, Mode::TextOnly, &scoring)
                .with_context(|| format!("scoring the real records with {c}"))?;
            n = scored.len();
            t1.push(pct(prep, &scored, 1));
            t5.push(pct(prep, &scored, 5));
        }
        if !t1.is_empty() {
            rows.insert(
                c.into(),
                json!({"top1": cell(&t1), "top5": cell(&t5),
                       "model": format!("the model trained on every room of the stand-in, one per seed ({} seeds)", t1.len())}),
            );
        }
    }
    let candidates = prep
        .rooms
        .iter()
        .map(|r| r.candidate_ids.len())
        .max()
        .unwrap_or(0);
    let chance1 = 100.0 / candidates.max(1) as f64;
    let chance5 = 100.0 * candidates.min(5) as f64 / candidates.max(1) as f64;
    let mut types: Vec<&str> = prep.samples.iter().map(|s| s.ref_type.name()).collect();
    types.sort_unstable();
    types.dedup();
    let result = json!({
        "data": format!("the published MM-Conv evaluation records of {} (scenes made of the ids they name, no motion)", records_file.display()),
        "n": n,
        "candidates": candidates,
        "chance": {"top1": chance1, "top5": chance5},
        "ref_types": types,
        "seeds": bundles.dirs.len(),
        "epochs": bundles.epochs,
        "trained_on": bundles.trained_on.display().to_string(),
        "ties": "fair: a target tied with others counts at its expected value under uniform tie-breaking",
        "rows": rows,
        "note": "n is small and the made scene has fewer candidates than the real room: a check of direction, not a measurement; nothing is fitted to these records",
    });
    std::fs::write(
        out.join("realism.json"),
        serde_json::to_string_pretty(&result)? + "\n",
    )?;
    let md = realism_md(&result);
    std::fs::write(out.join("realism.md"), &md)?;
    Ok(md)
}

/// The realism table's Markdown, from `realism.json` alone.
pub fn realism_md(r: &Value) -> String {
    let f = |m: &Value| match (m["mean"].as_f64(), m["std"].as_f64()) {
        (Some(a), Some(b)) => format!("{a:.1} ± {b:.1}"),
        _ => "–".into(),
    };
    let mut md = format!(
        "| on the {} real records of room 209 ({} candidates) | top-1 (%) | top-5 (%) |\n|---|---|---|\n| chance | {:.1} | {:.1} |\n",
        r["n"],
        r["candidates"],
        r["chance"]["top1"].as_f64().unwrap_or(f64::NAN),
        r["chance"]["top5"].as_f64().unwrap_or(f64::NAN),
    );
    let label = |c: &str| match c {
        "MiniLM_zero_shot" => "MiniLM zero-shot, the utterance (nothing trained)".to_string(),
        "MiniLM_zero_shot_phrase" => "MiniLM zero-shot, the phrase (nothing trained)".to_string(),
        c => format!(
            "{c} trained on the stand-in ({} seeds, {} epochs)",
            r["seeds"], r["epochs"]
        ),
    };
    for (c, row) in r["rows"].as_object().into_iter().flatten() {
        md += &format!(
            "| {} | {} | {} |\n",
            label(c),
            f(&row["top1"]),
            f(&row["top5"])
        );
    }
    md
}
