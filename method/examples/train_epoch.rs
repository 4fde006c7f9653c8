//! Times training epochs of one configuration on a dataset.
//! `cargo run --release -p poserefer-method --example train_epoch -- DATA [CONFIG] [EPOCHS]`

use std::time::Instant;

use poserefer_method::dataset::Dataset;
use poserefer_method::gesture::{TierConfig, tiers_cached};
use poserefer_method::model::embed::MiniLmEmbedder;
use poserefer_method::model::{ModelConfig, Prepared, TrainingConfig, train};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).map(String::as_str).unwrap_or("data/standin");
    let name = args.get(2).map(String::as_str).unwrap_or("PT_minilm");
    let epochs: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let t0 = Instant::now();
    let data = Dataset::load(std::path::Path::new(dir))?;
    let filtered = data.filter();
    let tiers = tiers_cached(&data, &filtered, &TierConfig::shipped()?)?;
    let emb = MiniLmEmbedder::provision(None)?;
    let prep = Prepared::new(&data, &filtered, tiers.as_ref(), &emb)?;
    println!(
        "prepared {} samples in {:.2} s",
        prep.samples.len(),
        t0.elapsed().as_secs_f64()
    );
    let cfg = ModelConfig::shipped(name).ok_or_else(|| anyhow::anyhow!("no config {name}"))??;
    let mut tc = TrainingConfig::shipped()?;
    tc.epochs = epochs;
    let train_idx: Vec<usize> = (0..prep.samples.len())
        .filter(|&i| prep.samples[i].room != 0)
        .collect();
    let t1 = Instant::now();
    let model = train::train(&prep, &cfg, &tc, &train_idx, 0, None)?;
    let dt = t1.elapsed().as_secs_f64();
    println!(
        "{name}: {} samples, {epochs} epochs in {dt:.2} s ({:.3} s/epoch)",
        train_idx.len(),
        dt / epochs as f64
    );
    let test: Vec<usize> = (0..prep.samples.len())
        .filter(|&i| prep.samples[i].room == 0)
        .collect();
    let scored = train::score(
        &model,
        &prep,
        &test,
        poserefer_method::model::Mode::Fused,
        64,
    )?;
    let top1 = scored
        .iter()
        .filter(|s| {
            let best = s
                .scores
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|x| x.0);
            best == Some(prep.samples[s.sample].target)
        })
        .count();
    println!(
        "held-out room 0 top-1: {:.1}%",
        100.0 * top1 as f64 / scored.len() as f64
    );
    Ok(())
}
