//! `poserefer bench --observers`: what the recorder and the live view cost the pipeline.
//!
//! Four variants, run in turn, in rounds whose order alternates (so a drift of the shared
//! machine falls on every variant alike), each compared with the plain pipeline of its round:
//! - `none`: the pipeline as launched;
//! - `live`: the recorder serving the live view only, with a viewer attached that subscribes
//!   to every channel and reads all it is sent ([`Viewer`]);
//! - `recorder`: the recorder writing the MCAP file;
//! - `recorder+live`: both, the viewer attached.
//!
//! Two figures per variant: the decision latency in real time (one recording at `--speed 1`,
//! after the last frame each reference needs, measured by `poserefer observe` as the
//! pipeline section does), and the throughput at `--speed 0` (wall time for the first
//! `recordings` recordings, where a recorder that falls behind holds the replays back).

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use poserefer_recorder::viewer::Viewer;
use serde_json::{Value, json};

use poserefer_launcher::Program;
use poserefer_launcher::inputs::count_lines;

use crate::pipeline::Launched;
use crate::sections::Args;

/// The variants, by name, with whether they record a file and serve the live view.
const VARIANTS: [(&str, bool, bool); 4] = [
    ("none", false, false),
    ("live", false, true),
    ("recorder", true, false),
    ("recorder+live", true, true),
];

/// A variant's short tag in file and pipeline names (a pipeline's name has 32 characters).
fn short(name: &str) -> &'static str {
    match name {
        "live" => "live",
        "recorder" => "rec",
        "recorder+live" => "rec-live",
        _ => "none",
    }
}

/// A viewer reading the live view in a thread of its own until stopped; how many messages it
/// got.
struct Watching {
    stop: Arc<AtomicBool>,
    got: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
}

impl Watching {
    fn start(addr: &str) -> Self {
        let (stop, got) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicU64::new(0)),
        );
        let (s, g, url) = (stop.clone(), got.clone(), format!("ws://{addr}"));
        let thread = std::thread::spawn(move || -> anyhow::Result<()> {
            // Tried again each second until stopped (a launch that failed never serves).
            let start = Instant::now();
            let mut v = loop {
                match Viewer::connect(&url, Duration::from_secs(1)) {
                    Ok(v) => break v,
                    Err(_) if s.load(Ordering::Relaxed) => return Ok(()),
                    Err(e) if start.elapsed() > Duration::from_secs(120) => return Err(e.into()),
                    Err(_) => {}
                }
            };
            while !s.load(Ordering::Relaxed) {
                match v.next(Duration::from_millis(100)) {
                    Ok(Some(_)) => {
                        g.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(None) => {}
                    Err(_) => break,
                }
            }
            Ok(())
        });
        Self {
            stop,
            got,
            thread: Some(thread),
        }
    }

    fn finish(mut self) -> anyhow::Result<u64> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            match t.join() {
                Ok(r) => r.context("the benchmark's viewer")?,
                Err(_) => bail!("the benchmark's viewer panicked"),
            }
        }
        Ok(self.got.load(Ordering::Relaxed))
    }
}

/// The launch flags of a variant (files under `dir`, named by `tag`).
fn flags(
    record: bool,
    live: bool,
    dir: &Path,
    tag: &str,
) -> anyhow::Result<(Vec<String>, Option<String>)> {
    let mut v = Vec::new();
    if record {
        let file = dir.join(format!("{tag}.mcap"));
        // A file of an earlier bench would make the recorder start `NAME.1.mcap` beside it.
        let _ = std::fs::remove_file(&file);
        v.extend(["--record".to_string(), file.display().to_string()]);
    }
    let addr = if live {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .context("finding a free port for the live view")?
            .port();
        let addr = format!("127.0.0.1:{port}");
        v.extend([
            "--live".to_string(),
            addr.clone(),
            // The run starts once the viewer watches (the recorder waits for it).
            "--set".to_string(),
            "recorder.wait_for_viewer_s=120".to_string(),
        ]);
        Some(addr)
    } else {
        None
    };
    Ok((v, addr))
}

/// `recordings` recordings at `--speed 0`: wall time, start-up included.
fn throughput(
    a: &Args,
    program: &Program,
    dir: &Path,
    tag: &str,
    record: bool,
    live: bool,
    recordings: usize,
) -> anyhow::Result<Value> {
    let (mut extra, addr) = flags(record, live, dir, tag)?;
    extra.extend([
        "--until-done".into(),
        "--set".into(),
        format!("pose-replay.recordings={recordings}"),
        "--set".into(),
        format!("speech-replay.recordings={recordings}"),
    ]);
    let out = dir.join(format!("{tag}.jsonl"));
    let _ = std::fs::remove_file(&out);
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    let started = Instant::now();
    let mut l = Launched::start(
        a,
        program,
        &a.inputs.launch,
        "0",
        &out,
        &extra,
        &dir.join(tag),
    )?;
    let viewer = addr.as_deref().map(Watching::start);
    let status = l.wait_sampling(Duration::from_secs(900), Duration::from_secs(1), || {})?;
    let wall_s = started.elapsed().as_secs_f64();
    let seen = viewer.map(Watching::finish).transpose()?;
    if !status.success() {
        bail!(
            "{tag}: the pipeline failed ({status}); see {}",
            l.log.display()
        );
    }
    let decisions = count_lines(&out)?;
    let file_bytes = record
        .then(|| {
            std::fs::metadata(dir.join(format!("{tag}.mcap")))
                .map(|m| m.len())
                .ok()
        })
        .flatten();
    eprintln!("observers {tag}: {decisions} decisions in {wall_s:.2} s at --speed 0");
    Ok(json!({
        "wall_s": wall_s,
        "decisions": decisions,
        "viewer_messages": seen,
        "file_bytes": file_bytes,
    }))
}

/// The observers section of `bench.json`.
pub fn measure(a: &Args, program: &Program) -> anyhow::Result<Value> {
    let quick = a.transport.quick;
    let dir = a.transport.out.join("observers");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let rounds = if quick { 1 } else { 2 };
    let recordings = if quick { 2 } else { 12 };
    let window = if quick {
        Duration::from_secs(15)
    } else {
        Duration::from_secs(120)
    };
    let mut runs = Vec::new();
    for round in 0..rounds {
        let order: Vec<_> = if round % 2 == 0 {
            VARIANTS.to_vec()
        } else {
            VARIANTS.iter().rev().copied().collect()
        };
        for (name, record, live) in order {
            let tag = format!("r{round}-{}", short(name));
            let fast = throughput(
                a,
                program,
                &dir,
                &format!("{tag}-s0"),
                record,
                live,
                recordings,
            )?;
            let (extra, addr) = flags(record, live, &dir, &format!("{tag}-s1"))?;
            let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
            let viewer = addr.as_deref().map(Watching::start);
            let slow = crate::pipeline::realtime(
                a,
                program,
                &dir,
                &format!("{tag}-s1"),
                &a.inputs.launch,
                None,
                window,
                &extra,
            )?;
            let seen = viewer.map(Watching::finish).transpose()?;
            runs.push(json!({
                "round": round,
                "variant": name,
                "speed0": fast,
                "speed1": slow,
                "speed1_viewer_messages": seen,
            }));
        }
    }
    // Each variant against the plain pipeline of its own round.
    let mut summary = serde_json::Map::new();
    for (name, _, _) in VARIANTS {
        let mut p50 = Vec::new();
        let mut p99 = Vec::new();
        let mut wall = Vec::new();
        for r in runs.iter().filter(|r| r["variant"] == name) {
            let Some(base) = runs
                .iter()
                .find(|b| b["variant"] == "none" && b["round"] == r["round"])
            else {
                continue;
            };
            let ratio = |x: &Value, y: &Value| match (x.as_f64(), y.as_f64()) {
                (Some(x), Some(y)) if y > 0.0 => Some(x / y),
                _ => None,
            };
            p50.extend(ratio(&r["speed1"]["p50_ms"], &base["speed1"]["p50_ms"]));
            p99.extend(ratio(&r["speed1"]["p99_ms"], &base["speed1"]["p99_ms"]));
            wall.extend(ratio(&r["speed0"]["wall_s"], &base["speed0"]["wall_s"]));
        }
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        summary.insert(
            name.into(),
            json!({
                "p50_ratio": mean(&p50),
                "p99_ratio": mean(&p99),
                "speed0_wall_ratio": mean(&wall),
            }),
        );
    }
    Ok(json!({
        "rounds": rounds,
        "recordings_at_speed0": recordings,
        "window_s": window.as_secs_f64(),
        "runs": runs,
        "against_none": summary,
        "what": "each variant's real-time decision latency (one recording at --speed 1, after the last frame each reference needs) and --speed 0 wall time, as ratios to the plain pipeline of the same round; rounds alternate the order",
    }))
}
