//! The affordance stage's join as a state machine: frames, cues, end marks and scenes go in;
//! which cue to score now (with the motion to score it on), which cannot be scored, and which
//! recording is done come out. No bus: the stage offers what it peeks at its queues, and a
//! frame or cue of a later recording is left there (`Offer::Later`), which holds the replays
//! back and bounds memory to one recording's frames plus `max_pending` cues.
//!
//! A cue is scored once every frame its features read has come ([`needed_frames`]: the arm
//! window around the hold frame, the head and body window around the phrase, and without an
//! annotated hold the whole window the hold-frame rule reads), and only if none of those
//! frames is missing: what it computes is then exactly what the offline evaluator computes,
//! whatever came before or was lost elsewhere. So a stage that joins in the middle of a
//! recording (restarted, with the topics' recent history) scores every cue whose frames it
//! has, and a gap in the frames costs only the cues whose windows it touches. Frames that
//! never came are stored as zeros (never read, by the rule above).
//!
//! A live session never ends, so the frames are kept in a window by time ([`Window`]): frames
//! older than `window_s` before the newest are dropped, except those a waiting cue still
//! reads. A replay is exact however long its recordings: its frames are not taken more than
//! `window_s` ahead of the cue stream (they wait in the transport, holding the replay back),
//! so no cue still to come can need a frame already dropped. A live source must never be
//! held back: its frames are always taken, and what cannot be scored exactly is counted and
//! skipped (a cue whose frames left the window, a cue whose window lies more than
//! `max_cue_lead_s` past the newest frame, frames whose event time runs backwards).
//!
//! End marks carry the writer's own sequence numbers (`header.source` is the writer's
//! instance id): a mark is complete once the message before its `next_sequence` has come from
//! that writer, or once a later recording's data has.

use std::collections::{HashMap, VecDeque};

use poserefer_messages as msg;
use poserefer_method::affordance::needed_frames;
use poserefer_method::dataset::Motion;
use poserefer_method::skeleton::JointLayout;
use poserefer_runtime::inbox::LogLimit;
use poserefer_runtime::marks::all_in;
use poserefer_runtime::topics::END_OF_STREAM;

/// What the join did with something offered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Offer {
    Taken,
    /// It belongs to a later recording (or there is no room yet): leave it where it is.
    Later,
    /// Taken and thrown away: it belongs to a recording that has passed, or came again.
    Dropped,
}

/// What to do next.
#[derive(Debug)]
pub enum Step {
    /// Score this cue on [`Join::motion`] (its frames are in).
    Score(Box<msg::ReferenceCue>),
    /// This cue cannot be scored exactly: why.
    Skip(Box<msg::ReferenceCue>, String),
    /// Every cue of the recording is handled; `scored` of them were scored.
    RecordingDone { recording: String, scored: u64 },
    /// The cue stream ended and nothing is left.
    StreamDone,
}

/// What came and was not used.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Counts {
    /// Frames or cues that came again (a resumed replay, history after a restart).
    pub repeated: u64,
    /// Frames or cues of recordings already passed.
    pub stale: u64,
    /// Frames the recording never delivered (gaps, a late start).
    pub missing_frames: u64,
    /// Live: new frames whose event time was before the newest frame's (the source's clock
    /// ran backwards), skipped.
    pub backwards: u64,
    /// Live: cues whose window lay more than `max_cue_lead_s` past the newest frame, skipped.
    pub future_cues: u64,
    /// Frames older than the window that came late (after it had moved on), skipped.
    pub behind_window: u64,
    /// Frames whose joint count differs from their recording's first frame's, skipped.
    pub wrong_joints: u64,
    /// Live: cues of a later recording than the one joined, held aside while it goes on,
    /// that were dropped because more than `max_pending_cues` of them waited.
    pub parked_overflow: u64,
    /// End marks of a recording already closed: by the next recording's frames and cues,
    /// which came first on their own topics, or before a restart. Redundant, so not in
    /// `dropped`: nothing they stood for was lost.
    pub late_marks: u64,
}

impl Counts {
    /// Everything that came and was thrown away unused (a stage's `dropped` figure).
    pub fn dropped(&self) -> u64 {
        self.stale
            + self.backwards
            + self.future_cues
            + self.behind_window
            + self.wrong_joints
            + self.parked_overflow
    }
}

/// How many frames the join keeps (see the module's doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// An open-ended session from a lab's own sources: frames are never held back.
    pub live: bool,
    /// Seconds of frames kept behind the newest (live) or behind the cue stream (a replay).
    pub window_s: f64,
    /// Live: how far past the newest frame a cue's window may reach and still be waited for.
    pub max_cue_lead_s: f64,
}

impl Window {
    /// No bound (the whole recording is kept, as the offline evaluator reads it).
    pub const WHOLE: Window = Window {
        live: false,
        window_s: f64::INFINITY,
        max_cue_lead_s: f64::INFINITY,
    };
}

/// The recording being joined.
struct Current {
    id: String,
    motion: Option<Motion>,
    layout: Option<JointLayout>,
    /// Which frames came (the others are zeros in `motion`).
    present: Vec<bool>,
    /// The pose mark: (writer, `next_sequence`, frame count).
    pose_mark: Option<(u32, u64, u64)>,
    frames_all_in: bool,
    /// The cue mark: (writer, `next_sequence`).
    cue_mark: Option<(u32, u64)>,
    cues_all_in: bool,
    cues: VecDeque<Box<msg::ReferenceCue>>,
    /// Frames this stage cannot use at all (an unknown joint layout), and why.
    unusable: Option<String>,
    scored: u64,
    /// A repeat was logged for this recording (one line per recording, not one per frame).
    told_repeat: bool,
    /// The latest phrase end of the cues taken, seconds: how far the cue stream has come.
    cue_watermark_s: f64,
    /// The event time of the newest frame.
    newest_event_ns: Option<u64>,
}

impl Current {
    fn new(id: &str) -> Self {
        Self {
            id: id.to_string(),
            motion: None,
            layout: None,
            present: Vec::new(),
            pose_mark: None,
            frames_all_in: false,
            cue_mark: None,
            cues_all_in: false,
            cues: VecDeque::new(),
            unusable: None,
            scored: 0,
            told_repeat: false,
            cue_watermark_s: 0.0,
            newest_event_ns: None,
        }
    }

    /// Whether frame `t` came (and is still kept).
    fn has(&self, t: usize) -> bool {
        let first = self.motion.as_ref().map_or(0, |m| m.first);
        t.checked_sub(first)
            .and_then(|i| self.present.get(i))
            .copied()
            .unwrap_or(false)
    }
}

/// The join.
pub struct Join {
    fill_gaps: bool,
    max_pending: usize,
    window: Window,
    /// At most one line every few seconds for each kind of live input that is skipped.
    told: [LogLimit; 5],
    current: Option<Current>,
    /// Live: cues of recordings after the one joined, in arrival order, held here rather than
    /// in the transport, so that the current session's cues behind them still come (a
    /// foreign source's cue for a recording it never streams holds back no one else's).
    parked: VecDeque<Box<msg::ReferenceCue>>,
    /// pose-replay's end-of-stream mark came.
    pose_ended: bool,
    /// The highest frame and cue sequence seen, per writer.
    frame_seq: HashMap<u32, u64>,
    cue_seq: HashMap<u32, u64>,
    /// The cue stream's end mark came and was passed on.
    stream_done: bool,
    pub counts: Counts,
}

impl std::fmt::Debug for Join {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Join")
            .field("recording", &self.current.as_ref().map(|c| &c.id))
            .field("counts", &self.counts)
            .finish()
    }
}

fn seen(map: &mut HashMap<u32, u64>, h: &msg::Header) {
    let s = map.entry(h.source).or_insert(h.sequence);
    *s = (*s).max(h.sequence);
}

impl Join {
    /// `fill_gaps`: repeat the previous frame over a gap instead of counting it missing (then
    /// cues across the gap are scored, but not as the offline evaluator would).
    pub fn new(fill_gaps: bool, max_pending: usize) -> Self {
        Self {
            fill_gaps,
            max_pending: max_pending.max(1),
            window: Window::WHOLE,
            told: Default::default(),
            current: None,
            parked: VecDeque::new(),
            pose_ended: false,
            frame_seq: HashMap::new(),
            cue_seq: HashMap::new(),
            stream_done: false,
            counts: Counts::default(),
        }
    }

    /// The same join, keeping frames in `window` (by default the whole recording).
    pub fn with_window(mut self, window: Window) -> Self {
        self.window = window;
        self
    }

    /// The recording being joined.
    pub fn recording(&self) -> Option<&str> {
        self.current.as_ref().map(|c| c.id.as_str())
    }

    /// The frames of the recording so far, and their joint layout.
    pub fn motion(&self) -> Option<(&Motion, JointLayout)> {
        let c = self.current.as_ref()?;
        Some((c.motion.as_ref()?, c.layout?))
    }

    fn current_for(&mut self, rec: &str) -> &mut Current {
        self.current.get_or_insert_with(|| Current::new(rec))
    }

    pub fn offer_frame(&mut self, f: &msg::PoseFrame) -> Offer {
        let rec = f.recording_id.as_str();
        if let Some(c) = &mut self.current
            && rec > c.id.as_str()
        {
            // The replay has moved on: this recording's frames are all sent.
            c.frames_all_in = true;
            return Offer::Later;
        }
        if self.current.as_ref().is_some_and(|c| rec < c.id.as_str()) {
            seen(&mut self.frame_seq, &f.header);
            self.counts.stale += 1;
            return Offer::Dropped;
        }
        let window = self.window;
        let c = self.current.get_or_insert_with(|| Current::new(rec));
        let newest = c.motion.as_ref().map_or(0, |m| m.frames);
        let is_new = f.frame_index >= newest as u64;
        if is_new && !window.live && !cues_all_in(c, &self.cue_seq) {
            // A replay: not more than the window ahead of the cue stream (it waits in the
            // transport), so every cue still to come finds its frames kept.
            let fps = f64::from(f.frame_rate_mhz) / 1000.0;
            if f.frame_index as f64 / fps > c.cue_watermark_s + window.window_s {
                return Offer::Later;
            }
        }
        seen(&mut self.frame_seq, &f.header);
        if is_new
            && let Some(last) = c.newest_event_ns
            && f.header.event_time_ns < last
        {
            // A new frame stamped before the newest one: the source's clock ran backwards.
            self.counts.backwards += 1;
            if let Some(n) = self.told[0].allow() {
                tracing::warn!(recording = %c.id, frame = f.frame_index, event_time_ns = f.header.event_time_ns, newest_event_ns = last, skipped_since_last_line = n, total = self.counts.backwards, "a frame whose event time runs backwards: skipped");
            }
            return Offer::Dropped;
        }
        let fill_gaps = self.fill_gaps;
        let counts = &mut self.counts;
        match push(c, f, fill_gaps) {
            Pushed::Frame { missing } => {
                counts.missing_frames += missing;
                if is_new {
                    c.newest_event_ns = Some(f.header.event_time_ns);
                }
                trim(c, &window);
                Offer::Taken
            }
            Pushed::Repeat => {
                counts.repeated += 1;
                if !c.told_repeat {
                    c.told_repeat = true;
                    tracing::warn!(recording = %c.id, frame = f.frame_index, "repeated frames ignored (once per recording; counted in `repeated`)");
                }
                Offer::Dropped
            }
            Pushed::BehindWindow => {
                counts.behind_window += 1;
                Offer::Dropped
            }
            Pushed::WrongJoints { joints, want } => {
                counts.wrong_joints += 1;
                if let Some(n) = self.told[4].allow() {
                    tracing::warn!(recording = %c.id, frame = f.frame_index, joints, recording_joints = want, skipped_since_last_line = n, total = counts.wrong_joints, "a frame with another joint count than its recording's: skipped");
                }
                Offer::Dropped
            }
            Pushed::Unusable => Offer::Dropped,
        }
    }

    pub fn offer_pose_end(&mut self, e: &msg::EndOfRecording) -> Offer {
        let rec = e.recording_id.as_str();
        let mark = (e.header.source, e.next_sequence, e.frame_count);
        match &mut self.current {
            None if rec == END_OF_STREAM => {
                self.pose_ended = true;
                Offer::Taken
            }
            None => {
                self.current_for(rec).pose_mark = Some(mark);
                Offer::Taken
            }
            Some(c) if rec == c.id => {
                c.pose_mark = Some(mark);
                Offer::Taken
            }
            Some(c) if rec == END_OF_STREAM || rec > c.id.as_str() => {
                // The current recording's own mark was missed (a late start): this one closes
                // it too, once what it counts has come. Left for the next recording.
                if c.pose_mark.is_none() {
                    c.pose_mark = Some(mark);
                }
                Offer::Later
            }
            Some(_) => {
                self.counts.late_marks += 1;
                Offer::Dropped
            }
        }
    }

    /// A cue: kept (a copy) with the current recording, left in the queue (`Later`) when it
    /// belongs to a later one or `max_pending` cues wait, or dropped when its recording has
    /// passed or it came before.
    pub fn offer_cue(&mut self, q: &msg::ReferenceCue) -> Offer {
        let rec = q.recording_id.as_str();
        let Some(c) = &mut self.current else {
            if self.pose_ended {
                seen(&mut self.cue_seq, &q.header);
                tracing::warn!(
                    reference = q.reference_id.as_str(),
                    "not scored: its recording's frames never came"
                );
                self.counts.stale += 1;
                return Offer::Dropped;
            }
            return Offer::Later;
        };
        if rec > c.id.as_str() {
            if self.window.live {
                // Live: sessions overlap, or a source names a recording it never streams;
                // the current one's cues must not wait behind it.
                seen(&mut self.cue_seq, &q.header);
                if self.parked.len() >= self.max_pending
                    && let Some(old) = self.parked.pop_front()
                {
                    self.counts.parked_overflow += 1;
                    if let Some(n) = self.told[3].allow() {
                        tracing::warn!(
                            reference = old.reference_id.as_str(),
                            recording = old.recording_id.as_str(),
                            skipped_since_last_line = n,
                            total = self.counts.parked_overflow,
                            "not scored: too many cues of recordings not yet streamed were held"
                        );
                    }
                }
                self.parked.push_back(Box::new(*q));
                return Offer::Taken;
            }
            // A later recording's cue: every cue of this one has been sent.
            c.cues_all_in = true;
            return Offer::Later;
        }
        if rec < c.id.as_str() {
            seen(&mut self.cue_seq, &q.header);
            self.counts.stale += 1;
            tracing::debug!(
                reference = q.reference_id.as_str(),
                recording = rec,
                "not scored: its recording's frames have passed"
            );
            return Offer::Dropped;
        }
        if c.cues.len() >= self.max_pending {
            return Offer::Later;
        }
        seen(&mut self.cue_seq, &q.header);
        if c.cues.iter().any(|x| x.reference_id == q.reference_id) {
            self.counts.repeated += 1;
            return Offer::Dropped;
        }
        if self.window.live
            && let Some(m) = &c.motion
        {
            // Live: a cue whose window lies far past the newest frame (another clock, a bad
            // timing) would wait for ever, holding a place among the pending cues.
            let needed = needed_frames(
                m.fps,
                q.hold().map(|h| h as usize),
                q.phrase_start_s,
                q.phrase_end_s,
            );
            let lead = (self.window.max_cue_lead_s * m.fps).min(1e12) as usize;
            if *needed.end() > m.frames.saturating_add(lead) {
                self.counts.future_cues += 1;
                if let Some(n) = self.told[1].allow() {
                    tracing::warn!(reference = q.reference_id.as_str(), recording = %c.id, last_needed_frame = *needed.end(), newest_frame = m.frames, skipped_since_last_line = n, total = self.counts.future_cues, "a cue whose window lies far past the newest frame: skipped");
                }
                return Offer::Dropped;
            }
        }
        c.cue_watermark_s = c.cue_watermark_s.max(q.phrase_end_s);
        c.cues.push_back(Box::new(*q));
        Offer::Taken
    }

    /// Live: offers again the cues held aside for later recordings, once one of them is the
    /// recording joined; whether any was taken or dropped.
    pub fn offer_parked(&mut self) -> bool {
        let Some(current) = self.current.as_ref().map(|c| c.id.clone()) else {
            return false;
        };
        if !self
            .parked
            .iter()
            .any(|q| q.recording_id.as_str() <= current.as_str())
        {
            return false;
        }
        let mut progressed = false;
        for q in std::mem::take(&mut self.parked) {
            if q.recording_id.as_str() > current.as_str() || self.offer_cue(&q) == Offer::Later {
                self.parked.push_back(q);
            } else {
                progressed = true;
            }
        }
        progressed
    }

    pub fn offer_cue_end(&mut self, e: &msg::EndOfRecording) -> Offer {
        let rec = e.recording_id.as_str();
        let mark = (e.header.source, e.next_sequence);
        let Some(c) = &mut self.current else {
            if rec == END_OF_STREAM {
                self.stream_done = true;
                return Offer::Taken;
            }
            if self.pose_ended {
                return Offer::Dropped;
            }
            // The cues of a recording whose frames have not started: wait for them.
            return Offer::Later;
        };
        if rec == c.id {
            c.cue_mark = Some(mark);
            Offer::Taken
        } else if rec == END_OF_STREAM || rec > c.id.as_str() {
            if c.cue_mark.is_none() {
                c.cue_mark = Some(mark);
            }
            Offer::Later
        } else {
            self.counts.late_marks += 1;
            Offer::Dropped
        }
    }

    /// The next thing to do, given whether the current recording's scene graph has come (or
    /// will not come any more): `scene_ready(recording)`.
    pub fn next(&mut self, scene_ready: impl Fn(&str) -> bool) -> Option<Step> {
        if self.stream_done && self.current.is_none() {
            self.stream_done = false;
            return Some(Step::StreamDone);
        }
        let frame_seq = &self.frame_seq;
        let cue_seq = &self.cue_seq;
        let c = self.current.as_mut()?;
        if let Some((w, next, count)) = c.pose_mark
            && !c.frames_all_in
            && (all_in(frame_seq.get(&w).copied(), next)
                || c.motion
                    .as_ref()
                    .is_some_and(|m| count > 0 && m.frames as u64 >= count))
        {
            c.frames_all_in = true;
        }
        if !c.cues_all_in && cues_all_in(c, cue_seq) {
            c.cues_all_in = true;
        }
        if let Some(q) = c.cues.front() {
            if let Some(why) = &c.unusable {
                let why = why.clone();
                return c.cues.pop_front().map(|q| Step::Skip(q, why));
            }
            if !scene_ready(&c.id) {
                return None;
            }
            let Some(m) = c.motion.as_ref() else {
                if c.frames_all_in {
                    let q = c.cues.pop_front()?;
                    return Some(Step::Skip(q, "no frame of its recording came".into()));
                }
                return None;
            };
            let hold = q.hold().map(|h| h as usize);
            let needed = needed_frames(m.fps, hold, q.phrase_start_s, q.phrase_end_s);
            let last = (*needed.end()).min(if c.frames_all_in {
                m.frames.saturating_sub(1)
            } else {
                usize::MAX
            });
            if m.frames <= last && !c.frames_all_in {
                return None;
            }
            let first = *needed.start();
            let kept_from = m.first;
            let missing = (first..=last.min(m.frames.saturating_sub(1))).find(|&t| !c.has(t));
            let q = c.cues.pop_front()?;
            let step = match missing {
                None => {
                    c.scored += 1;
                    Step::Score(q)
                }
                Some(t) if t < kept_from => Step::Skip(
                    q,
                    format!(
                        "the frames it needs ({first}..={last}) begin before the window kept \
                         (frames from {kept_from})"
                    ),
                ),
                Some(t) => Step::Skip(
                    q,
                    format!("frame {t} of the frames it needs ({first}..={last}) never came"),
                ),
            };
            // The frames this cue held in the window may go now.
            let window = self.window;
            trim(c, &window);
            return Some(step);
        }
        if c.frames_all_in && c.cues_all_in {
            let done = Step::RecordingDone {
                recording: c.id.clone(),
                scored: c.scored,
            };
            self.current = None;
            return Some(done);
        }
        None
    }
}

enum Pushed {
    /// Stored, after `missing` frames that never came.
    Frame {
        missing: u64,
    },
    Repeat,
    /// A late frame from before the window kept.
    BehindWindow,
    /// A frame with another joint count than its recording's first.
    WrongJoints {
        joints: usize,
        want: usize,
    },
    Unusable,
}

/// Whether every cue of the recording has come: its cue writer's mark is complete (or a later
/// recording's cue said so before).
fn cues_all_in(c: &Current, cue_seq: &HashMap<u32, u64>) -> bool {
    c.cues_all_in
        || c.cue_mark
            .is_some_and(|(w, next)| all_in(cue_seq.get(&w).copied(), next))
}

/// Drops the frames the window no longer needs: those older than `window_s` before the newest
/// frame (live) or before the cue stream (a replay), unless a waiting cue reads them. Frames
/// go a second's worth at a time or more, so the copy this costs is amortised.
fn trim(c: &mut Current, window: &Window) {
    let Some(m) = c.motion.as_mut() else { return };
    if !window.window_s.is_finite() || m.frames == 0 {
        return;
    }
    let newest_s = m.frames as f64 / m.fps;
    let reached_s = if window.live {
        newest_s
    } else {
        newest_s.min(c.cue_watermark_s)
    };
    let mut keep_from = ((reached_s - window.window_s) * m.fps).floor().max(0.0) as usize;
    for q in &c.cues {
        let needed = needed_frames(
            m.fps,
            q.hold().map(|h| h as usize),
            q.phrase_start_s,
            q.phrase_end_s,
        );
        keep_from = keep_from.min(*needed.start());
    }
    let keep_from = keep_from.min(m.frames);
    let drop = keep_from.saturating_sub(m.first);
    if drop == 0 || (drop as f64) < m.fps.max(1.0) {
        return;
    }
    let row = m.joints * 3;
    m.data.to_mut().drain(..drop * row);
    c.present.drain(..drop);
    m.first += drop;
}

/// Adds a frame at its index: frames that never came before it are zeros (or, with
/// `fill_gaps`, copies of the previous one), a frame that came before is a repeat.
fn push(c: &mut Current, f: &msg::PoseFrame, fill_gaps: bool) -> Pushed {
    if c.unusable.is_some() {
        return Pushed::Unusable;
    }
    let joints = f.joint_count as usize;
    let m = match &mut c.motion {
        Some(m) => m,
        None => {
            let layout = match joints {
                55 => JointLayout::SmplX55,
                22 => JointLayout::Smpl22,
                n => {
                    c.unusable = Some(format!("{n} joints per frame (55 or 22 are read)"));
                    tracing::warn!(recording = %c.id, "not scoring it: {n} joints per frame");
                    return Pushed::Unusable;
                }
            };
            c.layout = Some(layout);
            c.motion.insert(Motion {
                fps: f64::from(f.frame_rate_mhz) / 1000.0,
                joints,
                frames: 0,
                first: 0,
                data: Vec::new().into(),
            })
        }
    };
    if joints != m.joints {
        return Pushed::WrongJoints {
            joints,
            want: m.joints,
        };
    }
    let Ok(at) = usize::try_from(f.frame_index) else {
        return Pushed::Unusable;
    };
    if at < m.first {
        return Pushed::BehindWindow;
    }
    if at < m.frames {
        let i = at - m.first;
        if c.present[i] {
            return Pushed::Repeat;
        }
        // A frame that was missing comes late (history after a gap): fill it in.
        let row = i * joints * 3;
        for (d, s) in m.data.to_mut()[row..row + joints * 3]
            .iter_mut()
            .zip(f.joints[..joints].iter().flatten())
        {
            *d = *s;
        }
        c.present[i] = true;
        return Pushed::Frame { missing: 0 };
    }
    // Bounded: a frame index far ahead of the recording (a foreign writer's) is not a reason
    // to allocate without limit.
    const MAX_GAP: usize = 1 << 20;
    if at - m.frames > MAX_GAP {
        tracing::warn!(recording = %c.id, frame = at, "frame index too far ahead: skipped");
        return Pushed::Unusable;
    }
    let missing = (at - m.frames) as u64;
    while m.frames < at {
        let filler = if fill_gaps && m.frames > m.first {
            m.data[m.data.len() - joints * 3..].to_vec()
        } else {
            vec![0.0; joints * 3]
        };
        m.data.to_mut().extend_from_slice(&filler);
        c.present.push(fill_gaps && m.frames > m.first);
        m.frames += 1;
    }
    m.data.to_mut().extend(f.joints[..joints].iter().flatten());
    c.present.push(true);
    m.frames += 1;
    Pushed::Frame { missing }
}

#[cfg(test)]
mod tests;
