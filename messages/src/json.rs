//! Every message as JSON, for people and tools (`poserefer topic echo`): what is in use of each
//! field (arrays up to their counts, texts as strings), named as in `LAYOUT.md`. A view only:
//! nothing reads it back.

use serde_json::{Value, json};

use crate::{
    Control, ControlReply, Decision, DecodeError, EndOfRecording, GroundTruth, Header, PoseFrame,
    PoseScores, ReferenceCue, SceneGraph, StageHealth, StageMetrics, TextScores, Wire, decode_box,
    kind,
};

/// A message that can be shown as JSON.
pub trait ToJson {
    fn to_json(&self) -> Value;
}

fn header(h: &Header) -> Value {
    json!({
        "kind": h.kind,
        "schema_version": h.schema_version,
        "sequence": h.sequence,
        "event_time_ns": h.event_time_ns,
        "source": h.source,
    })
}

/// Rows of scores, one per configuration in use, each cut to the objects in use.
fn score_rows(
    configs: &[crate::ShortText],
    scores: &[[f32; crate::MAX_OBJECTS]],
    config_count: u32,
    object_count: u32,
) -> Value {
    let (c, n) = (
        (config_count as usize).min(configs.len()),
        (object_count as usize).min(crate::MAX_OBJECTS),
    );
    configs[..c]
        .iter()
        .zip(scores)
        .map(|(name, row)| json!({"config": name.as_str(), "scores": &row[..n]}))
        .collect()
}

impl ToJson for PoseFrame {
    fn to_json(&self) -> Value {
        let n = (self.joint_count as usize).min(crate::MAX_JOINTS);
        json!({
            "header": header(&self.header),
            "frame_index": self.frame_index,
            "joint_count": self.joint_count,
            "frame_rate_mhz": self.frame_rate_mhz,
            "recording_id": self.recording_id.as_str(),
            "joints": &self.joints[..n],
            "confidence": self.confidence,
        })
    }
}

impl ToJson for SceneGraph {
    fn to_json(&self) -> Value {
        json!({
            "header": header(&self.header),
            "scene_id": self.scene_id.as_str(),
            "recording_id": self.recording_id.as_str(),
            "objects": self.objects().iter().map(|o| json!({
                "id": o.id.as_str(),
                "category": o.category.as_str(),
                "centre": o.centre,
                "size": o.size,
            })).collect::<Vec<_>>(),
        })
    }
}

impl ToJson for ReferenceCue {
    fn to_json(&self) -> Value {
        let n = (self.word_count as usize).min(crate::MAX_WORDS);
        let text = self.utterance.as_str();
        json!({
            "header": header(&self.header),
            "reference_id": self.reference_id.as_str(),
            "recording_id": self.recording_id.as_str(),
            "hold_frame": self.hold_frame,
            "phrase_start_s": self.phrase_start_s,
            "phrase_end_s": self.phrase_end_s,
            "utterance": text,
            "phrase": self.phrase.as_str(),
            "words": self.words[..n].iter().map(|w| json!({
                "word": text.get(w.start_byte as usize..w.end_byte as usize).unwrap_or(""),
                "start_byte": w.start_byte,
                "end_byte": w.end_byte,
                "start_s": w.start_s,
                "end_s": w.end_s,
            })).collect::<Vec<_>>(),
        })
    }
}

impl ToJson for GroundTruth {
    fn to_json(&self) -> Value {
        json!({
            "header": header(&self.header),
            "reference_id": self.reference_id.as_str(),
            "recording_id": self.recording_id.as_str(),
            "target_object_id": self.target_object_id.as_str(),
        })
    }
}

impl ToJson for PoseScores {
    fn to_json(&self) -> Value {
        let n = (self.object_count as usize).min(crate::MAX_OBJECTS);
        json!({
            "header": header(&self.header),
            "reference_id": self.reference_id.as_str(),
            "bundle_id": self.bundle_id.as_str(),
            "features": &self.features[..n],
            "configs": score_rows(&self.configs, &self.scores, self.config_count, self.object_count),
        })
    }
}

impl ToJson for TextScores {
    fn to_json(&self) -> Value {
        json!({
            "header": header(&self.header),
            "reference_id": self.reference_id.as_str(),
            "bundle_id": self.bundle_id.as_str(),
            "configs": score_rows(&self.configs, &self.scores, self.config_count, self.object_count),
        })
    }
}

impl ToJson for Decision {
    fn to_json(&self) -> Value {
        let n = (self.ranked_count as usize).min(crate::MAX_OBJECTS);
        json!({
            "header": header(&self.header),
            "reference_id": self.reference_id.as_str(),
            "recording_id": self.recording_id.as_str(),
            "bundle_id": self.bundle_id.as_str(),
            "config": self.config.as_str(),
            "mode": crate::mode_name(self.mode),
            "reason": self.reason,
            "confidence": self.confidence,
            "ranked": self.ranked_ids[..n].iter().map(|t| t.as_str()).collect::<Vec<_>>(),
            "ranked_indices": &self.ranked_indices[..n],
            "scores": &self.ranked_scores[..n],
        })
    }
}

impl ToJson for EndOfRecording {
    fn to_json(&self) -> Value {
        json!({
            "header": header(&self.header),
            "recording_id": self.recording_id.as_str(),
            "frame_count": self.frame_count,
            "next_sequence": self.next_sequence,
        })
    }
}

impl ToJson for StageHealth {
    fn to_json(&self) -> Value {
        json!({
            "header": header(&self.header),
            "stage": self.stage.as_str(),
            "state": self.state,
            "pid": self.pid,
            "uptime_ns": self.uptime_ns,
            "status": self.status.as_str(),
        })
    }
}

impl ToJson for StageMetrics {
    fn to_json(&self) -> Value {
        json!({
            "header": header(&self.header),
            "stage": self.stage.as_str(),
            "messages_in": self.messages_in,
            "messages_out": self.messages_out,
            "decode_errors": self.decode_errors,
            "dropped": self.dropped,
            "latency_p50_us": self.latency_p50_us,
            "latency_p99_us": self.latency_p99_us,
            "busy_fraction": self.busy_fraction,
        })
    }
}

impl ToJson for Control {
    fn to_json(&self) -> Value {
        json!({
            "header": header(&self.header),
            "request_id": self.request_id,
            "command": self.command,
            "stage": self.stage.as_str(),
            "args": self.args.as_str(),
        })
    }
}

impl ToJson for ControlReply {
    fn to_json(&self) -> Value {
        json!({
            "header": header(&self.header),
            "request_id": self.request_id,
            "status": self.status,
            "text": self.text.as_str(),
        })
    }
}

/// Decodes one message of type `M` (validated) as JSON.
pub fn decode_json<M: Wire + ToJson>(bytes: &[u8]) -> Result<Value, DecodeError> {
    Ok(decode_box::<M>(bytes)?.to_json())
}

/// Decodes a message of any kind, by its header's `kind`, as JSON. Bytes too short for a
/// header, or of a kind this build does not know, are errors as `decode` names them.
pub fn decode_any_json(bytes: &[u8]) -> Result<Value, DecodeError> {
    match crate::peek_kind(bytes)? {
        kind::POSE_FRAME => decode_json::<PoseFrame>(bytes),
        kind::SCENE_GRAPH => decode_json::<SceneGraph>(bytes),
        kind::REFERENCE_CUE => decode_json::<ReferenceCue>(bytes),
        kind::GROUND_TRUTH => decode_json::<GroundTruth>(bytes),
        kind::POSE_SCORES => decode_json::<PoseScores>(bytes),
        kind::TEXT_SCORES => decode_json::<TextScores>(bytes),
        kind::DECISION => decode_json::<Decision>(bytes),
        kind::END_OF_RECORDING => decode_json::<EndOfRecording>(bytes),
        kind::STAGE_HEALTH => decode_json::<StageHealth>(bytes),
        kind::STAGE_METRICS => decode_json::<StageMetrics>(bytes),
        kind::CONTROL => decode_json::<Control>(bytes),
        kind::CONTROL_REPLY => decode_json::<ControlReply>(bytes),
        other => Err(DecodeError::Kind {
            type_name: "a message of a known kind",
            got: other,
            want: 0,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::example as ex;

    #[test]
    fn every_kind_decodes_to_json_by_its_header() {
        fn check<M: Wire + ToJson>(m: &M) -> Value {
            let v = decode_any_json(crate::encode(m)).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(
                v["header"]["kind"].as_u64(),
                Some(u64::from(M::KIND)),
                "{v}"
            );
            assert_eq!(v, m.to_json());
            v
        }
        let f = check(&ex::pose_frame(1));
        assert_eq!(
            f["joints"].as_array().map(Vec::len),
            Some(ex::pose_frame(1).joint_count as usize),
            "joints up to the count"
        );
        let g = check(&ex::scene_graph(2, 5));
        assert_eq!(g["objects"].as_array().map(Vec::len), Some(5));
        check(&ex::reference_cue(3));
        check(&ex::ground_truth(4));
        check(&ex::pose_scores(5));
        check(&ex::text_scores(6));
        let d = check(&ex::decision(7));
        assert!(d["mode"].is_string(), "{d}");
        check(&ex::end_of_recording(8));
        check(&ex::stage_health(9));
        check(&ex::stage_metrics(10));
        check(&ex::control(11));
        check(&ex::control_reply(12));
        let mut junk = crate::encode(&ex::decision(7)).to_vec();
        junk[0] ^= 0xff;
        assert!(matches!(decode_any_json(&junk), Err(DecodeError::Magic(_))));
        assert!(decode_any_json(&[1, 2, 3]).is_err());
        let mut unknown = crate::encode(&ex::decision(7)).to_vec();
        unknown[6] = 99;
        assert!(matches!(
            decode_any_json(&unknown),
            Err(DecodeError::Kind { got: 99, .. })
        ));
    }
}
