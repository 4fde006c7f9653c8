//! `poserefer run`: the main job on the built-in default data. Generates the stand-in dataset
//! if it is missing or was made by other code or settings, and checks it; provisions the
//! MiniLM model; trains the bundle if there is none that matches; then launches the pipeline on
//! this host (`launch/local.toml`), replays the whole stand-in through the processes and prints
//! the online results and each stage's figures. Any step that fails ends the job with a
//! non-zero exit and a line that names the step: it never says "done" of results it did not
//! make.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use poserefer_launcher::inputs::count_lines;
use poserefer_launcher::{Program, launch};
use poserefer_method::dataset::check::CheckReport;
use poserefer_method::dataset::{Dataset, METADATA_FILE};
use poserefer_method::model::bundle::Manifest;
use poserefer_method::model::{ModelConfig, TrainingConfig};
use poserefer_standin::{GENERATOR_VERSION, SynthConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the stand-in dataset lives (generated there if missing or stale).
    #[arg(long, default_value = "data/standin")]
    pub data: PathBuf,
    /// Seed for generating the stand-in and for training the bundle.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The model bundle (trained there if missing or stale).
    #[arg(long, default_value = "bundles/standin-seed0")]
    pub bundle: PathBuf,
    /// Configurations the bundle is trained with if it is missing.
    #[arg(long, value_delimiter = ',', default_value = "PT_minilm,PT")]
    pub train_configs: Vec<String>,
    /// Epochs for a missing bundle (default: the recipe's 50).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// The configuration the pipeline runs.
    #[arg(long, default_value = "PT_minilm")]
    pub config: String,
    /// The launch file.
    #[arg(long, default_value = "launch/local.toml")]
    pub launch: PathBuf,
    /// Replay speed: 0 = as fast as the stages take it, 1 = real time.
    #[arg(long, default_value_t = 0.0)]
    pub speed: f64,
    /// Where the online decisions are written.
    #[arg(long, default_value = "runs/standin/decisions.jsonl")]
    pub decisions_out: PathBuf,
    /// Only generate, check and provision (the pipeline is not launched).
    #[arg(long)]
    pub check_only: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if !args.config.is_empty() && !args.train_configs.contains(&args.config) {
        bail!(
            "--config {}: the bundle is trained with {} only; add it to --train-configs",
            args.config,
            args.train_configs.join(",")
        );
    }
    let (data, report) = ensure_standin(&args)?;
    let files =
        poserefer_minilm::ModelFiles::provision(&poserefer_minilm::ProvisionOptions::from_env())
            .context("provisioning all-MiniLM-L6-v2")?;
    eprintln!(
        "all-MiniLM-L6-v2 ready in {} ({:?}, sha256 verified)",
        files.dir.display(),
        files.source
    );
    if args.check_only {
        return Ok(ExitCode::SUCCESS);
    }
    ensure_bundle(&args, &data, &files.sha256)?;
    let started = std::time::Instant::now();
    let log_dir = launch_pipeline(&args)?;
    let expected = report.references;
    let written = count_lines(&args.decisions_out)?;
    if written != expected {
        bail!(
            "the pipeline stopped with {written} decisions in {} for {expected} references (see \
             the stage logs in {})",
            args.decisions_out.display(),
            log_dir.display()
        );
    }
    eprint!("{}", results_table(&data, &args.decisions_out)?);
    eprintln!(
        "pipeline done in {:.1} s: {written} decisions, one per reference, in {} (stage logs in \
         {}); the scorer's JSON line and each stage's figures are on stdout",
        started.elapsed().as_secs_f64(),
        args.decisions_out.display(),
        log_dir.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Step 1: the stand-in dataset, generated when it is missing or stale, read and checked
/// (its report printed).
fn ensure_standin(args: &Args) -> anyhow::Result<(Dataset, CheckReport)> {
    let synth_cfg = super::synth::load_config(None, None)?;
    match standin_state(&args.data, args.seed, &synth_cfg)? {
        Standin::Matches => eprintln!(
            "reusing the stand-in in {} (generator {GENERATOR_VERSION}, seed {})",
            args.data.display(),
            args.seed
        ),
        other => {
            if let Standin::Stale(why) = &other {
                eprintln!(
                    "regenerating the stand-in in {}: {why}",
                    args.data.display()
                );
                std::fs::remove_dir_all(&args.data)
                    .with_context(|| format!("removing the old {}", args.data.display()))?;
            } else {
                eprintln!(
                    "generating the stand-in dataset into {} ...",
                    args.data.display()
                );
            }
            super::synth::run(super::synth::Args {
                out: args.data.clone(),
                seed: args.seed,
                config: None,
                objects: None,
            })
            .context("generating the stand-in")?;
        }
    }
    let data = Dataset::load(&args.data)
        .with_context(|| format!("reading the dataset at {}", args.data.display()))?;
    let report = super::data::check_loaded(&args.data, &data)
        .with_context(|| format!("checking {}", args.data.display()))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok((data, report))
}

/// Step 2: the bundle, trained when there is none that matches the data, the recipe, the
/// configurations, the seed and the MiniLM weights (`minilm_sha256`).
fn ensure_bundle(args: &Args, data: &Dataset, minilm_sha256: &str) -> anyhow::Result<()> {
    let want = WantedBundle {
        data_hash: super::common::data_info(&args.data, data)?.hash,
        training: training_config(args.epochs)?,
        configs: args
            .train_configs
            .iter()
            .map(|c| super::train::read_config(c))
            .collect::<anyhow::Result<_>>()?,
        seed: args.seed,
        minilm_sha256: minilm_sha256.to_string(),
    };
    let retrain = match Manifest::read(&args.bundle) {
        Ok(m) => match bundle_mismatch(&m, &want) {
            None => {
                eprintln!(
                    "reusing the bundle {} at {} ({})",
                    m.bundle_id,
                    args.bundle.display(),
                    m.configs.keys().cloned().collect::<Vec<_>>().join(", ")
                );
                false
            }
            Some(why) => {
                eprintln!("retraining the bundle {}: {why}", args.bundle.display());
                std::fs::remove_dir_all(&args.bundle)
                    .with_context(|| format!("removing the old {}", args.bundle.display()))?;
                true
            }
        },
        Err(_) if args.bundle.exists() && !is_empty_dir(&args.bundle) => bail!(
            "{} exists but holds no readable bundle (no manifest.json): move it away, or pass \
             --bundle DIR for a new one",
            args.bundle.display()
        ),
        Err(_) => true,
    };
    if !retrain {
        return Ok(());
    }
    eprintln!(
        "training the bundle {} ({}, {} epochs) on {}: a few minutes on two cores ...",
        args.bundle.display(),
        args.train_configs.join(", "),
        want.training.epochs,
        args.data.display()
    );
    let code = super::train::run(super::train::Args {
        configs: args.train_configs.clone(),
        data: args.data.clone(),
        out: args.bundle.clone(),
        seed: args.seed,
        folds: super::train::Folds::Loro,
        epochs: args.epochs,
        model_dir: None,
    })
    .context("training the bundle")?;
    if code != ExitCode::SUCCESS {
        bail!("training the bundle {} failed", args.bundle.display());
    }
    Ok(())
}

/// Step 3: the pipeline launched on this host over the whole stand-in until every reference
/// has its decision; where the stages' logs are.
fn launch_pipeline(args: &Args) -> anyhow::Result<PathBuf> {
    eprintln!(
        "launching the pipeline ({}) on this host: the whole stand-in at speed {} ...",
        args.launch.display(),
        args.speed
    );
    let log_dir = args
        .decisions_out
        .parent()
        .map_or_else(|| PathBuf::from("logs"), |p| p.join("logs"));
    if args.decisions_out.exists() {
        // A decisions file from an earlier run would be taken for this one's.
        std::fs::remove_file(&args.decisions_out)
            .with_context(|| format!("removing the old {}", args.decisions_out.display()))?;
    }
    let launch = launch::Args {
        pipeline: Some(format!("run-{}", std::process::id())),
        data: Some(args.data.clone()),
        bundle: Some(args.bundle.clone()),
        config: Some(args.config.clone()),
        speed: Some(args.speed),
        until_done: true,
        decisions_out: Some(args.decisions_out.clone()),
        log_dir: Some(log_dir.clone()),
        ..launch::Args::of(&args.launch)
    };
    let program = Program::this().context("finding the poserefer binary")?;
    let code = launch::run(launch, &program).context("launching the pipeline")?;
    if code != ExitCode::SUCCESS {
        bail!(
            "the pipeline failed (see the launcher's lines above and the stage logs in {})",
            log_dir.display()
        );
    }
    Ok(log_dir)
}

/// What the data directory holds, compared with what the generator would write now.
#[derive(Debug, PartialEq)]
enum Standin {
    Missing,
    /// Written by this generator, with this seed and configuration.
    Matches,
    /// Written by the generator, but another version, seed or configuration: why.
    Stale(String),
}

/// Whether the stand-in in `dir` can be reused. A directory the generator did not write is
/// refused (it may be someone's data): the error says how to proceed.
fn standin_state(dir: &Path, seed: u64, cfg: &SynthConfig) -> anyhow::Result<Standin> {
    let meta = dir.join(METADATA_FILE);
    if !meta.exists() {
        if dir.exists() && !is_empty_dir(dir) {
            bail!(
                "{} is not empty and has no {METADATA_FILE}: move it away, or pass --data DIR \
                 for the stand-in",
                dir.display()
            );
        }
        return Ok(Standin::Missing);
    }
    let text =
        std::fs::read_to_string(&meta).with_context(|| format!("reading {}", meta.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", meta.display()))?;
    let generator = &v["generator"];
    if generator["name"] != "poserefer synth" {
        bail!(
            "{} holds a dataset the stand-in generator did not write ({}): the main job runs on \
             the stand-in; pass --data DIR for it, or evaluate this dataset with `poserefer eval`",
            dir.display(),
            meta.display()
        );
    }
    if generator["version"] != GENERATOR_VERSION {
        return Ok(Standin::Stale(format!(
            "it was made by generator {}, this is {GENERATOR_VERSION}",
            generator["version"]
        )));
    }
    if generator["seed"] != seed {
        return Ok(Standin::Stale(format!(
            "it was made with seed {}, the job asks for {seed}",
            generator["seed"]
        )));
    }
    if generator["config"] != serde_json::to_value(cfg)? {
        return Ok(Standin::Stale(
            "its generator configuration differs from configs/synth.toml and configs/objects.toml"
                .into(),
        ));
    }
    Ok(Standin::Matches)
}

/// What a reusable bundle must have been trained from.
#[derive(Debug)]
struct WantedBundle {
    data_hash: String,
    training: TrainingConfig,
    configs: Vec<ModelConfig>,
    seed: u64,
    minilm_sha256: String,
}

fn training_config(epochs: Option<usize>) -> anyhow::Result<TrainingConfig> {
    let mut tc = TrainingConfig::shipped()?;
    if let Some(e) = epochs {
        tc.epochs = e;
    }
    Ok(tc)
}

/// Why the bundle `m` is not the one the job would train now, or `None` when it is.
fn bundle_mismatch(m: &Manifest, want: &WantedBundle) -> Option<String> {
    if m.code_version != poserefer_method::CODE_VERSION {
        return Some(format!(
            "it was trained by code {}, this is {}",
            m.code_version,
            poserefer_method::CODE_VERSION
        ));
    }
    if m.data.hash != want.data_hash {
        return Some("it was trained on other data (the dataset's hash differs)".into());
    }
    if m.training != want.training {
        return Some(format!(
            "it was trained with another recipe ({} epochs; the job's: {})",
            m.training.epochs, want.training.epochs
        ));
    }
    if m.seed != want.seed {
        return Some(format!(
            "it has seed {}, the job asks for {}",
            m.seed, want.seed
        ));
    }
    if m.minilm_sha256 != want.minilm_sha256 {
        return Some("it was trained with other MiniLM weights".into());
    }
    for c in &want.configs {
        match m.configs.get(&c.name) {
            None => return Some(format!("it has no configuration {}", c.name)),
            Some(e) if &e.config != c => {
                return Some(format!(
                    "its configuration {} differs from the shipped one",
                    c.name
                ));
            }
            Some(_) => {}
        }
    }
    None
}

/// The online results for a person, from the decisions file the scorer wrote and the
/// dataset's targets.
fn results_table(data: &Dataset, decisions: &Path) -> anyhow::Result<String> {
    let target: std::collections::HashMap<&str, &str> = data
        .records
        .iter()
        .filter_map(|r| Some((r.reference_id.as_str(), r.object_id.as_deref()?)))
        .collect();
    let text = std::fs::read_to_string(decisions)
        .with_context(|| format!("reading {}", decisions.display()))?;
    let mut tallies = poserefer_scorer::Tallies::default();
    for (i, line) in text.lines().enumerate() {
        let d: poserefer_method::model::eval::Decision = serde_json::from_str(line)
            .with_context(|| format!("{}:{}: not a decision", decisions.display(), i + 1))?;
        let t = target.get(d.reference_id.as_str()).copied().unwrap_or("");
        tallies.add(&d.config, &d.mode, &d.ranked, &d.scores, t);
    }
    Ok(tallies.table(true))
}

fn is_empty_dir(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_none())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn cfg() -> SynthConfig {
        crate::cmd::synth::load_config(None, None).unwrap()
    }

    fn write_meta(dir: &Path, generator: serde_json::Value) {
        std::fs::create_dir_all(dir).unwrap();
        let meta = serde_json::json!({ "dataset": "x", "generator": generator });
        std::fs::write(dir.join(METADATA_FILE), meta.to_string()).unwrap();
    }

    fn ours(seed: u64) -> serde_json::Value {
        serde_json::json!({
            "name": "poserefer synth",
            "version": GENERATOR_VERSION,
            "seed": seed,
            "config": serde_json::to_value(cfg()).unwrap(),
        })
    }

    #[test]
    fn a_missing_or_empty_directory_is_generated() {
        let tmp = tempfile::tempdir().unwrap();
        assert_eq!(
            standin_state(&tmp.path().join("no"), 0, &cfg()).unwrap(),
            Standin::Missing
        );
        assert_eq!(
            standin_state(tmp.path(), 0, &cfg()).unwrap(),
            Standin::Missing
        );
    }

    #[test]
    fn the_stand_in_is_reused_only_when_version_seed_and_config_match() {
        let tmp = tempfile::tempdir().unwrap();
        write_meta(tmp.path(), ours(0));
        assert_eq!(
            standin_state(tmp.path(), 0, &cfg()).unwrap(),
            Standin::Matches
        );
        let Standin::Stale(why) = standin_state(tmp.path(), 1, &cfg()).unwrap() else {
            panic!("another seed was reused");
        };
        assert!(why.contains("seed 0") && why.contains('1'), "{why}");
        let mut old = ours(0);
        old["version"] = "0+abc".into();
        write_meta(tmp.path(), old);
        let Standin::Stale(why) = standin_state(tmp.path(), 0, &cfg()).unwrap() else {
            panic!("another generator version was reused");
        };
        assert!(why.contains("0+abc"), "{why}");
        let mut other = ours(0);
        other["config"]["records"] = 7.into();
        write_meta(tmp.path(), other);
        assert!(matches!(
            standin_state(tmp.path(), 0, &cfg()).unwrap(),
            Standin::Stale(_)
        ));
    }

    #[test]
    fn data_the_generator_did_not_write_is_refused_with_what_to_do() {
        let tmp = tempfile::tempdir().unwrap();
        write_meta(tmp.path(), serde_json::Value::Null);
        let e = standin_state(tmp.path(), 0, &cfg())
            .unwrap_err()
            .to_string();
        assert!(e.contains("did not write") && e.contains("--data"), "{e}");
        let other = tempfile::tempdir().unwrap();
        std::fs::write(other.path().join("notes.txt"), "mine").unwrap();
        let e = standin_state(other.path(), 0, &cfg())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not empty") && e.contains("--data"), "{e}");
    }

    fn manifest(want: &WantedBundle) -> Manifest {
        use poserefer_method::model::bundle::{ConfigEntry, DataInfo};
        Manifest {
            format: poserefer_method::model::bundle::FORMAT.into(),
            bundle_id: "b".into(),
            seed: want.seed,
            training: want.training.clone(),
            data: DataInfo {
                dataset: "d".into(),
                root: "r".into(),
                hash: want.data_hash.clone(),
                rooms: Vec::new(),
            },
            minilm_sha256: want.minilm_sha256.clone(),
            code_version: poserefer_method::CODE_VERSION.into(),
            categories: Vec::new(),
            configs: want
                .configs
                .iter()
                .map(|c| {
                    (
                        c.name.clone(),
                        ConfigEntry {
                            config: c.clone(),
                            models: Vec::new(),
                        },
                    )
                })
                .collect(),
        }
    }

    #[test]
    fn a_bundle_is_reused_only_when_data_recipe_configs_and_code_match() {
        let want = WantedBundle {
            data_hash: "h".into(),
            training: training_config(None).unwrap(),
            configs: vec![ModelConfig::shipped("PT_minilm").unwrap().unwrap()],
            seed: 0,
            minilm_sha256: "m".into(),
        };
        let good = manifest(&want);
        assert_eq!(bundle_mismatch(&good, &want), None);
        let mut m = good.clone();
        m.code_version = "0.1.0+old".into();
        assert!(bundle_mismatch(&m, &want).unwrap().contains("0.1.0+old"));
        let mut m = good.clone();
        m.data.hash = "other".into();
        assert!(bundle_mismatch(&m, &want).unwrap().contains("other data"));
        let mut m = good.clone();
        m.training.epochs = 1;
        assert!(bundle_mismatch(&m, &want).unwrap().contains("1 epochs"));
        let mut m = good.clone();
        m.configs.clear();
        assert!(bundle_mismatch(&m, &want).unwrap().contains("PT_minilm"));
        let mut m = good;
        m.seed = 3;
        assert!(bundle_mismatch(&m, &want).unwrap().contains("seed 3"));
    }
}
