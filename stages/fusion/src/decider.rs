//! Fusion's decision rule as a state machine: cues, scores, marks, scenes and what is known of
//! the pathways' liveness go in; decisions and end marks come out. No bus, no clock of its own
//! (the caller passes `now`), so every case the pipeline can meet is a unit test here.
//!
//! A reference is decided, in cue order, once each pathway has either scored it or is absent
//! for it:
//! - not there: it never announced itself, or it has been neither alive (its node or
//!   liveliness token) nor heard from (its heartbeats) for `rejoin_grace` (a killed pathway
//!   that the launcher respawns is back well within it, with the recent past of its inputs,
//!   and scores the references that came meanwhile: they are fused, late, instead of
//!   degraded). Heartbeats count as presence as liveness does: across hosts, liveliness can
//!   trail the data under load;
//! - silent: in real time only, no heartbeat for `absent_after` (a hung process keeps its
//!   node, so liveness alone does not see it);
//! - past it: it scored a later cue (a pathway scores cues in order), or it marked the cue's
//!   recording done (and every score the mark counts has come);
//! - out of time: in real time only, `deadline` after the cue came.
//!
//! Every cue gets exactly one decision: `fused`, `pose_only`, `text_only`, or `none` with the
//! reason when nothing could score it. A reference decided before (by this process, or by a
//! predecessor: see [`Decider::restore`]) is never decided again; a cue or a score that comes
//! again (history after a restart) is counted and ignored.
//!
//! End marks and scores carry per-process sequence numbers: a restarted pathway counts from 0
//! again, so a mark is matched with the scores of the same writer (`header.source`, the
//! writer's instance id).

use std::collections::{HashMap, VecDeque};

use std::time::{Duration, Instant};

use poserefer_messages as msg;
use poserefer_method::model::Mode;
use poserefer_runtime::marks::all_in;
use poserefer_runtime::recent::Recent;
use poserefer_runtime::scenes::Scenes;
use poserefer_runtime::topics::END_OF_STREAM;

/// What the fusion stage fuses with: the served configurations' gates.
pub trait Gate {
    /// Whether `config` is served.
    fn serves(&self, config: &str) -> bool;
    /// The fused scores of one reference in `room` from the pathways' raw scores (either may
    /// be absent), and the mode; `None` when the configuration's pathways did not score it.
    fn fuse(
        &self,
        config: &str,
        room: &str,
        pose: Option<&[f32]>,
        text: Option<&[f32]>,
    ) -> anyhow::Result<Option<(Vec<f32>, Mode)>>;
}

/// The pathways fusion waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Which {
    Pose,
    Text,
}

impl Which {
    pub fn name(self) -> &'static str {
        match self {
            Which::Pose => "pose",
            Which::Text => "text",
        }
    }
}

/// The decision rule's settings.
#[derive(Debug, Clone)]
pub struct Rules {
    /// Wall-clock rules apply (the replays run in real time): heartbeats and the deadline.
    pub realtime: bool,
    /// In real time, a pathway not heard from for this long is absent.
    pub absent_after: Duration,
    /// A pathway whose process went away counts as absent only after this long (zero: at
    /// once); it may be respawned and rejoin first.
    pub rejoin_grace: Duration,
    /// In real time, a reference waits at most this long after its cue (`None`: no limit).
    pub deadline: Option<Duration>,
    /// In real time, a reference whose recording's scene has not come waits at most this long
    /// after its cue, then is decided `none` (`None`: it waits for the scene).
    pub scene_wait: Option<Duration>,
    /// The configuration before a text-encoder says which.
    pub config: String,
    /// The bundle whose scores are fused; scores of another are refused.
    pub bundle_id: String,
}

/// Why a reference got no ranking.
pub mod reason {
    pub const NO_PATHWAY: &str = "neither pathway scored it";
    pub const NO_SCENE: &str = "its recording's scene graph never came";
    pub const NOT_SCORED_FOR_CONFIG: &str = "the configuration's pathways did not score it";
}

/// One decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Decided {
    pub reference_id: String,
    pub recording_id: String,
    pub config: String,
    /// `None`: no pathway could score it (`reason` says why).
    pub mode: Option<Mode>,
    /// Scene object indices, best first, and their fused scores.
    pub ranked: Vec<usize>,
    pub scores: Vec<f32>,
    pub reason: Option<&'static str>,
    /// The latest event time of what it was decided from.
    pub event_time_ns: u64,
}

/// What the rule says.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    Decision(Decided),
    /// Every cue of the recording is decided (by this process: `decided` of them).
    RecordingDone {
        recording: String,
        decided: u64,
    },
    /// The cue stream ended and every cue is decided (`decided` by this process).
    StreamDone {
        decided: u64,
    },
}

/// Counters of what came and was not used.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Counts {
    pub decided: u64,
    /// Decisions without a ranking (mode `none`).
    pub undecidable: u64,
    /// Scores of another bundle or for another scene's objects.
    pub refused: u64,
    /// Cues or scores of references decided before (history after a restart, a repeat).
    pub repeated: u64,
    /// Real time: references decided `none` because their recording's scene did not come
    /// within the scene wait (a source that never sent it).
    pub scene_never_came: u64,
}

struct Pending {
    cue: Box<msg::ReferenceCue>,
    index: u64,
    arrived: Instant,
}

/// Recordings marked done, bounded.
struct Done(Recent<String>);

impl Default for Done {
    fn default() -> Self {
        Self(Recent::new(DONE_KEPT))
    }
}

impl Done {
    fn contains(&self, r: &str) -> bool {
        self.0.contains(r)
    }
    fn insert(&mut self, r: String) {
        self.0.put(r);
    }
}

/// What fusion knows of one pathway.
#[derive(Default)]
struct Pathway {
    alive: bool,
    /// When liveness last said it went away (`None`: alive, or never seen).
    gone_since: Option<Instant>,
    /// It was alive at some point (else it never announced itself: absent at once).
    seen_alive: bool,
    /// Its health said "running" at some point (it announced itself on the health topic).
    announced: bool,
    heard: Option<Instant>,
    /// Back (respawned) since then, and neither heard from nor scoring yet: its start-up
    /// (reading its inputs' history) runs before its first heartbeat, so until that comes it
    /// is judged by the rejoin grace, not by silence.
    rejoining_since: Option<Instant>,
    /// The index of the latest cue it scored.
    progress: Option<u64>,
    /// Recordings it marked done, once every score before the mark came (the latest
    /// [`DONE_KEPT`]).
    done: Done,
    /// Marks that came before the scores they close: (writer, recording) -> `next_sequence`.
    marks: HashMap<(u32, String), u64>,
    /// The highest score sequence seen, per writer.
    seq: HashMap<u32, u64>,
}

impl Pathway {
    /// Alive by liveness (its node or liveliness token), or heard from (a heartbeat) within
    /// `grace`: heartbeats count as presence as much as liveness does, because across hosts,
    /// under a loaded router, liveliness can trail the data and the heartbeats by more than
    /// the grace.
    fn there(&self, now: Instant, grace: Duration) -> bool {
        self.alive
            || self
                .heard
                .is_some_and(|t| now.saturating_duration_since(t) < grace)
    }

    fn absent_for(&self, p: &Pending, now: Instant, rules: &Rules) -> bool {
        // Silence is the sign of a hang: a process that went away is judged by the grace.
        let silent = rules.realtime
            && self.alive
            && match self.rejoining_since {
                Some(t) => now.saturating_duration_since(t) >= rules.rejoin_grace,
                None => self
                    .heard
                    .is_none_or(|t| now.saturating_duration_since(t) > rules.absent_after),
            };
        // Never announced and never heard from: absent at once (an ablated pathway). One
        // whose scores or whose "running" came is there, whatever liveness says yet (a remote
        // host's liveliness can trail its data, and the replays start on that "running"):
        // absent only once gone for the grace.
        // Gone: neither alive nor heard from within the grace, and known to have gone for the
        // grace (or never known at all).
        let known = self.seen_alive || self.announced || !self.seq.is_empty();
        let over = |t: Instant| now.saturating_duration_since(t) >= rules.rejoin_grace;
        let gone = !self.there(now, rules.rejoin_grace)
            && (!known
                || self.gone_since.is_some_and(over)
                || (self.gone_since.is_none() && !self.alive && self.heard.is_some_and(over)));
        gone || silent
            || self.progress.is_some_and(|i| i > p.index)
            || self.done.contains(p.cue.recording_id.as_str())
    }

    /// A score from `writer` with sequence `seq` came: apply the marks it completes.
    fn scored(&mut self, writer: u32, seq: u64) {
        // Scoring, its loop runs: from now on silence judges it, as after a heartbeat.
        self.rejoining_since = None;
        let s = self.seq.entry(writer).or_insert(seq);
        *s = (*s).max(seq);
        let highest = Some(*s);
        let done: Vec<(u32, String)> = self
            .marks
            .iter()
            .filter(|((w, _), next)| *w == writer && all_in(highest, **next))
            .map(|(k, _)| k.clone())
            .collect();
        for k in done {
            self.marks.remove(&k);
            self.done.insert(k.1);
        }
    }

    fn mark(&mut self, writer: u32, recording: &str, next: u64) {
        if all_in(self.seq.get(&writer).copied(), next) {
            self.done.insert(recording.to_string());
        } else {
            self.marks.insert((writer, recording.to_string()), next);
        }
    }
}

impl std::fmt::Debug for Decider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Decider")
            .field("pending", &self.pending.len())
            .field("decided", &self.decided.len())
            .field("counts", &self.counts)
            .finish()
    }
}

/// Fusion's decision rule.
pub struct Decider {
    rules: Rules,
    pending: VecDeque<Pending>,
    /// Reference id -> cue index, for the pending ones.
    index_of: HashMap<String, u64>,
    next_index: u64,
    /// The references decided lately, by this process or (restored) a predecessor: the last
    /// [`DECIDED_KEPT`], far more than the topics' history can bring back, so a session of any
    /// length keeps bounded memory (the soak benchmark's looped replay).
    decided: Recent<String>,
    pose_scores: HashMap<String, Box<msg::PoseScores>>,
    text_scores: HashMap<String, Box<msg::TextScores>>,
    pose: Pathway,
    text: Pathway,
    scenes: Scenes,
    last_config: String,
    /// Per recording: cues taken, and decisions made by this process.
    seen: HashMap<String, u64>,
    decided_in: HashMap<String, u64>,
    /// Cue marks not yet passed on: recording -> (writer, `next_sequence`).
    cue_marks: HashMap<String, (u32, u64)>,
    stream_end: Option<(u32, u64)>,
    /// The highest cue sequence seen, per writer.
    cue_seq: HashMap<u32, u64>,
    /// The latest recording a cue came from: earlier recordings' cues no longer come.
    latest: Option<String>,
    /// When fusion last looked ([`Decider::looking`]).
    last_look: Option<Instant>,
    pub counts: Counts,
}

/// A turn of fusion's loop is at most a heartbeat period (50 ms) of waiting plus its work; a
/// gap between two looks longer than this means fusion itself was held up.
pub const HELD_UP: Duration = Duration::from_millis(100);

/// How many decided references are remembered (see `Decider::decided`).
pub const DECIDED_KEPT: usize = 16_384;
/// How many recordings a pathway's done marks are remembered for.
const DONE_KEPT: usize = 4_096;

/// Scores kept for references whose cue has not come: bounded, so a stream of scores for
/// references that never come cannot grow without end.
const MAX_EARLY_SCORES: usize = 4096;

impl Decider {
    pub fn new(rules: Rules) -> Self {
        let last_config = rules.config.clone();
        Self {
            rules,
            pending: VecDeque::new(),
            index_of: HashMap::new(),
            next_index: 0,
            decided: Recent::new(DECIDED_KEPT),
            pose_scores: HashMap::new(),
            text_scores: HashMap::new(),
            pose: Pathway::default(),
            text: Pathway::default(),
            scenes: Scenes::default(),
            last_config,
            seen: HashMap::new(),
            decided_in: HashMap::new(),
            cue_marks: HashMap::new(),
            stream_end: None,
            cue_seq: HashMap::new(),
            latest: None,
            last_look: None,
            counts: Counts::default(),
        }
    }

    /// Fusion looks at its inputs at `now` (call it first in each turn of the loop). Silence
    /// is what fusion did not hear while it was listening: when its own loop was held up
    /// since the last look (a starved core, a slow iceoryx2 cleanup), the heartbeats that
    /// came meanwhile are still queued, but a pathway that was as starved has not sent them
    /// yet. So the time fusion was away does not count toward any pathway's silence: a hung
    /// one is still found silent after `absent_after` of listening. Returns how long fusion
    /// was away, when it was held up.
    pub fn looking(&mut self, now: Instant) -> Option<Duration> {
        let away = self
            .last_look
            .map(|t| now.saturating_duration_since(t))
            .filter(|&d| d > HELD_UP);
        self.last_look = Some(now);
        let away = away?;
        for p in [&mut self.pose, &mut self.text] {
            if let Some(t) = p.heard.as_mut() {
                *t = (*t + away).min(now);
            }
        }
        Some(away)
    }

    /// References a predecessor decided (its log): they are not decided again.
    pub fn restore(&mut self, decided: impl IntoIterator<Item = String>) {
        for r in decided {
            self.decided.put(r);
        }
    }

    /// The scene's object ids of `recording` at `indices` (empty if its scene is gone).
    pub fn object_ids(&self, recording: &str, indices: &[usize]) -> Vec<msg::ObjectIdText> {
        let Some(scene) = self.scenes.get(recording) else {
            return Vec::new();
        };
        let objects = scene.objects();
        indices
            .iter()
            .filter_map(|&i| objects.get(i).map(|o| o.id))
            .collect()
    }

    /// How many references are waiting.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    fn pathway(&mut self, w: Which) -> &mut Pathway {
        match w {
            Which::Pose => &mut self.pose,
            Which::Text => &mut self.text,
        }
    }

    /// What liveness says of a pathway (node or liveliness token present), now.
    pub fn set_alive(&mut self, w: Which, alive: bool, now: Instant) {
        let p = self.pathway(w);
        if p.alive && !alive {
            p.gone_since = Some(now);
        }
        if alive && !p.alive {
            // Back (respawned): judged by the grace until its first heartbeat.
            p.heard = Some(now);
            if p.seen_alive {
                p.rejoining_since = Some(now);
            }
        }
        if alive {
            p.gone_since = None;
            p.seen_alive = true;
        }
        p.alive = alive;
    }

    /// A "running" health (a heartbeat) of a pathway came.
    pub fn heard(&mut self, w: Which, now: Instant) {
        let p = self.pathway(w);
        p.heard = Some(now);
        p.rejoining_since = None;
        p.announced = true;
    }

    /// Whether a pathway counts as there now (alive, and in real time heard from lately).
    pub fn present(&self, w: Which, now: Instant) -> bool {
        let p = match w {
            Which::Pose => &self.pose,
            Which::Text => &self.text,
        };
        let rejoining = p
            .rejoining_since
            .is_some_and(|t| now.saturating_duration_since(t) < self.rules.rejoin_grace);
        p.there(now, self.rules.rejoin_grace)
            && (!self.rules.realtime
                || rejoining
                || p.heard
                    .is_some_and(|t| now.saturating_duration_since(t) <= self.rules.absent_after))
    }

    pub fn on_scene(&mut self, g: Box<msg::SceneGraph>) {
        self.scenes.insert(g);
    }

    pub fn on_cue(&mut self, c: Box<msg::ReferenceCue>, now: Instant) {
        let rid = c.reference_id.as_str().to_string();
        let rec = c.recording_id.as_str().to_string();
        let s = self.cue_seq.entry(c.header.source).or_insert(0);
        *s = (*s).max(c.header.sequence);
        if self.decided.contains(&rid) || self.index_of.contains_key(&rid) {
            self.counts.repeated += 1;
            return;
        }
        if self.latest.as_deref().is_none_or(|l| rec.as_str() > l) {
            self.latest = Some(rec.clone());
        }
        *self.seen.entry(rec).or_default() += 1;
        let index = self.next_index;
        self.next_index += 1;
        self.index_of.insert(rid.clone(), index);
        if self.pose_scores.contains_key(&rid) {
            self.pose.progress = self.pose.progress.max(Some(index));
        }
        if self.text_scores.contains_key(&rid) {
            self.text.progress = self.text.progress.max(Some(index));
        }
        self.pending.push_back(Pending {
            cue: c,
            index,
            arrived: now,
        });
    }

    /// A score of pathway `w` for reference `rid` from bundle `bundle` (writer, sequence):
    /// whether it is kept.
    fn on_score(&mut self, w: Which, rid: &str, bundle: &str, writer: u32, seq: u64) -> bool {
        // A refused score still came: the writer's marks count it.
        self.pathway(w).scored(writer, seq);
        if bundle != self.rules.bundle_id {
            self.counts.refused += 1;
            tracing::error!(reference = rid, theirs = bundle, ours = %self.rules.bundle_id, pathway = w.name(), "scores of another bundle refused");
            return false;
        }
        let index = self.index_of.get(rid).copied();
        let p = self.pathway(w);
        if let Some(i) = index {
            p.progress = p.progress.max(Some(i));
        }
        if self.decided.contains(rid) {
            self.counts.repeated += 1;
            return false;
        }
        let early = self.pose_scores.len() + self.text_scores.len();
        if index.is_none() && early >= MAX_EARLY_SCORES {
            tracing::warn!(
                reference = rid,
                "scores for a reference whose cue has not come: too many waiting, dropped"
            );
            return false;
        }
        true
    }

    pub fn on_pose_scores(&mut self, s: Box<msg::PoseScores>) {
        let rid = s.reference_id.as_str().to_string();
        let (w, q) = (s.header.source, s.header.sequence);
        if self.on_score(Which::Pose, &rid, s.bundle_id.as_str(), w, q) {
            self.pose_scores.insert(rid, s);
        }
    }

    pub fn on_text_scores(&mut self, s: Box<msg::TextScores>) {
        let rid = s.reference_id.as_str().to_string();
        let (w, q) = (s.header.source, s.header.sequence);
        if self.on_score(Which::Text, &rid, s.bundle_id.as_str(), w, q) {
            self.text_scores.insert(rid, s);
        }
    }

    /// A pathway's end-of-recording mark.
    pub fn on_scores_end(&mut self, w: Which, e: &msg::EndOfRecording) {
        let r = e.recording_id.as_str();
        if r != END_OF_STREAM {
            let writer = e.header.source;
            self.pathway(w).mark(writer, r, e.next_sequence);
        }
    }

    /// speech-replay's end-of-recording (or end-of-stream) mark.
    pub fn on_cues_end(&mut self, e: &msg::EndOfRecording) {
        let r = e.recording_id.as_str();
        let mark = (e.header.source, e.next_sequence);
        if r == END_OF_STREAM {
            self.stream_end = Some(mark);
        } else {
            self.cue_marks.insert(r.to_string(), mark);
        }
    }

    /// Everything that can be decided now, in cue order, then the end marks that follow.
    pub fn decide(&mut self, now: Instant, gate: &dyn Gate) -> anyhow::Result<Vec<Output>> {
        // A pathway that scored or said "running" but that liveness has not shown: its grace
        // runs from now.
        for p in [&mut self.pose, &mut self.text] {
            if !p.alive
                && !p.seen_alive
                && (p.announced || !p.seq.is_empty())
                && p.gone_since.is_none()
            {
                p.gone_since = Some(now);
            }
        }
        let mut out = Vec::new();
        // Recordings whose scene has not come: their cues wait, in order, while the cues of
        // other recordings go on (a foreign source's cue for a recording whose scene it never
        // sends holds back no one else's).
        let mut waiting_for_scene: Vec<String> = Vec::new();
        let mut at = 0;
        while let Some(p) = self.pending.get(at) {
            let rid = p.cue.reference_id.as_str();
            let rec = p.cue.recording_id.as_str();
            if waiting_for_scene.iter().any(|r| r == rec) {
                at += 1;
                continue;
            }
            let waited = now.saturating_duration_since(p.arrived);
            let late = self.rules.realtime && self.rules.deadline.is_some_and(|d| waited > d);
            let no_scene = self.scenes.get(rec).is_none() && !self.scenes.passed(rec);
            // In real time a scene that has not come within its wait will not: decided
            // `none` (no scene) rather than held for ever.
            let scene_given_up = no_scene
                && self.rules.realtime
                && self.rules.scene_wait.is_some_and(|w| waited > w);
            if no_scene && !late && !scene_given_up {
                // The scene comes on its own topic: wait for it, unless it will not come.
                waiting_for_scene.push(rec.to_string());
                at += 1;
                continue;
            }
            let pose_ok =
                self.pose_scores.contains_key(rid) || self.pose.absent_for(p, now, &self.rules);
            let text_ok =
                self.text_scores.contains_key(rid) || self.text.absent_for(p, now, &self.rules);
            if !(late || scene_given_up || (pose_ok && text_ok)) {
                break;
            }
            let Some(p) = self.pending.remove(at) else {
                break;
            };
            if scene_given_up {
                self.counts.scene_never_came += 1;
                tracing::warn!(
                    reference = p.cue.reference_id.as_str(),
                    recording = p.cue.recording_id.as_str(),
                    waited_s = waited.as_secs_f64(),
                    total = self.counts.scene_never_came,
                    "decided without a ranking: its recording's scene did not come within scene_wait_s"
                );
            }
            let d = self.decide_one(&p.cue, gate)?;
            self.index_of.remove(&d.reference_id);
            self.decided.put(d.reference_id.clone());
            *self.decided_in.entry(d.recording_id.clone()).or_default() += 1;
            self.counts.decided += 1;
            if d.mode.is_none() {
                self.counts.undecidable += 1;
            }
            out.push(Output::Decision(d));
        }
        self.recordings_done(&mut out);
        Ok(out)
    }

    fn decide_one(&mut self, cue: &msg::ReferenceCue, gate: &dyn Gate) -> anyhow::Result<Decided> {
        let rid = cue.reference_id.as_str();
        let rec = cue.recording_id.as_str();
        let ps = self.pose_scores.remove(rid);
        let ts = self.text_scores.remove(rid);
        // Which configuration: the text-encoder's, else the last one.
        if let Some(t) = &ts
            && let Some(c) = t.configs[..(t.config_count as usize).min(msg::MAX_CONFIGS)]
                .iter()
                .map(|c| c.as_str())
                .find(|c| gate.serves(c))
        {
            self.last_config = c.to_string();
        }
        let config = self.last_config.clone();
        let event = ps
            .as_ref()
            .map_or(0, |p| p.header.event_time_ns)
            .max(ts.as_ref().map_or(0, |t| t.header.event_time_ns));
        let mut d = Decided {
            reference_id: rid.to_string(),
            recording_id: rec.to_string(),
            config: config.clone(),
            mode: None,
            ranked: Vec::new(),
            scores: Vec::new(),
            reason: None,
            event_time_ns: event,
        };
        let Some(scene) = self.scenes.get(rec) else {
            d.reason = Some(reason::NO_SCENE);
            return Ok(d);
        };
        if ps.is_none() && ts.is_none() {
            d.reason = Some(reason::NO_PATHWAY);
            return Ok(d);
        }
        let n = scene.objects().len();
        let row = |configs: &[msg::ShortText], scores: &[[f32; msg::MAX_OBJECTS]]| {
            configs
                .iter()
                .position(|c| c.as_str() == config)
                .map(|i| scores[i][..n].to_vec())
        };
        let mut refused = 0;
        let prow = ps.as_ref().and_then(|p| {
            if p.object_count as usize != n {
                refused += 1;
                tracing::error!(
                    reference = rid,
                    got = p.object_count,
                    want = n,
                    "pose scores for another scene refused"
                );
                return None;
            }
            row(&p.configs[..p.config_count as usize], &p.scores)
        });
        let trow = ts.as_ref().and_then(|t| {
            if t.object_count as usize != n {
                refused += 1;
                tracing::error!(
                    reference = rid,
                    got = t.object_count,
                    want = n,
                    "text scores for another scene refused"
                );
                return None;
            }
            row(&t.configs[..t.config_count as usize], &t.scores)
        });
        self.counts.refused += refused;
        let room = scene.scene_id.as_str().to_string();
        match gate.fuse(&config, &room, prow.as_deref(), trow.as_deref())? {
            Some((scores, mode)) => {
                // Ties in the offline evaluator's seeded order (by reference and object id).
                let objects = scene.objects();
                let order = poserefer_method::model::eval::ranking_by(&scores, |i| {
                    objects.get(i).map_or(i as u64, |o| {
                        poserefer_method::model::eval::tie_key(rid, o.id.as_str())
                    })
                });
                d.scores = order.iter().map(|&i| scores[i]).collect();
                d.ranked = order;
                d.mode = Some(mode);
            }
            None => d.reason = Some(reason::NOT_SCORED_FOR_CONFIG),
        }
        Ok(d)
    }

    /// Recordings whose every cue is decided (their mark complete, or a later recording's
    /// cues came), and the stream's end once every recording is.
    fn recordings_done(&mut self, out: &mut Vec<Output>) {
        let mut done: Vec<String> = self
            .cue_marks
            .iter()
            .filter(|(r, (w, next))| {
                (all_in(self.cue_seq.get(w).copied(), *next)
                    || self.latest.as_deref().is_some_and(|l| l > r.as_str()))
                    && !self
                        .pending
                        .iter()
                        .any(|p| p.cue.recording_id.as_str() == r.as_str())
            })
            .map(|(r, _)| r.clone())
            .collect();
        done.sort();
        for r in done {
            self.cue_marks.remove(&r);
            self.seen.remove(&r);
            let decided = self.decided_in.remove(&r).unwrap_or(0);
            out.push(Output::RecordingDone {
                recording: r,
                decided,
            });
        }
        if let Some((w, next)) = self.stream_end
            && all_in(self.cue_seq.get(&w).copied(), next)
            && self.cue_marks.is_empty()
            && self.pending.is_empty()
        {
            out.push(Output::StreamDone {
                decided: self.counts.decided,
            });
            self.stream_end = None;
        }
    }
}

#[cfg(test)]
mod tests;
