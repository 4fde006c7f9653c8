//! The data layer: reading a dataset in the published layouts, validating it, and the method's
//! validity filter.
//!
//! A dataset is a directory with a `metadata.json` that says where everything is (see
//! docs/MMCONV.md, "Dataset layout"). Reading validates everything and fails with a [`DataError`]
//! naming the file, record and field; the validity filter is separate and never fails: it
//! drops references the method cannot use and says why.

pub mod annotations;
pub mod check;
pub mod motion;
pub mod samples;
pub mod scene;
pub mod truth;

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use annotations::{AnnotationFormat, Record, RefType, Timing, Word};
pub use motion::Motion;
pub use samples::SampleRow;
pub use scene::{Room, SceneFrame, SceneObject};
pub use truth::GestureTruth;

use crate::error::{DataError, DataErrorKind, Location, json_kind, read_utf8};
use crate::hold::hold_frame_rule;
use crate::skeleton::JointLayout;
use crate::vocab::Vocabulary;

/// The name of the file that describes a dataset directory.
pub const METADATA_FILE: &str = "metadata.json";

/// `metadata.json`: what a dataset is and where its parts are, relative to its directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Metadata {
    pub dataset: String,
    #[serde(default)]
    pub description: String,
    /// Frames per second of every motion file.
    pub fps: f64,
    pub joint_layout: JointLayout,
    /// The frame of the scene files' coordinates.
    #[serde(default)]
    pub scene_frame: SceneFrame,
    pub rooms: Vec<RoomEntry>,
    /// The folder of `<recording_id>.npy` motion files.
    #[serde(default = "default_motion_dir")]
    pub motion_dir: String,
    /// Recordings whose room is not the one their id names (`hsi_7_0719_209_003` -> FloorPlan209).
    #[serde(default)]
    pub recording_rooms: BTreeMap<String, String>,
    pub annotations: Vec<AnnotationSource>,
    #[serde(default)]
    pub sample_table: Option<String>,
    #[serde(default)]
    pub gesture_truth: Option<String>,
    /// Free-form: the generator's version, seed and parameters for the stand-in.
    #[serde(default)]
    pub generator: Option<serde_json::Value>,
}

fn default_motion_dir() -> String {
    "motion".into()
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomEntry {
    pub room_id: String,
    pub scene: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnnotationSource {
    pub format: AnnotationFormat,
    pub path: String,
}

/// One recording and its motion, if the dataset has it.
#[derive(Debug, Clone)]
pub struct Recording {
    pub recording_id: String,
    pub room_id: String,
    pub motion: Option<Motion>,
}

/// A dataset read and validated.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub metadata: Metadata,
    /// Rooms in the order of the metadata.
    pub rooms: Vec<Room>,
    /// Recordings sorted by id.
    pub recordings: Vec<Recording>,
    /// Every annotation record, sorted by reference id.
    pub records: Vec<Record>,
    pub samples: Vec<SampleRow>,
    pub truth: BTreeMap<String, GestureTruth>,
}

/// The room a recording id names: its fourth `_` field (`hsi_7_0719_209_003` -> `FloorPlan209`).
pub fn room_of_recording(recording_id: &str) -> Option<String> {
    let room = recording_id.split('_').nth(3)?;
    room.chars()
        .all(|c| c.is_ascii_digit())
        .then(|| format!("FloorPlan{room}"))
}

impl Dataset {
    /// Reads and validates a dataset directory.
    pub fn load(root: &Path) -> Result<Self, DataError> {
        Self::load_with(root, &Vocabulary::default())
    }

    pub fn load_with(root: &Path, vocab: &Vocabulary) -> Result<Self, DataError> {
        let meta_path = root.join(METADATA_FILE);
        let meta_text = read_utf8(&meta_path)?;
        let metadata: Metadata = serde_json::from_str(&meta_text)
            .map_err(|e| DataError::file(&meta_path, json_kind(&e)))?;
        if !(metadata.fps.is_finite() && metadata.fps > 0.0) {
            return Err(DataError::field(
                &meta_path,
                "metadata",
                "fps",
                DataErrorKind::Invalid(format!("{} is not a positive frame rate", metadata.fps)),
            ));
        }

        let mut room_ids = HashSet::new();
        for r in &metadata.rooms {
            if !room_ids.insert(r.room_id.clone()) {
                return Err(DataError::new(
                    &meta_path,
                    Location::field("metadata", "rooms"),
                    DataErrorKind::DuplicateId(r.room_id.clone()),
                ));
            }
        }
        let rooms = metadata
            .rooms
            .par_iter()
            .map(|r| {
                scene::read_scene(
                    &root.join(&r.scene),
                    &r.room_id,
                    metadata.scene_frame,
                    vocab,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;

        let mut records = Vec::new();
        for src in &metadata.annotations {
            records.extend(annotations::read_annotations(
                &root.join(&src.path),
                src.format,
            )?);
        }
        records.sort_by(|a, b| a.reference_id.cmp(&b.reference_id));
        if let Some(w) = records
            .windows(2)
            .find(|w| w[0].reference_id == w[1].reference_id)
        {
            let id = w[0].reference_id.clone();
            let path = annotation_path(root, &metadata);
            return Err(DataError::new(
                path,
                Location::record(&id),
                DataErrorKind::DuplicateId(id),
            ));
        }

        let room_index: HashMap<&str, &Room> =
            rooms.iter().map(|r| (r.room_id.as_str(), r)).collect();
        let recording_room = |id: &str| -> Option<String> {
            metadata
                .recording_rooms
                .get(id)
                .cloned()
                .or_else(|| room_of_recording(id))
        };
        for rec in &records {
            let path = annotation_path(root, &metadata);
            let name = rec.reference_id.as_str();
            let room_id = recording_room(&rec.recording_id).ok_or_else(|| {
                DataError::field(&path, name, "recording_id", DataErrorKind::Invalid(format!(
                    "{:?} names no room (expected hsi_<session>_<date>_<room>_<take>, or an entry in metadata recording_rooms)",
                    rec.recording_id
                )))
            })?;
            let room = room_index.get(room_id.as_str()).ok_or_else(|| {
                DataError::field(
                    &path,
                    name,
                    "recording_id",
                    DataErrorKind::Invalid(format!(
                        "room {room_id} has no scene in {METADATA_FILE}"
                    )),
                )
            })?;
            if let Some(obj) = &rec.object_id
                && room.object(obj).is_none()
            {
                return Err(DataError::field(
                    &path,
                    name,
                    "object_id",
                    DataErrorKind::UnknownObject {
                        id: obj.clone(),
                        room: room_id.clone(),
                    },
                ));
            }
        }

        let mut recording_ids: Vec<String> =
            records.iter().map(|r| r.recording_id.clone()).collect();
        recording_ids.sort();
        recording_ids.dedup();
        let joints = metadata.joint_layout.joints();
        let recordings = recording_ids
            .par_iter()
            .map(|id| {
                let path = root.join(&metadata.motion_dir).join(format!("{id}.npy"));
                let motion = if path.exists() {
                    Some(Motion::read_npy(&path, joints, metadata.fps)?)
                } else {
                    None
                };
                // Validated above: every record's recording names a room.
                let room_id = recording_room(id).unwrap_or_default();
                Ok(Recording {
                    recording_id: id.clone(),
                    room_id,
                    motion,
                })
            })
            .collect::<Result<Vec<_>, DataError>>()?;

        let samples = match &metadata.sample_table {
            Some(p) => samples::read_sample_table(&root.join(p))?,
            None => Vec::new(),
        };
        let truth = match &metadata.gesture_truth {
            Some(p) => {
                let path = root.join(p);
                let truth = truth::read_truth(&path)?;
                let ids: HashSet<&str> = records.iter().map(|r| r.reference_id.as_str()).collect();
                if let Some(id) = truth.keys().find(|id| !ids.contains(id.as_str())) {
                    return Err(DataError::field(
                        &path,
                        id,
                        "reference_id",
                        DataErrorKind::Invalid("no annotation record has this id".into()),
                    ));
                }
                truth
            }
            None => BTreeMap::new(),
        };
        Ok(Self {
            root: root.to_path_buf(),
            metadata,
            rooms,
            recordings,
            records,
            samples,
            truth,
        })
    }

    pub fn room(&self, room_id: &str) -> Option<&Room> {
        self.rooms.iter().find(|r| r.room_id == room_id)
    }

    pub fn recording(&self, recording_id: &str) -> Option<&Recording> {
        self.recordings
            .binary_search_by(|r| r.recording_id.as_str().cmp(recording_id))
            .ok()
            .map(|i| &self.recordings[i])
    }
}

fn annotation_path(root: &Path, metadata: &Metadata) -> PathBuf {
    match metadata.annotations.as_slice() {
        [one] => root.join(&one.path),
        _ => root.join("<annotations>"),
    }
}

/// Why the validity filter dropped a reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FilterReason {
    /// No target, or the target is room structure (a wall, the floor).
    NoValidTarget,
    /// No utterance or no referring phrase.
    NoText,
    /// The recording has no motion file.
    NoMotion,
    /// The phrase window or hold frame lies outside the recording.
    WindowOutsideRecording,
}

impl FilterReason {
    pub fn name(self) -> &'static str {
        match self {
            FilterReason::NoValidTarget => "no_valid_target",
            FilterReason::NoText => "no_text",
            FilterReason::NoMotion => "no_motion",
            FilterReason::WindowOutsideRecording => "window_outside_recording",
        }
    }
}

/// Where a reference's hold frame came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldSource {
    Annotation,
    SampleTable,
    Rule,
    /// No motion and no hold frame in the data: none (the reference's `hold_frame` is 0 and
    /// means nothing; only a configuration without a pose pathway scores it).
    None,
}

/// Whether what scores the references needs motion: the validity filter and the replays
/// take it, so that a configuration without a pose pathway (T, T_minilm, or a fused one scored
/// by its text pathway alone) can score data that has no motion files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionNeed {
    /// A reference needs its recording's motion (the pose pathway, the gesture tiers).
    #[default]
    Required,
    /// A reference without motion passes, checked for its target, text and phrase window
    /// alone; one with motion is checked as under `Required`.
    Optional,
}

/// A reference that passed the filter, with everything resolved to indices.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    /// Index into [`Dataset::records`].
    pub record: usize,
    /// Index into [`Dataset::rooms`].
    pub room: usize,
    /// Index into [`Dataset::recordings`].
    pub recording: usize,
    /// Index of the target into the room's objects.
    pub target: usize,
    pub hold_frame: usize,
    pub hold_source: HoldSource,
}

/// The outcome of the validity filter.
#[derive(Debug, Clone, Default)]
pub struct Filtered {
    pub references: Vec<Reference>,
    pub dropped: BTreeMap<FilterReason, usize>,
}

/// A replay's recording that the dataset does not have (with motion).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("start_recording {0:?}: no such recording with motion")]
pub struct NoSuchRecording(pub String);

/// The id of a recording or a reference in pass `pass` of a looped replay (the soak
/// benchmark's): pass 0 keeps the dataset's id, a later pass prefixes `~<pass, 4 digits>~`, so
/// each pass's references are new to every stage (fusion decides each reference once) and the
/// ids still sort in replay order (`~` sorts after the characters of ids, the stages take
/// recordings in the order of their ids).
pub fn id_in_pass(id: &str, pass: usize) -> String {
    if pass == 0 {
        id.to_string()
    } else {
        format!("~{pass:04}~{id}")
    }
}

/// Where a replay starts and how much it sends.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Selection {
    /// The first recording (empty: the first of all).
    pub start_recording: String,
    /// The first reference of the first recording (empty: its first).
    pub start_reference: String,
    /// At most this many recordings (0: all).
    pub recordings: usize,
    /// Whether a recording needs motion to be replayed.
    pub motion: MotionNeed,
}

/// Why a replay selection does not fit the dataset.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SelectionError {
    #[error(transparent)]
    Recording(#[from] NoSuchRecording),
    #[error("start_reference {reference:?}: not a replayed reference of recording {recording}")]
    Reference {
        reference: String,
        recording: String,
    },
}

impl Dataset {
    /// The recordings a replay sends, in its order, as indices into `recordings`: those with
    /// motion, sorted by id, from `start` on (empty: from the first), at most `limit` (0: all).
    /// Both replays, and whoever counts what they send, call this one function, so they agree.
    pub fn replay_order(&self, start: &str, limit: usize) -> Result<Vec<usize>, NoSuchRecording> {
        self.replay_order_with(start, limit, MotionNeed::Required)
    }

    /// [`Dataset::replay_order`], with `MotionNeed::Optional` also the recordings without
    /// motion (a text-only pipeline replays their references).
    pub fn replay_order_with(
        &self,
        start: &str,
        limit: usize,
        motion: MotionNeed,
    ) -> Result<Vec<usize>, NoSuchRecording> {
        // `recordings` is sorted by id (see `load_with`).
        let mut recs: Vec<usize> = (0..self.recordings.len())
            .filter(|&i| motion == MotionNeed::Optional || self.recordings[i].motion.is_some())
            .collect();
        if !start.is_empty() {
            let at = recs
                .iter()
                .position(|&i| self.recordings[i].recording_id == start)
                .ok_or_else(|| NoSuchRecording(start.into()))?;
            recs.drain(..at);
        }
        if limit > 0 {
            recs.truncate(limit);
        }
        Ok(recs)
    }

    /// What speech-replay sends, in its order: each selected recording (an index into
    /// `recordings`) with its references that pass the filter (`refs`), by phrase end. The
    /// scorer calls it too, to know which references are to be decided.
    pub fn replay_plan<'a>(
        &'a self,
        refs: &'a [Reference],
        sel: &Selection,
    ) -> Result<Vec<(usize, Vec<&'a Reference>)>, SelectionError> {
        let recs = self.replay_order_with(&sel.start_recording, sel.recordings, sel.motion)?;
        let mut out = Vec::new();
        for (k, &rec) in recs.iter().enumerate() {
            let mut mine: Vec<&Reference> = refs.iter().filter(|r| r.recording == rec).collect();
            mine.sort_by(|a, b| {
                let (ra, rb) = (&self.records[a.record], &self.records[b.record]);
                ra.timing
                    .phrase_end
                    .total_cmp(&rb.timing.phrase_end)
                    .then(ra.reference_id.cmp(&rb.reference_id))
            });
            if k == 0 && !sel.start_reference.is_empty() {
                let at = mine
                    .iter()
                    .position(|r| self.records[r.record].reference_id == sel.start_reference)
                    .ok_or_else(|| SelectionError::Reference {
                        reference: sel.start_reference.clone(),
                        recording: self.recordings[rec].recording_id.clone(),
                    })?;
                mine.drain(..at);
            }
            out.push((rec, mine));
        }
        Ok(out)
    }

    /// The method's validity filter: keeps the references with a candidate target, text, and a
    /// phrase window inside a recording that has motion; counts the others by reason.
    pub fn filter(&self) -> Filtered {
        self.filter_for(MotionNeed::Required)
    }

    /// The validity filter for what scores the references: with `MotionNeed::Optional` a
    /// reference whose recording has no motion is kept if its target and text are valid and
    /// its phrase window is well-formed (it cannot be checked against a recording's length).
    pub fn filter_for(&self, motion: MotionNeed) -> Filtered {
        let mut out = Filtered::default();
        let room_pos: HashMap<&str, usize> = self
            .rooms
            .iter()
            .enumerate()
            .map(|(i, r)| (r.room_id.as_str(), i))
            .collect();
        for (ri, rec) in self.records.iter().enumerate() {
            match self.check(ri, rec, &room_pos, motion) {
                Ok(r) => out.references.push(r),
                Err(reason) => *out.dropped.entry(reason).or_default() += 1,
            }
        }
        out
    }

    fn check(
        &self,
        ri: usize,
        rec: &Record,
        room_pos: &HashMap<&str, usize>,
        need: MotionNeed,
    ) -> Result<Reference, FilterReason> {
        let rec_index = self
            .recordings
            .binary_search_by(|r| r.recording_id.as_str().cmp(&rec.recording_id))
            .map_err(|_| FilterReason::NoMotion)?;
        let recording = &self.recordings[rec_index];
        let room_index = *room_pos
            .get(recording.room_id.as_str())
            .ok_or(FilterReason::NoValidTarget)?;
        let room = &self.rooms[room_index];
        let target = rec
            .object_id
            .as_deref()
            .and_then(|id| room.objects.iter().position(|o| o.id == id))
            .filter(|&i| room.objects[i].is_candidate)
            .ok_or(FilterReason::NoValidTarget)?;
        if rec.utterance.trim().is_empty() || rec.phrase.trim().is_empty() {
            return Err(FilterReason::NoText);
        }
        let Timing {
            phrase_start,
            phrase_end,
        } = rec.timing;
        let Some(motion) = recording.motion.as_ref() else {
            if need == MotionNeed::Required {
                return Err(FilterReason::NoMotion);
            }
            // Without motion only the window's form can be checked (`!(a <= b)` also
            // catches NaN).
            if !(0.0 <= phrase_start && phrase_start <= phrase_end) {
                return Err(FilterReason::WindowOutsideRecording);
            }
            let (hold_frame, hold_source) = match (rec.hold_frame, self.sample_for(rec)) {
                (Some(h), _) => (h, HoldSource::Annotation),
                (None, Some(s)) => (s.global_peak_frame(), HoldSource::SampleTable),
                (None, None) => (0, HoldSource::None),
            };
            return Ok(Reference {
                record: ri,
                room: room_index,
                recording: rec_index,
                target,
                hold_frame: usize::try_from(hold_frame).unwrap_or(usize::MAX),
                hold_source,
            });
        };
        if phrase_start < 0.0 || phrase_end < phrase_start || phrase_end > motion.duration() {
            return Err(FilterReason::WindowOutsideRecording);
        }
        let (hold_frame, hold_source) = if let Some(h) = rec.hold_frame {
            (h, HoldSource::Annotation)
        } else if let Some(s) = self.sample_for(rec) {
            (s.global_peak_frame(), HoldSource::SampleTable)
        } else {
            (
                hold_frame_rule(motion, phrase_start, phrase_end) as u64,
                HoldSource::Rule,
            )
        };
        if hold_frame >= motion.frames as u64 {
            return Err(FilterReason::WindowOutsideRecording);
        }
        Ok(Reference {
            record: ri,
            room: room_index,
            recording: rec_index,
            target,
            hold_frame: hold_frame as usize,
            hold_source,
        })
    }

    /// The sample-table row of a record: same recording and object, peak inside the phrase
    /// window widened by a second on each side.
    fn sample_for(&self, rec: &Record) -> Option<&SampleRow> {
        let obj = rec.object_id.as_deref()?;
        let fps = self.metadata.fps;
        self.samples.iter().find(|s| {
            let t = s.global_peak_frame() as f64 / fps;
            s.recording_id == rec.recording_id
                && s.object_id == obj
                && t >= rec.timing.phrase_start - 1.0
                && t <= rec.timing.phrase_end + 1.0
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A room with a sofa and a wall; two recordings, only the first with motion (10 s); in
    /// each, one reference to the sofa and one to the wall.
    fn dataset(dir: &Path) -> Dataset {
        std::fs::create_dir_all(dir.join("motion")).unwrap();
        std::fs::write(
            dir.join("scene.json"),
            r#"{"Sofa_1": {"bbox_center": [1, 0.5, 2], "bbox_size": [2, 1, 1], "volume_total": 2, "category": "Sofa"},
                "Wall": {"bbox_center": [0, 1.5, 0], "bbox_size": [8, 3, 0.1], "volume_total": 2.4, "category": "Wall"}}"#,
        )
        .unwrap();
        let mut lines = String::new();
        for (i, (rec, obj, start)) in [
            ("hsi_1_0101_209_001", "Sofa_1", 2.0),
            ("hsi_1_0101_209_001", "Wall", 3.0),
            ("hsi_1_0101_209_002", "Sofa_1", 20.0),
            ("hsi_1_0101_209_002", "Wall", 4.0),
            ("hsi_1_0101_209_002", "Sofa_1", -1.0),
        ]
        .into_iter()
        .enumerate()
        {
            lines.push_str(&format!(
                r#"{{"reference_id": "r{i}", "recording_id": "{rec}", "ref_type": "exact", "phrase": "the sofa", "utterance": "look at the sofa", "object_id": "{obj}", "timing": {{"phrase_start": {start}, "phrase_end": {}}}}}"#,
                start + 0.5
            ));
            lines.push('\n');
        }
        std::fs::write(dir.join("refs.jsonl"), lines).unwrap();
        Motion {
            fps: 30.0,
            joints: 55,
            frames: 300,
            first: 0,
            data: vec![0.0; 300 * 55 * 3].into(),
        }
        .write_npy(&dir.join("motion/hsi_1_0101_209_001.npy"))
        .unwrap();
        std::fs::write(
            dir.join(METADATA_FILE),
            r#"{"dataset": "t", "fps": 30, "joint_layout": "smplx55",
                "rooms": [{"room_id": "FloorPlan209", "scene": "scene.json"}],
                "annotations": [{"format": "poserefer", "path": "refs.jsonl"}]}"#,
        )
        .unwrap();
        Dataset::load(dir).unwrap()
    }

    fn ids(data: &Dataset, f: &Filtered) -> Vec<String> {
        f.references
            .iter()
            .map(|r| data.records[r.record].reference_id.clone())
            .collect()
    }

    #[test]
    fn without_motion_a_text_only_filter_keeps_what_has_a_target_text_and_a_window() {
        let tmp = tempfile::tempdir().unwrap();
        let data = dataset(tmp.path());
        let full = data.filter();
        assert_eq!(ids(&data, &full), ["r0"]);
        assert_eq!(full.dropped.get(&FilterReason::NoMotion), Some(&2));
        assert_eq!(full.dropped.get(&FilterReason::NoValidTarget), Some(&2));

        let text = data.filter_for(MotionNeed::Optional);
        // r2's window is past the end of r0's recording, but its own has no motion to end it.
        assert_eq!(ids(&data, &text), ["r0", "r2"]);
        assert_eq!(text.dropped.get(&FilterReason::NoMotion), None);
        assert_eq!(
            text.dropped.get(&FilterReason::WindowOutsideRecording),
            Some(&1),
            "a negative phrase start is still refused"
        );
        let r2 = &text.references[1];
        assert_eq!(r2.hold_source, HoldSource::None);
        assert_eq!(
            text.references[0], full.references[0],
            "a reference with motion is checked as before"
        );
    }

    #[test]
    fn ids_of_later_passes_are_new_and_sort_after_the_earlier_passes() {
        let ids = ["hsi_1_0101_209_001", "hsi_1_0710_211_007", "Zz_9"];
        let mut all: Vec<String> = (0..12)
            .flat_map(|p| ids.iter().map(move |i| id_in_pass(i, p)))
            .collect();
        assert_eq!(id_in_pass(ids[0], 0), ids[0]);
        all.sort();
        // Within a pass the dataset's order; every id of pass p before those of pass p + 1.
        let mut sorted_ids = ids.to_vec();
        sorted_ids.sort();
        let expected: Vec<String> = (0..12)
            .flat_map(|p| sorted_ids.iter().map(move |i| id_in_pass(i, p)))
            .collect();
        assert_eq!(all, expected);
        all.dedup();
        assert_eq!(all.len(), 36, "every pass's ids are new");
    }

    #[test]
    fn replays_take_recordings_without_motion_only_when_asked() {
        let tmp = tempfile::tempdir().unwrap();
        let data = dataset(tmp.path());
        assert_eq!(data.replay_order("", 0).unwrap(), [0]);
        assert_eq!(
            data.replay_order_with("", 0, MotionNeed::Optional).unwrap(),
            [0, 1]
        );
        assert_eq!(
            data.replay_order_with("hsi_1_0101_209_002", 0, MotionNeed::Optional)
                .unwrap(),
            [1]
        );
        assert!(data.replay_order("hsi_1_0101_209_002", 0).is_err());
    }
}
