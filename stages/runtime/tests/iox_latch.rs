#![allow(clippy::unwrap_used)]
//! A latched topic's publishers share one latch event service (the topic's), so one
//! publisher going away must not stop the others' latches: a subscriber that comes after it
//! still gets the history of a publisher that stays.

use std::time::Duration;

use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::{Wire, example as ex};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, topics};

#[test]
fn a_publisher_that_goes_away_leaves_the_others_latches_serving() {
    let ns = Namespace::unique("latch");
    let bus = |name: &str| IoxBus::new(&ns, name, IoxOptions::default()).unwrap();
    let (stays, goes, late) = (
        bus("speech-replay"),
        bus("pose-replay"),
        bus("text-encoder"),
    );
    let mut kept = stays.publisher(topics::SCENE).unwrap();
    kept.publish(&ex::scene_graph(9, 12)).unwrap();
    // Another process's publisher of the same topic, dropped: its latch stops.
    let gone = goes.publisher(topics::SCENE).unwrap();
    drop(gone);
    // A subscriber that comes after it rings the latch, and the publisher that stayed answers.
    let mut sub = late.subscriber(topics::SCENE).unwrap();
    let got = sub
        .recv(Duration::from_secs(5))
        .unwrap()
        .expect("the scene of the publisher that stayed, from its latch");
    assert_eq!(got.object_count, 12);
    assert!(got.header().sequence == 0);
}
