#![allow(clippy::unwrap_used)]
//! The join's cases, including those the end-to-end tests reach only by luck.

use super::*;
use poserefer_method::affordance::features;
use poserefer_method::geometry::Vec3;
use poserefer_method::hold::hold_frame_rule;
use poserefer_runtime::stage::id_text;

const REC: &str = "hsi_1_0101_209_001";
const REC2: &str = "hsi_1_0101_209_002";
const JOINTS: usize = 55;

/// A frame whose joints move with `t` (so that a wrong frame would change the features), the
/// right arm reaching out between frames 100 and 140.
fn frame(rec: &str, t: u64, writer: u32, seq: u64) -> msg::PoseFrame {
    let mut f = msg::zeroed::<msg::PoseFrame>();
    f.header.source = writer;
    f.header.sequence = seq;
    f.recording_id = id_text(rec);
    f.frame_index = t;
    f.joint_count = JOINTS as u32;
    f.frame_rate_mhz = 30_000;
    f.confidence = 1.0;
    let x = t as f32 * 0.001;
    for (j, p) in f.joints[..JOINTS].iter_mut().enumerate() {
        *p = [
            x + j as f32 * 0.01,
            1.0 + j as f32 * 0.02,
            0.1 * (t % 7) as f32,
        ];
    }
    use poserefer_method::skeleton::joint;
    f.joints[joint::SHOULDER_R] = [-0.2, 1.4, 0.0];
    f.joints[joint::ELBOW_R] = [-0.2, 1.15, 0.0];
    f.joints[joint::WRIST_R] = [-0.2, 0.9, 0.0];
    if (100..140).contains(&t) {
        f.joints[joint::ELBOW_R] = [-0.2, 1.4, 0.3];
        f.joints[joint::WRIST_R] = [-0.2 + x, 1.4, 0.6];
    }
    f
}

fn cue(
    rec: &str,
    rid: &str,
    hold: Option<i64>,
    ps: f64,
    pe: f64,
    seq: u64,
) -> Box<msg::ReferenceCue> {
    let mut c = msg::zeroed_box::<msg::ReferenceCue>();
    c.header.source = 5;
    c.header.sequence = seq;
    c.reference_id = id_text(rid);
    c.recording_id = id_text(rec);
    c.hold_frame = hold.unwrap_or(-1);
    c.phrase_start_s = ps;
    c.phrase_end_s = pe;
    c
}

fn mark(rec: &str, writer: u32, next: u64, count: u64) -> msg::EndOfRecording {
    let mut e = msg::zeroed::<msg::EndOfRecording>();
    e.header.source = writer;
    e.recording_id = id_text(rec);
    e.next_sequence = next;
    e.frame_count = count;
    e
}

/// The whole recording as the offline evaluator reads it.
fn offline(frames: u64) -> Motion {
    let mut data = Vec::new();
    for t in 0..frames {
        data.extend(frame(REC, t, 1, t).joints[..JOINTS].iter().flatten());
    }
    Motion {
        fps: 30.0,
        joints: JOINTS,
        frames: frames as usize,
        first: 0,
        data: data.into(),
    }
}

fn features_of(m: &Motion, q: &msg::ReferenceCue) -> (usize, Vec<[f32; 6]>) {
    let hold = q.hold().map_or_else(
        || hold_frame_rule(m, q.phrase_start_s, q.phrase_end_s),
        |h| h as usize,
    );
    let targets = [Vec3::new(0.0, 1.4, 2.0), Vec3::new(1.0, 0.5, 1.0)];
    (
        hold,
        features(
            m,
            JointLayout::SmplX55,
            hold,
            q.phrase_start_s,
            q.phrase_end_s,
            &targets,
        ),
    )
}

fn steps(j: &mut Join) -> Vec<Step> {
    std::iter::from_fn(|| j.next(|_| true)).collect()
}

#[test]
fn a_cue_is_scored_once_its_last_needed_frame_came_and_equals_offline() {
    let mut j = Join::new(false, 16);
    // Hold 120, phrase 3.5-4.0 s: frames up to max(130, 135) = 135 are needed.
    let q = cue(REC, "r1", Some(120), 3.5, 4.0, 0);
    for t in 0..135 {
        assert_eq!(j.offer_frame(&frame(REC, t, 1, t)), Offer::Taken);
    }
    assert_eq!(j.offer_cue(&q), Offer::Taken);
    assert!(steps(&mut j).is_empty(), "frame 135 has not come");
    j.offer_frame(&frame(REC, 135, 1, 135));
    let s = steps(&mut j);
    let [Step::Score(got)] = &s[..] else {
        panic!("{s:?}")
    };
    let (m, _) = j.motion().unwrap();
    assert_eq!(features_of(m, got), features_of(&offline(300), &q));
}

#[test]
fn the_hold_frame_rule_online_waits_for_its_window_and_picks_the_offline_hold() {
    let mut j = Join::new(false, 16);
    // No hold: the rule reads 3.5-0.5 .. 4.0+0.5 s = frames 90..=135, the arm window to 145.
    let q = cue(REC, "r1", None, 3.5, 4.0, 0);
    assert_eq!(j.offer_cue(&q), Offer::Later, "no frame yet");
    for t in 0..145 {
        j.offer_frame(&frame(REC, t, 1, t));
        if t == 0 {
            assert_eq!(j.offer_cue(&q), Offer::Taken);
        }
    }
    assert!(steps(&mut j).is_empty(), "frame 145 is needed");
    j.offer_frame(&frame(REC, 145, 1, 145));
    let s = steps(&mut j);
    let [Step::Score(got)] = &s[..] else {
        panic!("{s:?}")
    };
    let (m, _) = j.motion().unwrap();
    let (hold, f) = features_of(m, got);
    let (want_hold, want) = features_of(&offline(300), &q);
    assert!(
        (100..140).contains(&hold),
        "the rule found the reach: {hold}"
    );
    assert_eq!((hold, f), (want_hold, want));
}

#[test]
fn a_late_joiner_scores_the_cues_whose_frames_it_has_and_skips_the_others() {
    let mut j = Join::new(false, 16);
    // Joined at frame 60 (history): a cue needing frames from 45 cannot be scored exactly, one
    // needing frames from 90 can.
    for t in 60..200 {
        j.offer_frame(&frame(REC, t, 1, t));
    }
    let early = cue(REC, "early", Some(60), 2.0, 2.2, 0);
    let later = cue(REC, "later", Some(120), 3.5, 4.0, 1);
    assert_eq!(j.offer_cue(&early), Offer::Taken);
    assert_eq!(j.offer_cue(&later), Offer::Taken);
    let s = steps(&mut j);
    assert!(
        matches!(&s[0], Step::Skip(q, why) if q.reference_id.as_str() == "early" && why.contains("never came")),
        "{s:?}"
    );
    let Step::Score(got) = &s[1] else {
        panic!("{s:?}")
    };
    let (m, _) = j.motion().unwrap();
    assert_eq!(features_of(m, got), features_of(&offline(300), &later));
    assert_eq!(j.counts.missing_frames, 60);
}

#[test]
fn a_gap_in_the_frames_costs_only_the_cues_whose_windows_it_touches() {
    let mut j = Join::new(false, 16);
    for t in (0..300).filter(|t| !(80..85).contains(t)) {
        j.offer_frame(&frame(REC, t, 1, t));
    }
    let across = cue(REC, "across", Some(82), 2.6, 2.8, 0);
    let after = cue(REC, "after", Some(200), 6.8, 7.0, 1);
    j.offer_cue(&across);
    j.offer_cue(&after);
    let s = steps(&mut j);
    assert!(matches!(&s[0], Step::Skip(..)), "{s:?}");
    let Step::Score(got) = &s[1] else {
        panic!("{s:?}")
    };
    let (m, _) = j.motion().unwrap();
    assert_eq!(features_of(m, got), features_of(&offline(300), &after));
    assert_eq!(j.counts.missing_frames, 5);
}

#[test]
fn an_end_mark_that_overtakes_its_frames_waits_for_them() {
    let mut j = Join::new(false, 16);
    j.offer_frame(&frame(REC, 0, 1, 0));
    // The mark says 3 frames (sequences 0..=2) and comes before frames 1 and 2.
    assert_eq!(j.offer_pose_end(&mark(REC, 1, 3, 3)), Offer::Taken);
    assert_eq!(j.offer_cue_end(&mark(REC, 5, 0, 0)), Offer::Taken);
    assert!(steps(&mut j).is_empty(), "frames 1 and 2 are on their way");
    j.offer_frame(&frame(REC, 1, 1, 1));
    assert!(steps(&mut j).is_empty());
    j.offer_frame(&frame(REC, 2, 1, 2));
    let s = steps(&mut j);
    assert!(
        matches!(&s[..], [Step::RecordingDone { recording, scored: 0 }] if recording == REC),
        "{s:?}"
    );
}

#[test]
fn a_resumed_replay_counts_from_zero_and_its_repeats_are_counted_not_used() {
    let mut j = Join::new(false, 16);
    for t in 0..10 {
        j.offer_frame(&frame(REC, t, 1, t));
    }
    // The replay was killed after frame 9 and its successor (writer 2) resends frame 9 first.
    assert_eq!(j.offer_frame(&frame(REC, 9, 2, 0)), Offer::Dropped);
    for (k, t) in (10..20).enumerate() {
        j.offer_frame(&frame(REC, t, 2, 1 + k as u64));
    }
    assert_eq!(j.counts.repeated, 1);
    // Its mark (next 11 of writer 2) is complete: writer 1's sequences do not count for it.
    j.offer_pose_end(&mark(REC, 2, 11, 20));
    j.offer_cue_end(&mark(REC, 5, 0, 0));
    let s = steps(&mut j);
    assert!(matches!(&s[..], [Step::RecordingDone { .. }]), "{s:?}");
}

#[test]
fn a_later_recording_closes_this_one_and_waits_in_the_queue() {
    let mut j = Join::new(false, 16);
    for t in 0..100 {
        j.offer_frame(&frame(REC, t, 1, t));
    }
    let q = cue(REC, "r1", Some(50), 1.5, 2.0, 0);
    j.offer_cue(&q);
    // The next recording's frame and cue: left in their queues, and they say this one is over.
    assert_eq!(j.offer_frame(&frame(REC2, 0, 1, 100)), Offer::Later);
    assert_eq!(
        j.offer_cue(&cue(REC2, "r2", Some(5), 0.1, 0.2, 1)),
        Offer::Later
    );
    let s = steps(&mut j);
    assert!(matches!(&s[0], Step::Score(_)), "{s:?}");
    assert!(
        matches!(&s[1], Step::RecordingDone { scored: 1, .. }),
        "{s:?}"
    );
    assert_eq!(j.recording(), None);
    assert_eq!(j.offer_frame(&frame(REC2, 0, 1, 100)), Offer::Taken);
    assert_eq!(j.recording(), Some(REC2));
    // A frame of the recording that passed is stale.
    assert_eq!(j.offer_frame(&frame(REC, 100, 1, 101)), Offer::Dropped);
    assert_eq!(j.counts.stale, 1);
}

/// Seen in first-command runs on a loaded machine (`dropped` 1-6, every reference decided):
/// a recording closed by the next one's frame and cue, whose own end marks came after them on
/// their topics. Such a mark is redundant: counted apart, not as something dropped, and the
/// recording is not reopened.
#[test]
fn end_marks_after_the_next_recordings_data_are_late_not_dropped() {
    let mut j = Join::new(false, 16);
    for t in 0..100 {
        j.offer_frame(&frame(REC, t, 1, t));
    }
    j.offer_cue(&cue(REC, "r1", Some(50), 1.5, 2.0, 0));
    assert_eq!(j.offer_frame(&frame(REC2, 0, 1, 100)), Offer::Later);
    assert_eq!(
        j.offer_cue(&cue(REC2, "r2", Some(5), 0.1, 0.2, 1)),
        Offer::Later
    );
    let s = steps(&mut j);
    assert!(
        matches!(
            &s[..],
            [Step::Score(_), Step::RecordingDone { scored: 1, .. }]
        ),
        "{s:?}"
    );
    assert_eq!(j.offer_frame(&frame(REC2, 0, 1, 100)), Offer::Taken);
    // The first recording's own marks, late.
    assert_eq!(j.offer_pose_end(&mark(REC, 1, 100, 100)), Offer::Dropped);
    assert_eq!(j.offer_cue_end(&mark(REC, 5, 1, 1)), Offer::Dropped);
    assert_eq!(j.counts.late_marks, 2);
    assert_eq!(j.counts.dropped(), 0);
    assert_eq!(j.recording(), Some(REC2));
    let s = steps(&mut j);
    assert!(
        !s.iter()
            .any(|x| matches!(x, Step::RecordingDone { recording, .. } if recording == REC)),
        "{s:?}"
    );
}

#[test]
fn cues_wait_for_the_scene_and_beyond_max_pending_stay_in_the_queue() {
    let mut j = Join::new(false, 2);
    for t in 0..100 {
        j.offer_frame(&frame(REC, t, 1, t));
    }
    for (i, r) in ["a", "b"].iter().enumerate() {
        j.offer_cue(&cue(REC, r, Some(10), 0.1, 0.2, i as u64));
    }
    assert_eq!(
        j.offer_cue(&cue(REC, "c", Some(10), 0.1, 0.2, 2)),
        Offer::Later,
        "no room"
    );
    assert!(j.next(|_| false).is_none(), "no scene yet");
    assert!(matches!(j.next(|_| true), Some(Step::Score(_))));
    // A cue that came again is not scored twice.
    assert_eq!(
        j.offer_cue(&cue(REC, "b", Some(10), 0.1, 0.2, 1)),
        Offer::Dropped
    );
}

#[test]
fn the_stream_ends_after_the_last_recording() {
    let mut j = Join::new(false, 4);
    j.offer_frame(&frame(REC, 0, 1, 0));
    assert_eq!(j.offer_pose_end(&mark(REC, 1, 1, 1)), Offer::Taken);
    assert_eq!(j.offer_cue_end(&mark(END_OF_STREAM, 5, 0, 0)), Offer::Later);
    let s = steps(&mut j);
    assert!(matches!(&s[..], [Step::RecordingDone { .. }]), "{s:?}");
    assert_eq!(j.offer_cue_end(&mark(END_OF_STREAM, 5, 0, 0)), Offer::Taken);
    assert!(matches!(j.next(|_| true), Some(Step::StreamDone)));
}

fn live(window_s: f64) -> Window {
    Window {
        live: true,
        window_s,
        max_cue_lead_s: 30.0,
    }
}

#[test]
fn a_live_session_keeps_a_bounded_window_and_scores_a_cue_in_it_as_offline() {
    let mut j = Join::new(false, 16).with_window(live(10.0));
    // An hour at 30 fps, its frames stamped on the source's clock.
    let hour = 30 * 3600;
    let q = cue(
        REC,
        "late",
        Some(hour - 60),
        (hour - 70) as f64 / 30.0,
        (hour - 50) as f64 / 30.0,
        0,
    );
    let mut most = 0;
    for t in 0..hour as u64 {
        let mut f = frame(REC, t, 1, t);
        f.header.event_time_ns = 1_700_000_000_000_000_000 + t * 33_333_333;
        assert_eq!(j.offer_frame(&f), Offer::Taken, "frame {t}");
        most = most.max(j.motion().unwrap().0.data.len());
        if t == hour as u64 - 30 {
            assert_eq!(j.offer_cue(&q), Offer::Taken);
        }
    }
    // At most the window and the second's worth that is dropped at once.
    assert!(most <= (11 * 30 + 1) * JOINTS * 3, "{most} floats kept");
    let s = steps(&mut j);
    let [Step::Score(got)] = &s[..] else {
        panic!("{s:?}")
    };
    let (m, _) = j.motion().unwrap();
    assert!(m.first > 0);
    assert_eq!(features_of(m, got), features_of(&offline(hour as u64), &q));
}

#[test]
fn a_live_cue_whose_frames_left_the_window_is_skipped_and_says_so() {
    let mut j = Join::new(false, 16).with_window(live(5.0));
    for t in 0..900 {
        j.offer_frame(&frame(REC, t, 1, t));
    }
    // Its frames (around 2 s) are 25 s behind the newest.
    assert_eq!(
        j.offer_cue(&cue(REC, "old", Some(60), 1.9, 2.1, 0)),
        Offer::Taken
    );
    let s = steps(&mut j);
    assert!(
        matches!(&s[..], [Step::Skip(_, why)] if why.contains("window")),
        "{s:?}"
    );
    // A late frame from before the window is dropped, and counted.
    assert_eq!(j.offer_frame(&frame(REC, 10, 1, 900)), Offer::Dropped);
    assert_eq!(j.counts.behind_window, 1);
}

#[test]
fn live_frames_whose_time_runs_backwards_and_cues_far_ahead_are_counted_and_skipped() {
    let mut j = Join::new(false, 16).with_window(live(60.0));
    let stamped = |t: u64, ns: u64| {
        let mut f = frame(REC, t, 1, t);
        f.header.event_time_ns = ns;
        f
    };
    assert_eq!(j.offer_frame(&stamped(0, 5_000)), Offer::Taken);
    assert_eq!(j.offer_frame(&stamped(1, 6_000)), Offer::Taken);
    // The clock stepped back.
    assert_eq!(j.offer_frame(&stamped(2, 4_000)), Offer::Dropped);
    assert_eq!(j.counts.backwards, 1);
    assert_eq!(j.offer_frame(&stamped(3, 7_000)), Offer::Taken);
    // A cue an hour ahead of the frames: not waited for.
    assert_eq!(
        j.offer_cue(&cue(REC, "ahead", Some(108_000), 3600.0, 3601.0, 0)),
        Offer::Dropped
    );
    assert_eq!(j.counts.future_cues, 1);
    assert_eq!(j.counts.dropped(), 2);
    // One within the lead is kept.
    assert_eq!(
        j.offer_cue(&cue(REC, "soon", Some(60), 1.9, 2.1, 1)),
        Offer::Taken
    );
}

#[test]
fn a_replay_is_held_back_by_its_cues_and_scores_exactly_with_a_small_window() {
    let w = Window {
        live: false,
        window_s: 2.0,
        max_cue_lead_s: 30.0,
    };
    let mut j = Join::new(false, 16).with_window(w);
    // No cue yet: frames up to 2 s (60) are taken, the next waits in the transport.
    let mut t = 0;
    while j.offer_frame(&frame(REC, t, 1, t)) == Offer::Taken {
        t += 1;
    }
    assert_eq!(t, 61);
    // A cue at 8 s moves the cue stream on: frames to 10 s are taken.
    let q = cue(REC, "r1", Some(240), 7.8, 8.0, 0);
    assert_eq!(j.offer_cue(&q), Offer::Taken);
    while j.offer_frame(&frame(REC, t, 1, t)) == Offer::Taken {
        t += 1;
    }
    assert_eq!(t, 301);
    let s = steps(&mut j);
    let [Step::Score(got)] = &s[..] else {
        panic!("{s:?}")
    };
    let (m, _) = j.motion().unwrap();
    assert_eq!(features_of(m, got), features_of(&offline(400), &q));
    // Nothing was lost: a replay's frames are held back, never dropped.
    assert_eq!(j.counts.dropped(), 0);
}

/// Live: a cue naming a recording after the one being streamed (a source's cue for a
/// recording it never streams) is held aside, and the session's own cues behind it are
/// scored as they come; once that recording is the one joined, its cues are offered again.
/// Beyond `max_pending` such cues, the oldest is dropped and counted.
#[test]
fn live_cues_of_another_recording_hold_back_no_cue_of_the_session() {
    let mut j = Join::new(false, 2).with_window(live(60.0));
    for t in 0..10 {
        assert_eq!(j.offer_frame(&frame(REC, t, 1, t)), Offer::Taken);
    }
    // Two cues of a recording not streamed, then one of the session: all taken.
    assert_eq!(
        j.offer_cue(&cue(REC2, "other1", Some(3), 0.0, 0.2, 0)),
        Offer::Taken
    );
    assert_eq!(
        j.offer_cue(&cue(REC2, "other2", Some(3), 0.0, 0.2, 1)),
        Offer::Taken
    );
    assert_eq!(
        j.offer_cue(&cue(REC, "mine", Some(3), 0.0, 0.2, 2)),
        Offer::Taken
    );
    for t in 10..40 {
        assert_eq!(j.offer_frame(&frame(REC, t, 1, t)), Offer::Taken);
    }
    let s = steps(&mut j);
    let [Step::Score(got)] = &s[..] else {
        panic!("{s:?}")
    };
    assert_eq!(got.reference_id.as_str(), "mine");
    // A third one of the other recording: the oldest held is dropped, counted.
    assert_eq!(
        j.offer_cue(&cue(REC2, "other3", Some(3), 0.0, 0.2, 3)),
        Offer::Taken
    );
    assert_eq!(j.counts.parked_overflow, 1);
    assert!(!j.offer_parked(), "not the recording joined yet");
    // The session ends; the other recording streams: its held cues are scored.
    assert_eq!(j.offer_pose_end(&mark(REC, 1, 40, 40)), Offer::Taken);
    assert_eq!(j.offer_cue_end(&mark(REC, 5, 3, 0)), Offer::Taken);
    let s = steps(&mut j);
    assert!(matches!(&s[..], [Step::RecordingDone { .. }]), "{s:?}");
    for t in 0..40 {
        assert_eq!(j.offer_frame(&frame(REC2, t, 2, t)), Offer::Taken);
    }
    assert!(j.offer_parked());
    let s = steps(&mut j);
    let ids: Vec<&str> = s
        .iter()
        .filter_map(|s| match s {
            Step::Score(q) => Some(q.reference_id.as_str()),
            _ => None,
        })
        .collect();
    assert_eq!(ids, ["other2", "other3"]);
}

/// A frame whose joint count differs from its recording's first is skipped and counted.
#[test]
fn a_frame_with_another_joint_count_is_counted_and_skipped() {
    let mut j = Join::new(false, 16).with_window(live(60.0));
    assert_eq!(j.offer_frame(&frame(REC, 0, 1, 0)), Offer::Taken);
    let mut f = frame(REC, 1, 1, 1);
    f.joint_count = 17;
    assert_eq!(j.offer_frame(&f), Offer::Dropped);
    assert_eq!(j.counts.wrong_joints, 1);
    assert!(j.counts.dropped() >= 1);
    // The frame of that index, right this time, is taken.
    assert_eq!(j.offer_frame(&frame(REC, 1, 1, 2)), Offer::Taken);
}
