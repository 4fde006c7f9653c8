//! Gesture truth: what the generated speaker actually did, for training the gesture
//! classifier. Only the stand-in has it; published data has the challenge's sample table.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, DataErrorKind, Location, json_kind, read_utf8};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GestureKind {
    /// No gesture: arms at rest.
    None,
    /// A beat or other non-referential hand movement.
    Beat,
    /// A pointing gesture toward the target.
    Point,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arms {
    Right,
    Left,
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointStyle {
    /// The stereotypical outstretched arm.
    Deliberate,
    /// Casual, "hip-fire" pointing: bent elbow, low arm, less accurate.
    Casual,
    /// Reduced pointing (a "small" point): the arm raised only part of the way, a weak cue.
    Reduced,
}

/// The truth about one reference's gesture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureTruth {
    pub reference_id: String,
    pub kind: GestureKind,
    pub arms: Option<Arms>,
    pub style: Option<PointStyle>,
    /// Frames of the stroke's phases (preparation start, hold start, hold end, retraction end).
    pub stroke_start: Option<u64>,
    pub hold_start: Option<u64>,
    pub hold_end: Option<u64>,
    pub stroke_end: Option<u64>,
    /// Angle between the forearm ray and the direction to the target at the hold (degrees).
    pub aim_error_deg: Option<f64>,
    /// How far the arm went from rest toward the full point (1 for a full point), pointing only.
    #[serde(default)]
    pub extent: Option<f64>,
    /// Whether the head turned toward the target during the phrase.
    pub gaze_on_target: bool,
}

impl GestureTruth {
    /// A clear pointing gesture: the positive class of the gesture classifier.
    pub fn is_clear_pointing(&self) -> bool {
        self.kind == GestureKind::Point && self.style == Some(PointStyle::Deliberate)
    }

    pub fn is_pointing(&self) -> bool {
        self.kind == GestureKind::Point
    }
}

/// Reads gesture truth (JSON lines), keyed by reference id.
pub fn read_truth(path: &Path) -> Result<BTreeMap<String, GestureTruth>, DataError> {
    let text = read_utf8(path)?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let t: GestureTruth = serde_json::from_str(line).map_err(|e| {
            let mut kind = json_kind(&e);
            if let DataErrorKind::Json { line, .. } = &mut kind {
                *line = i + 1;
            }
            DataError::file(path, kind)
        })?;
        if out.contains_key(&t.reference_id) {
            let id = t.reference_id.clone();
            return Err(DataError::new(
                path,
                Location::record(&id),
                DataErrorKind::DuplicateId(id),
            ));
        }
        out.insert(t.reference_id.clone(), t);
    }
    Ok(out)
}

/// Writes gesture truth as JSON lines.
pub fn write_truth(path: &Path, truth: &[GestureTruth]) -> std::io::Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    for t in truth {
        serde_json::to_writer(&mut w, t)?;
        w.write_all(b"\n")?;
    }
    w.flush()
}
