#![allow(clippy::unwrap_used)]
//! A latched topic's publishers share one latch event service (the topic's), so one
//! publisher going away must not stop the others' latches: a subscriber that comes after it
//! still gets the history of a publisher that stays. And a latch thread, which looks at its
//! own stop flag ten times a second, must cost next to nothing while idle.

mod common;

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

/// A latch thread looks at its stop flag every 100 ms, so it wakes ten times a second while
/// nobody asks for history; those wake-ups must cost next to nothing (a stage has one latch
/// thread per latched publisher, and a spinning one would eat a core).
#[test]
fn an_idle_latch_thread_sleeps() {
    let ns = Namespace::unique("latch-idle");
    let bus = IoxBus::new(&ns, "pose-replay", IoxOptions::default()).unwrap();
    let mut scene = bus.publisher(topics::SCENE).unwrap();
    scene.publish(&ex::scene_graph(1, 4)).unwrap();
    // Other tests of this file run at the same time, with latch threads of their own: measure
    // each thread on its own, and judge the busiest.
    let before: Vec<_> = common::threads_named("iox-latch")
        .into_iter()
        .filter_map(|t| common::time_on_cpu(&t).map(|c| (t, c)))
        .collect();
    assert!(!before.is_empty(), "no thread named iox-latch");
    let window = Duration::from_secs(2);
    std::thread::sleep(window);
    let (busiest, runs) = before
        .iter()
        .filter_map(|(t, (c0, r0))| {
            common::time_on_cpu(t).map(|(c1, r1)| (c1.saturating_sub(*c0), r1 - r0))
        })
        .max()
        .expect("the scene publisher's latch thread is still there");
    let per_second = busiest.as_secs_f64() / window.as_secs_f64();
    eprintln!(
        "idle latch thread: {:.1} µs of CPU a second, scheduled {:.1} times a second ({} threads measured)",
        per_second * 1e6,
        runs as f64 / window.as_secs_f64(),
        before.len()
    );
    // Ten wake-ups a second cost microseconds each; a thread that spun would use ~1 s/s.
    assert!(
        per_second < 0.005,
        "an idle latch thread used {busiest:?} of CPU in {window:?}"
    );
    drop(scene);
}
