//! speech-replay: a dataset's references as the pipeline's speech alignment.
//!
//! For each recording, in the order of their ids (the order pose-replay uses): each reference
//! that passes the dataset's validity filter (the references `poserefer eval` scores), in the
//! order of its phrase's end, as a `ReferenceCue` sent at that end (event time = phrase end),
//! its ground truth on the scorer's own topic just before it, then an end-of-recording mark
//! with the number of cues. After the last recording, a mark with the recording id `*`.
//!
//! A cue carries the hold frame where the data gives one (annotation or sample table); else
//! -1, and the affordance stage applies the documented hold-frame rule, as offline.
//!
//! With a state directory it saves its position after every reference, and a respawned
//! speech-replay resumes there (see pose-replay).
//!
//! `motion = "optional"` is for a pipeline that scores text alone (no pose pathway): the
//! recordings without motion are replayed too, with the references the text-only validity
//! filter keeps (`Dataset::filter_for`), as `poserefer eval` scores a configuration without a
//! pose pathway. The default, `"required"`, replays what pose-replay replays.

use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_messages as msg;
use poserefer_method::dataset::{Dataset, HoldSource, Reference, Selection, id_in_pass};
use poserefer_replay_args::{ReplayArgs, ReplaySettings};
use poserefer_runtime::resume::{Checkpoint, Position, Resume, Schedule, Walk};
use poserefer_runtime::stage::{Endpoints, Metrics, Out, id_text, name as stage};
use poserefer_runtime::{shutdown, topics};

pub const SHIPPED: &str = include_str!("../../../configs/stages/speech-replay.toml");

/// The stage's flags (`poserefer stage speech-replay --help`): the replays' own, shared with
/// pose-replay, and where to start in the first recording.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub replay: ReplayArgs,
    /// Start at this reference of the start recording.
    #[arg(long)]
    pub start_reference: Option<String>,
}

/// Its settings: the replays' (`configs/stages/speech-replay.toml`), and its own.
#[derive(Debug, Clone)]
pub struct Settings {
    pub replay: ReplaySettings,
    pub start_reference: String,
}

/// The settings speech-replay has beside the replays' shared ones.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Own {
    start_reference: String,
}

/// The keys of [`Own`].
const OWN_KEYS: [&str; 1] = ["start_reference"];

impl Args {
    /// The resolved settings, or `None` after `--print-settings`.
    fn settings(&self) -> Result<Option<Settings>, poserefer_runtime::settings::SettingsError> {
        let flags = self
            .replay
            .flags()
            .text("start_reference", self.start_reference.as_ref());
        Ok(self
            .replay
            .settings_with::<Own>(stage::SPEECH_REPLAY, SHIPPED, flags, &OWN_KEYS)?
            .map(|(replay, own)| Settings {
                replay,
                start_reference: own.start_reference,
            }))
    }
}

impl Settings {
    /// What it replays.
    pub fn selection(&self) -> Selection {
        Selection {
            start_recording: self.replay.start_recording.clone(),
            start_reference: self.start_reference.clone(),
            recordings: self.replay.recordings,
            motion: self.replay.motion,
        }
    }
}

/// The replay as it runs: its topics, its position file, its figures.
struct Replay<'a> {
    data: &'a Dataset,
    /// 0: as fast as the readers take the cues.
    speed: f64,
    truth: Out<msg::GroundTruth>,
    cues: Out<msg::ReferenceCue>,
    end: Out<msg::EndOfRecording>,
    checkpoint: Checkpoint,
    metrics: Metrics,
}

impl Replay<'_> {
    /// Sends the references `refs` of recording `rec` (the `k`-th of the replay) from the
    /// `first` on, each at its phrase's end (paced by `speed`), then the recording's end mark
    /// at its end, saving the position after each. Whether it got to the end (false: asked to
    /// stop).
    #[allow(clippy::too_many_arguments)]
    fn recording(
        &mut self,
        k: usize,
        pass: usize,
        rec: usize,
        refs: &[&Reference],
        first: usize,
        origin: Option<Instant>,
    ) -> anyhow::Result<bool> {
        let data = self.data;
        let recording = &data.recordings[rec];
        let recording_id = id_text(&id_in_pass(&recording.recording_id, pass));
        // Paced from the recording's start: a resumed replay keeps its predecessor's schedule
        // (`origin`), sending what fell due meanwhile at once. Without one (an unpaced
        // predecessor) it paces the rest from the last reference sent, as if that had just gone.
        let sent_up_to = first
            .checked_sub(1)
            .and_then(|i| refs.get(i))
            .map_or(0.0, |r| data.records[r.record].timing.phrase_end);
        let schedule = Schedule::start(k, origin, sent_up_to, self.speed, &mut self.checkpoint);
        for (i, r) in refs.iter().enumerate().skip(first) {
            let record = &data.records[r.record];
            if !schedule.wait_for(record.timing.phrase_end, &mut self.metrics) {
                return Ok(false);
            }
            let started = Instant::now();
            let event_ns = (record.timing.phrase_end.max(0.0) * 1e9) as u64;
            let reference_id = id_text(&id_in_pass(&record.reference_id, pass));
            let room = &data.rooms[r.room];
            let target = &room.objects[r.target].id;
            self.truth.send_with(|g| {
                g.header.event_time_ns = event_ns;
                g.reference_id = reference_id;
                g.recording_id = recording_id;
                g.target_object_id = id_text(target);
            })?;
            self.cues
                .send_with(|c| fill_cue(c, data, r, event_ns, reference_id, recording_id))?;
            self.checkpoint.save(Position {
                recording: k as u64,
                item: i as u64 + 1,
            })?;
            self.metrics.messages_out += 1;
            self.metrics.record(started.elapsed());
            self.metrics.tick();
        }
        // Without motion, the recording is known to last until its last phrase.
        let duration = recording.motion.as_ref().map_or_else(
            || {
                refs.iter()
                    .map(|r| data.records[r.record].timing.phrase_end)
                    .fold(0.0, f64::max)
            },
            |m| m.duration(),
        );
        if !schedule.wait_for(duration, &mut self.metrics) {
            return Ok(false);
        }
        let n = refs.len() as u64;
        let next = self.cues.next_sequence();
        self.end.send_with(|e| {
            e.header.event_time_ns = (duration * 1e9) as u64;
            e.recording_id = recording_id;
            e.frame_count = n;
            e.next_sequence = next;
        })?;
        self.checkpoint.save_recording_done(k)?;
        Ok(true)
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let Some(settings) = args.settings()? else {
        return Ok(());
    };
    let selection = settings.selection();
    let s = settings.replay;
    let data = Dataset::load(&s.data)
        .with_context(|| format!("reading the dataset at {}", s.data.display()))?;
    let filtered = data.filter_for(s.motion);
    let plan = data.replay_plan(&filtered.references, &selection)?;
    let ends = Endpoints::open(stage::SPEECH_REPLAY, &args.replay.common.bus)?;
    let truth = ends.publisher(topics::GROUND_TRUTH)?;
    let cues = ends.publisher(topics::CUES)?;
    let end = ends.publisher(topics::CUES_END)?;
    // (the settings are checked: finite, not negative)
    ends.wait_for_readers(
        &["cues", "cues-end", "ground-truth"],
        Duration::from_secs_f64(s.wait_for_readers_s),
    );
    let mut metrics = Metrics::new(stage::SPEECH_REPLAY, &ends);
    let walk = Walk {
        n: plan.len(),
        passes: s.passes,
    };
    let mut resume = Resume::open(&s.state_dir, stage::SPEECH_REPLAY)?;
    // A batch run restarts whole after a fault: back to the first recording not decided whole.
    resume.rewind_for_batch(&s.state_dir, s.speed, walk, |i, pass| {
        plan.get(i)
            .and_then(|(rec, _)| data.recordings.get(*rec))
            .map_or_else(String::new, |r| id_in_pass(&r.recording_id, pass))
    })?;
    let Resume {
        checkpoint,
        from,
        origin,
    } = resume;
    if from != Position::START {
        tracing::info!(
            on_schedule = origin.is_some(),
            recording = from.recording,
            reference = from.item,
            "resuming where the previous speech-replay stopped"
        );
        metrics.event(&format!(
            "resumed at recording {} reference {}",
            from.recording, from.item
        ));
    }
    let total: usize = plan.iter().map(|(_, r)| r.len()).sum();
    tracing::info!(
        recordings = plan.len(),
        references = total,
        speed = s.speed,
        "replaying references"
    );
    let mut r = Replay {
        data: &data,
        speed: s.speed,
        truth,
        cues,
        end,
        checkpoint,
        metrics,
    };
    let end = walk.end();
    let mut finished = true;
    for step in walk.from(from) {
        let Some((rec, refs)) = plan.get(step.index) else {
            break;
        };
        let origin = origin.filter(|_| step.resumed);
        if !r.recording(step.k, step.pass, *rec, refs, step.first, origin)? {
            finished = false;
            break;
        }
    }
    if finished && !shutdown::requested() {
        let next = r.cues.next_sequence();
        r.end.send_with(|e| {
            e.recording_id = id_text(topics::END_OF_STREAM);
            e.frame_count = (total * s.passes) as u64;
            e.next_sequence = next;
        })?;
        r.checkpoint.save(Position {
            recording: end as u64,
            item: 0,
        })?;
        tracing::info!(
            references = total,
            passes = s.passes,
            "every reference sent"
        );
    }
    r.metrics.linger_then_finish(s.linger);
    Ok(())
}

/// The ReferenceCue of reference `r` (what speech-replay sends; `poserefer bench --stages`
/// feeds the stages the same): its phrase window, hold frame if the data gives one, utterance,
/// phrase and word timings.
///
/// The phrase is the annotation's. A record without one (the validity filter refuses those, so
/// a replay sends none; other callers may) gets the words of the utterance whose timings lie
/// within the phrase window (the utterance's bytes from the first of them to the last), or
/// stays empty. Either is cut to the field's 252 bytes on a character boundary.
pub fn fill_cue(
    c: &mut msg::ReferenceCue,
    data: &Dataset,
    r: &Reference,
    event_ns: u64,
    reference_id: msg::IdText,
    recording_id: msg::IdText,
) {
    let record = &data.records[r.record];
    let hold = match r.hold_source {
        HoldSource::Annotation | HoldSource::SampleTable => r.hold_frame as i64,
        HoldSource::Rule | HoldSource::None => -1,
    };
    c.header.event_time_ns = event_ns;
    c.reference_id = reference_id;
    c.recording_id = recording_id;
    c.hold_frame = hold;
    c.phrase_start_s = record.timing.phrase_start;
    c.phrase_end_s = record.timing.phrase_end.max(record.timing.phrase_start);
    c.utterance.set_truncated(&record.utterance);
    let words = timed_words(c.utterance.as_str(), &record.words);
    for (slot, w) in c.words.iter_mut().zip(&words) {
        *slot = msg::WordTiming {
            start_byte: w.bytes.0 as u32,
            end_byte: w.bytes.1 as u32,
            start_s: w.start as f32,
            end_s: w.end as f32,
        };
    }
    c.word_count = words.len().min(msg::MAX_WORDS) as u32;
    let phrase = record.phrase.trim();
    if phrase.is_empty() {
        let text = c.utterance.as_str();
        let window = c.phrase_start_s..=c.phrase_end_s;
        let inside: Vec<&TimedWord> = words
            .iter()
            .filter(|w| window.contains(&w.start) && window.contains(&w.end))
            .collect();
        if let (Some(first), Some(last)) = (inside.first(), inside.last()) {
            c.phrase.set_truncated(&text[first.bytes.0..last.bytes.1]);
        }
    } else {
        c.phrase.set_truncated(phrase);
    }
}

/// A word of the utterance with its byte range and its timing in seconds.
#[derive(Debug, Clone, PartialEq)]
struct TimedWord {
    bytes: (usize, usize),
    start: f64,
    end: f64,
}

/// The word timings that fit, at most [`msg::MAX_WORDS`]: each word found in the utterance
/// after the previous one, with finite times (an end before its start is taken as the start).
fn timed_words(text: &str, words: &[poserefer_method::dataset::Word]) -> Vec<TimedWord> {
    let mut out = Vec::new();
    let mut from = 0usize;
    for w in words {
        if out.len() == msg::MAX_WORDS {
            break;
        }
        let Some(at) = text.get(from..).and_then(|t| t.find(w.word.as_str())) else {
            continue;
        };
        let (a, b) = (from + at, from + at + w.word.len());
        let (start, end) = (w.start, w.end.max(w.start));
        // As they go on the wire (f32): finite there too.
        if !((start as f32).is_finite() && (end as f32).is_finite()) {
            continue;
        }
        out.push(TimedWord {
            bytes: (a, b),
            start,
            end,
        });
        from = b;
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use poserefer_method::dataset::MotionNeed;
    use poserefer_method::dataset::{
        Metadata, Motion, Record, Recording, RefType, Room, SceneFrame, SceneObject, Timing,
    };
    use poserefer_method::skeleton::JointLayout;
    use std::path::PathBuf;

    /// One room, two recordings (only the first has motion), a reference to the sofa in each.
    fn dataset() -> Dataset {
        let record = |id: &str, rec: &str| Record {
            reference_id: id.into(),
            recording_id: rec.into(),
            segment_id: String::new(),
            plurality: "single".into(),
            ref_type: RefType::Exact,
            phrase: "the sofa".into(),
            utterance: "look at the sofa".into(),
            object_id: Some("Sofa_1".into()),
            topic: String::new(),
            timing: Timing {
                phrase_start: 1.0,
                phrase_end: 1.5,
            },
            hold_frame: None,
            words: Vec::new(),
        };
        Dataset {
            root: PathBuf::from("."),
            metadata: Metadata {
                dataset: "t".into(),
                description: String::new(),
                fps: 30.0,
                joint_layout: JointLayout::SmplX55,
                scene_frame: SceneFrame::Project,
                rooms: Vec::new(),
                motion_dir: "motion".into(),
                recording_rooms: Default::default(),
                annotations: Vec::new(),
                sample_table: None,
                gesture_truth: None,
                generator: None,
            },
            rooms: vec![Room {
                room_id: "FloorPlan209".into(),
                objects: vec![SceneObject {
                    id: "Sofa_1".into(),
                    raw_category: "Sofa".into(),
                    category: "sofa".into(),
                    center: [1.0, 0.5, 2.0],
                    size: [2.0, 1.0, 1.0],
                    volume: 2.0,
                    is_candidate: true,
                }],
            }],
            recordings: vec![
                Recording {
                    recording_id: "hsi_1_0101_209_001".into(),
                    room_id: "FloorPlan209".into(),
                    motion: Some(Motion {
                        fps: 30.0,
                        joints: 55,
                        frames: 90,
                        first: 0,
                        data: vec![0.0; 90 * 55 * 3].into(),
                    }),
                },
                Recording {
                    recording_id: "hsi_1_0101_209_002".into(),
                    room_id: "FloorPlan209".into(),
                    motion: None,
                },
            ],
            records: vec![
                record("r0", "hsi_1_0101_209_001"),
                record("r1", "hsi_1_0101_209_002"),
            ],
            samples: Vec::new(),
            truth: Default::default(),
        }
    }

    fn settings(motion: MotionNeed) -> Settings {
        let shipped: toml::Table = toml::from_str(SHIPPED).unwrap();
        let (replay, own): (ReplaySettings, Own) =
            poserefer_replay_args::split(stage::SPEECH_REPLAY, shipped, &OWN_KEYS).unwrap();
        Settings {
            replay: ReplaySettings { motion, ..replay },
            start_reference: own.start_reference,
        }
    }

    fn replayed(data: &Dataset, motion: MotionNeed) -> Vec<String> {
        let filtered = data.filter_for(motion);
        data.replay_plan(&filtered.references, &settings(motion).selection())
            .unwrap()
            .iter()
            .flat_map(|(_, refs)| {
                refs.iter()
                    .map(|r| data.records[r.record].reference_id.clone())
            })
            .collect()
    }

    /// The cue of the first record (the validity filter refuses a record without a phrase,
    /// but a live source or another reader may have none).
    fn cue_of(data: &Dataset) -> msg::ReferenceCue {
        let r = Reference {
            record: 0,
            room: 0,
            recording: 0,
            target: 0,
            hold_frame: 0,
            hold_source: HoldSource::Rule,
        };
        let mut c = msg::zeroed::<msg::ReferenceCue>();
        fill_cue(&mut c, data, &r, 1, id_text("r0"), id_text("rec"));
        msg::decode::<msg::ReferenceCue>(msg::encode(&c)).unwrap()
    }

    fn word(word: &str, start: f64, end: f64) -> poserefer_method::dataset::Word {
        poserefer_method::dataset::Word {
            word: word.into(),
            start,
            end,
        }
    }

    #[test]
    fn a_cue_carries_the_annotated_phrase() {
        let c = cue_of(&dataset());
        assert_eq!(c.phrase.as_str(), "the sofa");
        assert_eq!(c.utterance.as_str(), "look at the sofa");
        assert_eq!(c.word_count, 0);
    }

    #[test]
    fn without_an_annotated_phrase_the_cue_has_the_words_spoken_in_its_window() {
        let mut data = dataset();
        for r in &mut data.records {
            r.phrase = String::new();
            // The window is 1.0..=1.5 s: "the sofa" lies within it, "at" ends after its start
            // but began before it.
            r.words = vec![
                word("look", 0.2, 0.5),
                word("at", 0.8, 1.05),
                word("the", 1.0, 1.2),
                word("sofa", 1.2, 1.5),
            ];
        }
        let c = cue_of(&data);
        assert_eq!(c.phrase.as_str(), "the sofa");
        assert_eq!(c.word_count, 4);
        assert_eq!((c.words[2].start_byte, c.words[2].end_byte), (8, 11));
        // No word timings, no annotated phrase: no phrase.
        for r in &mut data.records {
            r.words.clear();
        }
        assert_eq!(cue_of(&data).phrase.as_str(), "");
        // Words, but none within the window.
        for r in &mut data.records {
            r.words = vec![word("look", 0.2, 0.5)];
        }
        assert_eq!(cue_of(&data).phrase.as_str(), "");
    }

    #[test]
    fn a_long_phrase_is_cut_on_a_character_boundary() {
        let mut data = dataset();
        for r in &mut data.records {
            r.phrase = "é".repeat(200); // 400 bytes
        }
        let c = cue_of(&data);
        assert_eq!(c.phrase.len(), 252);
        assert_eq!(c.phrase.as_str(), "é".repeat(126));
    }

    #[test]
    fn the_shipped_setting_replays_only_recordings_with_motion() {
        let shipped: toml::Table = toml::from_str(SHIPPED).unwrap();
        let (replay, _): (ReplaySettings, Own) =
            poserefer_replay_args::split(stage::SPEECH_REPLAY, shipped, &OWN_KEYS).unwrap();
        assert_eq!(replay.motion, MotionNeed::Required);
        assert_eq!(replayed(&dataset(), MotionNeed::Required), ["r0"]);
    }

    #[test]
    fn motion_optional_replays_the_references_of_recordings_without_motion() {
        assert_eq!(replayed(&dataset(), MotionNeed::Optional), ["r0", "r1"]);
    }
}
