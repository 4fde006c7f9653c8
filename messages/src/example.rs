//! Deterministic, valid example messages: for the golden tests, the transport tests, the fuzz
//! seeds and the Python interoperability test. Each is a function of `seed` only.

use crate::*;

fn id<const N: usize>(s: &str) -> Text<N> {
    let mut t = Text::empty();
    t.set_truncated(s);
    t
}

/// A 55-joint frame of recording `rec-<seed>`.
pub fn pose_frame(seed: u64) -> PoseFrame {
    let mut m = zeroed::<PoseFrame>();
    m.header = Header::new::<PoseFrame>(seed, seed * 33_333_333, 1);
    m.frame_index = seed;
    m.joint_count = MAX_JOINTS as u32;
    m.frame_rate_mhz = 30_000;
    m.recording_id = id(&format!("rec-{seed}"));
    for (j, p) in m.joints.iter_mut().enumerate() {
        let j = j as f32;
        *p = [0.01 * j, 1.0 + 0.02 * j, -0.5 + 0.001 * seed as f32];
    }
    m.confidence = 1.0;
    m
}

/// A scene of `n` objects (at most 64).
pub fn scene_graph(seed: u64, n: usize) -> SceneGraph {
    let mut m = zeroed::<SceneGraph>();
    m.header = Header::new::<SceneGraph>(seed, 0, 1);
    m.scene_id = id(&format!("room-{seed}"));
    m.recording_id = id(&format!("rec-{seed}"));
    let n = n.min(MAX_OBJECTS);
    m.object_count = n as u32;
    for (i, o) in m.objects[..n].iter_mut().enumerate() {
        o.id = id(&format!("obj{i}"));
        o.category = id(["cup", "coffee table", "vase", "lamp"][i % 4]);
        let x = i as f32;
        o.centre = [x, 0.5, -x];
        o.size = [0.2, 0.3, 0.4];
    }
    m
}

/// A cue with an utterance, word timings and a hold frame.
pub fn reference_cue(seed: u64) -> ReferenceCue {
    let mut m = zeroed::<ReferenceCue>();
    m.header = Header::new::<ReferenceCue>(seed, 2_000_000_000 + seed, 2);
    m.reference_id = id(&format!("ref-{seed}"));
    m.recording_id = id(&format!("rec-{seed}"));
    m.hold_frame = 60;
    m.phrase_start_s = 1.5;
    m.phrase_end_s = 2.25;
    let text = "put the cup on that one";
    m.utterance = id(text);
    m.phrase = id("that one");
    let mut at = 0u32;
    let mut t = 1.0f32;
    for (i, w) in text.split(' ').enumerate() {
        let end = at + w.len() as u32;
        m.words[i] = WordTiming {
            start_byte: at,
            end_byte: end,
            start_s: t,
            end_s: t + 0.2,
        };
        at = end + 1;
        t += 0.25;
        m.word_count = i as u32 + 1;
    }
    m
}

/// The target of `reference_cue(seed)`.
pub fn ground_truth(seed: u64) -> GroundTruth {
    let mut m = zeroed::<GroundTruth>();
    m.header = Header::new::<GroundTruth>(seed, 2_000_000_000 + seed, 2);
    m.reference_id = id(&format!("ref-{seed}"));
    m.recording_id = id(&format!("rec-{seed}"));
    m.target_object_id = id("obj2");
    m
}

/// Pose scores for 5 objects under two configurations.
pub fn pose_scores(seed: u64) -> PoseScores {
    let mut m = zeroed::<PoseScores>();
    m.header = Header::new::<PoseScores>(seed, 2_000_000_000 + seed, 3);
    m.reference_id = id(&format!("ref-{seed}"));
    m.bundle_id = id("bundle-seed0-0123456789abcdef");
    m.object_count = 5;
    m.config_count = 2;
    m.configs[0] = id("P");
    m.configs[1] = id("PT");
    for o in 0..5 {
        for f in 0..AFFORDANCE_FEATURES {
            m.features[o][f] = (o * 10 + f) as f32 / 100.0;
        }
        m.scores[0][o] = o as f32 - 2.0;
        m.scores[1][o] = 0.5 * o as f32;
    }
    m
}

/// Text scores for 5 objects under one configuration.
pub fn text_scores(seed: u64) -> TextScores {
    let mut m = zeroed::<TextScores>();
    m.header = Header::new::<TextScores>(seed, 2_000_000_000 + seed, 4);
    m.reference_id = id(&format!("ref-{seed}"));
    m.bundle_id = id("bundle-seed0-0123456789abcdef");
    m.object_count = 5;
    m.config_count = 1;
    m.configs[0] = id("PT");
    for o in 0..5 {
        m.scores[0][o] = 1.0 - o as f32 * 0.25;
    }
    m
}

/// A fused decision over 3 ranked objects.
pub fn decision(seed: u64) -> Decision {
    let mut m = zeroed::<Decision>();
    m.header = Header::new::<Decision>(seed, 2_000_000_000 + seed, 5);
    m.reference_id = id(&format!("ref-{seed}"));
    m.recording_id = id(&format!("rec-{seed}"));
    m.bundle_id = id("bundle-seed0-0123456789abcdef");
    m.config = id("PT");
    m.mode = Mode::Fused.as_u32();
    m.ranked_count = 3;
    m.confidence = 0.75;
    m.ranked_indices[..3].copy_from_slice(&[2, 0, 1]);
    for (k, i) in [2, 0, 1].into_iter().enumerate() {
        m.ranked_ids[k] = id(&format!("obj{i}"));
        m.ranked_scores[k] = 1.5 - k as f32;
    }
    m
}

/// The end of `rec-<seed>` after 100 frames.
pub fn end_of_recording(seed: u64) -> EndOfRecording {
    let mut m = zeroed::<EndOfRecording>();
    m.header = Header::new::<EndOfRecording>(seed, 3_300_000_000, 1);
    m.recording_id = id(&format!("rec-{seed}"));
    m.frame_count = 100;
    m.next_sequence = 250;
    m
}

/// A running stage.
pub fn stage_health(seed: u64) -> StageHealth {
    let mut m = zeroed::<StageHealth>();
    m.header = Header::new::<StageHealth>(seed, 0, 3);
    m.stage = id("affordance");
    m.state = health::RUNNING;
    m.pid = 4242;
    m.uptime_ns = 1_000_000_000 * seed;
    m.status = id("ok");
    m
}

/// Some counters.
pub fn stage_metrics(seed: u64) -> StageMetrics {
    let mut m = zeroed::<StageMetrics>();
    m.header = Header::new::<StageMetrics>(seed, 0, 3);
    m.stage = id("affordance");
    m.messages_in = 10 + seed;
    m.messages_out = 9;
    m.latency_p50_us = 12.5;
    m.latency_p99_us = 40.0;
    m.busy_fraction = 0.25;
    m
}

/// `ctl start affordance --set config=PT`.
pub fn control(seed: u64) -> Control {
    let mut m = zeroed::<Control>();
    m.header = Header::new::<Control>(seed, 0, 0);
    m.request_id = 1000 + seed;
    m.command = command::START;
    m.stage = id("affordance");
    m.args = id("config=PT\nspin_us=50");
    m
}

/// The launcher's answer to `control(seed)`.
pub fn control_reply(seed: u64) -> ControlReply {
    let mut m = zeroed::<ControlReply>();
    m.header = Header::new::<ControlReply>(seed, 0, 0);
    m.request_id = 1000 + seed;
    m.status = reply::OK;
    m.text = id("started affordance (pid 4243)");
    m
}
