//! Scene files: one JSON object per room mapping object id to its bounding box and category,
//! as in the public referential-gesture challenge release, in Unity's left-handed frame.

use std::fmt;
use std::path::Path;

use serde::de::{MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};

use crate::error::{DataError, DataErrorKind, Location, json_kind, read_utf8};
use crate::geometry::unity_to_project;
use crate::vocab::Vocabulary;

/// One scene entry as it is in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEntry {
    pub bbox_center: [f64; 3],
    pub bbox_size: [f64; 3],
    pub volume_total: f64,
    pub category: String,
}

/// An object of a room, in the project frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    pub id: String,
    /// The label in the file (`RedVase`).
    pub raw_category: String,
    /// The normalised category (`vase`).
    pub category: String,
    /// Bounding-box centre in the project's right-handed frame (metres); the method aims at it.
    pub center: [f64; 3],
    pub size: [f64; 3],
    pub volume: f64,
    /// False for structure (wall, floor): never a candidate.
    pub is_candidate: bool,
}

/// A room: its objects in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    pub room_id: String,
    pub objects: Vec<SceneObject>,
}

impl Room {
    /// The candidate objects (all but structure), in file order.
    pub fn candidates(&self) -> impl Iterator<Item = &SceneObject> {
        self.objects.iter().filter(|o| o.is_candidate)
    }

    pub fn object(&self, id: &str) -> Option<&SceneObject> {
        self.objects.iter().find(|o| o.id == id)
    }
}

/// Which frame a scene file's coordinates are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SceneFrame {
    /// AI2-THOR's Unity frame (left-handed, y up): converted by negating z.
    #[default]
    Unity,
    /// Already the project frame (right-handed, y up).
    Project,
}

/// The entries of a scene file in file order. A JSON object may legally repeat a key, and
/// serde's maps keep only the last: this keeps them all so that a duplicate id is reported.
struct OrderedEntries(Vec<(String, serde_json::Value)>);

impl<'de> Deserialize<'de> for OrderedEntries {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = OrderedEntries;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a JSON object mapping object id to its entry")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
                let mut out = Vec::new();
                while let Some((k, v)) = map.next_entry::<String, serde_json::Value>()? {
                    out.push((k, v));
                }
                Ok(OrderedEntries(out))
            }
        }
        d.deserialize_map(V)
    }
}

/// Reads and validates one scene file.
pub fn read_scene(
    path: &Path,
    room_id: &str,
    frame: SceneFrame,
    vocab: &Vocabulary,
) -> Result<Room, DataError> {
    let text = read_utf8(path)?;
    parse_scene(path, &text, room_id, frame, vocab)
}

/// [`read_scene`] on text already read; `path` names it in errors.
pub fn parse_scene(
    path: &Path,
    text: &str,
    room_id: &str,
    frame: SceneFrame,
    vocab: &Vocabulary,
) -> Result<Room, DataError> {
    let entries: OrderedEntries =
        serde_json::from_str(text).map_err(|e| DataError::file(path, json_kind(&e)))?;
    let mut seen = std::collections::HashSet::new();
    let mut objects = Vec::with_capacity(entries.0.len());
    for (id, value) in entries.0 {
        if !seen.insert(id.clone()) {
            return Err(DataError::new(
                path,
                Location::record(&id),
                DataErrorKind::DuplicateId(id),
            ));
        }
        if id.trim().is_empty() {
            return Err(DataError::new(
                path,
                Location::record(format!("{id:?}")),
                DataErrorKind::Invalid("empty object id".into()),
            ));
        }
        let entry: SceneEntry = serde_json::from_value(value).map_err(|e| {
            DataError::new(
                path,
                Location::record(&id),
                DataErrorKind::Invalid(e.to_string()),
            )
        })?;
        let check = |field: &str, v: &[f64]| -> Result<(), DataError> {
            match v.iter().find(|x| !x.is_finite()) {
                Some(x) => Err(DataError::field(
                    path,
                    &id,
                    field,
                    DataErrorKind::NotFinite(*x),
                )),
                None => Ok(()),
            }
        };
        check("bbox_center", &entry.bbox_center)?;
        check("bbox_size", &entry.bbox_size)?;
        check("volume_total", &[entry.volume_total])?;
        if entry.bbox_size.iter().any(|&s| s < 0.0) {
            return Err(DataError::field(
                path,
                &id,
                "bbox_size",
                DataErrorKind::Invalid(format!("negative size {:?}", entry.bbox_size)),
            ));
        }
        let label = if entry.category.trim().is_empty() {
            id.as_str()
        } else {
            &entry.category
        };
        let category = vocab.normalize(label);
        let center = match frame {
            SceneFrame::Unity => unity_to_project(entry.bbox_center),
            SceneFrame::Project => entry.bbox_center,
        };
        objects.push(SceneObject {
            is_candidate: !vocab.is_structure(&category),
            id,
            raw_category: entry.category,
            category,
            center,
            size: entry.bbox_size,
            volume: entry.volume_total,
        });
    }
    Ok(Room {
        room_id: room_id.to_string(),
        objects,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const SCENE: &str = r#"{
        "FloorLamp_75348c2c": {"bbox_center": [1.0, 0.8, 2.0], "bbox_size": [0.3, 1.6, 0.3], "volume_total": 0.1, "category": "FloorLamp"},
        "Wall": {"bbox_center": [0.0, 1.5, 0.0], "bbox_size": [8.0, 3.0, 0.1], "volume_total": 2.4, "category": "Wall"},
        "TropicalPlantLarge (2)": {"bbox_center": [2.0, 0.5, -1.0], "bbox_size": [0.5, 1.0, 0.5], "volume_total": 0.2, "category": ""}
    }"#;

    fn parse(text: &str) -> Result<Room, DataError> {
        parse_scene(
            Path::new("scenes/X.json"),
            text,
            "FloorPlan209",
            SceneFrame::Unity,
            &Vocabulary::default(),
        )
    }

    #[test]
    fn reads_converts_and_normalises() {
        let room = parse(SCENE).unwrap();
        assert_eq!(room.objects.len(), 3);
        let lamp = room.object("FloorLamp_75348c2c").unwrap();
        assert_eq!(lamp.center, [1.0, 0.8, -2.0], "Unity z is negated");
        assert_eq!(lamp.category, "floor lamp");
        assert!(!room.object("Wall").unwrap().is_candidate);
        assert_eq!(
            room.object("TropicalPlantLarge (2)").unwrap().category,
            "house plant"
        );
        assert_eq!(room.candidates().count(), 2);
    }

    #[test]
    fn duplicate_id_is_an_error() {
        let text = r#"{"A_1": {"bbox_center": [0,0,0], "bbox_size": [1,1,1], "volume_total": 1, "category": "A"},
                       "A_1": {"bbox_center": [1,0,0], "bbox_size": [1,1,1], "volume_total": 1, "category": "A"}}"#;
        let e = parse(text).unwrap_err();
        assert!(
            matches!(e.kind, DataErrorKind::DuplicateId(ref id) if id == "A_1"),
            "{e}"
        );
        assert!(e.to_string().contains("scenes/X.json: record A_1"), "{e}");
    }

    #[test]
    fn missing_field_names_the_record() {
        let e =
            parse(r#"{"Vase_1": {"bbox_center": [0,0,0], "volume_total": 1, "category": "Vase"}}"#)
                .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("record Vase_1") && msg.contains("bbox_size"),
            "{msg}"
        );
    }

    #[test]
    fn bad_json_gives_line_and_column() {
        let e = parse("{\n \"A\": [1, 2,\n").unwrap_err();
        assert!(matches!(e.kind, DataErrorKind::Json { line: 3, .. }), "{e}");
    }

    #[test]
    fn negative_size_is_rejected() {
        let e = parse(r#"{"Box_1": {"bbox_center": [0,0,0], "bbox_size": [1,-1,1], "volume_total": 1, "category": "Box"}}"#).unwrap_err();
        assert!(e.to_string().contains("field `bbox_size`"), "{e}");
    }
}
