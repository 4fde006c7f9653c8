//! fusion: the gate as a process; exactly one Decision per reference.
//!
//! Fusion reads the cues itself, so it knows every reference and their order. A reference is
//! decided when each pathway has either scored it or is absent for it: not alive (its node or
//! liveliness token is gone, or it never announced itself), past it (it scored a later cue or
//! marked the recording done: a pathway scores cues in order), or, in real time only, out of
//! time (`deadline_s`). The configuration follows the text-encoder: the first configuration of
//! its TextScores that fusion serves; without text scores, the last one it used. The scores
//! are z-normalised and gated exactly as the offline model does (`serve::ServedPart::fuse`).
//! Scores from another bundle are refused (logged, and treated as absent).

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::model::Mode;
use poserefer_method::model::bundle::Manifest;
use poserefer_method::model::eval::{confidence, ranking};
use poserefer_method::model::serve::{self, Part, ServedPart};
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::marks::all_in;
use poserefer_runtime::scenes::Scenes;
use poserefer_runtime::settings::Flags;
use poserefer_runtime::stage::{CommonArgs, Endpoints, Metrics, id_text, name as stage, short};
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
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub bundle: PathBuf,
    pub configs: String,
    pub config: String,
    pub fold: String,
    pub deadline_s: f64,
    pub liveness_period_s: f64,
}

impl Args {
    fn flags(&self) -> Vec<(String, toml::Value)> {
        Flags::default()
            .text("bundle", self.bundle.as_ref().map(|d| d.display()))
            .text("config", self.config.as_ref())
            .text("fold", self.fold.as_ref())
            .float("deadline_s", self.deadline_s)
            .into_vec()
    }
}

struct Pending {
    cue: Box<msg::ReferenceCue>,
    index: u64,
    arrived: Instant,
}

/// What fusion knows of one pathway.
#[derive(Default)]
struct Pathway {
    alive: bool,
    /// The index of the latest cue it scored.
    progress: Option<u64>,
    /// Recordings it marked done, once every score before the mark came.
    done: HashSet<String>,
    /// Marks that came before the scores they close (they travel on different topics):
    /// recording -> the mark's `next_sequence`.
    marks: HashMap<String, u64>,
    /// The latest score's header sequence.
    seq: Option<u64>,
}

impl Pathway {
    fn gone_for(&self, p: &Pending) -> bool {
        !self.alive
            || self.progress.is_some_and(|i| i > p.index)
            || self.done.contains(p.cue.recording_id.as_str())
    }

    /// A score with this header sequence came: apply the marks it completes.
    fn scored(&mut self, seq: u64) {
        self.seq = Some(seq);
        let done: Vec<String> = self
            .marks
            .iter()
            .filter(|(_, next)| all_in(Some(seq), **next))
            .map(|(r, _)| r.clone())
            .collect();
        for r in done {
            self.marks.remove(&r);
            self.done.insert(r);
        }
    }

    fn mark(&mut self, recording: &str, next: u64) {
        if all_in(self.seq, next) {
            self.done.insert(recording.to_string());
        } else {
            self.marks.insert(recording.to_string(), next);
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let Some(s) = args
        .common
        .settings::<Settings>(stage::FUSION, SHIPPED, args.flags())?
    else {
        return Ok(());
    };
    let manifest = Manifest::read(&s.bundle)
        .with_context(|| format!("reading the bundle at {}", s.bundle.display()))?;
    let names = serve::select_configs(&manifest, &s.configs, Part::Gate)?;
    let mut served: HashMap<String, ServedPart> = HashMap::new();
    for n in &names {
        served.insert(n.clone(), serve::load_fusion(&s.bundle, &manifest, n)?);
    }
    if !served.contains_key(&s.config) {
        anyhow::bail!(
            "config {:?} is not among the configurations served ({})",
            s.config,
            names.join(", ")
        );
    }
    let fold = (!s.fold.is_empty()).then(|| s.fold.clone());
    let ends = Endpoints::open(stage::FUSION, &args.common.bus)?;
    let mut inbox = Inbox::new();
    let mut scenes_in = ends.subscribe(&mut inbox, topics::SCENE, 16)?;
    let mut cues_in = ends.subscribe(&mut inbox, topics::CUES, 256)?;
    let mut cues_end_in = ends.subscribe(&mut inbox, topics::CUES_END, 64)?;
    let mut pose_in = ends.subscribe(&mut inbox, topics::POSE_SCORES, 256)?;
    let mut pose_end_in = ends.subscribe(&mut inbox, topics::POSE_SCORES_END, 64)?;
    let mut text_in = ends.subscribe(&mut inbox, topics::TEXT_SCORES, 256)?;
    let mut text_end_in = ends.subscribe(&mut inbox, topics::TEXT_SCORES_END, 64)?;
    let mut decisions = ends.publisher(topics::DECISIONS)?;
    let mut decisions_end = ends.publisher(topics::DECISIONS_END)?;
    let mut metrics = Metrics::new(stage::FUSION, &ends);
    let mut scenes = Scenes::default();
    let bundle_id = manifest.bundle_id.clone();
    let mut pending: VecDeque<Pending> = VecDeque::new();
    let mut index_of: HashMap<String, u64> = HashMap::new();
    // The latest recording a cue came from: earlier recordings' cues no longer come.
    let mut latest: Option<String> = None;
    let mut next_index = 0u64;
    let mut pose_scores: HashMap<String, Box<msg::PoseScores>> = HashMap::new();
    let mut text_scores: HashMap<String, Box<msg::TextScores>> = HashMap::new();
    let (mut pose, mut text) = (Pathway::default(), Pathway::default());
    let mut last_config = s.config.clone();
    // Per recording: cues seen, and (once the mark came) cues sent.
    let mut seen: HashMap<String, u64> = HashMap::new();
    let mut sent: HashMap<String, u64> = HashMap::new();
    let mut stream_end: Option<(u64, u64)> = None;
    // The latest cue's header sequence: a cue mark is complete once the cues before it came.
    let mut cue_seq: Option<u64> = None;
    let mut decided_total = 0u64;
    let mut refused = 0u64;
    let mut last_liveness = Instant::now() - Duration::from_secs(60);
    let liveness_period = Duration::from_secs_f64(s.liveness_period_s.max(0.01));
    tracing::info!(configs = ?names, config = %s.config, bundle = %bundle_id, "fusing");
    while !shutdown::requested() {
        let mut progressed = false;
        if last_liveness.elapsed() >= liveness_period {
            pose.alive = ends.is_alive(stage::AFFORDANCE).unwrap_or(false);
            text.alive = ends.is_alive(stage::TEXT_ENCODER).unwrap_or(false);
            last_liveness = Instant::now();
        }
        while let Some(g) = scenes_in.pop() {
            scenes.insert(g);
            progressed = true;
        }
        while let Some(c) = cues_in.pop() {
            let rid = c.reference_id.as_str().to_string();
            let rec = c.recording_id.as_str().to_string();
            cue_seq = Some(c.header.sequence);
            if latest.as_deref().is_none_or(|l| rec.as_str() > l) {
                latest = Some(rec.clone());
            }
            *seen.entry(rec).or_default() += 1;
            index_of.insert(rid.clone(), next_index);
            if pose_scores.contains_key(&rid) {
                pose.progress = pose.progress.max(Some(next_index));
            }
            if text_scores.contains_key(&rid) {
                text.progress = text.progress.max(Some(next_index));
            }
            pending.push_back(Pending {
                cue: c,
                index: next_index,
                arrived: Instant::now(),
            });
            next_index += 1;
            progressed = true;
        }
        while let Some(p) = pose_in.pop() {
            progressed = true;
            if p.bundle_id.as_str() != bundle_id {
                refused += 1;
                tracing::error!(reference = p.reference_id.as_str(), theirs = p.bundle_id.as_str(), ours = %bundle_id, "pose scores of another bundle refused");
                continue;
            }
            let rid = p.reference_id.as_str().to_string();
            if let Some(&i) = index_of.get(&rid) {
                pose.progress = pose.progress.max(Some(i));
            }
            pose.scored(p.header.sequence);
            pose_scores.insert(rid, p);
        }
        while let Some(t) = text_in.pop() {
            progressed = true;
            if t.bundle_id.as_str() != bundle_id {
                refused += 1;
                tracing::error!(reference = t.reference_id.as_str(), theirs = t.bundle_id.as_str(), ours = %bundle_id, "text scores of another bundle refused");
                continue;
            }
            let rid = t.reference_id.as_str().to_string();
            if let Some(&i) = index_of.get(&rid) {
                text.progress = text.progress.max(Some(i));
            }
            text.scored(t.header.sequence);
            text_scores.insert(rid, t);
        }
        for (q, pw) in [(&mut pose_end_in, &mut pose), (&mut text_end_in, &mut text)] {
            while let Some(e) = q.pop() {
                let r = e.recording_id.as_str();
                if r != topics::END_OF_STREAM {
                    pw.mark(r, e.next_sequence);
                }
                progressed = true;
            }
        }
        while let Some(e) = cues_end_in.pop() {
            let r = e.recording_id.as_str();
            if r == topics::END_OF_STREAM {
                stream_end = Some((e.frame_count, e.next_sequence));
            } else {
                sent.insert(r.to_string(), e.next_sequence);
            }
            progressed = true;
        }
        // Decide, in cue order.
        while let Some(p) = pending.front() {
            let rid = p.cue.reference_id.as_str().to_string();
            let rec = p.cue.recording_id.as_str().to_string();
            let late = s.deadline_s > 0.0 && p.arrived.elapsed().as_secs_f64() > s.deadline_s;
            let has_p = pose_scores.contains_key(&rid);
            let has_t = text_scores.contains_key(&rid);
            let pose_ok = has_p || pose.gone_for(p) || late;
            let text_ok = has_t || text.gone_for(p) || late;
            if !(pose_ok && text_ok) {
                break;
            }
            let Some(scene) = scenes.get(&rec) else {
                if scenes.passed(&rec) {
                    tracing::error!(reference = %rid, recording = %rec, "no decision: the recording's scene graph was never seen");
                    pending.pop_front();
                    metrics.dropped += 1;
                    continue;
                }
                break;
            };
            let started = Instant::now();
            let p = pending.pop_front().map(|p| p.cue);
            let ps = pose_scores.remove(&rid);
            let ts = text_scores.remove(&rid);
            index_of.remove(&rid);
            progressed = true;
            let Some(cue) = p else { break };
            if ps.is_none() && ts.is_none() {
                tracing::error!(reference = %rid, "no decision: neither pathway scored it");
                metrics.dropped += 1;
                continue;
            }
            // Which configuration: the text-encoder's, else the last one.
            if let Some(t) = &ts
                && let Some(c) = t.configs[..t.config_count as usize]
                    .iter()
                    .map(|c| c.as_str())
                    .find(|c| served.contains_key(*c))
            {
                last_config = c.to_string();
            }
            let config = last_config.clone();
            let row = |configs: &[msg::ShortText], scores: &[[f32; msg::MAX_OBJECTS]], n: u32| {
                configs
                    .iter()
                    .position(|c| c.as_str() == config)
                    .map(|i| scores[i][..n as usize].to_vec())
            };
            let n = scene.objects().len();
            let prow = ps.as_ref().and_then(|p| {
                if p.object_count as usize != n {
                    tracing::error!(reference = %rid, got = p.object_count, want = n, "pose scores for another scene refused");
                    return None;
                }
                row(&p.configs[..p.config_count as usize], &p.scores, p.object_count)
            });
            let trow = ts.as_ref().and_then(|t| {
                if t.object_count as usize != n {
                    tracing::error!(reference = %rid, got = t.object_count, want = n, "text scores for another scene refused");
                    return None;
                }
                row(&t.configs[..t.config_count as usize], &t.scores, t.object_count)
            });
            let Some(part) = served.get(&config) else {
                continue;
            };
            let room = scene.scene_id.as_str().to_string();
            let fused = part
                .fuse(&room, fold.as_deref(), prow.as_deref(), trow.as_deref())
                .with_context(|| format!("fusing {rid} under {config}"))?;
            let Some((scores, mode)) = fused else {
                tracing::error!(reference = %rid, config = %config, "no decision: the configuration's pathways did not score it");
                metrics.dropped += 1;
                continue;
            };
            let order = ranking(&scores);
            let conf = confidence(&scores) as f32;
            let event = ps
                .as_ref()
                .map_or(0, |p| p.header.event_time_ns)
                .max(ts.as_ref().map_or(0, |t| t.header.event_time_ns));
            let objects = scene.objects();
            let bundle = &bundle_id;
            decisions.send_with(|d| {
                d.header.event_time_ns = event;
                d.reference_id = cue.reference_id;
                d.recording_id = cue.recording_id;
                d.bundle_id.set_truncated(bundle);
                d.config = short(&config);
                d.mode = match mode {
                    Mode::Fused => msg::MODE_FUSED,
                    Mode::PoseOnly => msg::MODE_POSE_ONLY,
                    Mode::TextOnly => msg::MODE_TEXT_ONLY,
                };
                d.ranked_count = order.len() as u32;
                d.confidence = conf.clamp(0.0, 1.0);
                for (k, &i) in order.iter().enumerate() {
                    d.ranked_indices[k] = i as u32;
                    d.ranked_ids[k] = objects[i].id;
                    d.ranked_scores[k] = scores[i];
                }
            })?;
            decided_total += 1;
            metrics.messages_out += 1;
            metrics.record(started.elapsed());
        }
        // Recordings whose every cue is decided.
        let done: Vec<String> = sent
            .iter()
            .filter(|(r, n)| {
                (all_in(cue_seq, **n) || latest.as_deref().is_some_and(|l| l > r.as_str()))
                    && !pending
                        .iter()
                        .any(|p| p.cue.recording_id.as_str() == r.as_str())
            })
            .map(|(r, _)| r.clone())
            .collect();
        for r in done {
            sent.remove(&r);
            let n = seen.remove(&r).unwrap_or(0);
            let next = decisions.next_sequence();
            decisions_end.send_with(|e| {
                e.recording_id = id_text(&r);
                e.frame_count = n;
                e.next_sequence = next;
            })?;
            progressed = true;
        }
        if let Some((total, next)) = stream_end
            && all_in(cue_seq, next)
            && sent.is_empty()
            && pending.is_empty()
        {
            let next = decisions.next_sequence();
            decisions_end.send_with(|e| {
                e.recording_id = id_text(topics::END_OF_STREAM);
                e.frame_count = decided_total;
                e.next_sequence = next;
            })?;
            tracing::info!(
                decided = decided_total,
                cues = total,
                refused,
                "end of the stream: every reference decided"
            );
            stream_end = None;
            progressed = true;
        }
        metrics.messages_in = cues_in.received() + pose_in.received() + text_in.received();
        metrics.decode_errors =
            cues_in.decode_errors() + pose_in.decode_errors() + text_in.decode_errors();
        metrics.tick();
        if !progressed {
            let wait = if pending.is_empty() {
                Duration::from_millis(200)
            } else {
                liveness_period
            };
            inbox.wait(wait);
        }
    }
    metrics.finish();
    Ok(())
}
