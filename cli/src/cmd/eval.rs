//! `poserefer eval`: evaluate a bundle on a dataset (its own, or one it was not trained on).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use poserefer_method::model::bundle::Manifest;
use poserefer_method::model::eval::{decision, hit, random_hit};
use poserefer_method::model::runner::{align_categories, evaluate};
use poserefer_method::model::{Mode, ModelKind};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Only {
    Pose,
    Text,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long)]
    pub bundle: PathBuf,
    #[arg(long)]
    pub data: PathBuf,
    /// Configuration to evaluate (default: every one in the bundle).
    #[arg(long)]
    pub config: Option<String>,
    /// Score one pathway of a fused configuration alone.
    #[arg(long, value_enum)]
    pub only: Option<Only>,
    /// For rooms the bundle has no fold for: use the fold that held out this room (else the
    /// all-rooms model).
    #[arg(long)]
    pub fold: Option<String>,
    /// Write every decision as JSON lines, sorted by reference id.
    #[arg(long)]
    pub decisions_out: Option<PathBuf>,
    #[arg(long)]
    pub model_dir: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let manifest = Manifest::read(&args.bundle)?;
    let mut loaded = super::common::load(&args.data, args.model_dir.clone())?;
    align_categories(&mut loaded.prep, &manifest.categories)?;
    let prep = &loaded.prep;
    let configs: Vec<String> = match &args.config {
        Some(c) => vec![c.clone()],
        None => manifest.configs.keys().cloned().collect(),
    };
    let mut decisions = Vec::new();
    let mut summary = Vec::new();
    for name in &configs {
        let kind = manifest.configs.get(name).map(|c| c.config.kind);
        let mode = match (args.only, kind) {
            (Some(Only::Pose), Some(ModelKind::Fused)) => Mode::PoseOnly,
            (Some(Only::Text), Some(ModelKind::Fused)) => Mode::TextOnly,
            (Some(_), Some(_)) => {
                anyhow::bail!("--only needs a fused configuration; {name} is not one")
            }
            (None, Some(ModelKind::Pose)) => Mode::PoseOnly,
            (None, Some(ModelKind::Text)) => Mode::TextOnly,
            _ => Mode::Fused,
        };
        let scored = evaluate(
            &args.bundle,
            &manifest,
            prep,
            name,
            mode,
            args.fold.as_deref(),
        )
        .with_context(|| format!("evaluating {name}"))?;
        let n = scored.len().max(1) as f64;
        let (top1, top5) = if kind == Some(ModelKind::Random) {
            let t1: f64 = scored.iter().map(|s| random_hit(s.scores.len(), 1)).sum();
            let t5: f64 = scored.iter().map(|s| random_hit(s.scores.len(), 5)).sum();
            (t1 / n, t5 / n)
        } else {
            let t = |k| {
                scored
                    .iter()
                    .filter(|s| hit(&s.scores, prep.samples[s.sample].target, k))
                    .count() as f64
                    / n
            };
            (t(1), t(5))
        };
        summary.push(serde_json::json!({"config": name, "mode": mode.name(), "n": scored.len(), "top1": 100.0 * top1, "top5": 100.0 * top5}));
        if kind != Some(ModelKind::Random) {
            decisions.extend(scored.iter().map(|s| decision(prep, s, name, mode)));
        }
    }
    println!(
        "{}",
        serde_json::json!({"bundle_id": manifest.bundle_id, "results": summary})
    );
    if let Some(path) = &args.decisions_out {
        decisions.sort_by(|a, b| {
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
    }
    Ok(ExitCode::SUCCESS)
}
