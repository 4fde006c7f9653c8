#![allow(clippy::unwrap_used)]
//! What the pipeline's fault handling adds to the contract: a cue without words is refused,
//! and a decision without a ranking (mode `none`) carries its reason and nothing else.

use poserefer_messages::example as ex;
use poserefer_messages::{DecodeError, MODE_FUSED, MODE_NONE, Text, decode, encode, reason};

#[test]
fn a_cue_with_an_empty_utterance_is_refused() {
    let mut c = ex::reference_cue(3);
    c.utterance = Text::empty();
    c.word_count = 0;
    c.words = poserefer_messages::zeroed::<poserefer_messages::ReferenceCue>().words;
    assert_eq!(
        decode::<poserefer_messages::ReferenceCue>(encode(&c)).unwrap_err(),
        DecodeError::Empty { field: "utterance" }
    );
}

#[test]
fn a_decision_without_a_ranking_has_a_reason_and_nothing_ranked() {
    let mut d = ex::decision(1);
    d.mode = MODE_NONE;
    d.reason = reason::NO_PATHWAY;
    d.ranked_count = 0;
    d.confidence = 0.0;
    d.ranked_indices = [0; poserefer_messages::MAX_OBJECTS];
    d.ranked_ids = [Text::empty(); poserefer_messages::MAX_OBJECTS];
    d.ranked_scores = [0.0; poserefer_messages::MAX_OBJECTS];
    let back = decode::<poserefer_messages::Decision>(encode(&d)).unwrap();
    assert_eq!(reason::text(back.reason), "neither pathway scored it");
    assert_eq!(reason::code(reason::text(back.reason)), reason::NO_PATHWAY);

    let mut no_reason = d;
    no_reason.reason = reason::NONE;
    assert!(matches!(
        decode::<poserefer_messages::Decision>(encode(&no_reason)),
        Err(DecodeError::Range {
            field: "reason",
            ..
        })
    ));
    let mut ranked_none = ex::decision(1);
    ranked_none.mode = MODE_NONE;
    ranked_none.reason = reason::NO_SCENE;
    assert!(matches!(
        decode::<poserefer_messages::Decision>(encode(&ranked_none)),
        Err(DecodeError::Range {
            field: "ranked_count",
            ..
        })
    ));
    let mut fused_with_reason = ex::decision(1);
    assert_eq!(fused_with_reason.mode, MODE_FUSED);
    fused_with_reason.reason = reason::NO_SCENE;
    assert!(matches!(
        decode::<poserefer_messages::Decision>(encode(&fused_with_reason)),
        Err(DecodeError::Range {
            field: "reason",
            ..
        })
    ));
    let mut unknown = d;
    unknown.reason = reason::MAX + 1;
    assert!(decode::<poserefer_messages::Decision>(encode(&unknown)).is_err());
}
