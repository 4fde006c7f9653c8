//! Annotation records: the MM-Conv evaluation form (a JSON object keyed by record index) and
//! the project's own form (JSON lines, one reference per line, with hold frame and word timings).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, DataErrorKind, Location, json_kind, read_utf8};

/// The kind of referring expression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RefType {
    /// An exact noun phrase ("that lamp").
    Exact,
    /// A partitive ("one of those books").
    Part,
    /// A pronominal ("that one", "it").
    Pronominal,
}

impl RefType {
    pub const ALL: [RefType; 3] = [RefType::Exact, RefType::Part, RefType::Pronominal];

    pub fn name(self) -> &'static str {
        match self {
            RefType::Exact => "exact",
            RefType::Part => "part",
            RefType::Pronominal => "pronominal",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == s)
    }
}

/// The phrase window, in seconds of the recording.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub phrase_start: f64,
    pub phrase_end: f64,
}

/// One spoken word with its time span in seconds of the recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Word {
    pub word: String,
    pub start: f64,
    pub end: f64,
}

/// An annotation record, in either published form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    pub reference_id: String,
    pub recording_id: String,
    pub segment_id: String,
    pub plurality: String,
    pub ref_type: RefType,
    pub phrase: String,
    pub utterance: String,
    /// The target; `None` (or empty in the file) when the annotators gave none.
    pub object_id: Option<String>,
    #[serde(default)]
    pub topic: String,
    pub timing: Timing,
    /// The gesture's hold frame where the data has one.
    #[serde(default)]
    pub hold_frame: Option<u64>,
    /// Word timings where the data has them (the stand-in does, MM-Conv does not).
    #[serde(default)]
    pub words: Vec<Word>,
}

/// The on-disk forms of annotation files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AnnotationFormat {
    /// The project's own JSON lines.
    Poserefer,
    /// The MM-Conv evaluation release: one JSON object keyed by record index.
    MmconvEval,
}

/// Reads one annotation file.
pub fn read_annotations(path: &Path, format: AnnotationFormat) -> Result<Vec<Record>, DataError> {
    let text = read_utf8(path)?;
    match format {
        AnnotationFormat::Poserefer => parse_poserefer(path, &text),
        AnnotationFormat::MmconvEval => parse_mmconv_eval(path, &text),
    }
}

/// Parses the project's JSON lines; a record is named by its line and, once read, its id.
pub fn parse_poserefer(path: &Path, text: &str) -> Result<Vec<Record>, DataError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let name = format!("at line {}", i + 1);
        let value: serde_json::Value = serde_json::from_str(line).map_err(|e| {
            let mut kind = json_kind(&e);
            if let DataErrorKind::Json { line, .. } = &mut kind {
                *line = i + 1;
            }
            DataError::file(path, kind)
        })?;
        let id = value
            .get("reference_id")
            .and_then(|v| v.as_str())
            .map(str::to_string);
        let name = match id {
            Some(id) => format!("{id} ({name})"),
            None => name,
        };
        out.push(record_from_value(path, &name, &value, None)?);
    }
    Ok(out)
}

/// Parses the MM-Conv evaluation form. Records have no id of their own: the id is the file
/// stem and the record's key (`mmconv_eval_sample_209/00010`), zero-padded so ids sort as keys.
pub fn parse_mmconv_eval(path: &Path, text: &str) -> Result<Vec<Record>, DataError> {
    let map: BTreeMap<String, serde_json::Value> =
        serde_json::from_str(text).map_err(|e| DataError::file(path, json_kind(&e)))?;
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut out = Vec::with_capacity(map.len());
    for (key, value) in &map {
        let id = match key.parse::<u64>() {
            Ok(n) => format!("{stem}/{n:05}"),
            Err(_) => format!("{stem}/{key}"),
        };
        out.push(record_from_value(
            path,
            &format!("{key:?}"),
            value,
            Some(id),
        )?);
    }
    out.sort_by(|a, b| a.reference_id.cmp(&b.reference_id));
    Ok(out)
}

/// Builds a record from one JSON value, field by field, so an error names the field.
fn record_from_value(
    path: &Path,
    name: &str,
    v: &serde_json::Value,
    reference_id: Option<String>,
) -> Result<Record, DataError> {
    let err = |field: &str, kind: DataErrorKind| DataError::field(path, name, field, kind);
    let obj = v.as_object().ok_or_else(|| {
        DataError::new(
            path,
            Location::record(name),
            DataErrorKind::Invalid("not a JSON object".into()),
        )
    })?;
    let string = |field: &str| -> Result<String, DataError> {
        match obj.get(field) {
            Some(serde_json::Value::String(s)) => Ok(s.clone()),
            // MM-Conv writes some ids as numbers; accept them as their decimal text.
            Some(serde_json::Value::Number(n)) => Ok(n.to_string()),
            Some(other) => Err(err(
                field,
                DataErrorKind::Invalid(format!("expected a string, found {other}")),
            )),
            None => Err(err(field, DataErrorKind::Missing)),
        }
    };
    let optional_string = |field: &str| -> Result<Option<String>, DataError> {
        match obj.get(field) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(serde_json::Value::String(s)) if s.trim().is_empty() => Ok(None),
            Some(serde_json::Value::String(s)) => Ok(Some(s.clone())),
            Some(other) => Err(err(
                field,
                DataErrorKind::Invalid(format!("expected a string, found {other}")),
            )),
        }
    };
    let number = |value: Option<&serde_json::Value>, field: &str| -> Result<f64, DataError> {
        match value {
            Some(serde_json::Value::Number(n)) => match n.as_f64() {
                Some(x) if x.is_finite() => Ok(x),
                Some(x) => Err(err(field, DataErrorKind::NotFinite(x))),
                None => Err(err(
                    field,
                    DataErrorKind::Invalid(format!("not a number: {n}")),
                )),
            },
            Some(other) => Err(err(
                field,
                DataErrorKind::Invalid(format!("expected a number, found {other}")),
            )),
            None => Err(err(field, DataErrorKind::Missing)),
        }
    };

    let reference_id = match reference_id {
        Some(id) => id,
        None => {
            let id = string("reference_id")?;
            if id.trim().is_empty() {
                return Err(err("reference_id", DataErrorKind::Invalid("empty".into())));
            }
            id
        }
    };
    let ref_type_text = string("ref_type")?;
    let ref_type = RefType::parse(&ref_type_text).ok_or_else(|| {
        err(
            "ref_type",
            DataErrorKind::Invalid(format!(
                "{ref_type_text:?} is not one of exact, part, pronominal"
            )),
        )
    })?;
    let timing_value = obj
        .get("timing")
        .ok_or_else(|| err("timing", DataErrorKind::Missing))?;
    let timing = Timing {
        phrase_start: number(timing_value.get("phrase_start"), "timing.phrase_start")?,
        phrase_end: number(timing_value.get("phrase_end"), "timing.phrase_end")?,
    };
    let hold_frame = match obj.get("hold_frame") {
        None | Some(serde_json::Value::Null) => None,
        Some(serde_json::Value::Number(n)) if n.as_u64().is_some() => n.as_u64(),
        Some(other) => {
            return Err(err(
                "hold_frame",
                DataErrorKind::Invalid(format!("expected a frame index, found {other}")),
            ));
        }
    };
    let mut words = Vec::new();
    if let Some(list) = obj.get("words") {
        let list = list
            .as_array()
            .ok_or_else(|| err("words", DataErrorKind::Invalid("expected a list".into())))?;
        for (i, w) in list.iter().enumerate() {
            let field = format!("words[{i}]");
            let word = match w.get("word") {
                Some(serde_json::Value::String(s)) => s.clone(),
                _ => return Err(err(&format!("{field}.word"), DataErrorKind::Missing)),
            };
            let start = number(w.get("start"), &format!("{field}.start"))?;
            let end = number(w.get("end"), &format!("{field}.end"))?;
            if end < start {
                return Err(err(
                    &field,
                    DataErrorKind::Invalid(format!("ends ({end}) before it starts ({start})")),
                ));
            }
            words.push(Word { word, start, end });
        }
    }
    Ok(Record {
        reference_id,
        recording_id: string("recording_id")?,
        segment_id: optional_string("segment_id")?.unwrap_or_default(),
        plurality: optional_string("plurality")?.unwrap_or_default(),
        ref_type,
        phrase: optional_string("phrase")?.unwrap_or_default(),
        utterance: optional_string("utterance")?.unwrap_or_default(),
        object_id: optional_string("object_id")?,
        topic: optional_string("topic")?.unwrap_or_default(),
        timing,
        hold_frame,
        words,
    })
}

/// Writes records in the project's JSON-lines form.
pub fn write_poserefer(path: &Path, records: &[Record]) -> std::io::Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    for r in records {
        serde_json::to_writer(&mut w, r)?;
        w.write_all(b"\n")?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn sample_path() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mmconv_eval_sample_209.json")
    }

    #[test]
    fn reads_the_real_mmconv_fixture() {
        let records = read_annotations(&sample_path(), AnnotationFormat::MmconvEval).unwrap();
        assert_eq!(records.len(), 40);
        let lamp = records
            .iter()
            .find(|r| r.reference_id == "mmconv_eval_sample_209/00100")
            .unwrap();
        assert_eq!(lamp.recording_id, "hsi_5_0718_209_002");
        assert_eq!(lamp.ref_type, RefType::Exact);
        assert_eq!(lamp.phrase, "that lamp");
        assert_eq!(lamp.object_id.as_deref(), Some("FloorLamp_4062327b"));
        assert!((lamp.timing.phrase_start - 273.227).abs() < 1e-9);
        assert!(lamp.hold_frame.is_none() && lamp.words.is_empty());
        let mut ids: Vec<_> = records.iter().map(|r| r.reference_id.clone()).collect();
        ids.dedup();
        assert_eq!(ids.len(), 40, "ids are unique and sorted");
    }

    #[test]
    fn project_form_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("refs.jsonl");
        let rec = Record {
            reference_id: "r1".into(),
            recording_id: "hsi_1_0101_209_001".into(),
            segment_id: "3".into(),
            plurality: "single".into(),
            ref_type: RefType::Pronominal,
            phrase: "that one".into(),
            utterance: "put it on that one".into(),
            object_id: Some("Sofa_1".into()),
            topic: String::new(),
            timing: Timing {
                phrase_start: 1.0,
                phrase_end: 1.5,
            },
            hold_frame: Some(40),
            words: vec![Word {
                word: "that".into(),
                start: 1.0,
                end: 1.2,
            }],
        };
        write_poserefer(&path, std::slice::from_ref(&rec)).unwrap();
        assert_eq!(
            read_annotations(&path, AnnotationFormat::Poserefer).unwrap(),
            vec![rec]
        );
    }

    #[test]
    fn bad_ref_type_names_record_and_field() {
        let line = r#"{"reference_id": "r7", "recording_id": "x", "ref_type": "demonstrative", "timing": {"phrase_start": 1, "phrase_end": 2}}"#;
        let e = parse_poserefer(Path::new("a.jsonl"), line).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("a.jsonl: record r7 (at line 1): field `ref_type`"),
            "{msg}"
        );
    }

    #[test]
    fn missing_timing_field_is_named() {
        let line = r#"{"reference_id": "r8", "recording_id": "x", "ref_type": "exact", "timing": {"phrase_start": 1}}"#;
        let e = parse_poserefer(Path::new("a.jsonl"), line).unwrap_err();
        assert!(
            e.to_string().contains("field `timing.phrase_end`: missing"),
            "{e}"
        );
    }

    #[test]
    fn json_error_reports_the_line_of_the_file() {
        let good = r#"{"reference_id": "a", "recording_id": "x", "ref_type": "exact", "timing": {"phrase_start": 1, "phrase_end": 2}}"#;
        let text = format!("{good}\n\n{{not json}}\n");
        let text = text.as_str();
        let e = parse_poserefer(Path::new("a.jsonl"), text).unwrap_err();
        assert!(matches!(e.kind, DataErrorKind::Json { line: 3, .. }), "{e}");
    }

    #[test]
    fn non_utf8_text_names_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.jsonl");
        std::fs::write(&path, b"{\"a\": 1}\n{\"utterance\": \"caf\xe9\"}\n").unwrap();
        let e = read_annotations(&path, AnnotationFormat::Poserefer).unwrap_err();
        assert!(
            matches!(e.kind, DataErrorKind::NotUtf8 { line: 2, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("bad.jsonl"), "{e}");
    }

    #[test]
    fn empty_object_id_is_none_not_an_error() {
        let line = r#"{"reference_id": "r9", "recording_id": "x", "ref_type": "exact", "object_id": "", "timing": {"phrase_start": 1, "phrase_end": 2}}"#;
        let r = parse_poserefer(Path::new("a.jsonl"), line).unwrap();
        assert_eq!(r[0].object_id, None);
    }
}
