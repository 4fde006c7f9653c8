//! scorer: the pipeline's results, online.
//!
//! Each Decision is matched with its reference's ground truth (speech-replay's own topic,
//! never seen by the pathways) and counted per configuration and mode; a line of the running
//! table goes to stderr every `report_period_s`. Every decision is appended to
//! `decisions_out` as it comes (nothing is lost if the stage is killed), and the file is
//! rewritten sorted by reference id when the stream ends, in the form of `poserefer eval
//! --decisions-out` plus `bundle_id`.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::model::eval::{Decision, confidence};
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::marks::all_in;
use poserefer_runtime::settings::Flags;
use poserefer_runtime::stage::{CommonArgs, Endpoints, Metrics, name as stage};
use poserefer_runtime::{shutdown, topics};

pub const SHIPPED: &str = include_str!("../../../configs/stages/scorer.toml");

/// The stage's flags (`poserefer stage scorer --help`).
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long)]
    pub decisions_out: Option<PathBuf>,
    /// Exit once every reference is decided.
    #[arg(long)]
    pub exit_when_done: bool,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub decisions_out: String,
    pub exit_when_done: bool,
    pub report_period_s: f64,
}

pub fn mode_name(m: u32) -> &'static str {
    match m {
        msg::MODE_FUSED => "fused",
        msg::MODE_POSE_ONLY => "pose_only",
        _ => "text_only",
    }
}

/// A decision off the bus in the form `poserefer eval --decisions-out` writes, with the
/// bundle id.
pub fn decision_of(d: &msg::Decision) -> Decision {
    let n = d.ranked_count as usize;
    let scores = d.ranked_scores[..n].to_vec();
    Decision {
        reference_id: d.reference_id.as_str().into(),
        config: d.config.as_str().into(),
        mode: mode_name(d.mode).into(),
        ranked: d.ranked_ids[..n]
            .iter()
            .map(|t| t.as_str().to_string())
            .collect(),
        // The same softmax as the offline evaluator, of the same scores.
        confidence: confidence(&scores),
        scores,
        bundle_id: Some(d.bundle_id.as_str().into()),
    }
}

#[derive(Debug, Default, Clone, Copy)]
struct Tally {
    n: u64,
    top1: u64,
    top5: u64,
}

/// Top-1 and top-5 counts per configuration and mode.
#[derive(Debug, Default, Clone)]
pub struct Tallies(BTreeMap<(String, String), Tally>);

impl Tallies {
    /// Counts one decision (`ranked`: object ids, best first) against its target.
    pub fn add(&mut self, config: &str, mode: &str, ranked: &[String], target: &str) {
        let t = self.0.entry((config.into(), mode.into())).or_default();
        t.n += 1;
        t.top1 += u64::from(ranked.first().is_some_and(|r| r == target));
        t.top5 += u64::from(ranked.iter().take(5).any(|r| r == target));
    }

    /// The results for a person: one row per configuration and mode.
    pub fn table(&self, complete: bool) -> String {
        table(&self.0, complete)
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let flags = Flags::default()
        .text(
            "decisions_out",
            args.decisions_out.as_ref().map(|p| p.display()),
        )
        .switch("exit_when_done", args.exit_when_done)
        .into_vec();
    let Some(s) = args
        .common
        .settings::<Settings>(stage::SCORER, SHIPPED, flags)?
    else {
        return Ok(());
    };
    let ends = Endpoints::open(stage::SCORER, &args.common.bus)?;
    let mut inbox = Inbox::new();
    let mut truth_in = ends.subscribe(&mut inbox, topics::GROUND_TRUTH, 256)?;
    let mut decisions_in = ends.subscribe(&mut inbox, topics::DECISIONS, 256)?;
    let mut end_in = ends.subscribe(&mut inbox, topics::DECISIONS_END, 64)?;
    let mut metrics = Metrics::new(stage::SCORER, &ends);
    let out_path = (!s.decisions_out.is_empty()).then(|| PathBuf::from(&s.decisions_out));
    let mut out = match &out_path {
        Some(p) => {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            Some(std::io::BufWriter::new(
                std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
            ))
        }
        None => None,
    };
    let mut truth: HashMap<String, String> = HashMap::new();
    let mut waiting: Vec<Box<msg::Decision>> = Vec::new();
    let mut lines: Vec<Decision> = Vec::new();
    let mut tallies = Tallies::default();
    let mut last_report = Instant::now();
    let mut done = false;
    let mut decided: Option<u64> = None;
    let mut decision_seq: Option<u64> = None;
    let mut unscored = 0u64;
    let period = Duration::from_secs_f64(s.report_period_s.max(0.1));
    while !shutdown::requested() {
        let mut progressed = false;
        while let Some(t) = truth_in.pop() {
            truth.insert(
                t.reference_id.as_str().into(),
                t.target_object_id.as_str().into(),
            );
            progressed = true;
        }
        while let Some(d) = decisions_in.pop() {
            decision_seq = Some(d.header.sequence);
            waiting.push(d);
            progressed = true;
        }
        // A decision is scored once its ground truth is in (they come on different topics).
        let mut keep = Vec::new();
        for d in waiting.drain(..) {
            let line = decision_of(&d);
            let Some(target) = truth.get(&line.reference_id) else {
                if done {
                    unscored += 1;
                    tracing::warn!(reference = %line.reference_id, "no ground truth for this decision");
                } else {
                    keep.push(d);
                    continue;
                }
                continue;
            };
            tallies.add(&line.config, &line.mode, &line.ranked, target);
            if let Some(w) = &mut out {
                serde_json::to_writer(&mut *w, &line)?;
                w.write_all(b"\n")?;
            }
            metrics.messages_in += 1;
            lines.push(line);
        }
        waiting = keep;
        while let Some(e) = end_in.pop() {
            if e.recording_id.as_str() == topics::END_OF_STREAM {
                decided = Some(e.next_sequence);
            }
            progressed = true;
        }
        // The mark and the decisions travel on different topics: done once all it counts came.
        if let Some(next) = decided
            && all_in(decision_seq, next)
        {
            done = true;
        }
        if last_report.elapsed() >= period {
            last_report = Instant::now();
            eprintln!("scorer: {}", report(&tallies.0));
            if let Some(w) = &mut out {
                w.flush()?;
            }
        }
        metrics.tick();
        if s.exit_when_done
            && done
            && waiting.is_empty()
            && truth_in.peek().is_none()
            && decisions_in.peek().is_none()
        {
            break;
        }
        if !progressed {
            inbox.wait(Metrics::HEARTBEAT);
        }
    }
    if let (Some(w), Some(p)) = (&mut out, &out_path) {
        w.flush()?;
        if done {
            // The whole stream: rewrite sorted, as `poserefer eval --decisions-out`.
            lines.sort_by(|a, b| {
                a.reference_id
                    .cmp(&b.reference_id)
                    .then(a.config.cmp(&b.config))
            });
            let mut text = Vec::new();
            for l in &lines {
                serde_json::to_writer(&mut text, l)?;
                text.push(b'\n');
            }
            poserefer_method::gesture::write_atomic(p, &text)
                .with_context(|| format!("rewriting {}", p.display()))?;
        }
    }
    let summary = serde_json::json!({
        "scorer": {
            "decisions": lines.len(),
            "complete": done,
            "without_ground_truth": unscored,
            "rows": tallies.0.iter().map(|((c, m), t)| serde_json::json!({
                "config": c, "mode": m, "n": t.n,
                "top1": 100.0 * t.top1 as f64 / t.n.max(1) as f64,
                "top5": 100.0 * t.top5 as f64 / t.n.max(1) as f64,
            })).collect::<Vec<_>>(),
        }
    });
    println!("{summary}");
    eprint!("{}", tallies.table(done));
    metrics.finish();
    Ok(())
}

/// The results for a person: one row per configuration and mode.
fn table(t: &BTreeMap<(String, String), Tally>, complete: bool) -> String {
    let mut out = format!(
        "online results ({}):\n  {:<16} {:<10} {:>7} {:>7} {:>7}\n",
        if complete {
            "every reference decided"
        } else {
            "incomplete: the stream did not end"
        },
        "configuration",
        "mode",
        "n",
        "top-1",
        "top-5"
    );
    for ((c, m), x) in t {
        let pct = |k: u64| 100.0 * k as f64 / x.n.max(1) as f64;
        out.push_str(&format!(
            "  {c:<16} {m:<10} {:>7} {:>6.1}% {:>6.1}%\n",
            x.n,
            pct(x.top1),
            pct(x.top5)
        ));
    }
    if t.is_empty() {
        out.push_str("  (no decisions)\n");
    }
    out
}

fn report(t: &BTreeMap<(String, String), Tally>) -> String {
    if t.is_empty() {
        return "no decisions yet".into();
    }
    t.iter()
        .map(|((c, m), x)| {
            format!(
                "{c} {m}: n={} top1={:.1}% top5={:.1}%",
                x.n,
                100.0 * x.top1 as f64 / x.n.max(1) as f64,
                100.0 * x.top5 as f64 / x.n.max(1) as f64
            )
        })
        .collect::<Vec<_>>()
        .join(" | ")
}
