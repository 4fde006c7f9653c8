//! `poserefer bench --stages`: each stage alone, on recorded inputs, with no other stage
//! running.
//!
//! The work stages run, in this process, the very function each stage calls per item, on the
//! dataset's references as speech-replay sends them and its recordings as pose-replay does:
//! - affordance per reference: the features and every pose pathway it serves
//!   ([`poserefer_affordance::score_reference`]) and its message;
//! - text-encoder per utterance, from the embedding cache (what the stage does) and from MiniLM
//!   itself (a new utterance) ([`poserefer_text_encoder::score_cue`]);
//! - fusion per decision ([`poserefer_fusion::decider::Decider::decide`] and the message), fed
//!   the scores the two runs above produced.
//!
//! The replays run as their own processes at `--speed 0` with nobody reading and report their
//! own figures (their exit summary): per message, their work is building it and handing it to
//! iceoryx2, which needs the process and its ports.

use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::Context;
use hdrhistogram::Histogram;
use poserefer_launcher::Program;
use poserefer_launcher::inputs::PipelineInputs;
use poserefer_messages as msg;
use poserefer_method::dataset::{Dataset, MotionNeed, Selection};
use poserefer_method::model::serve::StageCategories;
use poserefer_runtime::stage::QUANTILES;
use serde_json::{Value, json};

use crate::pipeline::wait_child;

/// One recording's inputs as the replays send them: its scene graph, its motion and its cues.
struct Recorded<'a> {
    scene: Box<msg::SceneGraph>,
    motion: &'a poserefer_method::dataset::Motion,
    cues: Vec<Box<msg::ReferenceCue>>,
}

/// Work times of one stage, in nanoseconds.
struct Timed {
    ns: Histogram<u64>,
    total_ns: u64,
}

impl Timed {
    fn new() -> anyhow::Result<Self> {
        Ok(Self {
            ns: Histogram::new_with_bounds(1, 3_600_000_000_000, 3)
                .context("making a histogram")?,
            total_ns: 0,
        })
    }

    fn record(&mut self, d: Duration) {
        let ns = d.as_nanos().clamp(1, u128::from(u64::MAX)) as u64;
        self.ns.saturating_record(ns);
        self.total_ns += ns;
    }

    /// p50, p99 and max per item, items per second of work back to back, and the quantiles
    /// its distribution is plotted from.
    fn figures(&self, what: &str) -> Value {
        let us = |q: f64| self.ns.value_at_quantile(q) as f64 / 1000.0;
        json!({
            "p50_us": us(0.5),
            "p99_us": us(0.99),
            "max_us": self.ns.max() as f64 / 1000.0,
            "per_s": self.ns.len() as f64 / (self.total_ns.max(1) as f64 / 1e9),
            "items": self.ns.len(),
            "quantiles_us": QUANTILES.iter().map(|&q| [q, us(q)]).collect::<Vec<_>>(),
            "what": what,
        })
    }
}

/// How many recordings `--quick` takes (all of them otherwise).
const QUICK_RECORDINGS: usize = 4;

/// The stages section of `bench.json`: each stage's figures alone.
pub fn measure(inputs: &PipelineInputs, quick: bool, program: &Program) -> anyhow::Result<Value> {
    let data = Dataset::load(&inputs.data).with_context(|| {
        format!(
            "reading {} (the stages are fed the data `poserefer run` makes)",
            inputs.data.display()
        )
    })?;
    let recordings = if quick { QUICK_RECORDINGS } else { 0 };
    let filtered = data.filter_for(MotionNeed::Required);
    let plan = data.replay_plan(
        &filtered.references,
        &Selection {
            start_recording: String::new(),
            start_reference: String::new(),
            recordings,
            motion: MotionNeed::Required,
        },
    )?;
    let mut recorded = Vec::with_capacity(plan.len());
    for (rec, refs) in &plan {
        let recording = &data.recordings[*rec];
        let Some(motion) = recording.motion.as_ref() else {
            continue;
        };
        let scene = poserefer_pose_replay::scene_graph(&data, recording)?;
        let cues = refs
            .iter()
            .map(|r| {
                let record = &data.records[r.record];
                let mut c = msg::zeroed_box::<msg::ReferenceCue>();
                let event_ns = (record.timing.phrase_end.max(0.0) * 1e9) as u64;
                poserefer_speech_replay::fill_cue(
                    &mut c,
                    &data,
                    r,
                    event_ns,
                    poserefer_runtime::stage::id_text(&record.reference_id),
                    scene.recording_id,
                );
                c
            })
            .collect();
        recorded.push(Recorded {
            scene,
            motion,
            cues,
        });
    }
    let references: usize = recorded.iter().map(|r| r.cues.len()).sum();
    eprintln!(
        "stages alone: {references} references of {} recordings",
        recorded.len()
    );
    let layout = data.metadata.joint_layout;

    let (pose_figures, pose_scores) = affordance(inputs, &recorded, layout)?;
    let (text_figures, text_scores) = text_encoder(inputs, &recorded)?;
    let fusion_figures = fusion(inputs, &recorded, pose_scores, text_scores)?;
    let mut out = serde_json::Map::new();
    out.insert("affordance".into(), pose_figures);
    out.insert("text-encoder".into(), text_figures);
    out.insert("fusion".into(), fusion_figures);
    for (stage, topic_readers) in [("pose-replay", "frames"), ("speech-replay", "cues")] {
        out.insert(
            stage.into(),
            replay_alone(inputs, stage, recordings, program)
                .with_context(|| format!("{stage} alone (its {topic_readers} read by nobody)"))?,
        );
    }
    Ok(json!({
        "data": inputs.data.display().to_string(),
        "recordings": recorded.len(),
        "references": references,
        "stages": out,
    }))
}

fn affordance(
    inputs: &PipelineInputs,
    recorded: &[Recorded<'_>],
    layout: poserefer_method::skeleton::JointLayout,
) -> anyhow::Result<(Value, Vec<Box<msg::PoseScores>>)> {
    let (manifest, served) = poserefer_affordance::load_pose_parts(&inputs.bundle, "*")?;
    let mut timed = Timed::new()?;
    let mut scores = Vec::new();
    for r in recorded {
        for cue in &r.cues {
            let started = Instant::now();
            let rows = poserefer_affordance::score_reference(
                &manifest, &served, None, &r.scene, r.motion, layout, cue,
            )?
            .with_context(|| format!("scoring {}", cue.reference_id.as_str()))?;
            let mut m = msg::zeroed_box::<msg::PoseScores>();
            rows.fill(&mut m, cue, &manifest.bundle_id);
            timed.record(started.elapsed());
            scores.push(m);
        }
    }
    let figures = timed.figures(&format!(
        "per reference: the affordance features and the pose pathway of {} configurations ({}), and the PoseScores message",
        served.len(),
        served
            .iter()
            .map(|p| p.config.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    ));
    Ok((figures, scores))
}

// The decider takes its messages boxed, as the bus hands them over.
#[allow(clippy::vec_box)]
fn text_encoder(
    inputs: &PipelineInputs,
    recorded: &[Recorded<'_>],
) -> anyhow::Result<(Value, Vec<Box<msg::TextScores>>)> {
    use poserefer_method::model::TextEmbedder;
    use poserefer_text_encoder::Embed;
    let (manifest, mut served) =
        poserefer_text_encoder::load_text_parts(&inputs.bundle, &inputs.config)?;
    let embedder = poserefer_method::model::embed::MiniLmEmbedder::provision(None)
        .context("provisioning all-MiniLM-L6-v2")?;
    let mut categories = StageCategories::new(&manifest);
    // Every utterance in the cache first, so the cached run only hits it.
    let utterances: Vec<&str> = recorded
        .iter()
        .flat_map(|r| r.cues.iter().map(|c| c.utterance.as_str()))
        .collect();
    embedder
        .embed(&utterances)
        .map_err(|e| anyhow::anyhow!("embedding the utterances: {e}"))?;
    let mut figures = serde_json::Map::new();
    let mut scores = Vec::new();
    for embed in [Embed::Uncached, Embed::Cached] {
        let mut timed = Timed::new()?;
        for r in recorded {
            for cue in &r.cues {
                let started = Instant::now();
                let rows = poserefer_text_encoder::score_cue(
                    &mut served,
                    &mut categories,
                    &embedder,
                    None,
                    &r.scene,
                    cue,
                    embed,
                )?
                .with_context(|| format!("scoring {}", cue.reference_id.as_str()))?;
                let mut m = msg::zeroed_box::<msg::TextScores>();
                rows.fill(&mut m, cue, &manifest.bundle_id);
                timed.record(started.elapsed());
                if embed == Embed::Cached {
                    scores.push(m);
                }
            }
        }
        let what = match embed {
            Embed::Cached => {
                "per utterance, as the stage runs: its embedding from the cache, the text pathway, the TextScores message"
            }
            Embed::Uncached => {
                "per utterance never seen: all-MiniLM-L6-v2 on it, the text pathway, the TextScores message"
            }
        };
        figures.insert(
            match embed {
                Embed::Cached => "cached",
                Embed::Uncached => "uncached",
            }
            .into(),
            timed.figures(what),
        );
    }
    // The stage's own row is the cached one (what it does in the pipeline), with the other
    // beside it.
    let mut row = figures
        .remove("cached")
        .context("the cached run has no figures")?;
    row["uncached"] = figures
        .remove("uncached")
        .context("the uncached run has no figures")?;
    Ok((row, scores))
}

#[allow(clippy::vec_box)]
fn fusion(
    inputs: &PipelineInputs,
    recorded: &[Recorded<'_>],
    pose: Vec<Box<msg::PoseScores>>,
    text: Vec<Box<msg::TextScores>>,
) -> anyhow::Result<Value> {
    use poserefer_fusion::decider::{Decider, Output, Which};
    let mut settings = poserefer_fusion::shipped()?;
    settings.bundle = inputs.bundle.clone();
    settings.config = inputs.config.clone();
    let (gate, manifest, _) = poserefer_fusion::load_gate(&settings)?;
    let mut rule = Decider::new(poserefer_fusion::rules(&settings, &manifest));
    let now = Instant::now();
    rule.set_alive(Which::Pose, true, now);
    rule.set_alive(Which::Text, true, now);
    let mut timed = Timed::new()?;
    let (mut pose, mut text) = (pose.into_iter(), text.into_iter());
    let mut decided = 0usize;
    for r in recorded {
        rule.on_scene(r.scene.clone());
        for cue in &r.cues {
            let (Some(p), Some(t)) = (pose.next(), text.next()) else {
                anyhow::bail!("fewer pathway scores than references");
            };
            let now = Instant::now();
            rule.on_cue(cue.clone(), now);
            rule.heard(Which::Pose, now);
            rule.heard(Which::Text, now);
            rule.on_pose_scores(p);
            rule.on_text_scores(t);
            let started = Instant::now();
            for out in rule.decide(now, &gate)? {
                if let Output::Decision(d) = out {
                    let mut m = msg::zeroed_box::<msg::Decision>();
                    poserefer_fusion::fill_decision(&mut m, &d, &manifest.bundle_id, &rule);
                    decided += 1;
                }
            }
            timed.record(started.elapsed());
        }
    }
    let references: usize = recorded.iter().map(|r| r.cues.len()).sum();
    if decided != references {
        anyhow::bail!("fusion decided {decided} of {references} references");
    }
    Ok(timed.figures(&format!(
        "per decision under {}: the gate on both pathways' scores, the ranking and the Decision message",
        inputs.config
    )))
}

/// A replay run alone at `--speed 0` (nobody reads its topics), its own exit summary.
fn replay_alone(
    inputs: &PipelineInputs,
    stage: &str,
    recordings: usize,
    program: &Program,
) -> anyhow::Result<Value> {
    let pipeline = format!("bench-alone-{}", std::process::id());
    let mut child = program
        .stage(stage)
        .args(["--pipeline", &pipeline, "--speed", "0"])
        .arg("--data")
        .arg(&inputs.data)
        .args([
            "--set",
            "wait_for_readers_s=0",
            "--set",
            "linger=false",
            "--set",
            &format!("recordings={recordings}"),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {stage}"))?;
    let stdout = child.stdout.take().context("the stage's stdout")?;
    let stderr = child.stderr.take().context("the stage's stderr")?;
    let out = std::thread::spawn(move || std::io::read_to_string(stdout).unwrap_or_default());
    let err = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let status = wait_child(&mut child, Duration::from_secs(600))?;
    let out = out.join().unwrap_or_default();
    let err = err.join().unwrap_or_default();
    if !status.success() {
        anyhow::bail!("{stage} failed ({status}): {}", err.trim());
    }
    let summary = out
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .find(|v| v.get("stage").and_then(Value::as_str) == Some(stage))
        .with_context(|| format!("{stage} printed no summary"))?;
    let get = |k: &str| summary.get(k).cloned().unwrap_or(Value::Null);
    let us = |k: &str| summary.get(k).and_then(Value::as_f64);
    Ok(json!({
        "p50_us": get("latency_p50_us"),
        "p99_us": get("latency_p99_us"),
        "max_us": get("latency_max_us"),
        "per_s": get("out_per_s"),
        "items": get("work_items"),
        "quantiles_us": get("latency_quantiles_us"),
        "wall_s": get("wall_s"),
        "what": format!(
            "per message, its own process alone at --speed 0 with nobody reading: building the message and handing it to iceoryx2 (per second: messages over its wall time, {:.0} ms)",
            us("wall_s").unwrap_or(0.0) * 1000.0
        ),
    }))
}
