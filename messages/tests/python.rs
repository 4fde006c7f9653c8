#![allow(clippy::unwrap_used)]
//! The wire in Python (`python/poserefer/wire.py`) against this crate, both ways:
//!
//! - the package's layouts (every field's offset, size and type), type names and sizes are
//!   those of `pipeline.toml`, generated from this crate's `LAYOUT` tables;
//! - golden bytes: every example of every kind (`messages::example`, and variants with
//!   multi-byte text, a full and an empty scene, an unranked decision) is written here, and
//!   Python decodes each to the same field values and encodes those to the same bytes;
//! - Python writes examples of its own (other values, other counts), and this crate decodes
//!   each to the field values Python meant and encodes them to the same bytes;
//! - corrupt input gives the same answer on both sides, error variant and values included:
//!   named cases (truncated, trailing bytes, bad magic, another schema version, wrong kind,
//!   the reserved word, NaN, a bad length, non-UTF-8, non-zero padding, a choice out of range)
//!   and every field of every kind mutated at several places in several ways, every pair of
//!   fields broken at once (so the order of the checks shows), plus seeded random edits.
//!
//! It needs python3 with venv and pip, and PyPI (the venv of `poserefer_test_support::python`,
//! with the package installed from the checkout): ignored by a plain `cargo test`, run by the
//! README's command, and failing, saying what is missing, where they are not there.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use poserefer_messages::example as ex;
use poserefer_messages::*;
use poserefer_test_support::python::python_with_poserefer;
use poserefer_test_support::{repo, require, run};
use serde_json::{Value, json};

fn f(x: f32) -> Value {
    json!(f64::from(x))
}

fn fs(xs: &[f32]) -> Value {
    Value::Array(xs.iter().map(|&x| f(x)).collect())
}

fn header(h: &Header) -> Value {
    json!({
        "magic": h.magic, "schema_version": h.schema_version, "kind": h.kind,
        "sequence": h.sequence, "event_time_ns": h.event_time_ns, "source": h.source,
    })
}

fn texts<const N: usize>(ts: &[Text<N>]) -> Value {
    Value::Array(ts.iter().map(|t| json!(t.as_str())).collect())
}

/// A message's fields as `poserefer.wire`'s dataclass has them (`dataclasses.asdict`): counts
/// are list lengths, unused slots and reserved words are not there, floats are the binary32
/// values.
fn fields(bytes: &[u8]) -> Value {
    let kind = peek_kind(bytes).unwrap();
    match kind {
        kind::POSE_FRAME => {
            let m = decode_box::<PoseFrame>(bytes).unwrap();
            let n = m.joint_count as usize;
            json!({
                "header": header(&m.header), "frame_index": m.frame_index,
                "frame_rate_mhz": m.frame_rate_mhz, "recording_id": m.recording_id.as_str(),
                "joints": m.joints[..n].iter().map(|j| fs(j)).collect::<Vec<_>>(),
                "confidence": f(m.confidence),
            })
        }
        kind::SCENE_GRAPH => {
            let m = decode_box::<SceneGraph>(bytes).unwrap();
            let objects: Vec<Value> = m
                .objects()
                .iter()
                .map(|o| {
                    json!({"id": o.id.as_str(), "category": o.category.as_str(),
                           "centre": fs(&o.centre), "size": fs(&o.size)})
                })
                .collect();
            json!({
                "header": header(&m.header), "scene_id": m.scene_id.as_str(),
                "recording_id": m.recording_id.as_str(), "objects": objects,
            })
        }
        kind::REFERENCE_CUE => {
            let m = decode_box::<ReferenceCue>(bytes).unwrap();
            let words: Vec<Value> = m.words[..m.word_count as usize]
                .iter()
                .map(|w| {
                    json!({"start_byte": w.start_byte, "end_byte": w.end_byte,
                           "start_s": f(w.start_s), "end_s": f(w.end_s)})
                })
                .collect();
            json!({
                "header": header(&m.header), "reference_id": m.reference_id.as_str(),
                "recording_id": m.recording_id.as_str(), "hold_frame": m.hold_frame,
                "phrase_start_s": m.phrase_start_s, "phrase_end_s": m.phrase_end_s,
                "utterance": m.utterance.as_str(), "phrase": m.phrase.as_str(), "words": words,
            })
        }
        kind::GROUND_TRUTH => {
            let m = decode_box::<GroundTruth>(bytes).unwrap();
            json!({
                "header": header(&m.header), "reference_id": m.reference_id.as_str(),
                "recording_id": m.recording_id.as_str(),
                "target_object_id": m.target_object_id.as_str(),
            })
        }
        kind::POSE_SCORES => {
            let m = decode_box::<PoseScores>(bytes).unwrap();
            let (n, c) = (m.object_count as usize, m.config_count as usize);
            json!({
                "header": header(&m.header), "reference_id": m.reference_id.as_str(),
                "bundle_id": m.bundle_id.as_str(), "object_count": n,
                "configs": texts(&m.configs[..c]),
                "features": m.features[..n].iter().map(|r| fs(r)).collect::<Vec<_>>(),
                "scores": m.scores[..c].iter().map(|r| fs(&r[..n])).collect::<Vec<_>>(),
            })
        }
        kind::TEXT_SCORES => {
            let m = decode_box::<TextScores>(bytes).unwrap();
            let (n, c) = (m.object_count as usize, m.config_count as usize);
            json!({
                "header": header(&m.header), "reference_id": m.reference_id.as_str(),
                "bundle_id": m.bundle_id.as_str(), "object_count": n,
                "configs": texts(&m.configs[..c]),
                "scores": m.scores[..c].iter().map(|r| fs(&r[..n])).collect::<Vec<_>>(),
            })
        }
        kind::DECISION => {
            let m = decode_box::<Decision>(bytes).unwrap();
            let n = m.ranked_count as usize;
            json!({
                "header": header(&m.header), "reference_id": m.reference_id.as_str(),
                "recording_id": m.recording_id.as_str(), "bundle_id": m.bundle_id.as_str(),
                "config": m.config.as_str(), "mode": m.mode().unwrap().as_u32(),
                "confidence": f(m.confidence), "reason": m.reason,
                "ranked_indices": &m.ranked_indices[..n], "ranked_ids": texts(&m.ranked_ids[..n]),
                "ranked_scores": fs(&m.ranked_scores[..n]),
            })
        }
        kind::END_OF_RECORDING => {
            let m = decode_box::<EndOfRecording>(bytes).unwrap();
            json!({
                "header": header(&m.header), "recording_id": m.recording_id.as_str(),
                "frame_count": m.frame_count, "next_sequence": m.next_sequence,
            })
        }
        kind::STAGE_HEALTH => {
            let m = decode_box::<StageHealth>(bytes).unwrap();
            json!({
                "header": header(&m.header), "stage": m.stage.as_str(), "state": m.state,
                "pid": m.pid, "uptime_ns": m.uptime_ns, "status": m.status.as_str(),
            })
        }
        kind::STAGE_METRICS => {
            let m = decode_box::<StageMetrics>(bytes).unwrap();
            json!({
                "header": header(&m.header), "stage": m.stage.as_str(),
                "messages_in": m.messages_in, "messages_out": m.messages_out,
                "decode_errors": m.decode_errors, "dropped": m.dropped,
                "latency_p50_us": f(m.latency_p50_us), "latency_p99_us": f(m.latency_p99_us),
                "busy_fraction": f(m.busy_fraction),
            })
        }
        kind::CONTROL => {
            let m = decode_box::<Control>(bytes).unwrap();
            json!({
                "header": header(&m.header), "request_id": m.request_id, "command": m.command,
                "stage": m.stage.as_str(), "args": m.args.as_str(),
            })
        }
        kind::CONTROL_REPLY => {
            let m = decode_box::<ControlReply>(bytes).unwrap();
            json!({
                "header": header(&m.header), "request_id": m.request_id, "status": m.status,
                "text": m.text.as_str(),
            })
        }
        k => panic!("kind {k}"),
    }
}

/// A `DecodeError` as the Python errors render themselves (`WireError.details()`).
fn error_json(e: &DecodeError) -> Value {
    match e {
        DecodeError::Truncated {
            type_name,
            got,
            want,
        } => json!({"variant": "Truncated", "type_name": type_name, "got": got, "want": want}),
        DecodeError::TrailingBytes {
            type_name,
            extra,
            want,
        } => {
            json!({"variant": "TrailingBytes", "type_name": type_name, "extra": extra, "want": want})
        }
        DecodeError::Misaligned { addr, align } => {
            json!({"variant": "Misaligned", "addr": addr, "align": align})
        }
        DecodeError::Magic(v) => json!({"variant": "Magic", "value": v}),
        DecodeError::Version { got, want } => {
            json!({"variant": "Version", "got": got, "want": want})
        }
        DecodeError::Kind {
            type_name,
            got,
            want,
        } => json!({"variant": "Kind", "type_name": type_name, "got": got, "want": want}),
        DecodeError::Length { field, len, cap } => {
            json!({"variant": "Length", "field": field, "len": len, "cap": cap})
        }
        DecodeError::Utf8 { field, .. } => json!({"variant": "Utf8", "field": field}),
        DecodeError::NonZeroPadding { field } => {
            json!({"variant": "NonZeroPadding", "field": field})
        }
        DecodeError::NonFinite { field, index } => {
            json!({"variant": "NonFinite", "field": field, "index": index})
        }
        DecodeError::Range { field, value } => {
            json!({"variant": "Range", "field": field, "value": value})
        }
        DecodeError::Empty { field } => json!({"variant": "Empty", "field": field}),
    }
}

/// The Rust decoder's answer for `bytes` read as the type named `ty`: "ok", or the error.
fn verdict(ty: &str, bytes: &[u8]) -> Value {
    macro_rules! try_type {
        ($t:ident) => {
            if ty == stringify!($t) {
                return match decode_box::<$t>(bytes) {
                    Ok(_) => json!("ok"),
                    Err(e) => error_json(&e),
                };
            }
        };
    }
    for_each_message!(try_type);
    panic!("no type {ty}")
}

/// Every example this side writes: (name, type, bytes).
fn rust_examples() -> Vec<(String, &'static str, Vec<u8>)> {
    let mut out: Vec<(String, &'static str, Vec<u8>)> = Vec::new();
    macro_rules! add {
        ($name:expr, $t:ident, $m:expr) => {
            out.push(($name.to_string(), stringify!($t), encode(&$m).to_vec()))
        };
    }
    add!("pose_frame", PoseFrame, ex::pose_frame(1));
    add!("scene_graph", SceneGraph, ex::scene_graph(1, 5));
    add!("scene_graph_full", SceneGraph, ex::scene_graph(2, 64));
    add!("scene_graph_empty", SceneGraph, ex::scene_graph(3, 0));
    add!("reference_cue", ReferenceCue, ex::reference_cue(1));
    let mut c = ex::reference_cue(2);
    c.recording_id = IdText::new("rec-ünïcödé").unwrap();
    c.utterance = UtteranceText::new("ça, là-bas: the lamp").unwrap();
    c.phrase = PhraseText::new("là-bas").unwrap();
    c.hold_frame = -1;
    c.word_count = 2;
    c.words = zeroed::<ReferenceCue>().words;
    c.words[0] = WordTiming {
        start_byte: 0,
        end_byte: 3,
        start_s: 0.5,
        end_s: 0.75,
    };
    c.words[1] = WordTiming {
        start_byte: 5,
        end_byte: 12,
        start_s: 1.0,
        end_s: 1.25,
    };
    add!("reference_cue_unicode", ReferenceCue, c);
    let mut c = ex::reference_cue(3);
    c.phrase = Text::empty();
    add!("reference_cue_no_phrase", ReferenceCue, c);
    add!("ground_truth", GroundTruth, ex::ground_truth(1));
    add!("pose_scores", PoseScores, ex::pose_scores(1));
    add!("text_scores", TextScores, ex::text_scores(1));
    add!("decision", Decision, ex::decision(1));
    let mut d = ex::decision(2);
    d.mode = Mode::None.as_u32();
    d.reason = reason::NO_SCENE;
    d.ranked_count = 0;
    d.confidence = 0.0;
    d.ranked_indices = [0; MAX_OBJECTS];
    d.ranked_ids = [Text::empty(); MAX_OBJECTS];
    d.ranked_scores = [0.0; MAX_OBJECTS];
    add!("decision_none", Decision, d);
    add!("end_of_recording", EndOfRecording, ex::end_of_recording(1));
    add!("stage_health", StageHealth, ex::stage_health(1));
    add!("stage_metrics", StageMetrics, ex::stage_metrics(1));
    add!("control", Control, ex::control(1));
    add!("control_reply", ControlReply, ex::control_reply(1));
    out
}

fn type_of(kind: u16) -> &'static str {
    match kind {
        kind::POSE_FRAME => "PoseFrame",
        kind::SCENE_GRAPH => "SceneGraph",
        kind::REFERENCE_CUE => "ReferenceCue",
        kind::GROUND_TRUTH => "GroundTruth",
        kind::POSE_SCORES => "PoseScores",
        kind::TEXT_SCORES => "TextScores",
        kind::DECISION => "Decision",
        kind::END_OF_RECORDING => "EndOfRecording",
        kind::STAGE_HEALTH => "StageHealth",
        kind::STAGE_METRICS => "StageMetrics",
        kind::CONTROL => "Control",
        kind::CONTROL_REPLY => "ControlReply",
        _ => "?",
    }
}

fn layout_of(ty: &str) -> &'static [FieldLayout] {
    macro_rules! l {
        ($t:ident) => {
            if ty == stringify!($t) {
                return $t::LAYOUT;
            }
        };
    }
    for_each_message!(l);
    &[]
}

/// A small seeded generator (xorshift64*), so the random cases are the same every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Corrupt (and some valid) inputs: (name, type to decode as, bytes).
fn cases() -> Vec<(String, &'static str, Vec<u8>)> {
    let mut out = Vec::new();
    let patch = |b: &[u8], at: usize, with: &[u8]| {
        let mut b = b.to_vec();
        b[at..at + with.len()].copy_from_slice(with);
        b
    };
    let frame = encode(&ex::pose_frame(1)).to_vec();
    let cue = encode(&ex::reference_cue(1)).to_vec();
    let decision = encode(&ex::decision(1)).to_vec();
    let scene = encode(&ex::scene_graph(1, 3)).to_vec();
    let named: Vec<(&str, &'static str, Vec<u8>)> = vec![
        ("truncated", "PoseFrame", frame[..775].to_vec()),
        ("empty", "PoseFrame", Vec::new()),
        ("trailing", "PoseFrame", [&frame[..], &[0]].concat()),
        ("bad_magic", "PoseFrame", patch(&frame, 0, b"XREF")),
        (
            "schema_2",
            "PoseFrame",
            patch(&frame, 4, &2u16.to_le_bytes()),
        ),
        (
            "schema_4",
            "ReferenceCue",
            patch(&cue, 4, &4u16.to_le_bytes()),
        ),
        (
            "wrong_kind",
            "PoseFrame",
            patch(&frame, 6, &7u16.to_le_bytes()),
        ),
        ("scene_as_frame", "PoseFrame", scene[..776].to_vec()),
        (
            "header_reserved",
            "Decision",
            patch(&decision, 28, &1u32.to_le_bytes()),
        ),
        (
            "nan_joint",
            "PoseFrame",
            patch(&frame, 112 + 13 * 4, &f32::NAN.to_le_bytes()),
        ),
        (
            "inf_confidence",
            "PoseFrame",
            patch(&frame, 772, &f32::INFINITY.to_le_bytes()),
        ),
        (
            "bad_length",
            "PoseFrame",
            patch(&frame, 48, &61u32.to_le_bytes()),
        ),
        (
            "joint_count",
            "PoseFrame",
            patch(&frame, 40, &56u32.to_le_bytes()),
        ),
        ("not_utf8", "ReferenceCue", patch(&cue, 196, &[0xff])),
        (
            "phrase_not_utf8",
            "ReferenceCue",
            patch(&cue, 2244, &[0xc3, 0x28]),
        ),
        (
            "phrase_padding",
            "ReferenceCue",
            patch(&cue, 2244 + 250, b"x"),
        ),
        ("padding", "PoseFrame", patch(&frame, 52 + 40, b"x")),
        (
            "mode_4",
            "Decision",
            patch(&decision, 264, &4u32.to_le_bytes()),
        ),
        (
            "reason_for_fused",
            "Decision",
            patch(&decision, 276, &1u32.to_le_bytes()),
        ),
        (
            "hold_frame_-2",
            "ReferenceCue",
            patch(&cue, 160, &(-2i64).to_le_bytes()),
        ),
        (
            "phrase_end_nan",
            "ReferenceCue",
            patch(&cue, 176, &f64::NAN.to_le_bytes()),
        ),
        (
            "confidence_1.5",
            "Decision",
            patch(&decision, 272, &1.5f32.to_le_bytes()),
        ),
        (
            "duplicate_index",
            "Decision",
            patch(&decision, 284, &2u32.to_le_bytes()),
        ),
        (
            "health_state_4",
            "StageHealth",
            patch(encode(&ex::stage_health(1)), 64, &4u32.to_le_bytes()),
        ),
        (
            "control_command_9",
            "Control",
            patch(encode(&ex::control(1)), 40, &9u32.to_le_bytes()),
        ),
        (
            "reply_status_2",
            "ControlReply",
            patch(encode(&ex::control_reply(1)), 40, &2u32.to_le_bytes()),
        ),
        (
            "duplicate_object",
            "SceneGraph",
            patch(&scene, 168 + 120 + 4, b"obj0"),
        ),
        ("valid_frame", "PoseFrame", frame.clone()),
    ];
    for (n, t, b) in named {
        out.push((n.to_string(), t, b));
    }
    // Every field of every example, at several places, several ways.
    let edits: [(&str, &[u8]); 8] = [
        ("ff", &[0xff]),
        ("01", &[0x01]),
        ("80", &[0x80]),
        ("c3", &[0xc3]),
        ("nan", &[0x00, 0x00, 0xc0, 0x7f]),
        ("minus1", &[0x00, 0x00, 0x80, 0xbf]),
        ("big", &[0xff, 0xff, 0xff, 0x7f]),
        ("len", &[0x41, 0x00, 0x00, 0x00]),
    ];
    let mut rng = Rng(0x5EED_0FC0_FFEE);
    // A word edit lands on the same place from several starting points: each case once.
    let mut seen = std::collections::HashSet::new();
    for (name, ty, bytes) in rust_examples() {
        for fl in layout_of(ty) {
            let (a, z) = (fl.offset, fl.offset + fl.size);
            let mut places = vec![a, a + 1, a + 4, a + fl.size / 2, z.saturating_sub(4), z - 1];
            places.retain(|&p| p >= a && p < z);
            places.sort_unstable();
            places.dedup();
            for at in places {
                for (en, with) in edits {
                    // Floats and lengths are 4-byte words: put those on a word.
                    let at = if with.len() == 4 { at & !3 } else { at };
                    if at + with.len() > bytes.len() {
                        continue;
                    }
                    let case = format!("{name}.{}@{at}:{en}", fl.name);
                    if seen.insert(case.clone()) {
                        out.push((case, ty, patch(&bytes, at, with)));
                    }
                }
            }
        }
        // Two fields broken at once, every pair: the order of the checks shows (the first
        // failing check is the one reported, on both sides).
        let layout = layout_of(ty);
        let breaking = |fl: &FieldLayout| -> Vec<u8> {
            if fl.size == 8 {
                vec![0xff; 8] // u64 max, i64 -1, f64 NaN
            } else {
                vec![0xff, 0xff, 0xff, 0x7f] // u32 2^31-1 (a count, a length), f32 NaN
            }
        };
        for (i, a) in layout.iter().enumerate().skip(1) {
            for b in &layout[i + 1..] {
                let mut m = patch(&bytes, a.offset, &breaking(a));
                m = patch(&m, b.offset, &breaking(b));
                out.push((format!("{name}.{}+{}", a.name, b.name), ty, m));
            }
        }
        // Seeded random edits of one to four bytes.
        for k in 0..24 {
            let mut b = bytes.clone();
            for _ in 0..=rng.below(4) {
                let at = rng.below(b.len());
                b[at] = rng.next() as u8;
            }
            out.push((format!("{name}.random{k}"), ty, b));
        }
    }
    out
}

fn write_set(dir: &Path, set: &[(String, &str, Vec<u8>)], with_fields: bool) {
    std::fs::create_dir_all(dir).unwrap();
    let mut blob = Vec::new();
    let mut index = Vec::new();
    for (name, ty, bytes) in set {
        let mut e = json!({"name": name, "type": ty, "at": blob.len(), "len": bytes.len()});
        if with_fields {
            e["fields"] = fields(bytes);
        }
        blob.extend_from_slice(bytes);
        index.push(e);
    }
    std::fs::write(dir.join("blob.bin"), blob).unwrap();
    std::fs::write(
        dir.join("index.json"),
        serde_json::to_string(&index).unwrap(),
    )
    .unwrap();
}

#[test]
#[ignore = "needs python3 with venv and pip, and PyPI (the poserefer package's venv); the README's test command runs it"]
fn python_and_rust_read_and_write_the_same_bytes() {
    let py = require(
        "python3 with venv and pip, and PyPI (iceoryx2 0.10, eclipse-zenoh 1.10, and the package from ./python)",
        python_with_poserefer(),
    );
    let dir = tempfile::tempdir().unwrap();
    let examples = rust_examples();
    let corrupt = cases();
    write_set(&dir.path().join("rust"), &examples, true);
    write_set(&dir.path().join("corrupt"), &corrupt, false);

    let mut cmd = Command::new(&py);
    cmd.arg(repo().join("messages/tests/peers/golden.py"))
        .arg(dir.path());
    let out = run(cmd, Duration::from_secs(300));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "golden.py failed: {stderr}");
    let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "golden.py said {}: {e}; stderr {stderr}",
            String::from_utf8_lossy(&out.stdout)
        )
    });

    // The package's layouts, topics and attach slots are pipeline.toml's (the Rust ones).
    assert_eq!(
        report["spec"],
        json!([]),
        "the package and pipeline.toml differ"
    );

    // Rust -> Python: same fields, same bytes back.
    let rust = report["rust"].as_object().unwrap();
    assert_eq!(rust.len(), examples.len(), "{report}");
    for (name, _, _) in &examples {
        assert_eq!(rust[name], "ok", "{name}: {}", rust[name]);
    }

    // Python -> Rust: its examples decode here to the fields it meant, and encode back.
    let py_dir = dir.path().join("python");
    let index: Vec<Value> =
        serde_json::from_slice(&std::fs::read(py_dir.join("index.json")).unwrap()).unwrap();
    let blob = std::fs::read(py_dir.join("blob.bin")).unwrap();
    let mut kinds = std::collections::BTreeSet::new();
    for e in &index {
        let (at, len) = (
            e["at"].as_u64().unwrap() as usize,
            e["len"].as_u64().unwrap() as usize,
        );
        let bytes = &blob[at..at + len];
        let ty = e["type"].as_str().unwrap();
        assert_eq!(verdict(ty, bytes), json!("ok"), "{}", e["name"]);
        assert_eq!(type_of(peek_kind(bytes).unwrap()), ty);
        assert_eq!(
            fields(bytes),
            e["fields"],
            "{}: the fields differ",
            e["name"]
        );
        kinds.insert(ty.to_owned());
        // Encoding what was decoded gives Python's bytes.
        macro_rules! same_bytes {
            ($t:ident) => {
                if ty == stringify!($t) {
                    assert_eq!(encode(&*decode_box::<$t>(bytes).unwrap()), bytes);
                }
            };
        }
        for_each_message!(same_bytes);
    }
    assert_eq!(kinds.len(), 12, "Python wrote every kind: {kinds:?}");

    // Corrupt input: the same verdict, variant and values.
    let verdicts = report["corrupt"].as_object().unwrap();
    assert_eq!(verdicts.len(), corrupt.len());
    let mut variants = std::collections::BTreeMap::<String, usize>::new();
    let mut differ = Vec::new();
    for (name, ty, bytes) in &corrupt {
        let want = verdict(ty, bytes);
        let v = want["variant"].as_str().unwrap_or("ok").to_owned();
        *variants.entry(v).or_default() += 1;
        if verdicts[name] != want {
            differ.push(format!("{name}: rust {want}, python {}", verdicts[name]));
        }
    }
    assert!(
        differ.is_empty(),
        "{} of {} cases differ:\n{}",
        differ.len(),
        corrupt.len(),
        differ.join("\n")
    );
    eprintln!("{} corrupt cases agree: {variants:?}", corrupt.len());
    for v in [
        "Truncated",
        "TrailingBytes",
        "Magic",
        "Version",
        "Kind",
        "Length",
        "Utf8",
        "NonZeroPadding",
        "NonFinite",
        "Range",
        "Empty",
        "ok",
    ] {
        assert!(variants.contains_key(v), "no case gave {v}: {variants:?}");
    }
}
