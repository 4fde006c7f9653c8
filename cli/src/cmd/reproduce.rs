//! `poserefer reproduce`: train and evaluate every configuration over seeds and write the
//! paper's tables, the oracle, the t-tests and the plots.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use poserefer_method::model::config::SHIPPED_CONFIGS;
use poserefer_method::model::eval::zero_shot_of;
use poserefer_method::model::findings;
use poserefer_method::model::runner::{
    TrainRequest, evaluate, in_pool, train_bundle, train_bundles,
};
use poserefer_method::model::tables::{self, SeedScores};
use poserefer_method::model::{Mode, ModelConfig, ModelKind, TrainingConfig};
use serde_json::json;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The dataset (the stand-in is generated there if missing).
    #[arg(long, default_value = "data/standin")]
    pub data: PathBuf,
    /// Number of seeds (the paper: 3).
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Epochs (the paper: 50).
    #[arg(long)]
    pub epochs: Option<usize>,
    #[arg(long, default_value = "runs/reproduce")]
    pub out: PathBuf,
    /// Configurations to run (default: all shipped ones).
    #[arg(long = "config", num_args = 1..)]
    pub configs: Vec<String>,
    #[arg(long)]
    pub model_dir: Option<PathBuf>,
    /// Make the Markdown (tables, findings) again from the JSON files a run wrote in this
    /// directory, and nothing else.
    #[arg(long, value_name = "DIR")]
    pub markdown_of: Option<PathBuf>,
    /// The realism check: these published MM-Conv evaluation records (the repository's
    /// `method/tests/fixtures/mmconv_eval_sample_209.json`) scored text only by the zero-shot
    /// baselines and by T_minilm and T_anchored trained on every room of the data (one model
    /// per seed, besides the folds): writes realism.json/.md. Nothing is fitted to them.
    #[arg(long, value_name = "RECORDS.json")]
    pub realism: Option<PathBuf>,
    /// Instead of the tables: top-1 of P and PT_minilm with Gaussian noise of 0, 2, 5 and 10 cm
    /// added to every joint (estimated rather than captured pose). Writes noise_sweep.json/.md.
    #[arg(long)]
    pub noise_sweep: bool,
}

/// The noise levels of the sweep, metres.
const NOISE_LEVELS_M: [f32; 4] = [0.0, 0.02, 0.05, 0.10];

/// Reads a JSON file a run wrote.
fn read_json(dir: &std::path::Path, name: &str) -> anyhow::Result<serde_json::Value> {
    let p = dir.join(name);
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not the JSON a run writes", p.display()))
}

/// Writes the Markdown of a run's tables and findings from its JSON files in `dir`.
pub fn write_markdown(dir: &std::path::Path) -> anyhow::Result<()> {
    let t1 = read_json(dir, "table1.json")?;
    let t2 = read_json(dir, "table2.json")?;
    let t3 = read_json(dir, "table3.json")?;
    let oracle = read_json(dir, "oracle.json")?;
    let tt = read_json(dir, "ttests.json")?;
    let f = findings::findings(&t1, &t2, &t3, &oracle, &tt);
    let write = |name: &str, text: String| -> anyhow::Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
    };
    write("findings.json", serde_json::to_string_pretty(&f)? + "\n")?;
    write("findings.md", findings::findings_md(&f))?;
    write("table1.md", tables::table1_md(&t1))?;
    write("table2.md", tables::grouped_md(&t2, "tiers"))?;
    write("table3.md", tables::grouped_md(&t3, "types"))?;
    write("oracle.md", oracle_md(&oracle, &tt))?;
    write("recipe.md", recipe_md(&t1))?;
    if dir.join("ties.json").exists() {
        write("ties.md", tables::ties_md(&read_json(dir, "ties.json")?))?;
    }
    if dir.join("realism.json").exists() {
        let r = read_json(dir, "realism.json")?;
        write("realism.md", super::realism::realism_md(&r))?;
    }
    Ok(())
}

/// What made the tables, from `table1.json`'s recipe: the sentence above them.
fn recipe_md(t1: &serde_json::Value) -> String {
    let r = &t1["recipe"];
    let text = |v: &serde_json::Value| v.as_str().unwrap_or("–").to_string();
    let wall = r["wall_s"].as_f64().unwrap_or(f64::NAN);
    format!(
        "{} seeds x {} epochs on dataset `{}` ({}, {} references; generator {}), code {}, \
         all-MiniLM-L6-v2 sha256 {}: `{}`, {:.1} min by the clock on {} threads{}.\n",
        r["seeds"],
        r["epochs"],
        t1["dataset"]["name"].as_str().unwrap_or("–"),
        text(&r["dataset_hash"])
            .chars()
            .take(16)
            .collect::<String>(),
        t1["n_references"],
        text(&r["generator"]),
        text(&r["code_version"]),
        text(&r["minilm_sha256"])
            .chars()
            .take(16)
            .collect::<String>(),
        text(&r["command"]),
        wall / 60.0,
        r["threads"],
        match (r["cpu_s"].as_f64(), r["load_at_start"].as_f64()) {
            (Some(cpu), Some(load)) => format!(
                " ({:.0} s of CPU, {:.2} cores busy on average; load average {load:.2} at the start)",
                cpu,
                cpu / wall
            ),
            (Some(cpu), None) => format!(" ({cpu:.0} s of CPU)"),
            _ => String::new(),
        },
    )
}

/// The oracle and the t-tests, as the sentence under the tables.
fn oracle_md(oracle: &serde_json::Value, tt: &serde_json::Value) -> String {
    let o = &oracle["top1"];
    let mut s = format!(
        "Singleton oracle (P on pointing tiers T1, T2, T5; T_minilm on the others): {:.1} ± {:.1}.\nPaired t-tests over the {} seeds:\n\n",
        o["mean"].as_f64().unwrap_or(f64::NAN),
        o["std"].as_f64().unwrap_or(f64::NAN),
        oracle["per_seed"].as_array().map_or(0, Vec::len)
    );
    for t in tt["tests"].as_array().into_iter().flatten() {
        s += &format!(
            "- {} vs {}: t({:.0}) = {:.2}, p = {:.4}\n",
            t["a"].as_str().unwrap_or(""),
            t["b"].as_str().unwrap_or(""),
            t["df"].as_f64().unwrap_or(f64::NAN),
            t["t"].as_f64().unwrap_or(f64::NAN),
            t["p"].as_f64().unwrap_or(f64::NAN)
        );
    }
    s
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if let Some(dir) = &args.markdown_of {
        write_markdown(dir)?;
        eprintln!(
            "wrote the tables' and findings' Markdown in {} from its JSON",
            dir.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    // The whole command's wall time, loading and preparing the data included.
    let started = std::time::Instant::now();
    let load_at_start = load_average();
    if !args
        .data
        .join(poserefer_method::dataset::METADATA_FILE)
        .exists()
    {
        super::synth::run(super::synth::Args {
            out: args.data.clone(),
            seed: 0,
            config: None,
            objects: None,
        })?;
    }
    let configs: Vec<ModelConfig> = if args.configs.is_empty() {
        SHIPPED_CONFIGS
            .iter()
            .map(|(n, t)| ModelConfig::from_toml(n, t))
            .collect::<Result<_, _>>()?
    } else {
        args.configs
            .iter()
            .map(|c| super::train::read_config(c))
            .collect::<anyhow::Result<_>>()?
    };
    let mut tc = TrainingConfig::shipped()?;
    if let Some(e) = args.epochs {
        tc.epochs = e;
    }
    let n_seeds = args.seeds.unwrap_or(tc.seeds);
    let loaded = super::common::load(&args.data, args.model_dir.clone())?;
    let prep = &loaded.prep;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    if args.noise_sweep {
        return noise_sweep(&args, &loaded, &tc, n_seeds);
    }
    // Every seed's every (configuration, fold) job in one pool, longest first, then every
    // (seed, configuration) evaluated in one pool: both cores busy to the end.
    let realism_for: Vec<String> = if args.realism.is_some() {
        super::realism::CONFIGS
            .iter()
            .filter(|c| configs.iter().any(|x| x.name == **c))
            .map(|c| c.to_string())
            .collect()
    } else {
        Vec::new()
    };
    let dirs: Vec<PathBuf> = (0..n_seeds)
        .map(|seed| args.out.join(format!("bundles/seed-{seed}")))
        .collect();
    for d in &dirs {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let reqs: Vec<TrainRequest<'_>> = dirs
        .iter()
        .enumerate()
        .map(|(seed, dir)| TrainRequest {
            prep,
            configs: &configs,
            training: &tc,
            seed: seed as u64,
            all_rooms: false,
            all_rooms_for: &realism_for,
            data: loaded.info.clone(),
            minilm_sha256: &loaded.minilm_sha256,
            out: dir,
            progress: None,
        })
        .collect();
    let bar = super::common::bar(0, &format!("training {n_seeds} seeds"));
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let trained = std::time::Instant::now();
    let manifests = train_bundles(&reqs, Some(&progress))?;
    bar.finish_and_clear();
    let train_s = trained.elapsed().as_secs_f64();
    let evaluated = std::time::Instant::now();
    let work: Vec<(usize, &ModelConfig)> = (0..n_seeds)
        .flat_map(|s| configs.iter().map(move |c| (s, c)))
        .collect();
    let scored = in_pool(&work, |&(s, c)| {
        evaluate(&dirs[s], &manifests[s], prep, &c.name, mode_of(c), None)
    });
    let mut seeds: Vec<SeedScores> = (0..n_seeds as u64)
        .map(|seed| SeedScores {
            seed,
            by_config: BTreeMap::new(),
        })
        .collect();
    for ((s, c), r) in work.iter().zip(scored) {
        seeds[*s].by_config.insert(c.name.clone(), r?);
    }
    // The zero-shot baselines need no training: the same scores for every seed.
    for z in super::eval::ZERO_SHOTS {
        let zs = zero_shot_of(prep, z);
        for s in &mut seeds {
            s.by_config.insert(z.config_name().to_string(), zs.clone());
        }
    }
    let eval_s = evaluated.elapsed().as_secs_f64();
    let mut names: Vec<String> = configs.iter().map(|c| c.name.clone()).collect();
    let at = names
        .iter()
        .position(|n| n == "T_minilm")
        .map_or(names.len(), |i| i + 1);
    for (k, z) in super::eval::ZERO_SHOTS.iter().enumerate() {
        names.insert(at + k, z.config_name().to_string());
    }
    let realism_md = match &args.realism {
        Some(records) => {
            let md = super::realism::check(
                records,
                &super::realism::Bundles {
                    dirs: &dirs,
                    manifests: &manifests,
                    epochs: tc.epochs,
                    trained_on: &args.data,
                },
                args.model_dir.clone(),
                &args.out,
            )
            .context("the realism check on real records")?;
            Some(md)
        }
        None => None,
    };
    let dataset = json!({"name": loaded.info.dataset, "root": loaded.info.root, "hash": loaded.info.hash, "rooms": loaded.info.rooms,
                         "note": "numbers from this dataset; the default is the stand-in generated by `poserefer synth`, not MM-Conv"});
    let mut t1 = tables::table1(prep, &seeds, &names, tc.epochs, dataset);
    t1["recipe"] = json!({
        "command": std::iter::once("poserefer".to_string())
            .chain(std::env::args().skip(1))
            .collect::<Vec<_>>()
            .join(" "),
        "seeds": n_seeds,
        "epochs": tc.epochs,
        "dataset_hash": loaded.info.hash,
        "code_version": poserefer_method::CODE_VERSION,
        "generator": loaded.data.metadata.generator.as_ref().and_then(|g| g.get("version")).cloned(),
        "minilm_sha256": loaded.minilm_sha256,
        "wall_s": started.elapsed().as_secs_f64(),
        "train_s": train_s,
        "eval_s": eval_s,
        "threads": std::thread::available_parallelism().map_or(1, usize::from),
        "cpu_s": cpu_seconds(),
        "load_at_start": load_at_start,
        "zero_shot": format!("{} and {} are the zero-shot text baselines of the utterance and of the phrase (nothing trained), the same for every seed", super::eval::ZERO_SHOT, super::eval::ZERO_SHOT_PHRASE),
        "ties": "top-k with fair ties: a target tied with others counts at its expected value under uniform tie-breaking",
        "realism": args.realism.as_ref().map(|p| p.display().to_string()),
    });
    let t2 = tables::table2(prep, &seeds, &names);
    let t3 = tables::table3(prep, &seeds, &names);
    let oracle = tables::oracle(prep, &seeds);
    let ties = tables::ties(prep, &seeds, &names);
    let tt = tables::ttests(prep, &seeds);
    let write = |name: &str, text: String| -> anyhow::Result<()> {
        let p = args.out.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
    };
    write("table1.json", serde_json::to_string_pretty(&t1)? + "\n")?;
    write("table2.json", serde_json::to_string_pretty(&t2)? + "\n")?;
    write("table3.json", serde_json::to_string_pretty(&t3)? + "\n")?;
    write("oracle.json", serde_json::to_string_pretty(&oracle)? + "\n")?;
    write("ttests.json", serde_json::to_string_pretty(&tt)? + "\n")?;
    write("ties.json", serde_json::to_string_pretty(&ties)? + "\n")?;
    write_markdown(&args.out)?;
    poserefer_method::model::plots::write_all(&args.out, &t1, &t2, &t3)
        .context("writing the plots")?;
    eprintln!("{}", tables::table1_md(&t1));
    if let Some(md) = realism_md {
        eprintln!("{md}");
    }
    eprintln!(
        "wrote tables and plots to {} in {:.0} s",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// The mode a configuration is evaluated in for the tables.
fn mode_of(c: &ModelConfig) -> Mode {
    match c.kind {
        ModelKind::Pose => Mode::PoseOnly,
        ModelKind::Text => Mode::TextOnly,
        _ => Mode::Fused,
    }
}

/// The CPU time this process has used, user and system, in seconds.
fn cpu_seconds() -> Option<f64> {
    use nix::sys::resource::{UsageWho, getrusage};
    let u = getrusage(UsageWho::RUSAGE_SELF).ok()?;
    let s = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
    Some(s(u.user_time()) + s(u.system_time()))
}

/// The 1-minute load average (`/proc/loadavg`), for the recipe: at the start of the run, what
/// else the machine was doing.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Trains and evaluates one seed's bundle of `configs` on `prep`; returns each configuration's
/// held-out scores.
fn seed_scores(
    prep: &poserefer_method::model::Prepared,
    loaded: &super::common::Loaded,
    configs: &[ModelConfig],
    tc: &TrainingConfig,
    seed: u64,
    dir: &std::path::Path,
    label: &str,
) -> anyhow::Result<SeedScores> {
    std::fs::create_dir_all(dir)?;
    let bar = super::common::bar(0, label);
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let manifest = train_bundle(&TrainRequest {
        prep,
        configs,
        training: tc,
        seed,
        all_rooms: false,
        all_rooms_for: &[],
        data: loaded.info.clone(),
        minilm_sha256: &loaded.minilm_sha256,
        out: dir,
        progress: Some(&progress),
    })?;
    bar.finish_and_clear();
    let mut by_config = BTreeMap::new();
    for c in configs {
        by_config.insert(
            c.name.clone(),
            evaluate(dir, &manifest, prep, &c.name, mode_of(c), None)?,
        );
    }
    Ok(SeedScores { seed, by_config })
}

fn noise_sweep(
    args: &Args,
    loaded: &super::common::Loaded,
    tc: &TrainingConfig,
    n_seeds: usize,
) -> anyhow::Result<ExitCode> {
    let configs: Vec<ModelConfig> = ["P", "PT_minilm"]
        .iter()
        .map(|n| super::train::read_config(n))
        .collect::<anyhow::Result<_>>()?;
    let mut rows: BTreeMap<String, Vec<serde_json::Value>> = BTreeMap::new();
    let mut md =
        String::from("| joint noise (cm) | P top-1 (%) | PT_minilm top-1 (%) |\n|---|---|---|\n");
    for sd in NOISE_LEVELS_M {
        let prep = loaded
            .prep
            .with_joint_noise(&loaded.data, &loaded.filtered, sd, 0x6e6f_6973);
        let mut seeds = Vec::new();
        for seed in 0..n_seeds as u64 {
            let dir = args
                .out
                .join(format!("noise/{:.0}cm/seed-{seed}", sd * 100.0));
            seeds.push(seed_scores(
                &prep,
                loaded,
                &configs,
                tc,
                seed,
                &dir,
                &format!("{:.0} cm, seed {}", sd * 100.0, seed + 1),
            )?);
        }
        let names: Vec<String> = configs.iter().map(|c| c.name.clone()).collect();
        let t = tables::table1(&prep, &seeds, &names, tc.epochs, json!({}));
        let cell = |c: &str| {
            format!(
                "{:.1} ± {:.1}",
                t["rows"][c]["top1"]["mean"].as_f64().unwrap_or(f64::NAN),
                t["rows"][c]["top1"]["std"].as_f64().unwrap_or(f64::NAN)
            )
        };
        md += &format!(
            "| {:.0} | {} | {} |\n",
            sd * 100.0,
            cell("P"),
            cell("PT_minilm")
        );
        for c in &names {
            rows.entry(c.clone())
                .or_default()
                .push(t["rows"][c]["top1"].clone());
        }
    }
    let out = json!({"levels_cm": NOISE_LEVELS_M.iter().map(|s| s * 100.0).collect::<Vec<_>>(), "top1": rows, "seeds": n_seeds, "epochs": tc.epochs});
    std::fs::write(
        args.out.join("noise_sweep.json"),
        serde_json::to_string_pretty(&out)?,
    )?;
    std::fs::write(args.out.join("noise_sweep.md"), &md)?;
    eprintln!("{md}");
    Ok(ExitCode::SUCCESS)
}
