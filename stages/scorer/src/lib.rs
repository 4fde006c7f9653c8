//! scorer: the pipeline's results, online.
//!
//! Each Decision is matched with its reference's target (from the dataset when the scorer is
//! given it, else speech-replay's own ground-truth topic, never seen by the pathways) and
//! counted per configuration and mode (`none` included); a line of the running table goes to
//! stderr every `report_period_s`.
//!
//! Every decision is appended to `decisions_out` as it comes, one whole line per write, and
//! each reference's decision is written exactly once: a respawned scorer reads the file
//! first, appends to it (never truncates), and takes the decisions it missed from the topic's
//! history. With the dataset, "done" means every reference the replays send (the same
//! selection: `recordings`, `start_recording`, `start_reference`) has its line, whatever
//! restarted in between; without it, fusion's end-of-stream mark. When done, the file is
//! rewritten sorted by reference id, in the form of `poserefer eval --decisions-out` plus
//! `bundle_id`.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::dataset::{Dataset, MotionNeed, Selection};
use poserefer_method::model::eval::{Decision, confidence, top_k};
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::marks::all_in;
use poserefer_runtime::recent::Recent;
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
    /// The dataset the replays read: its targets, and which references are to be decided.
    #[arg(long)]
    pub data: Option<PathBuf>,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub decisions_out: String,
    pub exit_when_done: bool,
    pub report_period_s: f64,
    pub data: String,
    pub start_recording: String,
    pub start_reference: String,
    pub recordings: usize,
    pub motion: MotionNeed,
}

pub use msg::mode_name;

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
        confidence: if n == 0 { 0.0 } else { confidence(&scores) },
        scores,
        bundle_id: Some(d.bundle_id.as_str().into()),
        reason: (d.reason != msg::reason::NONE).then(|| msg::reason::text(d.reason).into()),
    }
}

#[derive(Debug, Default, Clone, Copy)]
struct Tally {
    n: u64,
    /// Sums of the decisions' top-k credit (fair ties: see [`Tallies::add`]).
    top1: f64,
    top5: f64,
}

/// Top-1 and top-5 counts per configuration and mode.
#[derive(Debug, Default, Clone)]
pub struct Tallies(BTreeMap<(String, String), Tally>);

impl Tallies {
    /// Counts one decision (`ranked`: object ids, best first; `scores`: theirs) against its
    /// target, with fair ties as the offline evaluator counts them
    /// (`poserefer_method::model::eval::top_k`): a target tied with others is in the top k at
    /// its expected value under uniform tie-breaking, whatever order the ties are listed in.
    pub fn add(
        &mut self,
        config: &str,
        mode: &str,
        ranked: &[String],
        scores: &[f32],
        target: &str,
    ) {
        let t = self.0.entry((config.into(), mode.into())).or_default();
        t.n += 1;
        let at = ranked.iter().position(|r| r == target);
        let credit = |k: usize| match at {
            Some(i) if scores.len() == ranked.len() => top_k(scores, i, k),
            // Without scores for every candidate, the listed order decides.
            Some(i) => f64::from(u8::from(i < k)),
            None => 0.0,
        };
        t.top1 += credit(1);
        t.top5 += credit(5);
    }

    /// The results for a person: one row per configuration and mode.
    pub fn table(&self, complete: bool) -> String {
        table(&self.0, complete)
    }
}

/// The decisions file: one line per reference, written once. A respawned scorer reads what
/// its predecessor wrote and appends; a line a kill cut short is dropped (its decision comes
/// again from the topic's history).
struct Ledger {
    path: Option<PathBuf>,
    file: Option<std::fs::File>,
    /// Lines in the file.
    count: usize,
    /// The references with a line, lately: the last [`LINES_REMEMBERED`] (a reference comes
    /// again only from the topics' history, a few hundred back), so a session of any length
    /// keeps bounded memory. The lines themselves stay in the file.
    recent: Recent<String>,
}

/// See [`Ledger::recent`].
const LINES_REMEMBERED: usize = 16_384;

impl Ledger {
    /// Opens (appending) the decisions file, and returns it with the decisions already in it
    /// (a predecessor's, for the tallies).
    fn open(path: Option<PathBuf>) -> anyhow::Result<(Self, Vec<Decision>)> {
        let mut me = Self {
            path: path.clone(),
            file: None,
            count: 0,
            recent: Recent::new(LINES_REMEMBERED),
        };
        let Some(p) = path else {
            return Ok((me, Vec::new()));
        };
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let (lines, whole, len) = read_lines(&p)?;
        let mut kept = Vec::with_capacity(lines.len());
        for d in lines {
            if !me.recent.contains(&d.reference_id) {
                me.recent.put(d.reference_id.clone());
                kept.push(d);
            }
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&p)
            .with_context(|| format!("opening {}", p.display()))?;
        if whole < len {
            file.set_len(whole as u64)
                .with_context(|| format!("cutting the partial last line of {}", p.display()))?;
        }
        if !kept.is_empty() {
            tracing::info!(
                decisions = kept.len(),
                "resuming: decisions already in the file are not written again"
            );
        }
        me.count = kept.len();
        me.file = Some(file);
        Ok((me, kept))
    }

    /// Whether `reference` has a line.
    fn has(&self, reference: &str) -> bool {
        self.recent.contains(reference)
    }

    /// Writes `d` unless its reference has a line; whether it did.
    fn add(&mut self, d: &Decision) -> anyhow::Result<bool> {
        if self.has(&d.reference_id) {
            return Ok(false);
        }
        if let Some(f) = &mut self.file {
            let mut line = serde_json::to_vec(d)?;
            line.push(b'\n');
            // One write per line: a kill leaves whole lines or none of this one.
            f.write_all(&line).context("appending a decision")?;
        }
        self.recent.put(d.reference_id.clone());
        self.count += 1;
        Ok(true)
    }

    /// Rewrites the file sorted by reference id (the form of `poserefer eval`).
    fn rewrite_sorted(&mut self) -> anyhow::Result<()> {
        let Some(p) = &self.path else {
            return Ok(());
        };
        let (mut lines, _, _) = read_lines(p)?;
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
            .with_context(|| format!("rewriting {}", p.display()))
    }
}

/// The whole lines of a decisions file (none if it is not there), where they end, and the
/// file's length: a line cut short by a kill is not a decision.
fn read_lines(p: &Path) -> anyhow::Result<(Vec<Decision>, usize, usize)> {
    let text = match std::fs::read_to_string(p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(e).with_context(|| format!("reading {}", p.display())),
    };
    let whole = text.rfind('\n').map_or(0, |i| i + 1);
    let mut out = Vec::new();
    for (i, line) in text[..whole].lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let d: Decision = serde_json::from_str(line).with_context(|| {
            format!(
                "{}:{}: not a decision line (a file of another program?)",
                p.display(),
                i + 1
            )
        })?;
        out.push(d);
    }
    Ok((out, whole, text.len()))
}

/// The references to be decided and their targets, from the dataset, with the replays'
/// selection.
fn expected(s: &Settings) -> anyhow::Result<Option<HashMap<String, String>>> {
    if s.data.is_empty() {
        return Ok(None);
    }
    let data = Dataset::load(Path::new(&s.data))
        .with_context(|| format!("reading the dataset at {}", s.data))?;
    let filtered = data.filter_for(s.motion);
    let sel = Selection {
        start_recording: s.start_recording.clone(),
        start_reference: s.start_reference.clone(),
        recordings: s.recordings,
        motion: s.motion,
    };
    let plan = data.replay_plan(&filtered.references, &sel)?;
    let mut out = HashMap::new();
    for (_, refs) in plan {
        for r in refs {
            let record = &data.records[r.record];
            let target = data.rooms[r.room].objects[r.target].id.clone();
            out.insert(record.reference_id.clone(), target);
        }
    }
    Ok(Some(out))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let flags = Flags::default()
        .text(
            "decisions_out",
            args.decisions_out.as_ref().map(|p| p.display()),
        )
        .switch("exit_when_done", args.exit_when_done)
        .text("data", args.data.as_ref().map(|p| p.display()))
        .into_vec();
    let Some(s) = args
        .common
        .settings::<Settings>(stage::SCORER, SHIPPED, flags)?
    else {
        return Ok(());
    };
    let expected = expected(&s)?;
    let ends = Endpoints::open(stage::SCORER, &args.common.bus)?;
    let mut inbox = Inbox::new();
    let mut truth_in = ends.subscribe(&mut inbox, topics::GROUND_TRUTH, 256)?;
    let mut decisions_in = ends.subscribe(&mut inbox, topics::DECISIONS, 256)?;
    let mut end_in = ends.subscribe(&mut inbox, topics::DECISIONS_END, 64)?;
    let mut metrics = Metrics::new(stage::SCORER, &ends);
    let out_path = (!s.decisions_out.is_empty()).then(|| PathBuf::from(&s.decisions_out));
    let (mut ledger, before) = Ledger::open(out_path)?;
    let mut truth: HashMap<String, String> = expected.clone().unwrap_or_default();
    // The expected references still without a line (none expected: done when fusion says).
    let mut missing: Option<HashSet<String>> =
        expected.as_ref().map(|e| e.keys().cloned().collect());
    let mut tallies = Tallies::default();
    for d in &before {
        let t = truth.get(&d.reference_id).map_or("", String::as_str);
        tallies.add(&d.config, &d.mode, &d.ranked, &d.scores, t);
        if let Some(m) = &mut missing {
            m.remove(&d.reference_id);
        }
    }
    drop(before);
    let mut waiting: Vec<Box<msg::Decision>> = Vec::new();
    let mut last_report = Instant::now();
    let mut done = false;
    let mut stream_mark: Option<(u32, u64)> = None;
    let mut decision_seq: HashMap<u32, u64> = HashMap::new();
    let mut unscored = 0u64;
    let period = Duration::from_secs_f64(s.report_period_s);
    while !shutdown::requested() {
        let mut progressed = false;
        while let Some(t) = truth_in.pop() {
            truth
                .entry(t.reference_id.as_str().into())
                .or_insert_with(|| t.target_object_id.as_str().into());
            progressed = true;
        }
        while let Some(d) = decisions_in.pop() {
            let q = decision_seq.entry(d.header.source).or_insert(0);
            *q = (*q).max(d.header.sequence);
            waiting.push(d);
            progressed = true;
        }
        // A decision is scored once its target is known (topic or data).
        let mut keep = Vec::new();
        for d in waiting.drain(..) {
            let line = decision_of(&d);
            if ledger.has(&line.reference_id) {
                metrics.repeated += 1;
                continue;
            }
            let target = match truth.get(&line.reference_id) {
                Some(t) => t.clone(),
                None if done => {
                    unscored += 1;
                    tracing::warn!(reference = %line.reference_id, "no ground truth for this decision");
                    String::new()
                }
                None => {
                    keep.push(d);
                    continue;
                }
            };
            if ledger.add(&line)? {
                tallies.add(
                    &line.config,
                    &line.mode,
                    &line.ranked,
                    &line.scores,
                    &target,
                );
                metrics.messages_in += 1;
                if let Some(m) = &mut missing {
                    m.remove(&line.reference_id);
                }
                // What came on the topic is needed once (what the data gives stays).
                if !expected
                    .as_ref()
                    .is_some_and(|e| e.contains_key(&line.reference_id))
                {
                    truth.remove(&line.reference_id);
                }
            } else {
                metrics.repeated += 1;
            }
        }
        waiting = keep;
        while let Some(e) = end_in.pop() {
            if e.recording_id.as_str() == topics::END_OF_STREAM {
                stream_mark = Some((e.header.source, e.next_sequence));
            }
            progressed = true;
        }
        done = match &expected {
            // Every reference the replays send has its line.
            Some(_) => missing.as_ref().is_some_and(HashSet::is_empty),
            // Fusion says so, and what its mark counts has come.
            None => {
                stream_mark.is_some_and(|(w, next)| all_in(decision_seq.get(&w).copied(), next))
            }
        };
        if last_report.elapsed() >= period {
            last_report = Instant::now();
            eprintln!("scorer: {}", report(&tallies.0));
        }
        metrics.tick();
        if s.exit_when_done && done && waiting.is_empty() && decisions_in.peek().is_none() {
            break;
        }
        if !progressed {
            inbox.wait(Metrics::HEARTBEAT);
        }
    }
    if done {
        ledger.rewrite_sorted()?;
    }
    let summary = serde_json::json!({
        "scorer": {
            "decisions": ledger.count,
            "expected": expected.as_ref().map(HashMap::len),
            "complete": done,
            "without_ground_truth": unscored,
            "rows": tallies.0.iter().map(|((c, m), t)| serde_json::json!({
                "config": c, "mode": m, "n": t.n,
                "top1": 100.0 * t.top1 / t.n.max(1) as f64,
                "top5": 100.0 * t.top5 / t.n.max(1) as f64,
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
        let pct = |k: f64| 100.0 * k / x.n.max(1) as f64;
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
                100.0 * x.top1 / x.n.max(1) as f64,
                100.0 * x.top5 / x.n.max(1) as f64
            )
        })
        .collect::<Vec<_>>()
        .join(" | ")
}
