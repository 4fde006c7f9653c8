#![allow(clippy::unwrap_used)]
//! The decision rule's cases, including those the end-to-end tests reach only by luck.

use super::*;
use poserefer_runtime::stage::{id_text, short};

const BUNDLE: &str = "b1";
const REC: &str = "hsi_1_0101_209_001";
const REC2: &str = "hsi_1_0101_209_002";

/// Adds the two rows elementwise when both came; passes one through otherwise.
struct SumGate;

impl Gate for SumGate {
    fn serves(&self, config: &str) -> bool {
        config == "A" || config == "B"
    }
    fn fuse(
        &self,
        _config: &str,
        _room: &str,
        pose: Option<&[f32]>,
        text: Option<&[f32]>,
    ) -> anyhow::Result<Option<(Vec<f32>, Mode)>> {
        Ok(match (pose, text) {
            (Some(p), Some(t)) => {
                Some((p.iter().zip(t).map(|(a, b)| a + b).collect(), Mode::Fused))
            }
            (Some(p), None) => Some((p.to_vec(), Mode::PoseOnly)),
            (None, Some(t)) => Some((t.to_vec(), Mode::TextOnly)),
            (None, None) => None,
        })
    }
}

fn rules(realtime: bool) -> Rules {
    Rules {
        realtime,
        absent_after: Duration::from_millis(250),
        rejoin_grace: Duration::ZERO,
        deadline: None,
        scene_wait: None,
        config: "A".into(),
        bundle_id: BUNDLE.into(),
    }
}

fn both_alive(d: &mut Decider) {
    d.set_alive(Which::Pose, true, Instant::now());
    d.set_alive(Which::Text, true, Instant::now());
}

fn scene(rec: &str, n: usize) -> Box<msg::SceneGraph> {
    let mut g = msg::zeroed_box::<msg::SceneGraph>();
    g.scene_id = id_text("FloorPlan209");
    g.recording_id = id_text(rec);
    g.object_count = n as u32;
    for (i, o) in g.objects[..n].iter_mut().enumerate() {
        o.id = id_text(&format!("Obj_{i}"));
        o.category = short("vase");
    }
    g
}

fn cue(rec: &str, rid: &str, writer: u32, seq: u64) -> Box<msg::ReferenceCue> {
    let mut c = msg::zeroed_box::<msg::ReferenceCue>();
    c.header.source = writer;
    c.header.sequence = seq;
    c.reference_id = id_text(rid);
    c.recording_id = id_text(rec);
    c
}

fn pose(rid: &str, scores: &[f32], writer: u32, seq: u64) -> Box<msg::PoseScores> {
    let mut p = msg::zeroed_box::<msg::PoseScores>();
    p.header.source = writer;
    p.header.sequence = seq;
    p.reference_id = id_text(rid);
    p.bundle_id.set_truncated(BUNDLE);
    p.object_count = scores.len() as u32;
    p.config_count = 2;
    p.configs[0] = short("A");
    p.configs[1] = short("B");
    p.scores[0][..scores.len()].copy_from_slice(scores);
    p.scores[1][..scores.len()].copy_from_slice(scores);
    p
}

fn text(rid: &str, scores: &[f32], config: &str, writer: u32, seq: u64) -> Box<msg::TextScores> {
    let mut t = msg::zeroed_box::<msg::TextScores>();
    t.header.source = writer;
    t.header.sequence = seq;
    t.reference_id = id_text(rid);
    t.bundle_id.set_truncated(BUNDLE);
    t.object_count = scores.len() as u32;
    t.config_count = 1;
    t.configs[0] = short(config);
    t.scores[0][..scores.len()].copy_from_slice(scores);
    t
}

fn mark(rec: &str, writer: u32, next: u64) -> msg::EndOfRecording {
    let mut e = msg::zeroed::<msg::EndOfRecording>();
    e.header.source = writer;
    e.recording_id = id_text(rec);
    e.next_sequence = next;
    e
}

fn decisions(out: &[Output]) -> Vec<&Decided> {
    out.iter()
        .filter_map(|o| match o {
            Output::Decision(d) => Some(d),
            _ => None,
        })
        .collect()
}

#[test]
fn both_scores_give_a_fused_decision_ranked_best_first() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.on_scene(scene(REC, 3));
    d.on_cue(cue(REC, "r1", 7, 0), now);
    assert!(
        d.decide(now, &SumGate).unwrap().is_empty(),
        "waits for both"
    );
    d.on_pose_scores(pose("r1", &[0.1, 0.5, 0.2], 1, 0));
    assert!(
        d.decide(now, &SumGate).unwrap().is_empty(),
        "waits for text"
    );
    d.on_text_scores(text("r1", &[0.0, 0.0, 0.9], "A", 2, 0));
    let out = d.decide(now, &SumGate).unwrap();
    let ds = decisions(&out);
    assert_eq!(ds.len(), 1);
    assert_eq!(ds[0].mode, Some(Mode::Fused));
    assert_eq!(ds[0].ranked, vec![2, 1, 0]);
    assert_eq!(ds[0].config, "A");
}

#[test]
fn a_pathway_that_is_absent_then_returns() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    // The affordance is gone: the text pathway decides alone, at once.
    d.set_alive(Which::Pose, false, now);
    d.on_cue(cue(REC, "r1", 7, 0), now);
    d.on_text_scores(text("r1", &[0.3, 0.1], "A", 2, 0));
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(decisions(&out)[0].mode, Some(Mode::TextOnly));
    // It is back: the next reference waits for it and is fused.
    d.set_alive(Which::Pose, true, now);
    d.on_cue(cue(REC, "r2", 7, 1), now);
    d.on_text_scores(text("r2", &[0.3, 0.1], "A", 2, 1));
    assert!(
        d.decide(now, &SumGate).unwrap().is_empty(),
        "waits for the pose pathway"
    );
    d.on_pose_scores(pose("r2", &[0.0, 1.0], 3, 0));
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(decisions(&out)[0].mode, Some(Mode::Fused));
}

#[test]
fn nothing_to_score_with_still_gives_one_decision_with_the_reason() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    d.on_scene(scene(REC, 2));
    // Neither pathway ever announced itself.
    d.on_cue(cue(REC, "r1", 7, 0), now);
    let out = d.decide(now, &SumGate).unwrap();
    let ds = decisions(&out);
    assert_eq!(ds.len(), 1);
    assert_eq!(ds[0].mode, None);
    assert_eq!(ds[0].reason, Some(reason::NO_PATHWAY));
    assert!(ds[0].ranked.is_empty());
    assert_eq!(d.counts.undecidable, 1);
    // A scene that will not come (a later recording's did): decided, with that reason.
    both_alive(&mut d);
    d.on_cue(cue(REC2, "r2", 7, 1), now);
    d.on_scene(scene("hsi_1_0101_209_003", 2));
    d.on_pose_scores(pose("r2", &[0.0, 1.0], 3, 0));
    d.on_text_scores(text("r2", &[0.0, 1.0], "A", 2, 0));
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(decisions(&out)[0].reason, Some(reason::NO_SCENE));
    // The configuration's pathways did not score it: a text-only configuration with only pose.
    struct TextOnlyGate;
    impl Gate for TextOnlyGate {
        fn serves(&self, c: &str) -> bool {
            c == "A"
        }
        fn fuse(
            &self,
            _: &str,
            _: &str,
            _: Option<&[f32]>,
            t: Option<&[f32]>,
        ) -> anyhow::Result<Option<(Vec<f32>, Mode)>> {
            Ok(t.map(|t| (t.to_vec(), Mode::TextOnly)))
        }
    }
    d.on_scene(scene(REC, 2));
    d.set_alive(Which::Text, false, now);
    d.on_cue(cue(REC, "r3", 7, 2), now);
    d.on_pose_scores(pose("r3", &[0.0, 1.0], 3, 1));
    let out = d.decide(now, &TextOnlyGate).unwrap();
    assert_eq!(
        decisions(&out)[0].reason,
        Some(reason::NOT_SCORED_FOR_CONFIG)
    );
}

#[test]
fn scores_from_another_bundle_are_refused_and_the_pathway_counts_as_absent_at_its_mark() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), now);
    let mut foreign = pose("r1", &[1.0, 0.0], 1, 0);
    foreign.bundle_id.set_truncated("another");
    d.on_pose_scores(foreign);
    assert_eq!(d.counts.refused, 1);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    assert!(d.decide(now, &SumGate).unwrap().is_empty());
    // The affordance marks the recording done after that (refused) score: fusion stops waiting.
    d.on_scores_end(Which::Pose, &mark(REC, 1, 1));
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(decisions(&out)[0].mode, Some(Mode::TextOnly));
}

#[test]
fn an_end_mark_that_overtakes_its_scores_waits_for_them() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), now);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    // The pose pathway's mark says it sent 1 score (next 1) and came before that score.
    d.on_scores_end(Which::Pose, &mark(REC, 1, 1));
    assert!(
        d.decide(now, &SumGate).unwrap().is_empty(),
        "the mark counts a score that has not come: not done yet"
    );
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 1, 0));
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(decisions(&out)[0].mode, Some(Mode::Fused));
}

#[test]
fn a_restarted_pathway_counts_from_zero_and_its_marks_are_its_own() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    // The first affordance (writer 1) scored 5 references of another recording.
    for i in 0..5 {
        d.on_pose_scores(pose(&format!("old{i}"), &[0.0, 1.0], 1, i));
    }
    // Its successor (writer 9) starts again at 0; its mark next 1 must wait for its score 0,
    // not be taken as complete because writer 1 reached sequence 4.
    d.on_cue(cue(REC, "r1", 7, 0), now);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    d.on_scores_end(Which::Pose, &mark(REC, 9, 1));
    assert!(d.decide(now, &SumGate).unwrap().is_empty());
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 9, 0));
    assert_eq!(
        decisions(&d.decide(now, &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
}

#[test]
fn a_late_joiner_decides_only_what_its_predecessor_did_not() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.restore(["r1".to_string(), "r2".to_string()]);
    d.on_scene(scene(REC, 2));
    // History: the scores and cues of r1..r3, scores before their cues.
    for (i, r) in ["r1", "r2", "r3"].iter().enumerate() {
        d.on_pose_scores(pose(r, &[1.0, 0.0], 1, i as u64));
        d.on_text_scores(text(r, &[1.0, 0.0], "A", 2, i as u64));
    }
    for (i, r) in ["r1", "r2", "r3"].iter().enumerate() {
        d.on_cue(cue(REC, r, 7, i as u64), now);
    }
    let out = d.decide(now, &SumGate).unwrap();
    let ds = decisions(&out);
    assert_eq!(ds.len(), 1, "r1 and r2 were decided by its predecessor");
    assert_eq!(ds[0].reference_id, "r3");
    assert_eq!(ds[0].mode, Some(Mode::Fused));
    assert_eq!(
        d.counts.repeated,
        2 * 2 + 2,
        "their scores and cues counted as repeats"
    );
    // A cue that comes again is not decided twice.
    d.on_cue(cue(REC, "r3", 7, 2), now);
    assert!(decisions(&d.decide(now, &SumGate).unwrap()).is_empty());
}

#[test]
fn in_real_time_a_silent_pathway_is_absent_and_heard_again_it_is_back() {
    let t0 = Instant::now();
    let mut d = Decider::new(rules(true));
    both_alive(&mut d);
    d.heard(Which::Pose, t0);
    d.heard(Which::Text, t0);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    let t1 = t0 + Duration::from_millis(200);
    d.heard(Which::Text, t1);
    assert!(
        d.decide(t1, &SumGate).unwrap().is_empty(),
        "not silent for long enough"
    );
    assert!(d.present(Which::Pose, t1));
    let t2 = t0 + Duration::from_millis(300);
    d.heard(Which::Text, t2);
    assert!(!d.present(Which::Pose, t2), "hung: alive but silent");
    let out = d.decide(t2, &SumGate).unwrap();
    assert_eq!(decisions(&out)[0].mode, Some(Mode::TextOnly));
    // It speaks again (SIGCONT): fused from the next reference on.
    d.heard(Which::Pose, t2);
    d.on_cue(cue(REC, "r2", 7, 1), t2);
    d.on_text_scores(text("r2", &[0.0, 1.0], "A", 2, 1));
    assert!(d.decide(t2, &SumGate).unwrap().is_empty());
    d.on_pose_scores(pose("r2", &[1.0, 0.0], 1, 0));
    assert_eq!(
        decisions(&d.decide(t2, &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
}

/// Fusion's own loop held up (a starved core) is no silence of the pathways: the time it was
/// away does not count, and a pathway that stays silent while fusion listens is still absent
/// after `absent_after` (250 ms here).
#[test]
fn in_real_time_the_time_fusion_was_held_up_does_not_count_as_a_pathways_silence() {
    let t0 = Instant::now();
    let mut d = Decider::new(rules(true));
    both_alive(&mut d);
    assert_eq!(d.looking(t0), None);
    d.heard(Which::Pose, t0);
    d.heard(Which::Text, t0);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    // Turns of 50 ms: listening. Then fusion is away for 3 s.
    let t1 = t0 + Duration::from_millis(50);
    assert_eq!(d.looking(t1), None);
    let t2 = t1 + Duration::from_secs(3);
    assert_eq!(d.looking(t2), Some(Duration::from_secs(3)));
    d.heard(Which::Text, t2);
    assert!(d.present(Which::Pose, t2), "heard 50 ms of listening ago");
    assert!(d.decide(t2, &SumGate).unwrap().is_empty(), "waits for pose");
    // The affordance speaks within the next turns: fused.
    let t3 = t2 + Duration::from_millis(50);
    assert_eq!(d.looking(t3), None);
    d.heard(Which::Pose, t3);
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 1, 0));
    assert_eq!(
        decisions(&d.decide(t3, &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
    // Then it hangs while fusion listens, turn after turn: absent after 250 ms of it.
    d.on_cue(cue(REC, "r2", 7, 1), t3);
    d.on_text_scores(text("r2", &[0.0, 1.0], "A", 2, 1));
    let mut t = t3;
    for _ in 0..4 {
        t += Duration::from_millis(50);
        assert_eq!(d.looking(t), None);
        d.heard(Which::Text, t);
        assert!(d.decide(t, &SumGate).unwrap().is_empty(), "not silent yet");
    }
    t += Duration::from_millis(60);
    d.looking(t);
    d.heard(Which::Text, t);
    assert!(!d.present(Which::Pose, t));
    assert_eq!(
        decisions(&d.decide(t, &SumGate).unwrap())[0].mode,
        Some(Mode::TextOnly)
    );
}

/// In real time with a 1 s rejoin grace, both pathways heard from at `t0`, and the pose
/// pathway killed then: its heartbeats stop with it, and liveness sees it go.
fn pose_killed_in_real_time() -> (Instant, Decider) {
    let t0 = Instant::now();
    let mut r = rules(true);
    r.rejoin_grace = Duration::from_secs(1);
    let mut d = Decider::new(r);
    both_alive(&mut d);
    d.heard(Which::Pose, t0);
    d.heard(Which::Text, t0);
    d.on_scene(scene(REC, 2));
    d.set_alive(Which::Pose, false, t0);
    (t0, d)
}

/// A respawned pathway's start-up comes before its first heartbeat: until that heartbeat it
/// is judged by the rejoin grace, not by silence; after it, by silence again.
#[test]
fn in_real_time_a_respawned_pathway_is_not_silent_before_its_first_heartbeat() {
    let (t0, mut d) = pose_killed_in_real_time();
    // Respawned: its node is back at t1, its loop (and heartbeats) later.
    let t1 = t0 + Duration::from_millis(300);
    d.set_alive(Which::Pose, true, t1);
    d.on_cue(cue(REC, "r1", 7, 0), t1);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    let t2 = t1 + Duration::from_millis(600);
    d.heard(Which::Text, t2);
    assert!(d.present(Which::Pose, t2), "starting up, within the grace");
    assert!(d.decide(t2, &SumGate).unwrap().is_empty(), "waits for it");
    d.heard(Which::Pose, t2);
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 1, 0));
    assert_eq!(
        decisions(&d.decide(t2, &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
    // Heard once, it is judged by silence again: absent after 250 ms without a heartbeat.
    d.on_cue(cue(REC, "r2", 7, 1), t2);
    d.on_text_scores(text("r2", &[0.0, 1.0], "A", 2, 1));
    let t3 = t2 + Duration::from_millis(300);
    d.heard(Which::Text, t3);
    assert!(!d.present(Which::Pose, t3));
    assert_eq!(
        decisions(&d.decide(t3, &SumGate).unwrap())[0].mode,
        Some(Mode::TextOnly)
    );
}

#[test]
fn heartbeats_do_not_count_at_full_speed() {
    let t0 = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    // Never heard from, a minute later: at --speed 0 only liveness and event time count.
    let later = t0 + Duration::from_secs(60);
    assert!(d.decide(later, &SumGate).unwrap().is_empty());
}

#[test]
fn the_deadline_decides_in_real_time_only() {
    let t0 = Instant::now();
    let mut r = rules(true);
    r.deadline = Some(Duration::from_secs(1));
    r.absent_after = Duration::from_secs(3600);
    let mut d = Decider::new(r);
    both_alive(&mut d);
    d.heard(Which::Pose, t0);
    d.heard(Which::Text, t0);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    assert!(d.decide(t0, &SumGate).unwrap().is_empty());
    let out = d
        .decide(t0 + Duration::from_millis(1500), &SumGate)
        .unwrap();
    assert_eq!(decisions(&out)[0].mode, Some(Mode::TextOnly));
}

#[test]
fn the_configuration_follows_the_text_encoder() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), now);
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 1, 0));
    d.on_text_scores(text("r1", &[0.0, 1.0], "B", 2, 0));
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(decisions(&out)[0].config, "B");
    // Without text, the last one stays.
    d.set_alive(Which::Text, false, now);
    d.on_cue(cue(REC, "r2", 7, 1), now);
    d.on_pose_scores(pose("r2", &[1.0, 0.0], 1, 1));
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(decisions(&out)[0].config, "B");
    assert_eq!(decisions(&out)[0].mode, Some(Mode::PoseOnly));
}

#[test]
fn recording_and_stream_marks_follow_the_decisions() {
    let now = Instant::now();
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), now);
    // The cue mark (next 2) overtakes the second cue.
    d.on_cues_end(&mark(REC, 7, 2));
    let mut eos = mark(END_OF_STREAM, 7, 3);
    eos.frame_count = 2;
    d.on_cues_end(&eos);
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 1, 0));
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(out.len(), 1, "r1 only: the recording is not done: {out:?}");
    d.on_cue(cue(REC, "r2", 7, 1), now);
    d.on_pose_scores(pose("r2", &[1.0, 0.0], 1, 1));
    d.on_text_scores(text("r2", &[0.0, 1.0], "A", 2, 1));
    let out = d.decide(now, &SumGate).unwrap();
    assert!(
        matches!(&out[1], Output::RecordingDone { recording, decided: 2 } if recording == REC),
        "{out:?}"
    );
    assert!(
        !out.iter().any(|o| matches!(o, Output::StreamDone { .. })),
        "the stream mark (next 3) counts one more message"
    );
    let mut last = msg::zeroed_box::<msg::ReferenceCue>();
    last.header.source = 7;
    last.header.sequence = 2;
    // A repeat of r2 under sequence 2 (a resumed replay's first message): counted, not decided.
    last.reference_id = id_text("r2");
    last.recording_id = id_text(REC);
    d.on_cue(last, now);
    let out = d.decide(now, &SumGate).unwrap();
    assert_eq!(out, vec![Output::StreamDone { decided: 2 }]);
}

#[test]
fn a_killed_pathway_respawned_within_the_grace_rejoins_and_its_references_are_fused() {
    let t0 = Instant::now();
    let mut r = rules(false);
    r.rejoin_grace = Duration::from_secs(1);
    let mut d = Decider::new(r);
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    // The affordance dies; a cue comes while it is down.
    d.set_alive(Which::Pose, false, t0);
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    let t1 = t0 + Duration::from_millis(600);
    assert!(
        d.decide(t1, &SumGate).unwrap().is_empty(),
        "within the grace: waits"
    );
    // Respawned, it scores the reference from its inputs' history: fused.
    d.set_alive(Which::Pose, true, t1);
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 9, 0));
    assert_eq!(
        decisions(&d.decide(t1, &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
    // Gone for longer than the grace: decided without it.
    let t2 = t1 + Duration::from_millis(10);
    d.set_alive(Which::Pose, false, t2);
    d.on_cue(cue(REC, "r2", 7, 1), t2);
    d.on_text_scores(text("r2", &[0.0, 1.0], "A", 2, 1));
    assert!(
        d.decide(t2 + Duration::from_millis(900), &SumGate)
            .unwrap()
            .is_empty()
    );
    assert_eq!(
        decisions(
            &d.decide(t2 + Duration::from_millis(1001), &SumGate)
                .unwrap()
        )[0]
        .mode,
        Some(Mode::TextOnly)
    );
    // A pathway that never announced itself is absent at once.
    let mut d = Decider::new(rules(false));
    d.set_alive(Which::Text, true, t0);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r3", 7, 0), t0);
    d.on_text_scores(text("r3", &[0.0, 1.0], "A", 2, 0));
    assert_eq!(
        decisions(&d.decide(t0, &SumGate).unwrap())[0].mode,
        Some(Mode::TextOnly)
    );
}

#[test]
fn in_real_time_a_killed_pathway_is_judged_by_the_grace_not_by_its_silence() {
    let (t0, mut d) = pose_killed_in_real_time();
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    let t1 = t0 + Duration::from_millis(600);
    d.heard(Which::Text, t1);
    assert!(
        d.decide(t1, &SumGate).unwrap().is_empty(),
        "silent for 600 ms, but gone within the grace: waits"
    );
    // Respawned: not yet heard from, it is not taken for hung before its first heartbeat.
    d.set_alive(Which::Pose, true, t1);
    assert!(d.present(Which::Pose, t1 + Duration::from_millis(100)));
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 9, 0));
    assert_eq!(
        decisions(&d.decide(t1, &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
    // Alive but silent (hung) past `absent_after`: absent, whatever the grace.
    let t2 = t1 + Duration::from_millis(300);
    d.heard(Which::Text, t2);
    d.on_cue(cue(REC, "r2", 7, 1), t2);
    d.on_text_scores(text("r2", &[0.0, 1.0], "A", 2, 1));
    assert_eq!(
        decisions(&d.decide(t2, &SumGate).unwrap())[0].mode,
        Some(Mode::TextOnly)
    );
}

#[test]
fn memory_is_bounded_however_long_the_session() {
    let mut d = Decider::new(rules(false));
    both_alive(&mut d);
    let n = DECIDED_KEPT + 1000;
    let t0 = Instant::now();
    let mut made = 0;
    // One recording per 100 references, each done by both pathways' marks.
    for k in 0..n {
        let rec = format!("hsi_1_0101_209_{:06}", k / 100);
        if k % 100 == 0 {
            d.on_scene(scene(&rec, 2));
        }
        let rid = format!("r{k}");
        d.on_cue(cue(&rec, &rid, 7, k as u64), t0);
        d.on_text_scores(text(&rid, &[0.0, 1.0], "A", 2, k as u64));
        d.on_pose_scores(pose(&rid, &[1.0, 0.0], 3, k as u64));
        made += decisions(&d.decide(t0, &SumGate).unwrap()).len();
    }
    assert_eq!(made, n, "every reference decided once");
    assert!(
        d.decided.len() <= DECIDED_KEPT,
        "{} remembered",
        d.decided.len()
    );
    // The latest are remembered: a repeat of one is still refused.
    d.on_cue(
        cue("hsi_1_0101_209_999999", &format!("r{}", n - 1), 7, n as u64),
        t0,
    );
    assert_eq!(d.pending(), 0);
}

#[test]
fn a_pathway_whose_scores_come_before_its_liveliness_is_waited_for() {
    let t0 = Instant::now();
    let mut r = rules(false);
    r.rejoin_grace = Duration::from_secs(1);
    let mut d = Decider::new(r);
    d.set_alive(Which::Pose, true, t0);
    d.on_scene(scene(REC, 2));
    // The text pathway on another host: its first score came, its liveliness not yet.
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 3, 0));
    d.on_cue(cue(REC, "r2", 7, 1), t0);
    d.on_pose_scores(pose("r2", &[1.0, 0.0], 3, 1));
    let out = d.decide(t0, &SumGate).unwrap();
    assert_eq!(
        decisions(&out).len(),
        1,
        "r1 fused, r2 waits for its text score"
    );
    assert_eq!(decisions(&out)[0].mode, Some(Mode::Fused));
    d.on_text_scores(text("r2", &[0.0, 1.0], "A", 2, 1));
    assert_eq!(
        decisions(&d.decide(t0 + Duration::from_millis(300), &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
    // Never heard of again and never shown alive: absent once the grace is over.
    d.on_cue(cue(REC, "r3", 7, 2), t0);
    d.on_pose_scores(pose("r3", &[1.0, 0.0], 3, 2));
    assert!(decisions(&d.decide(t0 + Duration::from_millis(900), &SumGate).unwrap()).is_empty());
    assert_eq!(
        decisions(
            &d.decide(t0 + Duration::from_millis(1001), &SumGate)
                .unwrap()
        )[0]
        .mode,
        Some(Mode::PoseOnly)
    );
}

#[test]
fn a_pathway_whose_running_comes_before_its_liveliness_is_waited_for() {
    // The text-encoder on another host: its "running" health reached the replays (which then
    // started) and fusion, but its liveliness token has not reached fusion yet.
    let t0 = Instant::now();
    let mut r = rules(false);
    r.rejoin_grace = Duration::from_secs(1);
    let mut d = Decider::new(r);
    d.set_alive(Which::Pose, true, t0);
    d.heard(Which::Text, t0);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 3, 0));
    assert!(
        decisions(&d.decide(t0, &SumGate).unwrap()).is_empty(),
        "decided without a pathway that said it runs"
    );
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    assert_eq!(
        decisions(&d.decide(t0 + Duration::from_millis(10), &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
    // It never shows alive nor scores again: absent once the grace is over, never waited for
    // forever.
    d.on_cue(cue(REC, "r2", 7, 1), t0);
    d.on_pose_scores(pose("r2", &[1.0, 0.0], 3, 1));
    assert!(decisions(&d.decide(t0 + Duration::from_millis(500), &SumGate).unwrap()).is_empty());
    assert_eq!(
        decisions(
            &d.decide(t0 + Duration::from_millis(1100), &SumGate)
                .unwrap()
        )[0]
        .mode,
        Some(Mode::PoseOnly)
    );
}

#[test]
fn a_remote_pathway_whose_liveliness_trails_its_heartbeats_is_there_until_they_stop() {
    // The text-encoder on another host, under a loaded router: its heartbeats come every
    // 50 ms, its liveliness token does not reach fusion for seconds, longer than the grace.
    let t0 = Instant::now();
    let mut r = rules(false);
    r.rejoin_grace = Duration::from_secs(1);
    let mut d = Decider::new(r);
    d.set_alive(Which::Pose, true, t0);
    d.on_scene(scene(REC, 2));
    d.on_cue(cue(REC, "r1", 7, 0), t0);
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 3, 0));
    let ms = |n: u64| t0 + Duration::from_millis(n);
    for k in 0..60 {
        d.heard(Which::Text, ms(50 * k));
        assert!(
            decisions(&d.decide(ms(50 * k), &SumGate).unwrap()).is_empty(),
            "decided at {} ms without a pathway whose heartbeats come",
            50 * k
        );
        assert!(d.present(Which::Text, ms(50 * k)));
    }
    d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
    assert_eq!(
        decisions(&d.decide(ms(3000), &SumGate).unwrap())[0].mode,
        Some(Mode::Fused)
    );
    // Its heartbeats stop (killed) and liveliness never showed: absent within the grace of
    // the last one.
    d.on_cue(cue(REC, "r2", 7, 1), ms(3000));
    d.on_pose_scores(pose("r2", &[1.0, 0.0], 3, 1));
    assert!(decisions(&d.decide(ms(3900), &SumGate).unwrap()).is_empty());
    assert!(!d.present(Which::Text, ms(3960)));
    assert_eq!(
        decisions(&d.decide(ms(3951), &SumGate).unwrap())[0].mode,
        Some(Mode::PoseOnly)
    );
}

#[test]
fn liveliness_that_goes_while_heartbeats_come_does_not_make_a_pathway_absent() {
    // A glitch of the liveliness token across hosts (it went and the heartbeats still come):
    // the pathway is there; once the heartbeats stop too, it is absent within the grace.
    let t0 = Instant::now();
    let mut r = rules(false);
    r.rejoin_grace = Duration::from_secs(1);
    let mut d = Decider::new(r);
    both_alive(&mut d);
    d.on_scene(scene(REC, 2));
    let ms = |n: u64| t0 + Duration::from_millis(n);
    d.set_alive(Which::Text, false, ms(0));
    d.on_cue(cue(REC, "r1", 7, 0), ms(0));
    d.on_pose_scores(pose("r1", &[1.0, 0.0], 3, 0));
    for k in 0..40 {
        d.heard(Which::Text, ms(50 * k));
        assert!(decisions(&d.decide(ms(50 * k), &SumGate).unwrap()).is_empty());
    }
    // The last heartbeat at 1950 ms: absent from 2950 ms.
    assert!(decisions(&d.decide(ms(2900), &SumGate).unwrap()).is_empty());
    assert_eq!(
        decisions(&d.decide(ms(2951), &SumGate).unwrap())[0].mode,
        Some(Mode::PoseOnly)
    );
}

/// A foreign source's cue for a recording whose scene it never sends: the other recordings'
/// cues behind it are decided as they come, and in real time it is decided `none` (no
/// scene) once the scene wait has passed, counted; without real time it waits (a replay's
/// scene always comes).
#[test]
fn a_cue_of_a_recording_without_a_scene_holds_back_no_one_else() {
    const UNKNOWN: &str = "zz_never_described";
    let now = Instant::now();
    let mut live = rules(true);
    live.scene_wait = Some(Duration::from_secs(5));
    for (rules, realtime) in [(rules(false), false), (live, true)] {
        let mut d = Decider::new(rules);
        both_alive(&mut d);
        d.on_scene(scene(REC, 2));
        d.on_cue(cue(UNKNOWN, "u1", 7, 0), now);
        d.on_cue(cue(REC, "r1", 7, 1), now);
        d.on_pose_scores(pose("r1", &[0.0, 1.0], 3, 0));
        d.on_text_scores(text("r1", &[0.0, 1.0], "A", 2, 0));
        let later = now + Duration::from_secs(1);
        for t in [now, later] {
            both_alive(&mut d);
            let out = d.decide(t, &SumGate).unwrap();
            let ds = decisions(&out);
            if t == now {
                assert_eq!(ds.len(), 1, "the known recording's cue goes first");
                assert_eq!(ds[0].reference_id, "r1");
                assert_eq!(ds[0].mode, Some(Mode::Fused));
            } else {
                assert!(ds.is_empty(), "within the wait, the unknown one waits");
            }
        }
        let past = now + Duration::from_secs(6);
        d.set_alive(Which::Pose, true, past);
        d.set_alive(Which::Text, true, past);
        let out = d.decide(past, &SumGate).unwrap();
        let ds = decisions(&out);
        if realtime {
            assert_eq!(ds.len(), 1, "decided once the scene wait passed");
            assert_eq!(ds[0].reference_id, "u1");
            assert_eq!(ds[0].mode, None);
            assert_eq!(ds[0].reason, Some(reason::NO_SCENE));
            assert_eq!(d.counts.scene_never_came, 1);
        } else {
            assert!(ds.is_empty(), "a replay waits for the scene");
            assert_eq!(d.counts.scene_never_came, 0);
        }
    }
}
