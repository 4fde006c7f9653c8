#![allow(clippy::unwrap_used)]
//! A latch thread looks at its own stop flag every 100 ms, so it wakes ten times a second
//! while nobody asks for history; those wake-ups must cost next to nothing (a stage has one
//! latch thread per publisher of a topic with history, and a spinning one would eat a core).
//!
//! Alone in its test binary, so that every thread named `iox-latch` in this process is the
//! one this test made.

mod common;

use std::time::Duration;

use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::example as ex;
use poserefer_runtime::{Bus, Namespace, Publish, topics};

#[test]
fn an_idle_latch_thread_sleeps() {
    let ns = Namespace::unique("latch-idle");
    let bus = IoxBus::new(&ns, "pose-replay", IoxOptions::default()).unwrap();
    let mut scene = bus.publisher(topics::SCENE).unwrap();
    scene.publish(&ex::scene_graph(1, 4)).unwrap();
    // A new thread takes its name only once it runs.
    let mut latch = Vec::new();
    assert!(
        common::eventually(Duration::from_secs(10), || {
            latch = common::threads_named("iox-latch");
            !latch.is_empty()
        }),
        "no thread named iox-latch"
    );
    let thread = &latch[0];
    let (cpu0, runs0) = common::time_on_cpu(thread).unwrap();
    let window = Duration::from_secs(2);
    std::thread::sleep(window);
    let (cpu1, runs1) = common::time_on_cpu(thread).expect("the latch thread is still there");
    let (busy, runs) = (cpu1.saturating_sub(cpu0), runs1 - runs0);
    let per_second = busy.as_secs_f64() / window.as_secs_f64();
    eprintln!(
        "idle latch thread: {:.1} µs of CPU a second, scheduled {:.1} times a second",
        per_second * 1e6,
        runs as f64 / window.as_secs_f64(),
    );
    // Ten wake-ups a second cost microseconds each; a thread that spun would use ~1 s/s.
    assert!(
        per_second < 0.005,
        "an idle latch thread used {busy:?} of CPU in {window:?}"
    );
    drop(scene);
}
