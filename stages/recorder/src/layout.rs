//! The schema of a wire channel: the type's layout as JSON, so that a reader without this code
//! (a Python script, a Foxglove extension) can take the bytes apart. It lists every field with
//! its offset, size and Rust type, and the layouts of the structs those fields use.

use poserefer_messages::{self as msg, FieldLayout, Wire};
use serde_json::json;

/// A wire type whose layout the recorder can describe.
pub trait Layout: Wire {
    const FIELDS: &'static [FieldLayout];

    /// The schema text: `{"type", "kind", "size", "align", "byte_order", "schema_version",
    /// "fields": [{"name", "offset", "size", "type"}], "structs": {name: fields}}`.
    fn schema() -> String {
        let fields = |f: &[FieldLayout]| {
            f.iter()
                .map(|f| json!({"name": f.name, "offset": f.offset, "size": f.size, "type": f.ty}))
                .collect::<Vec<_>>()
        };
        json!({
            "type": Self::TYPE_NAME,
            "kind": Self::KIND,
            "size": std::mem::size_of::<Self>(),
            "align": std::mem::align_of::<Self>(),
            "byte_order": "little",
            "schema_version": msg::SCHEMA_VERSION,
            "magic": msg::MAGIC,
            "fields": fields(Self::FIELDS),
            "structs": {
                "Header": fields(msg::Header::LAYOUT),
                "SceneObject": fields(msg::SceneObject::LAYOUT),
                "WordTiming": fields(msg::WordTiming::LAYOUT),
            },
            "layout_doc": "messages/LAYOUT.md",
        })
        .to_string()
    }
}

macro_rules! layouts {
    ($($t:ident),*) => { $( impl Layout for msg::$t { const FIELDS: &'static [FieldLayout] = msg::$t::LAYOUT; } )* };
}
layouts!(
    PoseFrame,
    SceneGraph,
    ReferenceCue,
    GroundTruth,
    PoseScores,
    TextScores,
    Decision,
    EndOfRecording,
    StageHealth,
    StageMetrics
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_schema_covers_every_byte_of_its_type() {
        let s: serde_json::Value =
            serde_json::from_str(&msg::Decision::schema()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s["type"], msg::Decision::TYPE_NAME);
        let size = s["size"].as_u64().unwrap_or_default();
        assert_eq!(size as usize, std::mem::size_of::<msg::Decision>());
        let mut end = 0;
        for f in s["fields"].as_array().into_iter().flatten() {
            assert_eq!(f["offset"].as_u64(), Some(end), "{f}");
            end += f["size"].as_u64().unwrap_or_default();
        }
        assert_eq!(end, size, "the fields tile the type");
        assert!(
            s["structs"]["Header"]
                .as_array()
                .is_some_and(|h| !h.is_empty())
        );
    }
}
