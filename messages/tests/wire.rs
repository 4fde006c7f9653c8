#![allow(clippy::unwrap_used)]
//! Layout, golden bytes, round trips and rejection of bad input for every wire type.

use poserefer_messages::example as ex;
use poserefer_messages::*;

/// FNV-1a 64: enough to pin several KiB of golden bytes in one number.
fn fnv(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn contiguous(name: &str, layout: &[FieldLayout], size: usize) {
    let mut at = 0;
    for f in layout {
        assert_eq!(f.offset, at, "{name}.{}: padding before it", f.name);
        at += f.size;
    }
    assert_eq!(at, size, "{name}: padding at the end");
}

#[test]
fn no_type_has_padding_and_sizes_are_pinned() {
    contiguous("Header", Header::LAYOUT, size_of::<Header>());
    contiguous("SceneObject", SceneObject::LAYOUT, size_of::<SceneObject>());
    contiguous("WordTiming", WordTiming::LAYOUT, size_of::<WordTiming>());
    macro_rules! check {
        ($t:ident) => {
            contiguous(stringify!($t), $t::LAYOUT, size_of::<$t>());
            assert_eq!(align_of::<$t>(), 8, stringify!($t));
        };
    }
    for_each_message!(check);
    assert_eq!(size_of::<Header>(), 32);
    assert_eq!(size_of::<Text<28>>(), 32);
    assert_eq!(size_of::<UtteranceText>(), 2048);
    assert_eq!(size_of::<PhraseText>(), 256);
    let sizes = [
        (size_of::<PoseFrame>(), 776),
        (size_of::<SceneGraph>(), 7848),
        (size_of::<ReferenceCue>(), 4544),
        (size_of::<GroundTruth>(), 224),
        (size_of::<PoseScores>(), 5168),
        (size_of::<TextScores>(), 3632),
        (size_of::<Decision>(), 4888),
        (size_of::<EndOfRecording>(), 112),
        (size_of::<StageHealth>(), 208),
        (size_of::<StageMetrics>(), 112),
        (size_of::<Control>(), 1104),
        (size_of::<ControlReply>(), 2064),
    ];
    for (got, want) in sizes {
        assert_eq!(got, want);
    }
}

#[test]
fn golden_end_of_recording_bytes() {
    let m = ex::end_of_recording(7);
    let mut want = Vec::new();
    want.extend_from_slice(b"PREF"); // magic
    want.extend_from_slice(&3u16.to_le_bytes()); // schema version
    want.extend_from_slice(&8u16.to_le_bytes()); // kind
    want.extend_from_slice(&7u64.to_le_bytes()); // sequence
    want.extend_from_slice(&3_300_000_000u64.to_le_bytes()); // event time
    want.extend_from_slice(&1u32.to_le_bytes()); // source
    want.extend_from_slice(&0u32.to_le_bytes()); // reserved
    want.extend_from_slice(&5u32.to_le_bytes()); // recording_id.len
    let mut id = [0u8; 60];
    id[..5].copy_from_slice(b"rec-7");
    want.extend_from_slice(&id);
    want.extend_from_slice(&100u64.to_le_bytes()); // frame_count
    want.extend_from_slice(&250u64.to_le_bytes()); // next_sequence
    assert_eq!(encode(&m), &want[..]);
    assert_eq!(decode::<EndOfRecording>(&want).unwrap(), m);
}

#[test]
fn golden_pose_frame_fields() {
    let m = ex::pose_frame(3);
    let b = encode(&m);
    assert_eq!(&b[0..4], b"PREF");
    assert_eq!(&b[6..8], &1u16.to_le_bytes());
    assert_eq!(&b[32..40], &3u64.to_le_bytes()); // frame_index
    assert_eq!(&b[40..44], &55u32.to_le_bytes()); // joint_count
    assert_eq!(&b[44..48], &30_000u32.to_le_bytes()); // frame rate
    assert_eq!(&b[48..52], &5u32.to_le_bytes()); // recording_id.len
    assert_eq!(&b[52..57], b"rec-3");
    // joint 1, y = 1.02
    assert_eq!(
        &b[112 + 12 + 4..112 + 12 + 8],
        &(1.0f32 + 0.02).to_le_bytes()
    );
    assert_eq!(&b[772..776], &1.0f32.to_le_bytes()); // confidence
}

#[test]
fn golden_hashes_pin_every_type() {
    let got = [
        fnv(encode(&ex::pose_frame(1))),
        fnv(encode(&ex::scene_graph(1, 5))),
        fnv(encode(&ex::reference_cue(1))),
        fnv(encode(&ex::ground_truth(1))),
        fnv(encode(&ex::pose_scores(1))),
        fnv(encode(&ex::text_scores(1))),
        fnv(encode(&ex::decision(1))),
        fnv(encode(&ex::end_of_recording(1))),
        fnv(encode(&ex::stage_health(1))),
        fnv(encode(&ex::stage_metrics(1))),
        fnv(encode(&ex::control(1))),
        fnv(encode(&ex::control_reply(1))),
    ];
    let want: [u64; 12] = GOLDEN;
    assert_eq!(
        got, want,
        "the wire layout changed: bump SCHEMA_VERSION and the type names"
    );
}

const GOLDEN: [u64; 12] = [
    9974126486124607103,
    88506744143597961,
    11138098400158747078,
    13169359305513187861,
    17877917008816756754,
    11889417187482615074,
    17382506778397729598,
    8821217726651403833,
    4881394645355449493,
    8501573037928223377,
    11378709854480678028,
    9379027691001300348,
];

#[test]
fn every_example_round_trips_by_copy_and_in_place() {
    fn round_trip<M: Wire + PartialEq>(m: M) {
        m.validate().unwrap();
        let bytes = encode(&m).to_vec();
        assert_eq!(*decode_box::<M>(&bytes).unwrap(), m);
        assert_eq!(decode::<M>(&bytes).unwrap(), m);
        // The box is aligned, for the in-place view.
        let boxed = Box::new(m);
        assert_eq!(*view::<M>(encode(&*boxed)).unwrap(), m);
    }
    macro_rules! rt {
        ($m:expr) => {
            round_trip($m)
        };
    }
    rt!(ex::pose_frame(1));
    rt!(ex::scene_graph(1, 64));
    rt!(ex::scene_graph(1, 0));
    rt!(ex::reference_cue(1));
    rt!(ex::ground_truth(1));
    rt!(ex::pose_scores(1));
    rt!(ex::text_scores(1));
    rt!(ex::decision(1));
    rt!(ex::end_of_recording(1));
    rt!(ex::stage_health(1));
    rt!(ex::stage_metrics(1));
    rt!(ex::control(1));
    rt!(ex::control_reply(1));
}

#[test]
fn sizes_are_exact() {
    let m = ex::pose_frame(1);
    let mut b = encode(&m).to_vec();
    assert!(matches!(
        decode::<PoseFrame>(&b[..775]),
        Err(DecodeError::Truncated { got: 775, .. })
    ));
    b.push(0);
    assert!(matches!(
        decode::<PoseFrame>(&b),
        Err(DecodeError::TrailingBytes { extra: 1, .. })
    ));
    assert!(matches!(
        decode::<PoseFrame>(&[]),
        Err(DecodeError::Truncated { .. })
    ));
}

#[test]
fn view_refuses_misaligned_buffers() {
    let m = ex::end_of_recording(1);
    let mut buf = [0u64; 16];
    let bytes: &mut [u8] = zerocopy::IntoBytes::as_mut_bytes(&mut buf);
    bytes[1..113].copy_from_slice(encode(&m));
    assert!(matches!(
        view::<EndOfRecording>(&bytes[1..113]),
        Err(DecodeError::Misaligned { .. })
    ));
    assert!(decode::<EndOfRecording>(&bytes[1..113]).is_ok());
}

fn corrupt<M: Wire>(m: &M, offset: usize, with: &[u8]) -> Result<M, DecodeError> {
    let mut b = encode(m).to_vec();
    b[offset..offset + with.len()].copy_from_slice(with);
    decode::<M>(&b)
}

#[test]
fn bad_headers_are_rejected() {
    let m = ex::pose_frame(1);
    assert!(matches!(
        corrupt(&m, 0, b"XREF"),
        Err(DecodeError::Magic(_))
    ));
    assert!(matches!(
        corrupt(&m, 4, &2u16.to_le_bytes()),
        Err(DecodeError::Version { got: 2, want: 3 })
    ));
    assert!(matches!(
        corrupt(&m, 6, &2u16.to_le_bytes()),
        Err(DecodeError::Kind {
            got: 2,
            want: 1,
            ..
        })
    ));
    assert!(corrupt(&m, 28, &1u32.to_le_bytes()).is_err());
    // A scene graph's bytes are not a pose frame, even cut to size.
    let s = ex::scene_graph(1, 3);
    assert!(matches!(
        decode::<PoseFrame>(&encode(&s)[..776]),
        Err(DecodeError::Kind { .. })
    ));
    assert_eq!(peek_kind(encode(&s)).unwrap(), kind::SCENE_GRAPH);
}

#[test]
fn bad_bodies_are_rejected() {
    let f = ex::pose_frame(1);
    let off = |name: &str| {
        PoseFrame::LAYOUT
            .iter()
            .find(|l| l.name == name)
            .unwrap()
            .offset
    };
    assert!(matches!(
        corrupt(&f, off("joint_count"), &56u32.to_le_bytes()),
        Err(DecodeError::Length { .. })
    ));
    assert!(matches!(
        corrupt(&f, off("joints") + 8, &f32::NAN.to_le_bytes()),
        Err(DecodeError::NonFinite { .. })
    ));
    assert!(matches!(
        corrupt(&f, off("recording_id") + 4, &[0xff]),
        Err(DecodeError::Utf8 { .. })
    ));
    assert!(matches!(
        corrupt(&f, off("recording_id") + 50, b"x"),
        Err(DecodeError::NonZeroPadding { .. })
    ));
    assert!(matches!(
        corrupt(&f, off("recording_id"), &61u32.to_le_bytes()),
        Err(DecodeError::Length { .. })
    ));
    assert!(corrupt(&f, off("confidence"), &1.5f32.to_le_bytes()).is_err());
    // A joint past joint_count must be zero.
    let mut g = f;
    g.joint_count = 22;
    assert!(matches!(
        g.validate(),
        Err(DecodeError::NonZeroPadding { .. })
    ));
    for j in &mut g.joints[22..] {
        *j = [0.0; 3];
    }
    g.validate().unwrap();

    let mut d = ex::decision(1);
    d.mode = 4;
    assert_eq!(
        d.validate(),
        Err(DecodeError::Range {
            field: "mode",
            value: 4
        })
    );
    assert_eq!(d.mode(), Mode::try_from(4));
    let mut d = ex::decision(1);
    d.ranked_indices[1] = 2; // duplicate
    assert!(d.validate().is_err());
    let mut d = ex::decision(1);
    d.ranked_indices[0] = 64;
    assert!(d.validate().is_err());

    let mut c = ex::reference_cue(1);
    c.hold_frame = -2;
    assert!(c.validate().is_err());
    c.hold_frame = -1;
    c.validate().unwrap();
    assert_eq!(c.hold(), None);
    c.words[0].end_byte = 4000;
    assert!(c.validate().is_err());
    let mut c = ex::reference_cue(1);
    c.phrase_end_s = 0.0;
    assert!(c.validate().is_err());
    // The phrase is text like any other: UTF-8, zeros past its length; it may be empty.
    let at = ReferenceCue::LAYOUT
        .iter()
        .find(|l| l.name == "phrase")
        .unwrap()
        .offset;
    let c = ex::reference_cue(1);
    assert_eq!(c.phrase.as_str(), "that one");
    assert!(matches!(
        corrupt(&c, at + 4, &[0xc3]),
        Err(DecodeError::Utf8 {
            field: "phrase",
            ..
        })
    ));
    assert!(matches!(
        corrupt(&c, at + 4 + 200, b"x"),
        Err(DecodeError::NonZeroPadding { field: "phrase" })
    ));
    assert!(matches!(
        corrupt(&c, at, &253u32.to_le_bytes()),
        Err(DecodeError::Length {
            field: "phrase",
            len: 253,
            cap: 252
        })
    ));
    let mut c = ex::reference_cue(1);
    c.phrase = Text::empty();
    c.validate().unwrap();

    let mut s = ex::scene_graph(1, 3);
    s.objects[1].id = s.objects[0].id;
    assert!(s.validate().is_err());
    let mut s = ex::scene_graph(1, 3);
    s.objects[2].size[0] = -1.0;
    assert!(s.validate().is_err());

    let mut p = ex::pose_scores(1);
    p.scores[0][5] = 1.0; // past object_count
    assert!(p.validate().is_err());
    let mut p = ex::pose_scores(1);
    p.configs[1] = p.configs[0];
    assert!(p.validate().is_err());
    let mut t = ex::text_scores(1);
    t.scores[1][0] = 1.0; // past config_count
    assert!(t.validate().is_err());

    let mut s = ex::scene_graph(1, 3);
    s.recording_id = Text::empty();
    assert!(s.validate().is_err());
    let mut c = ex::control(1);
    c.command = 9;
    assert!(c.validate().is_err());
    let mut c = ex::control(1);
    c.stage = Text::empty();
    assert!(c.validate().is_err());
    c.command = command::STATUS;
    assert!(c.validate().is_ok());
    let mut r = ex::control_reply(1);
    r.status = 2;
    assert!(r.validate().is_err());
}

#[test]
fn modes_are_their_wire_values_and_names() {
    let names: Vec<(u32, &str)> = Mode::ALL.iter().map(|m| (m.as_u32(), m.name())).collect();
    assert_eq!(
        names,
        [
            (0, "fused"),
            (1, "pose_only"),
            (2, "text_only"),
            (3, "none")
        ]
    );
    for m in Mode::ALL {
        assert_eq!(Mode::try_from(m.as_u32()), Ok(m));
        assert_eq!(mode_name(m.as_u32()), m.name());
        assert_eq!(u32::from(m), m.as_u32());
        assert_eq!(m.to_string(), m.name());
    }
    assert_eq!(
        Mode::try_from(4),
        Err(DecodeError::Range {
            field: "mode",
            value: 4
        })
    );
    assert_eq!(mode_name(u32::MAX), "none");
    assert_eq!(
        (MODE_FUSED, MODE_POSE_ONLY, MODE_TEXT_ONLY, MODE_NONE),
        (0, 1, 2, 3)
    );
    assert_eq!(ex::decision(1).mode(), Ok(Mode::Fused));
    assert!(!Mode::None.is_ranked() && Mode::TextOnly.is_ranked());
}

#[test]
fn text_holds_what_fits_and_cuts_on_char_boundaries() {
    assert!(ShortText::new(&"x".repeat(28)).is_ok());
    assert_eq!(
        ShortText::new(&"x".repeat(29)),
        Err(TextTooLong { len: 29, cap: 28 })
    );
    let mut u = UtteranceText::empty();
    let long = "é".repeat(1500); // 3000 bytes
    assert!(u.set_truncated(&long));
    assert_eq!(u.len(), 2044);
    u.validate("u").unwrap();
}

/// `LAYOUT.md` is generated from the layout tables; this keeps it from drifting.
/// `POSEREFER_BLESS=1 cargo test -p poserefer-messages` rewrites the generated part.
#[test]
fn layout_md_matches_the_types() {
    let mut out = String::new();
    let mut table = |name: &str, type_name: &str, size: usize, layout: &[FieldLayout]| {
        out.push_str(&format!("\n### {name} ({size} bytes)"));
        if !type_name.is_empty() {
            out.push_str(&format!(", `{type_name}`"));
        }
        out.push_str("\n\n| offset | size | field | type |\n|---:|---:|---|---|\n");
        for f in layout {
            out.push_str(&format!(
                "| {} | {} | `{}` | `{}` |\n",
                f.offset,
                f.size,
                f.name,
                f.ty.replace(' ', "")
            ));
        }
    };
    table("Header", "", size_of::<Header>(), Header::LAYOUT);
    table(
        "SceneObject",
        "",
        size_of::<SceneObject>(),
        SceneObject::LAYOUT,
    );
    table(
        "WordTiming",
        "",
        size_of::<WordTiming>(),
        WordTiming::LAYOUT,
    );
    macro_rules! t {
        ($t:ident) => {
            table(
                &format!("{} (kind {})", stringify!($t), <$t as Wire>::KIND),
                <$t as Wire>::TYPE_NAME,
                size_of::<$t>(),
                $t::LAYOUT,
            );
        };
    }
    for_each_message!(t);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/LAYOUT.md");
    let doc = std::fs::read_to_string(path).unwrap_or_default();
    let (begin, end) = ("<!-- BEGIN GENERATED -->", "<!-- END GENERATED -->");
    let (Some(a), Some(b)) = (doc.find(begin), doc.find(end)) else {
        panic!("LAYOUT.md lacks the generated-section markers");
    };
    let current = &doc[a + begin.len()..b];
    if current != out {
        if std::env::var_os("POSEREFER_BLESS").is_some() {
            let new = format!("{}{begin}{out}{}", &doc[..a], &doc[b..]);
            std::fs::write(path, new).unwrap();
        } else {
            panic!("LAYOUT.md is out of date: rerun with POSEREFER_BLESS=1\n{out}");
        }
    }
}
