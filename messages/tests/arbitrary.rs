#![allow(clippy::unwrap_used)]
//! Property tests: no decoder panics on any bytes, and valid messages survive any single-field
//! change either intact or with a typed error.

use poserefer_messages::example as ex;
use poserefer_messages::*;
use proptest::prelude::*;

fn all_decoders(bytes: &[u8]) {
    macro_rules! d {
        ($t:ident) => {
            let _ = decode::<$t>(bytes);
            let _ = decode_box::<$t>(bytes);
            let _ = view::<$t>(bytes);
        };
    }
    for_each_message!(d);
    let _ = peek_kind(bytes);
}

fn valid_bytes(which: usize) -> Vec<u8> {
    match which % 12 {
        0 => encode(&ex::pose_frame(1)).to_vec(),
        1 => encode(&ex::scene_graph(1, 7)).to_vec(),
        2 => encode(&ex::reference_cue(1)).to_vec(),
        3 => encode(&ex::ground_truth(1)).to_vec(),
        4 => encode(&ex::pose_scores(1)).to_vec(),
        5 => encode(&ex::text_scores(1)).to_vec(),
        6 => encode(&ex::decision(1)).to_vec(),
        7 => encode(&ex::end_of_recording(1)).to_vec(),
        8 => encode(&ex::stage_health(1)).to_vec(),
        9 => encode(&ex::stage_metrics(1)).to_vec(),
        10 => encode(&ex::control(1)).to_vec(),
        _ => encode(&ex::control_reply(1)).to_vec(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..6000)) {
        all_decoders(&bytes);
    }

    #[test]
    fn arbitrary_bytes_behind_a_valid_header_never_panic(
        kind in 1u16..=12,
        body in proptest::collection::vec(any::<u8>(), 0..8000),
    ) {
        let mut bytes = Vec::new();
        bytes.extend_from_slice(b"PREF");
        bytes.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
        bytes.extend_from_slice(&kind.to_le_bytes());
        bytes.extend_from_slice(&[0; 24]);
        bytes.extend_from_slice(&body);
        all_decoders(&bytes);
    }

    #[test]
    fn mutated_valid_messages_decode_or_error(
        which in 0usize..12,
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in proptest::option::of(any::<prop::sample::Index>()),
    ) {
        let mut bytes = valid_bytes(which);
        for (i, b) in edits {
            let i = i.index(bytes.len());
            bytes[i] = b;
        }
        if let Some(c) = cut {
            bytes.truncate(c.index(bytes.len()));
        }
        all_decoders(&bytes);
    }

    #[test]
    fn pose_frames_round_trip(
        seq in any::<u64>(),
        t in any::<u64>(),
        n in 1usize..=55,
        xs in proptest::collection::vec(-100.0f32..100.0, 165),
        rec in "[a-z0-9_-]{1,60}",
    ) {
        let mut m = zeroed::<PoseFrame>();
        m.header = Header::new::<PoseFrame>(seq, t, 9);
        m.joint_count = n as u32;
        m.frame_rate_mhz = 30_000;
        m.recording_id = IdText::new(&rec).unwrap();
        for j in 0..n {
            m.joints[j] = [xs[3 * j], xs[3 * j + 1], xs[3 * j + 2]];
        }
        let back = decode::<PoseFrame>(encode(&m)).unwrap();
        prop_assert_eq!(back, m);
    }
}
