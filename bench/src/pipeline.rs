//! `poserefer bench --pipeline`: the whole pipeline as processes, twice: the stand-in at
//! `--speed 0` (how many times real time, decisions per second) and one recording in real
//! time (`--speed 1`, the decision latency after the last frame each reference needs,
//! measured from outside by `poserefer observe`), as launched and under a competing load.

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use poserefer_launcher::Program;
use poserefer_launcher::inputs::{LaunchGuard, count_lines};
use poserefer_launcher::pinning::Pinning;
use poserefer_method::dataset::Dataset;

use crate::sections::Args;

/// How long the real-time run watches decisions: one recording's references come every few
/// seconds, so the full run watches four minutes per run (the quick one, 15 s: two or three).
fn realtime_window(quick: bool) -> Duration {
    Duration::from_secs(if quick { 15 } else { 240 })
}

/// The pipeline section of `bench.json`.
pub fn measure(a: &Args, program: &Program) -> anyhow::Result<serde_json::Value> {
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
    let mut fast = Launched::start(
        a,
        program,
        &a.inputs.launch,
        "0",
        &out0,
        &["--until-done"],
        &dir.join("speed0"),
    )?;
    // Decisions over time, from the scorer's file as it grows (the throughput plot).
    let mut over_time: Vec<[f64; 2]> = Vec::new();
    let status = fast.wait_sampling(Duration::from_secs(900), THROUGHPUT_EVERY, || {
        let n = count_lines(&out0).unwrap_or(0);
        over_time.push([started.elapsed().as_secs_f64(), n as f64]);
    })?;
    let wall_s = started.elapsed().as_secs_f64();
    over_time.push([wall_s, count_lines(&out0).unwrap_or(0) as f64]);
    if !status.success() {
        let log = std::fs::read_to_string(&fast.log).unwrap_or_default();
        let tail: Vec<&str> = log.lines().rev().take(5).collect();
        bail!(
            "the pipeline at --speed 0 failed ({status}); the end of its log ({}):\n{}",
            fast.log.display(),
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    let decisions = count_lines(&out0)?;
    let stages = stage_summaries(&fast.stdout)?;
    eprintln!(
        "pipeline --speed 0: {decisions} decisions in {wall_s:.1} s ({:.0}x real time, {:.0} decisions/s)",
        recorded_s / wall_s,
        decisions as f64 / wall_s
    );

    // At --speed 1: one recording in real time, watched from outside for a window: as
    // launched, then with a competing busy loop on one CPU and the stages placed on another,
    // and (the full run) with the load and the stages not placed, for what placement buys.
    let window = realtime_window(a.transport.quick);
    let live = realtime(
        a,
        program,
        &dir,
        "speed1",
        &a.inputs.launch,
        None,
        window,
        &[],
    )?;
    let mut loaded = serde_json::Map::new();
    match load_placement()? {
        Some((load_cpu, stage_cpu)) => {
            let placed = placed_launch_file(&a.inputs.launch, stage_cpu, &dir)?;
            let run = realtime(
                a,
                program,
                &dir,
                "speed1-load-placed",
                &placed,
                Some(Load {
                    cpu: load_cpu,
                    observe_cpu: Some(stage_cpu),
                }),
                window,
                &[],
            )?;
            loaded.insert("placed".into(), run);
            if !a.transport.quick {
                let run = realtime(
                    a,
                    program,
                    &dir,
                    "speed1-load-unplaced",
                    &a.inputs.launch,
                    Some(Load {
                        cpu: load_cpu,
                        observe_cpu: None,
                    }),
                    window,
                    &[],
                )?;
                loaded.insert("unplaced".into(), run);
            }
        }
        None => {
            eprintln!("pipeline under load: NOT MEASURED: this host gives fewer than 2 CPUs");
            loaded.insert(
                "not_measured".into(),
                "this host gives fewer than 2 CPUs: no CPU to place the stages away from the load"
                    .into(),
            );
        }
    }
    Ok(serde_json::json!({
        "data": a.inputs.data.display().to_string(),
        "config": a.inputs.config,
        // What the launches inherited (a bench that ran them pinned would show one CPU).
        "cpus": Pinning::usable_cpus()?,
        "speed0": {
            "recordings": data.recordings.len(),
            "recorded_s": recorded_s,
            "wall_s": wall_s,
            "decisions": decisions,
            "times_real_time": recorded_s / wall_s,
            "decisions_per_s": decisions as f64 / wall_s,
            "what": "the whole dataset at --speed 0 until every reference has its decision; wall time from the launch to its exit, start-up included",
            "stages": stages,
            "decisions_over_time": over_time,
        },
        "speed1": live,
        "speed1_under_load": loaded,
        "targets_ms": {"p99_quiet": 5.0, "p99_under_load": 20.0},
    }))
}

/// How often the `--speed 0` run's decisions are counted (the throughput plot's points).
const THROUGHPUT_EVERY: Duration = Duration::from_millis(100);

/// A competing load: a busy loop pinned to `cpu` for the whole run, with `poserefer observe`
/// pinned to `observe_cpu` (beside the stages it watches; none: anywhere).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Load {
    cpu: usize,
    observe_cpu: Option<usize>,
}

/// The CPU of the competing load and the one the stages are placed on: the first and the last
/// this process may use (`None` with fewer than two).
fn load_placement() -> anyhow::Result<Option<(usize, usize)>> {
    let cpus = Pinning::usable_cpus()?;
    Ok(match (cpus.first(), cpus.last()) {
        (Some(&first), Some(&last)) if first != last => Some((first, last)),
        _ => None,
    })
}

/// `launch` with every stage placed on `cpu` (`cpus = [cpu]`), written beside the run's logs.
fn placed_launch_file(launch: &Path, cpu: usize, dir: &Path) -> anyhow::Result<PathBuf> {
    let text =
        std::fs::read_to_string(launch).with_context(|| format!("reading {}", launch.display()))?;
    let mut file: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}: not TOML", launch.display()))?;
    let stages = file
        .get_mut("stages")
        .and_then(toml::Value::as_array_mut)
        .with_context(|| format!("{}: no [[stages]]", launch.display()))?;
    for st in stages.iter_mut() {
        if let Some(t) = st.as_table_mut() {
            t.insert(
                "cpus".into(),
                toml::Value::Array(vec![toml::Value::Integer(cpu as i64)]),
            );
        }
    }
    let path = dir.join(format!("placed-on-cpu{cpu}.toml"));
    let out = toml::to_string(&file).context("writing the placed launch file")?;
    std::fs::write(
        &path,
        format!(
            "# {} with every stage on CPU {cpu} (poserefer bench)\n{out}",
            launch.display()
        ),
    )
    .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// One recording in real time through `launch`, watched by `poserefer observe` for `window`,
/// under `load` if given, with `extra` launch flags: its decision latency after the last frame
/// each reference needs.
#[allow(clippy::too_many_arguments)]
pub(crate) fn realtime(
    a: &Args,
    program: &Program,
    dir: &Path,
    name: &str,
    launch: &Path,
    load: Option<Load>,
    window: Duration,
    extra: &[&str],
) -> anyhow::Result<serde_json::Value> {
    let out = dir.join(format!("{name}.jsonl"));
    let _ = std::fs::remove_file(&out);
    let mut sets = vec![
        "--set",
        "pose-replay.recordings=1",
        "--set",
        "speech-replay.recordings=1",
    ];
    sets.extend_from_slice(extra);
    let busy = match load {
        Some(l) => Some(BusyLoop::start(l.cpu)?),
        None => None,
    };
    let mut live = Launched::start(a, program, launch, "1", &out, &sets, &dir.join(name))?;
    let observed = dir.join(format!("{name}.observe.json"));
    let _ = std::fs::remove_file(&observed);
    let mut cmd = program.subcommand("observe");
    cmd.args(["--pipeline", &live.pipeline])
        .arg("--duration")
        .arg(window.as_secs_f64().to_string())
        .arg("--out")
        .arg(&observed)
        .stdout(Stdio::null());
    if let Some(cpu) = load.and_then(|l| l.observe_cpu) {
        Pinning::new("poserefer observe", &[cpu], None)?.apply_to(&mut cmd);
    }
    let mut observe = cmd.spawn().context("starting poserefer observe")?;
    let watched = wait_child(&mut observe, window + Duration::from_secs(60))?;
    live.stop();
    drop(busy);
    if !watched.success() {
        bail!("poserefer observe failed ({watched})");
    }
    let latency: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&observed)
            .with_context(|| format!("reading {}", observed.display()))?,
    )
    .with_context(|| format!("{}: not JSON", observed.display()))?;
    let ms = &latency["after_last_needed_frame_ms"];
    let placement = match load {
        None => "as launched, no competing load".to_string(),
        Some(l) => format!(
            "a busy loop on CPU {}; {}",
            l.cpu,
            match l.observe_cpu {
                Some(c) => format!("every stage and observe placed on CPU {c}"),
                None => "the stages not placed".to_string(),
            }
        ),
    };
    eprintln!(
        "pipeline --speed 1 ({placement}): {} decisions in {} s, after the last frame needed p50 {} ms, p99 {} ms, max {} ms",
        latency["decisions"],
        window.as_secs(),
        ms["p50"],
        ms["p99"],
        ms["max"]
    );
    Ok(serde_json::json!({
        "recordings": 1,
        "window_s": window.as_secs_f64(),
        "decisions": latency["decisions"],
        "unmatched": latency["unmatched"],
        "p50_ms": ms["p50"],
        "p99_ms": ms["p99"],
        "max_ms": ms["max"],
        "placement": placement,
        "launch": launch.display().to_string(),
        "what": "the first recording in real time; each decision's arrival minus the arrival of the last frame its windows need, both seen by poserefer observe",
    }))
}

/// A process spinning on one CPU (`sh -c 'while :; do :; done'`), like `stress --cpu 1`:
/// killed and reaped when dropped.
struct BusyLoop(Child);

impl BusyLoop {
    fn start(cpu: usize) -> anyhow::Result<Self> {
        let mut cmd = std::process::Command::new("sh");
        cmd.args(["-c", "while :; do :; done"])
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        Pinning::new("the competing load", &[cpu], None)?.apply_to(&mut cmd);
        Ok(Self(
            cmd.spawn().context("starting the competing busy loop")?,
        ))
    }
}

impl Drop for BusyLoop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Each stage's own figures from its exit summary (`Metrics::summary`, one JSON line on the
/// launcher's stdout, which the stages share): its work per item (p50, p99), items out per
/// second and the fraction of its wall time it was busy, which says where the time goes.
fn stage_summaries(stdout: &Path) -> anyhow::Result<serde_json::Value> {
    const KEEP: [&str; 7] = [
        "work_items",
        "latency_p50_us",
        "latency_p99_us",
        "latency_quantiles_us",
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
pub(crate) struct Launched {
    guard: LaunchGuard,
    pipeline: String,
    pub(crate) log: PathBuf,
    /// The launcher's stdout, where each stage prints its summary when it stops.
    stdout: PathBuf,
}

impl Launched {
    pub(crate) fn start(
        a: &Args,
        program: &Program,
        launch: &Path,
        speed: &str,
        decisions: &Path,
        extra: &[&str],
        logs: &Path,
    ) -> anyhow::Result<Self> {
        let pipeline = format!(
            "bench-{}-{}",
            std::process::id(),
            logs.file_name().and_then(|n| n.to_str()).unwrap_or("run")
        );
        let log = logs.with_extension("launch.log");
        let err =
            std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let stdout = logs.with_extension("stdout");
        let summaries = std::fs::File::create(&stdout)
            .with_context(|| format!("creating {}", stdout.display()))?;
        let child = a
            .inputs
            .launch_command(program, launch, &pipeline, speed, decisions, logs)
            .args(extra)
            .stdout(summaries)
            .stderr(err)
            .spawn()
            .context("starting poserefer launch")?;
        Ok(Self {
            guard: LaunchGuard::new(child, Duration::from_secs(30)),
            pipeline,
            log,
            stdout,
        })
    }

    /// Waits for the launcher's exit at most `limit`, calling `sample` every `every`.
    pub(crate) fn wait_sampling(
        &mut self,
        limit: Duration,
        every: Duration,
        mut sample: impl FnMut(),
    ) -> anyhow::Result<std::process::ExitStatus> {
        // Reaped either way (killed past the limit): never signalled again.
        let mut child = self
            .guard
            .take()
            .context("the launcher was already stopped")?;
        let deadline = Instant::now() + limit;
        let mut next = Instant::now();
        loop {
            if let Some(st) = child.try_wait().context("waiting for the launcher")? {
                return Ok(st);
            }
            let now = Instant::now();
            if now >= deadline {
                let _ = child.kill();
                let _ = child.wait();
                bail!("the launcher ran past {} s and was killed", limit.as_secs());
            }
            if now >= next {
                sample();
                next += every;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGTERM (the launcher stops its stages), then SIGKILL after 30 s; reaped.
    fn stop(&mut self) {
        self.guard.stop();
    }
}

/// Waits for `child` at most `limit`; past it, kills and reaps it and says so.
pub(crate) fn wait_child(
    child: &mut Child,
    limit: Duration,
) -> anyhow::Result<std::process::ExitStatus> {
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
