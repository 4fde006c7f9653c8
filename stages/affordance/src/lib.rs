//! affordance: the pose pathway as a process.
//!
//! It joins two streams by event time: the frames of a recording (pose-replay) and the cues of
//! the same recording (speech-replay). A cue is scored once the frames its windows need have
//! arrived (the arm window up to hold + 10 frames, head and body up to phrase end + 0.5 s;
//! without a hold frame, the hold-frame rule's window), or the recording has ended: so what it
//! computes depends only on the data, never on the two replays' relative speed. Recordings are
//! taken one at a time in the replays' order; the next one's frames wait in the transport
//! (holding pose-replay back) until every cue of this one is scored, so memory is bounded by
//! one recording's frames and `max_pending_cues` cues.
//!
//! A stage that joins in the middle of a recording has missed frames; it skips that
//! recording's cues (fusion then decides them from the text pathway) rather than score them
//! differently from the offline evaluator.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::affordance;
use poserefer_method::dataset::Motion;
use poserefer_method::geometry::Vec3;
use poserefer_method::hold::{WINDOW_PAD_S, hold_frame_rule};
use poserefer_method::model::bundle::Manifest;
use poserefer_method::model::serve::{self, Part, Reference, ServedPart};
use poserefer_method::skeleton::JointLayout;
use poserefer_runtime::inbox::{Inbox, Queue};
use poserefer_runtime::marks::all_in;
use poserefer_runtime::scenes::Scenes;
use poserefer_runtime::settings::Flags;
use poserefer_runtime::stage::{
    CommonArgs, Endpoints, Metrics, Out, id_text, name as stage, short,
};
use poserefer_runtime::{shutdown, topics};

pub const SHIPPED: &str = include_str!("../../../configs/stages/affordance.toml");

/// The stage's flags (`poserefer stage affordance --help`).
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Configurations to serve (`*` or a comma-separated list).
    #[arg(long)]
    pub config: Option<String>,
    #[arg(long)]
    pub fold: Option<String>,
}

#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    pub bundle: PathBuf,
    pub config: String,
    pub fold: String,
    pub max_pending_cues: usize,
    pub fill_gaps: bool,
}

impl Args {
    fn flags(&self) -> Vec<(String, toml::Value)> {
        Flags::default()
            .text("bundle", self.bundle.as_ref().map(|d| d.display()))
            .text("config", self.config.as_ref())
            .text("fold", self.fold.as_ref())
            .into_vec()
    }
}

/// The recording being joined.
struct Current {
    id: String,
    motion: Option<Motion>,
    layout: Option<JointLayout>,
    /// The pose-end mark's `next_sequence` (once it arrived): every frame of the recording
    /// has a smaller header sequence.
    pose_mark: Option<u64>,
    /// Every frame of the recording has been taken (by the mark, or a later one is next).
    frames_all_in: bool,
    /// The cues-end mark's `next_sequence`, once it arrived.
    cue_mark: Option<u64>,
    /// Every cue of the recording has been taken.
    cues_all_in: bool,
    cues: VecDeque<Box<msg::ReferenceCue>>,
    /// Joined mid-recording (first frame not 0), or frames this stage cannot use.
    unusable: Option<String>,
    scored: u64,
    fill_gaps: bool,
}

impl Current {
    fn new(id: &str, fill_gaps: bool) -> Self {
        Self {
            id: id.to_string(),
            motion: None,
            layout: None,
            pose_mark: None,
            frames_all_in: false,
            cue_mark: None,
            cues_all_in: false,
            cues: VecDeque::new(),
            unusable: None,
            scored: 0,
            fill_gaps,
        }
    }

    fn pose_done(&self) -> bool {
        self.frames_all_in
    }

    fn cues_done(&self) -> bool {
        self.cues_all_in
    }

    /// Adds a frame; frames must come in order from 0 (a gap repeats the last frame, with a
    /// warning; a repeat is ignored).
    fn push(&mut self, f: &msg::PoseFrame) {
        if self.unusable.is_some() {
            return;
        }
        let joints = f.joint_count as usize;
        let m = match &mut self.motion {
            Some(m) => m,
            None => {
                if f.frame_index != 0 {
                    self.unusable = Some(format!(
                        "joined at frame {} (frames before it were missed)",
                        f.frame_index
                    ));
                    return;
                }
                let layout = match joints {
                    55 => JointLayout::SmplX55,
                    22 => JointLayout::Smpl22,
                    n => {
                        self.unusable = Some(format!("{n} joints per frame (55 or 22 are read)"));
                        return;
                    }
                };
                self.layout = Some(layout);
                self.motion.insert(Motion {
                    fps: f64::from(f.frame_rate_mhz) / 1000.0,
                    joints,
                    frames: 0,
                    data: Vec::new(),
                })
            }
        };
        if joints != m.joints {
            tracing::warn!(recording = %self.id, frame = f.frame_index, joints, "joint count changed: frame skipped");
            return;
        }
        let at = f.frame_index as usize;
        if at < m.frames {
            tracing::warn!(recording = %self.id, frame = at, "repeated frame ignored");
            return;
        }
        if at > m.frames && !self.fill_gaps {
            self.unusable = Some(format!("frames {}..{} are missing", m.frames, at));
            return;
        }
        while m.frames < at {
            tracing::warn!(recording = %self.id, frame = m.frames, "missing frame: the previous one repeated");
            let last = m.data[m.data.len() - joints * 3..].to_vec();
            m.data.extend_from_slice(&last);
            m.frames += 1;
        }
        m.data.extend(f.joints[..joints].iter().flatten());
        m.frames += 1;
    }
}

/// The last frame a cue needs (hold known, or the hold rule's window otherwise).
fn last_needed(fps: f64, cue: &msg::ReferenceCue) -> usize {
    let hold = match cue.hold() {
        Some(h) => h as usize,
        None => ((cue.phrase_end_s + WINDOW_PAD_S) * fps).round().max(0.0) as usize,
    };
    affordance::last_needed_frame(fps, hold, cue.phrase_end_s)
}

struct Stage {
    manifest: Manifest,
    served: Vec<ServedPart>,
    fold: Option<String>,
    scores: Out<msg::PoseScores>,
    scores_end: Out<msg::EndOfRecording>,
    metrics: Metrics,
    scenes: Scenes,
    /// pose-replay's end-of-stream mark was seen.
    pose_ended: bool,
    /// Header sequences of the latest frame and cue taken.
    frame_seq: Option<u64>,
    cue_seq: Option<u64>,
    fill_gaps: bool,
}

impl Stage {
    /// Scores one cue and publishes its PoseScores (or says why it cannot); whether it did.
    fn score(&mut self, cur: &Current, cue: &msg::ReferenceCue) -> anyhow::Result<bool> {
        let started = Instant::now();
        let rid = cue.reference_id.as_str();
        if let Some(why) = &cur.unusable {
            tracing::warn!(reference = rid, recording = %cur.id, "not scored: {why}");
            return Ok(false);
        }
        let Some(scene) = self.scenes.get(&cur.id) else {
            tracing::warn!(reference = rid, recording = %cur.id, "not scored: the recording's scene graph never came");
            return Ok(false);
        };
        let objects = scene.objects();
        let names: Vec<&str> = objects.iter().map(|o| o.category.as_str()).collect();
        let cats = match serve::category_indices(&self.manifest, &names) {
            Ok(c) => c,
            Err(e) => {
                tracing::error!(
                    reference = rid,
                    scene = scene.scene_id.as_str(),
                    "not scored: {e}"
                );
                return Ok(false);
            }
        };
        let centres: Vec<Vec3> = objects
            .iter()
            .map(|o| Vec3::new(o.centre[0], o.centre[1], o.centre[2]))
            .collect();
        let empty = Motion {
            fps: 30.0,
            joints: 0,
            frames: 0,
            data: Vec::new(),
        };
        let motion = cur.motion.as_ref().unwrap_or(&empty);
        let layout = cur.layout.unwrap_or(JointLayout::SmplX55);
        let hold = match cue.hold() {
            Some(h) => h as usize,
            None => hold_frame_rule(motion, cue.phrase_start_s, cue.phrase_end_s),
        };
        let feats = affordance::features(
            motion,
            layout,
            hold,
            cue.phrase_start_s,
            cue.phrase_end_s,
            &centres,
        );
        let flat: Vec<f32> = feats.concat();
        let room = scene.scene_id.as_str().to_string();
        let mut rows = Vec::with_capacity(self.served.len());
        for part in &self.served {
            let s = part
                .score(
                    Reference {
                        room: &room,
                        categories: &cats,
                    },
                    self.fold.as_deref(),
                    &flat,
                    &[],
                )
                .with_context(|| format!("{}: scoring {rid}", part.config.name))?;
            rows.push((part.config.name.clone(), s));
        }
        let n = objects.len();
        let needed = last_needed(motion.fps, cue).min(motion.frames.saturating_sub(1));
        let event_ns = (needed as f64 / motion.fps.max(1e-9) * 1e9) as u64;
        let bundle = id_text(&self.manifest.bundle_id);
        self.scores.send_with(|p| {
            p.header.event_time_ns = event_ns;
            p.reference_id = cue.reference_id;
            p.bundle_id.set_truncated(bundle.as_str());
            p.object_count = n as u32;
            p.config_count = rows.len() as u32;
            for (o, f) in feats.iter().enumerate() {
                p.features[o] = *f;
            }
            for (c, (name, s)) in rows.iter().enumerate() {
                p.configs[c] = short(name);
                p.scores[c][..n].copy_from_slice(s);
            }
        })?;
        self.metrics.messages_out += 1;
        self.metrics.record(started.elapsed());
        Ok(true)
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let Some(s) = args
        .common
        .settings::<Settings>(stage::AFFORDANCE, SHIPPED, args.flags())?
    else {
        return Ok(());
    };
    let manifest = Manifest::read(&s.bundle)
        .with_context(|| format!("reading the bundle at {}", s.bundle.display()))?;
    let names = serve::select_configs(&manifest, &s.config, Part::Pose)?;
    if names.len() > msg::MAX_CONFIGS {
        anyhow::bail!(
            "{} configurations to serve; a PoseScores carries at most {}",
            names.len(),
            msg::MAX_CONFIGS
        );
    }
    let served = names
        .iter()
        .map(|n| serve::load_part(&s.bundle, &manifest, n, Part::Pose))
        .collect::<Result<Vec<_>, _>>()?;
    let ends = Endpoints::open(stage::AFFORDANCE, &args.common.bus)?;
    let mut inbox = Inbox::new();
    let mut scenes_in = ends.subscribe(&mut inbox, topics::SCENE, 16)?;
    let mut frames_in = ends.subscribe(&mut inbox, topics::POSE_FRAMES, 256)?;
    let mut pose_end_in = ends.subscribe(&mut inbox, topics::POSE_END, 16)?;
    let mut cues_in = ends.subscribe(&mut inbox, topics::CUES, 64)?;
    let mut cues_end_in = ends.subscribe(&mut inbox, topics::CUES_END, 16)?;
    let mut st = Stage {
        manifest,
        served,
        fold: (!s.fold.is_empty()).then(|| s.fold.clone()),
        scores: ends.publisher(topics::POSE_SCORES)?,
        scores_end: ends.publisher(topics::POSE_SCORES_END)?,
        metrics: Metrics::new(stage::AFFORDANCE, &ends),
        scenes: Scenes::default(),
        pose_ended: false,
        frame_seq: None,
        cue_seq: None,
        fill_gaps: s.fill_gaps,
    };
    tracing::info!(configs = ?names, bundle = %st.manifest.bundle_id, "serving the pose pathway");
    let mut cur: Option<Current> = None;
    let mut stream_ended = false;
    while !shutdown::requested() {
        let mut progressed = false;
        while let Some(g) = scenes_in.pop() {
            st.scenes.insert(g);
            progressed = true;
        }
        progressed |= step(
            &mut st,
            &mut cur,
            &mut frames_in,
            &mut pose_end_in,
            &mut cues_in,
            &mut cues_end_in,
            s.max_pending_cues,
        )?;
        // Scenes that came during this pass are needed by the next one.
        while let Some(g) = scenes_in.pop() {
            st.scenes.insert(g);
            progressed = true;
        }
        if cur.is_none()
            && !stream_ended
            && let Some(e) = cues_end_in.peek()
            && e.recording_id.as_str() == topics::END_OF_STREAM
        {
            {
                cues_end_in.pop();
                let (n, next) = (st.metrics.messages_out, st.scores.next_sequence());
                st.scores_end.send_with(|m| {
                    m.recording_id = id_text(topics::END_OF_STREAM);
                    m.frame_count = n;
                    m.next_sequence = next;
                })?;
                stream_ended = true;
                tracing::info!("end of the stream: every cue handled");
                progressed = true;
            }
        }
        st.metrics.decode_errors =
            frames_in.decode_errors() + cues_in.decode_errors() + scenes_in.decode_errors();
        st.metrics.messages_in = frames_in.received() + cues_in.received();
        st.metrics.tick();
        if !progressed {
            inbox.wait(Duration::from_millis(200));
        }
    }
    st.metrics.finish();
    Ok(())
}

/// One pass over the inputs; whether anything moved.
fn step(
    st: &mut Stage,
    cur: &mut Option<Current>,
    frames_in: &mut Queue<msg::PoseFrame>,
    pose_end_in: &mut Queue<msg::EndOfRecording>,
    cues_in: &mut Queue<msg::ReferenceCue>,
    cues_end_in: &mut Queue<msg::EndOfRecording>,
    max_pending: usize,
) -> anyhow::Result<bool> {
    let mut progressed = false;
    // Which recording: the one the pose stream is on.
    if cur.is_none() {
        let next = frames_in
            .peek()
            .map(|f| f.recording_id.as_str().to_string())
            .or_else(|| {
                pose_end_in
                    .peek()
                    .map(|e| e.recording_id.as_str().to_string())
                    .filter(|r| r != topics::END_OF_STREAM)
            });
        match next {
            Some(r) => *cur = Some(Current::new(&r, st.fill_gaps)),
            None => {
                if let Some(e) = pose_end_in.peek()
                    && e.recording_id.as_str() == topics::END_OF_STREAM
                {
                    pose_end_in.pop();
                    st.pose_ended = true;
                }
                // After the pose stream's end, cues of recordings whose frames never came.
                let mut moved = false;
                if st.pose_ended {
                    while let Some(q) = cues_in.pop() {
                        tracing::warn!(
                            reference = q.reference_id.as_str(),
                            "not scored: its recording's frames never came"
                        );
                        moved = true;
                    }
                    while cues_end_in
                        .peek()
                        .is_some_and(|e| e.recording_id.as_str() != topics::END_OF_STREAM)
                    {
                        cues_end_in.pop();
                        moved = true;
                    }
                }
                return Ok(moved);
            }
        }
    }
    let Some(c) = cur.as_mut() else {
        return Ok(false);
    };
    // Frames of this recording (leftovers of an earlier one, after joining late, are dropped).
    while let Some(f) = frames_in.peek() {
        let r = f.recording_id.as_str();
        if r > c.id.as_str() {
            c.frames_all_in = c.pose_mark.is_some();
            break;
        }
        let mine = r == c.id;
        if let Some(f) = frames_in.pop() {
            st.frame_seq = Some(f.header.sequence);
            if mine {
                c.push(&f);
            }
        }
        progressed = true;
    }
    if c.pose_mark.is_none()
        && let Some(e) = pose_end_in.peek()
        && (e.recording_id.as_str() == c.id || e.recording_id.as_str() == topics::END_OF_STREAM)
    {
        c.pose_mark = Some(e.next_sequence);
        if e.recording_id.as_str() == c.id {
            pose_end_in.pop();
        }
        progressed = true;
    }
    if let Some(next) = c.pose_mark
        && !c.frames_all_in
        && all_in(st.frame_seq, next)
    {
        c.frames_all_in = true;
        progressed = true;
    }
    // Cues of this recording (earlier recordings' cues are not scored: their frames passed).
    while c.cues.len() < max_pending {
        let Some(q) = cues_in.peek() else { break };
        let r = q.recording_id.as_str().to_string();
        if r.as_str() > c.id.as_str() {
            // A cue of a later recording: every cue of this one has been taken (this stage
            // may have joined after its mark).
            if !c.cues_all_in {
                c.cues_all_in = true;
                progressed = true;
            }
            break;
        }
        if let Some(q) = cues_in.pop() {
            st.cue_seq = Some(q.header.sequence);
            if r == c.id {
                c.cues.push_back(q);
            } else {
                tracing::warn!(reference = q.reference_id.as_str(), recording = %r, "not scored: its recording's frames were not seen");
            }
        }
        progressed = true;
    }
    while c.cue_mark.is_none() {
        let Some(e) = cues_end_in.peek() else { break };
        let (r, next) = (e.recording_id.as_str().to_string(), e.next_sequence);
        if r == c.id {
            c.cue_mark = Some(next);
        } else if r == topics::END_OF_STREAM || r.as_str() > c.id.as_str() {
            // This stage joined after the recording's mark (or speech-replay has none):
            // wait for what was sent before the later mark.
            c.cue_mark = Some(next);
            break;
        }
        cues_end_in.pop();
        progressed = true;
    }
    if let Some(next) = c.cue_mark
        && !c.cues_all_in
        && all_in(st.cue_seq, next)
    {
        c.cues_all_in = true;
        progressed = true;
    }
    // Score every cue whose frames are in.
    while let Some(q) = c.cues.front() {
        let ready = c.pose_done()
            || c.unusable.is_some()
            || c.motion
                .as_ref()
                .is_some_and(|m| m.frames > last_needed(m.fps, q));
        // The scene comes on its own topic: wait for it, unless a later one has come.
        let scene = st.scenes.get(&c.id).is_some() || st.scenes.passed(&c.id);
        if !(ready && scene) {
            break;
        }
        if let Some(q) = c.cues.pop_front()
            && st.score(c, &q)?
        {
            c.scored += 1;
        }
        progressed = true;
    }
    if c.pose_done() && c.cues_done() && c.cues.is_empty() {
        let (id, n, next) = (id_text(&c.id), c.scored, st.scores.next_sequence());
        st.scores_end.send_with(|e| {
            e.recording_id = id;
            e.frame_count = n;
            e.next_sequence = next;
        })?;
        tracing::debug!(recording = %c.id, scored = n, "recording done");
        *cur = None;
        progressed = true;
    }
    Ok(progressed)
}
