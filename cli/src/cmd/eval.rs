//! `poserefer eval`: evaluate a bundle on a dataset (its own, or one it was not trained on).
//!
//! Which model scores each configuration is chosen (`--model`) or defaulted from the data (its
//! hash against the bundle's), and said on stderr and in the summary. Categories the bundle
//! never saw are scored where the configuration can: a frozen MiniLM table takes the vector of
//! the name; a learned table only with `--unseen-fallback`, and the output says so. Data without
//! motion is scored by configurations without a pose pathway.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use poserefer_method::dataset::{FilterReason, MotionNeed};
use poserefer_method::model::bundle::{Manifest, ModelChoice};
use poserefer_method::model::eval::{
    Decision, ZeroShotText, decision, random_hit, top_k, zero_shot_of,
};
use poserefer_method::model::runner::{
    RunError, Scoring, align_categories, evaluate_with, fallback_pathways, needs_motion,
};
use poserefer_method::model::train::Scored;
use poserefer_method::model::{Mode, ModelKind, Prepared};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Only {
    Pose,
    Text,
}

/// How a learned category table scores a category the bundle never saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UnseenFallback {
    /// The mean of the table's trained rows (the average learned category).
    Mean,
}

/// What the summary and stderr say of the fallback.
const FALLBACK_RULE: &str = "the mean of the learned table's rows";

/// A decision line, marked when a category of its room was scored by the fallback.
#[derive(Debug, serde::Serialize)]
struct Line {
    #[serde(flatten)]
    decision: Decision,
    #[serde(skip_serializing_if = "Option::is_none")]
    unseen_fallback: Option<&'static str>,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The bundle to evaluate (not needed with `--zero-shot` alone).
    #[arg(long, required_unless_present = "zero_shot")]
    pub bundle: Option<PathBuf>,
    /// Also score the zero-shot text baselines, which nothing trains: the cosine between the
    /// utterance's MiniLM vector and each candidate's category name's (config
    /// `MiniLM_zero_shot`), and the same of the phrase where the reference has one, else of
    /// the utterance (`MiniLM_zero_shot_phrase`).
    #[arg(long)]
    pub zero_shot: bool,
    #[arg(long)]
    pub data: PathBuf,
    /// Configuration to evaluate (default: every one in the bundle).
    #[arg(long)]
    pub config: Option<String>,
    /// Score one pathway of a fused configuration alone.
    #[arg(long, value_enum)]
    pub only: Option<Only>,
    /// Which model scores: `loro` (each reference by the fold that held its room out), `all`
    /// (the model trained on every room), `fold:ROOM` (the fold that held ROOM out). Default:
    /// `loro` on the bundle's own training set (same dataset hash), else `all`.
    #[arg(long, value_name = "all|loro|fold:ROOM")]
    pub model: Option<ModelChoice>,
    /// Score categories the bundle never saw with a learned table too (configurations whose
    /// scoring pathways have frozen MiniLM tables take any category without it); the results
    /// and decisions so scored are marked.
    #[arg(long, value_enum)]
    pub unseen_fallback: Option<UnseenFallback>,
    /// Write every decision as JSON lines, sorted by reference id.
    #[arg(long)]
    pub decisions_out: Option<PathBuf>,
    #[arg(long)]
    pub model_dir: Option<PathBuf>,
}

/// The mode a configuration is scored in.
fn mode_of(name: &str, kind: ModelKind, only: Option<Only>) -> anyhow::Result<Mode> {
    Ok(match (only, kind) {
        (Some(Only::Pose), ModelKind::Fused) => Mode::PoseOnly,
        (Some(Only::Text), ModelKind::Fused) => Mode::TextOnly,
        (Some(_), _) => anyhow::bail!("--only needs a fused configuration; {name} is not one"),
        (None, ModelKind::Pose) => Mode::PoseOnly,
        (None, ModelKind::Text) => Mode::TextOnly,
        _ => Mode::Fused,
    })
}

/// The name the zero-shot baseline's results and decisions carry.
pub const ZERO_SHOT: &str = "MiniLM_zero_shot";
/// The name the zero-shot baseline of the phrase carries.
pub const ZERO_SHOT_PHRASE: &str = "MiniLM_zero_shot_phrase";
/// Both zero-shot baselines, in the order tables list them.
pub const ZERO_SHOTS: [ZeroShotText; 2] = [ZeroShotText::Utterance, ZeroShotText::Phrase];

/// The share of `scored` whose target is among the first `k`, with fair ties (a target tied
/// with others counts at its expected value under uniform tie-breaking; 0 when nothing was
/// scored).
fn share_top_k(prep: &Prepared, scored: &[Scored], k: usize) -> f64 {
    let credit: f64 = scored
        .iter()
        .map(|s| top_k(&s.scores, prep.samples[s.sample].target, k))
        .sum();
    credit / scored.len().max(1) as f64
}

/// A zero-shot baseline's summary entry and decisions.
fn zero_shot_result(prep: &Prepared, text: ZeroShotText) -> (serde_json::Value, Vec<Line>) {
    let scored = zero_shot_of(prep, text);
    let name = text.config_name();
    let what = match text {
        ZeroShotText::Utterance => "the utterance's MiniLM vector",
        ZeroShotText::Phrase => "the MiniLM vector of the phrase (else the utterance)",
    };
    let t = |k| share_top_k(prep, &scored, k);
    let percent = |x: f64| (!scored.is_empty()).then_some(100.0 * x);
    let result = serde_json::json!({
        "config": name,
        "mode": Mode::TextOnly.name(),
        "n": scored.len(),
        "top1": percent(t(1)),
        "top5": percent(t(5)),
        "model": "none",
        "model_reason": format!("zero-shot: cosine of {what} and each category name's, nothing trained"),
    });
    let lines = scored
        .iter()
        .map(|s| Line {
            decision: decision(prep, s, name, Mode::TextOnly),
            unseen_fallback: None,
        })
        .collect();
    (result, lines)
}

fn write_decisions(path: &std::path::Path, mut decisions: Vec<Line>) -> anyhow::Result<()> {
    decisions.sort_by(|a, b| {
        let (a, b) = (&a.decision, &b.decision);
        a.reference_id
            .cmp(&b.reference_id)
            .then(a.config.cmp(&b.config))
    });
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    for d in &decisions {
        serde_json::to_writer(&mut w, d)?;
        w.write_all(b"\n")?;
    }
    w.flush()?;
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Some(bundle) = args.bundle.clone() else {
        // The zero-shot baseline alone: no bundle, any data with text.
        let loaded =
            super::common::load_with(&args.data, args.model_dir.clone(), MotionNeed::Optional)?;
        let mut results = Vec::new();
        let mut lines = Vec::new();
        for z in ZERO_SHOTS {
            let (result, l) = zero_shot_result(&loaded.prep, z);
            eprintln!("{}: scored with nothing trained", z.config_name());
            results.push(result);
            lines.extend(l);
        }
        println!(
            "{}",
            serde_json::json!({"bundle_id": null, "unseen_categories": [], "results": results})
        );
        if let Some(path) = &args.decisions_out {
            write_decisions(path, lines)?;
        }
        return Ok(ExitCode::SUCCESS);
    };
    let manifest = Manifest::read(&bundle)?;
    let names: Vec<String> = match &args.config {
        Some(c) => vec![c.clone()],
        None => manifest.configs.keys().cloned().collect(),
    };
    let mut configs = Vec::new();
    for name in &names {
        let entry = manifest.config_entry(name)?;
        let mode = mode_of(name, entry.config.kind, args.only)?;
        configs.push((name.clone(), entry.config.clone(), mode));
    }
    // References without motion are kept unless every configuration here needs the pose
    // pathway; those that do score only the references with motion.
    let motion = if configs.iter().all(|(_, c, m)| needs_motion(c, *m)) {
        MotionNeed::Required
    } else {
        MotionNeed::Optional
    };
    let mut loaded = super::common::load_with(&args.data, args.model_dir.clone(), motion)?;
    let without_motion = match loaded.filtered.dropped.get(&FilterReason::NoMotion) {
        Some(&n) => n,
        None => loaded.prep.samples.iter().filter(|s| !s.has_motion).count(),
    };
    let unseen = align_categories(&mut loaded.prep, &manifest.categories, &loaded.embedder)
        .context("aligning the dataset's categories to the bundle's")?;
    if !unseen.is_empty() {
        if !manifest.minilm_sha256.is_empty() && manifest.minilm_sha256 != loaded.minilm_sha256 {
            anyhow::bail!(
                "the dataset has categories the bundle never saw, and the MiniLM here ({}) is not the one the bundle was trained with ({}): their vectors would not match the bundle's",
                loaded.minilm_sha256,
                manifest.minilm_sha256
            );
        }
        eprintln!(
            "the dataset has {} categories the bundle never saw: {}; frozen MiniLM tables take the vectors of their names",
            unseen.len(),
            unseen
                .iter()
                .map(|c| format!("{c:?}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let prep = &loaded.prep;
    let bundle_rows = manifest.categories.len() as u32;
    let mut decisions = Vec::new();
    let mut summary = Vec::new();
    for (name, config, mode) in &configs {
        let random = config.kind == ModelKind::Random;
        let (choice, why) = match &args.model {
            // Chance has no model to choose.
            _ if random => (ModelChoice::All, "chance has no model".to_string()),
            Some(c) => (c.clone(), format!("chosen with --model {c}")),
            None => manifest.default_model(name, &loaded.info.hash),
        };
        // The pathways that score unseen categories by the fallback (only when asked: else
        // evaluation refuses them).
        let fallback = match args.unseen_fallback {
            Some(UnseenFallback::Mean) => fallback_pathways(config, *mode, &unseen),
            None => Vec::new(),
        };
        let scoring = Scoring {
            model: choice.clone(),
            unseen_fallback: args.unseen_fallback.is_some(),
        };
        let scored = match evaluate_with(&bundle, &manifest, prep, name, *mode, &scoring) {
            Err(e @ RunError::UnseenCategories { .. }) => anyhow::bail!(
                "{e}; configurations whose text-side category is frozen MiniLM (T_minilm, PT_minilm --only text) take any category, or pass --unseen-fallback mean to score them with {FALLBACK_RULE}"
            ),
            other => other.with_context(|| format!("evaluating {name}"))?,
        };
        let model_name = match &choice {
            ModelChoice::Loro => "the fold that never saw each reference's room".to_string(),
            ModelChoice::All => "the model trained on every room".to_string(),
            ModelChoice::Fold(r) => format!("the fold that held out {r}"),
        };
        if random {
            eprintln!("{name}: computed, not scored: {why}");
        } else {
            eprintln!("{name}: scored by {model_name} (--model {choice}): {why}");
        }
        if without_motion > 0 && needs_motion(config, *mode) {
            eprintln!(
                "{name}: {without_motion} references have no motion and are not scored: its pose pathway needs motion (a configuration without one, or --only text, scores them)"
            );
        }
        if !fallback.is_empty() {
            eprintln!(
                "{name}: categories the bundle never saw scored in its {} pathway by {FALLBACK_RULE} (--unseen-fallback mean); marked in the results",
                fallback.join(" and ")
            );
        }
        let n = scored.len().max(1) as f64;
        let (top1, top5) = if config.kind == ModelKind::Random {
            let t1: f64 = scored.iter().map(|s| random_hit(s.scores.len(), 1)).sum();
            let t5: f64 = scored.iter().map(|s| random_hit(s.scores.len(), 5)).sum();
            (t1 / n, t5 / n)
        } else {
            (share_top_k(prep, &scored, 1), share_top_k(prep, &scored, 5))
        };
        // No reference scored: no accuracy (null), rather than a 0% that looks measured.
        let percent = |x: f64| (!scored.is_empty()).then_some(100.0 * x);
        let mut result = serde_json::json!({
            "config": name,
            "mode": mode.name(),
            "n": scored.len(),
            "top1": percent(top1),
            "top5": percent(top5),
            "model": if random { "none".to_string() } else { choice.to_string() },
            "model_reason": why,
        });
        if !fallback.is_empty() {
            result["unseen_fallback"] = serde_json::json!({
                "rule": FALLBACK_RULE,
                "pathways": fallback,
                "categories": unseen,
            });
        }
        summary.push(result);
        if config.kind != ModelKind::Random {
            for s in &scored {
                let room = &prep.rooms[prep.samples[s.sample].room];
                let marked = !fallback.is_empty()
                    && room.candidate_categories.iter().any(|&c| c >= bundle_rows);
                decisions.push(Line {
                    decision: decision(prep, s, name, *mode),
                    unseen_fallback: marked.then_some("mean"),
                });
            }
        }
    }
    if args.zero_shot {
        for z in ZERO_SHOTS {
            let (result, lines) = zero_shot_result(prep, z);
            eprintln!("{}: scored with nothing trained", z.config_name());
            summary.push(result);
            decisions.extend(lines);
        }
    }
    println!(
        "{}",
        serde_json::json!({"bundle_id": manifest.bundle_id, "unseen_categories": unseen, "results": summary})
    );
    if let Some(path) = &args.decisions_out {
        write_decisions(path, decisions)?;
    }
    Ok(ExitCode::SUCCESS)
}
