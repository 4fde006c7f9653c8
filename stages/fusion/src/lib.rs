//! fusion: the gate as a process; exactly one Decision per reference.
//!
//! Fusion reads the cues itself, so it knows every reference and their order. The decision
//! rule is [`decider::Decider`], a state machine with no bus: this module only wires it to
//! the topics, tells it which pathways are alive (their iceoryx2 node or Zenoh liveliness)
//! and, in real time, when they were last heard (their heartbeats on the health topic), and
//! publishes what it decides. The scores are z-normalised and gated exactly as the offline
//! model does (`serve::ServedPart::fuse`, which calls the model's own `net::fuse`).
//!
//! With a state directory, every decided reference is appended to `fusion-decided.txt` there
//! before its Decision is sent, so a respawned fusion does not decide it again; the cues and
//! scores that came while it was down come back through the topics' history. Each recording
//! decided whole is appended to `fusion-done.txt` ([`RecordingsDone`]): a batch run restarted
//! after a fault goes back to the first recording not in it.

pub mod decider;

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::model::Mode;
use poserefer_method::model::bundle::Manifest;
use poserefer_method::model::eval::confidence;
use poserefer_method::model::serve::{self, Part, ServedPart};
use poserefer_runtime::inbox::{Inbox, Queue};
use poserefer_runtime::resume::RecordingsDone;
use poserefer_runtime::settings::Flags;
use poserefer_runtime::stage::{
    CommonArgs, Endpoints, Metrics, Out, id_text, name as stage, short,
};
use poserefer_runtime::{shutdown, topics};

pub const SHIPPED: &str = include_str!("../../../configs/stages/fusion.toml");

/// The stage's flags (`poserefer stage fusion --help`).
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// The configuration before a text-encoder says which.
    #[arg(long)]
    pub config: Option<String>,
    #[arg(long)]
    pub fold: Option<String>,
    /// Wall-clock deadline per reference in seconds (real time only; 0: none).
    #[arg(long)]
    pub deadline_s: Option<f64>,
    /// The replays run in real time: heartbeats and the deadline count.
    #[arg(long)]
    pub realtime: bool,
    /// Where fusion keeps what it decided, for a respawned fusion (none: nothing kept).
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub bundle: PathBuf,
    pub configs: String,
    pub config: String,
    pub fold: String,
    pub deadline_s: f64,
    pub scene_wait_s: f64,
    pub liveness_period_s: f64,
    pub realtime: bool,
    pub absent_after_ms: f64,
    pub rejoin_grace_ms: f64,
    pub state_dir: String,
}

impl Args {
    fn flags(&self) -> Vec<(String, toml::Value)> {
        Flags::default()
            .text("bundle", self.bundle.as_ref().map(|d| d.display()))
            .text("config", self.config.as_ref())
            .text("fold", self.fold.as_ref())
            .float("deadline_s", self.deadline_s)
            .switch("realtime", self.realtime)
            .text("state_dir", self.state_dir.as_ref().map(|d| d.display()))
            .into_vec()
    }
}

/// The served configurations' gates, as the decision rule needs them.
/// The gate of every configuration served (what [`decider::Decider::decide`] fuses with).
#[derive(Debug)]
pub struct Served {
    parts: HashMap<String, ServedPart>,
    fold: Option<String>,
}

/// The shipped settings (`configs/stages/fusion.toml`).
pub fn shipped() -> anyhow::Result<Settings> {
    toml::from_str(SHIPPED).context("configs/stages/fusion.toml")
}

impl decider::Gate for Served {
    fn serves(&self, config: &str) -> bool {
        self.parts.contains_key(config)
    }

    fn fuse(
        &self,
        config: &str,
        room: &str,
        pose: Option<&[f32]>,
        text: Option<&[f32]>,
    ) -> anyhow::Result<Option<(Vec<f32>, Mode)>> {
        let Some(part) = self.parts.get(config) else {
            return Ok(None);
        };
        part.fuse(room, self.fold.as_deref(), pose, text)
            .with_context(|| format!("fusing under {config}"))
    }
}

/// The log of decided references in the state directory: read on start, appended before each
/// Decision goes out (so a reference is never decided twice, even across a kill).
struct DecidedLog {
    file: Option<std::fs::File>,
    /// The recordings decided whole: where a batch run's replays go back to after a fault.
    recordings: RecordingsDone,
}

impl DecidedLog {
    const FILE: &str = poserefer_runtime::resume::FUSION_DECIDED_FILE;

    fn open(dir: &str) -> anyhow::Result<(Self, Vec<String>)> {
        let recordings = RecordingsDone::open(dir)?;
        if dir.is_empty() {
            return Ok((
                Self {
                    file: None,
                    recordings,
                },
                Vec::new(),
            ));
        }
        let path = Path::new(dir).join(Self::FILE);
        std::fs::create_dir_all(dir).with_context(|| format!("creating {dir}"))?;
        let before = match std::fs::read_to_string(&path) {
            Ok(t) => t
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .map(String::from)
                .collect(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok((
            Self {
                file: Some(file),
                recordings,
            },
            before,
        ))
    }

    fn append(&mut self, reference_id: &str) -> anyhow::Result<()> {
        if let Some(f) = &mut self.file {
            // One write per line: a kill leaves whole lines (the page cache keeps them).
            f.write_all(format!("{reference_id}\n").as_bytes())
                .context("appending to the decided log")?;
        }
        Ok(())
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let Some(s) = args
        .common
        .settings::<Settings>(stage::FUSION, SHIPPED, args.flags())?
    else {
        return Ok(());
    };
    let (gate, manifest, names) = load_gate(&s)?;
    let (mut log, before) = DecidedLog::open(&s.state_dir)?;
    let rules = rules(&s, &manifest);
    let absent_after = rules.absent_after;
    let mut rule = decider::Decider::new(rules);
    if !before.is_empty() {
        tracing::info!(
            decided = before.len(),
            "resuming: references a predecessor decided are not decided again"
        );
    }
    rule.restore(before);
    let ends = Endpoints::open(stage::FUSION, &args.common.bus)?;
    let mut inbox = Inbox::new();
    let liveness_period = Duration::from_secs_f64(s.liveness_period_s.max(0.01));
    let mut wiring = Wiring::open(&ends, &mut inbox, liveness_period)?;
    let mut metrics = Metrics::new(stage::FUSION, &ends);
    let bundle_id = manifest.bundle_id;
    tracing::info!(configs = ?names, config = %s.config, bundle = %bundle_id, realtime = s.realtime, "fusing");
    while !shutdown::requested() {
        let now = Instant::now();
        // At full speed a reliable reader holding fusion back is normal; say it in real time.
        if let Some(away) = rule.looking(now)
            && s.realtime
            && away > absent_after
        {
            tracing::warn!(
                away_ms = away.as_millis() as u64,
                "fusion's loop was held up; the time does not count toward a pathway's silence"
            );
        }
        wiring.watch_pathways(&ends, &mut rule, &mut metrics, now);
        let mut progressed = wiring.feed(&mut rule, now);
        let started = Instant::now();
        for out in rule.decide(now, &gate)? {
            progressed = true;
            wiring.publish(out, &rule, &bundle_id, &mut log, &mut metrics, started)?;
        }
        wiring.count(&rule, &mut metrics);
        metrics.tick();
        if !progressed {
            let wait = if rule.pending() == 0 {
                Duration::from_millis(200)
            } else {
                liveness_period
            };
            inbox.wait(wait.min(metrics.heartbeat_period()));
        }
    }
    metrics.finish();
    Ok(())
}

/// The gate of every configuration served, from the bundle; the one decided must be among them.
pub fn load_gate(s: &Settings) -> anyhow::Result<(Served, Manifest, Vec<String>)> {
    let manifest = Manifest::read(&s.bundle)
        .with_context(|| format!("reading the bundle at {}", s.bundle.display()))?;
    let names = serve::select_configs(&manifest, &s.configs, Part::Gate)?;
    let mut parts: HashMap<String, ServedPart> = HashMap::new();
    for n in &names {
        parts.insert(n.clone(), serve::load_fusion(&s.bundle, &manifest, n)?);
    }
    if !parts.contains_key(&s.config) {
        anyhow::bail!(
            "config {:?} is not among the configurations served ({})",
            s.config,
            names.join(", ")
        );
    }
    let gate = Served {
        parts,
        fold: (!s.fold.is_empty()).then(|| s.fold.clone()),
    };
    Ok((gate, manifest, names))
}

/// The decision rule's settings.
pub fn rules(s: &Settings, manifest: &Manifest) -> decider::Rules {
    decider::Rules {
        realtime: s.realtime,
        absent_after: Duration::from_secs_f64(s.absent_after_ms / 1000.0),
        rejoin_grace: Duration::from_secs_f64(s.rejoin_grace_ms / 1000.0),
        deadline: (s.deadline_s > 0.0).then(|| Duration::from_secs_f64(s.deadline_s)),
        scene_wait: (s.scene_wait_s > 0.0).then(|| Duration::from_secs_f64(s.scene_wait_s)),
        config: s.config.clone(),
        bundle_id: manifest.bundle_id.clone(),
    }
}

/// Fusion's ports, and what it watches of the pathways: the wiring between the topics and
/// the [`decider::Decider`].
struct Wiring {
    scenes_in: Queue<msg::SceneGraph>,
    cues_in: Queue<msg::ReferenceCue>,
    cues_end_in: Queue<msg::EndOfRecording>,
    pose_in: Queue<msg::PoseScores>,
    pose_end_in: Queue<msg::EndOfRecording>,
    text_in: Queue<msg::TextScores>,
    text_end_in: Queue<msg::EndOfRecording>,
    health_in: Vec<Queue<msg::StageHealth>>,
    decisions: Out<msg::Decision>,
    decisions_end: Out<msg::EndOfRecording>,
    last_liveness: Instant,
    liveness_period: Duration,
    /// Whether each pathway (pose, text) was present at the last look.
    was_present: (Option<bool>, Option<bool>),
}

impl Wiring {
    fn open(
        ends: &Endpoints,
        inbox: &mut Inbox,
        liveness_period: Duration,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            scenes_in: ends.subscribe(inbox, topics::SCENE, 16)?,
            cues_in: ends.subscribe(inbox, topics::CUES, 256)?,
            cues_end_in: ends.subscribe(inbox, topics::CUES_END, 64)?,
            pose_in: ends.subscribe(inbox, topics::POSE_SCORES, 256)?,
            pose_end_in: ends.subscribe(inbox, topics::POSE_SCORES_END, 64)?,
            text_in: ends.subscribe(inbox, topics::TEXT_SCORES, 256)?,
            text_end_in: ends.subscribe(inbox, topics::TEXT_SCORES_END, 64)?,
            health_in: ends.subscribe_all(inbox, topics::HEALTH, 256)?,
            decisions: ends.publisher(topics::DECISIONS)?,
            decisions_end: ends.publisher(topics::DECISIONS_END)?,
            last_liveness: Instant::now() - Duration::from_secs(60),
            liveness_period,
            was_present: (None, None),
        })
    }

    /// Tells the rule which pathways are alive (every liveness period) and when each was last
    /// heard (their heartbeats); says when a pathway comes or goes (what `poserefer faults`
    /// times).
    fn watch_pathways(
        &mut self,
        ends: &Endpoints,
        rule: &mut decider::Decider,
        metrics: &mut Metrics,
        now: Instant,
    ) {
        use decider::Which::{Pose, Text};
        if now.duration_since(self.last_liveness) >= self.liveness_period {
            rule.set_alive(Pose, ends.is_alive(stage::AFFORDANCE).unwrap_or(false), now);
            rule.set_alive(
                Text,
                ends.is_alive(stage::TEXT_ENCODER).unwrap_or(false),
                now,
            );
            self.last_liveness = now;
        }
        for q in self.health_in.iter_mut() {
            while let Some(h) = q.pop() {
                let which = match h.stage.as_str() {
                    stage::AFFORDANCE => Pose,
                    stage::TEXT_ENCODER => Text,
                    _ => continue,
                };
                if h.state == msg::health::RUNNING {
                    rule.heard(which, now);
                }
            }
        }
        let present = (Some(rule.present(Pose, now)), Some(rule.present(Text, now)));
        for (w, was, is) in [
            (stage::AFFORDANCE, self.was_present.0, present.0),
            (stage::TEXT_ENCODER, self.was_present.1, present.1),
        ] {
            if was.is_some() && was != is {
                let what = if is == Some(true) { "back" } else { "absent" };
                tracing::info!(pathway = w, "{what}");
                metrics.event(&format!("{w} {what}"));
            }
        }
        self.was_present = present;
    }

    /// Hands the rule everything that came; whether anything did.
    fn feed(&mut self, rule: &mut decider::Decider, now: Instant) -> bool {
        let mut n = 0usize;
        while let Some(g) = self.scenes_in.pop() {
            rule.on_scene(g);
            n += 1;
        }
        while let Some(c) = self.cues_in.pop() {
            rule.on_cue(c, now);
            n += 1;
        }
        while let Some(p) = self.pose_in.pop() {
            rule.on_pose_scores(p);
            n += 1;
        }
        while let Some(t) = self.text_in.pop() {
            rule.on_text_scores(t);
            n += 1;
        }
        while let Some(e) = self.pose_end_in.pop() {
            rule.on_scores_end(decider::Which::Pose, &e);
            n += 1;
        }
        while let Some(e) = self.text_end_in.pop() {
            rule.on_scores_end(decider::Which::Text, &e);
            n += 1;
        }
        while let Some(e) = self.cues_end_in.pop() {
            rule.on_cues_end(&e);
            n += 1;
        }
        n > 0
    }

    /// Sends what the rule decided: a Decision (logged as decided first, so a respawned
    /// fusion does not decide it again), or a recording's or the stream's end mark.
    fn publish(
        &mut self,
        out: decider::Output,
        rule: &decider::Decider,
        bundle_id: &str,
        log: &mut DecidedLog,
        metrics: &mut Metrics,
        started: Instant,
    ) -> anyhow::Result<()> {
        let (recording, decided) = match out {
            decider::Output::Decision(d) => {
                log.append(&d.reference_id)?;
                send_decision(&mut self.decisions, &d, bundle_id, rule)?;
                metrics.messages_out += 1;
                metrics.record(started.elapsed());
                return Ok(());
            }
            decider::Output::RecordingDone { recording, decided } => {
                log.recordings.append(&recording)?;
                (recording, decided)
            }
            decider::Output::StreamDone { decided } => {
                tracing::info!(?rule.counts, "end of the stream: every reference decided");
                (topics::END_OF_STREAM.to_owned(), decided)
            }
        };
        let next = self.decisions.next_sequence();
        self.decisions_end.send_with(|e| {
            e.recording_id = id_text(&recording);
            e.frame_count = decided;
            e.next_sequence = next;
        })?;
        Ok(())
    }

    /// The counters of the stage's metrics.
    fn count(&self, rule: &decider::Decider, metrics: &mut Metrics) {
        metrics.messages_in =
            self.cues_in.received() + self.pose_in.received() + self.text_in.received();
        metrics.decode_errors = self.scenes_in.decode_errors()
            + self.cues_in.decode_errors()
            + self.cues_end_in.decode_errors()
            + self.pose_in.decode_errors()
            + self.pose_end_in.decode_errors()
            + self.text_in.decode_errors()
            + self.text_end_in.decode_errors()
            + self.health_in.iter().map(Queue::decode_errors).sum::<u64>();
        metrics.dropped = rule.counts.refused;
        metrics.repeated = rule.counts.repeated;
    }
}

/// Publishes one decision (the scene's object ids for the ranked indices).
fn send_decision(
    out: &mut Out<msg::Decision>,
    d: &decider::Decided,
    bundle_id: &str,
    rule: &decider::Decider,
) -> anyhow::Result<()> {
    out.send_with(|m| fill_decision(m, d, bundle_id, rule))?;
    Ok(())
}

/// The Decision message of one decided reference (the scene's object ids for the ranked
/// indices, the confidence of the scores).
pub fn fill_decision(
    m: &mut msg::Decision,
    d: &decider::Decided,
    bundle_id: &str,
    rule: &decider::Decider,
) {
    let ids: Vec<msg::ObjectIdText> = rule.object_ids(&d.recording_id, &d.ranked);
    let conf = confidence(&d.scores) as f32;
    m.header.event_time_ns = d.event_time_ns;
    m.reference_id = id_text(&d.reference_id);
    m.recording_id = id_text(&d.recording_id);
    m.bundle_id.set_truncated(bundle_id);
    m.config = short(&d.config);
    let mode = match d.mode {
        Some(Mode::Fused) => msg::Mode::Fused,
        Some(Mode::PoseOnly) => msg::Mode::PoseOnly,
        Some(Mode::TextOnly) => msg::Mode::TextOnly,
        None => msg::Mode::None,
    };
    m.mode = mode.as_u32();
    m.reason = d.reason.map_or(msg::reason::NONE, msg::reason::code);
    m.ranked_count = ids.len() as u32;
    m.confidence = if ids.is_empty() {
        0.0
    } else {
        conf.clamp(0.0, 1.0)
    };
    for (k, (&i, id)) in d.ranked.iter().zip(&ids).enumerate() {
        m.ranked_indices[k] = i as u32;
        m.ranked_ids[k] = *id;
        m.ranked_scores[k] = d.scores[k];
    }
}
