//! `poserefer bench`: the transports and paced hops (`poserefer_bench::transport`), then the
//! whole pipeline as processes, twice: the stand-in at `--speed 0` (how many times real time,
//! decisions per second) and one recording in real time (`--speed 1`, the decision latency
//! after the last frame each reference needs, measured from outside by `poserefer observe`).
//! Writes `bench.json` and its report `bench.md`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use poserefer_method::dataset::Dataset;

mod stages;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub transport: poserefer_bench::transport::Args,
    /// Measure only the pipeline section (the transports and paced hops are skipped).
    #[arg(long)]
    pub pipeline: bool,
    /// Measure only each stage alone, on recorded inputs (with `--pipeline`: both sections).
    #[arg(long)]
    pub stages: bool,
    #[command(flatten)]
    pub inputs: super::common::PipelineInputs,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if let Some(path) = &a.transport.markdown_of {
        poserefer_bench::transport::print_markdown_of(path)?;
        return Ok(ExitCode::SUCCESS);
    }
    let everything = !a.pipeline && !a.stages;
    let mut doc = if everything {
        poserefer_bench::transport::measure_transport(&a.transport)?
    } else {
        serde_json::json!({})
    };
    if everything || a.stages {
        let alone = stages::measure(&a.inputs, a.transport.quick).context("the stages section")?;
        doc["stages"] = alone["stages"].clone();
        doc["stages_inputs"] = serde_json::json!({
            "data": alone["data"],
            "recordings": alone["recordings"],
            "references": alone["references"],
        });
    }
    if everything || a.pipeline {
        doc["pipeline"] = pipeline(&a).context("the pipeline section")?;
    }
    poserefer_bench::transport::write(&a.transport.out, &doc)?;
    Ok(ExitCode::SUCCESS)
}

/// How long the real-time run watches decisions: one recording's references come every few
/// seconds, so the full run watches five minutes.
fn realtime_window(quick: bool) -> Duration {
    Duration::from_secs(if quick { 20 } else { 300 })
}

fn pipeline(a: &Args) -> anyhow::Result<serde_json::Value> {
    let data = Dataset::load(&a.inputs.data).with_context(|| {
        format!(
            "reading {} (the pipeline section replays the data `poserefer run` makes)",
            a.inputs.data.display()
        )
    })?;
    let recorded_s: f64 = data
        .recordings
        .iter()
        .filter_map(|r| r.motion.as_ref())
        .map(|m| m.duration())
        .sum();
    let dir = a.transport.out.join("pipeline");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;

    // At --speed 0: the whole dataset, until every reference has its decision.
    let out0 = dir.join("speed0.jsonl");
    let _ = std::fs::remove_file(&out0);
    let started = Instant::now();
    let mut fast = Launched::start(a, "0", &out0, &["--until-done"], &dir.join("speed0"))?;
    let status = fast.wait(Duration::from_secs(900))?;
    let wall_s = started.elapsed().as_secs_f64();
    if !status.success() {
        let log = std::fs::read_to_string(&fast.log).unwrap_or_default();
        let tail: Vec<&str> = log.lines().rev().take(5).collect();
        bail!(
            "the pipeline at --speed 0 failed ({status}); the end of its log ({}):\n{}",
            fast.log.display(),
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    let decisions = super::run::count_lines(&out0)?;
    let stages = stage_summaries(&fast.stdout)?;
    eprintln!(
        "pipeline --speed 0: {decisions} decisions in {wall_s:.1} s ({:.0}x real time, {:.0} decisions/s)",
        recorded_s / wall_s,
        decisions as f64 / wall_s
    );

    // At --speed 1: one recording in real time, watched from outside for a window.
    let window = realtime_window(a.transport.quick);
    let out1 = dir.join("speed1.jsonl");
    let _ = std::fs::remove_file(&out1);
    let sets = [
        "--set",
        "pose-replay.recordings=1",
        "--set",
        "speech-replay.recordings=1",
    ];
    let mut live = Launched::start(a, "1", &out1, &sets, &dir.join("speed1"))?;
    let observed = dir.join("observe.json");
    let _ = std::fs::remove_file(&observed);
    let exe = std::env::current_exe().context("finding the poserefer binary")?;
    let mut observe = Command::new(&exe)
        .arg("observe")
        .args(["--pipeline", &live.pipeline])
        .arg("--duration")
        .arg(window.as_secs_f64().to_string())
        .arg("--out")
        .arg(&observed)
        .stdout(Stdio::null())
        .spawn()
        .context("starting poserefer observe")?;
    let watched = wait_child(&mut observe, window + Duration::from_secs(60))?;
    live.stop();
    if !watched.success() {
        bail!("poserefer observe failed ({watched})");
    }
    let latency: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&observed)
            .with_context(|| format!("reading {}", observed.display()))?,
    )
    .with_context(|| format!("{}: not JSON", observed.display()))?;
    let ms = &latency["after_last_needed_frame_ms"];
    eprintln!(
        "pipeline --speed 1: {} decisions in {} s, after the last frame needed p50 {} ms, p99 {} ms, max {} ms",
        latency["decisions"],
        window.as_secs(),
        ms["p50"],
        ms["p99"],
        ms["max"]
    );
    Ok(serde_json::json!({
        "data": a.inputs.data.display().to_string(),
        "config": a.inputs.config,
        "speed0": {
            "recordings": data.recordings.len(),
            "recorded_s": recorded_s,
            "wall_s": wall_s,
            "decisions": decisions,
            "times_real_time": recorded_s / wall_s,
            "decisions_per_s": decisions as f64 / wall_s,
            "what": "the whole dataset at --speed 0 until every reference has its decision; wall time from the launch to its exit, start-up included",
            "stages": stages,
        },
        "speed1": {
            "recordings": 1,
            "window_s": window.as_secs_f64(),
            "decisions": latency["decisions"],
            "unmatched": latency["unmatched"],
            "p50_ms": ms["p50"],
            "p99_ms": ms["p99"],
            "max_ms": ms["max"],
            "what": "the first recording in real time; each decision's arrival minus the arrival of the last frame its windows need, both seen by poserefer observe",
        },
    }))
}

/// Each stage's own figures from its exit summary (`Metrics::summary`, one JSON line on the
/// launcher's stdout, which the stages share): its work per item (p50, p99), items out per
/// second and the fraction of its wall time it was busy, which says where the time goes.
fn stage_summaries(stdout: &Path) -> anyhow::Result<serde_json::Value> {
    const KEEP: [&str; 6] = [
        "work_items",
        "latency_p50_us",
        "latency_p99_us",
        "out_per_s",
        "busy_fraction",
        "wall_s",
    ];
    let text =
        std::fs::read_to_string(stdout).with_context(|| format!("reading {}", stdout.display()))?;
    let mut out = serde_json::Map::new();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        let Some(stage) = v.get("stage").and_then(|s| s.as_str()) else {
            continue;
        };
        if v.get("busy_fraction").is_none() {
            continue;
        }
        let kept: serde_json::Map<String, serde_json::Value> = KEEP
            .iter()
            .filter_map(|k| v.get(*k).map(|x| (k.to_string(), x.clone())))
            .collect();
        out.insert(stage.to_string(), kept.into());
    }
    Ok(out.into())
}

/// A launcher running the pipeline, stopped and reaped when dropped.
struct Launched {
    child: Option<Child>,
    pipeline: String,
    log: PathBuf,
    /// The launcher's stdout, where each stage prints its summary when it stops.
    stdout: PathBuf,
}

impl Launched {
    fn start(
        a: &Args,
        speed: &str,
        decisions: &Path,
        extra: &[&str],
        logs: &Path,
    ) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("finding the poserefer binary")?;
        let pipeline = format!("bench-{}-s{speed}", std::process::id());
        let log = logs.with_extension("launch.log");
        let err =
            std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let stdout = logs.with_extension("stdout");
        let summaries = std::fs::File::create(&stdout)
            .with_context(|| format!("creating {}", stdout.display()))?;
        let child = Command::new(exe)
            .arg("launch")
            .arg(&a.inputs.launch)
            .args([
                "--pipeline",
                &pipeline,
                "--speed",
                speed,
                "--config",
                &a.inputs.config,
            ])
            .arg("--data")
            .arg(&a.inputs.data)
            .arg("--bundle")
            .arg(&a.inputs.bundle)
            .arg("--decisions-out")
            .arg(decisions)
            .arg("--log-dir")
            .arg(logs)
            .args(extra)
            .stdout(summaries)
            .stderr(err)
            .spawn()
            .context("starting poserefer launch")?;
        Ok(Self {
            child: Some(child),
            pipeline,
            log,
            stdout,
        })
    }

    fn wait(&mut self, limit: Duration) -> anyhow::Result<std::process::ExitStatus> {
        // Reaped either way (`wait_child` kills it past the limit): never signalled again.
        let mut child = self
            .child
            .take()
            .context("the launcher was already stopped")?;
        wait_child(&mut child, limit)
    }

    /// SIGTERM (the launcher stops its stages), then SIGKILL after 30 s; reaped.
    fn stop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        let pid = nix::unistd::Pid::from_raw(child.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
        if wait_child(&mut child, Duration::from_secs(30)).is_err() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Drop for Launched {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Waits for `child` at most `limit`; past it, kills and reaps it and says so.
fn wait_child(child: &mut Child, limit: Duration) -> anyhow::Result<std::process::ExitStatus> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(st) = child.try_wait().context("waiting for a child")? {
            return Ok(st);
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            bail!("a child ran past {} s and was killed", limit.as_secs());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
