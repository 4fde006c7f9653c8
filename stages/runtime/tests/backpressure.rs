#![allow(clippy::unwrap_used)]
//! A reliable topic over iceoryx2 holds a fast publisher back instead of dropping: a reader
//! that is much slower than the writer still gets every message, in order.

use std::time::Duration;

use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::example as ex;
use poserefer_runtime::{Bus, Namespace, Publish, topics};

#[test]
fn a_slow_reader_gets_every_frame_in_order() {
    let ns = Namespace::unique("bp");
    let reader = IoxBus::new(&ns, "affordance", IoxOptions::default()).unwrap();
    let writer = IoxBus::new(&ns, "pose-replay", IoxOptions::default()).unwrap();
    let mut inbox = Inbox::new();
    let mut q = inbox
        .add(
            "pose-frames",
            reader.subscriber(topics::POSE_FRAMES).unwrap(),
            8,
        )
        .unwrap();
    let mut p = writer.publisher(topics::POSE_FRAMES).unwrap();
    // No pause here: the publisher waits for the reader to attach (before that, a full
    // queue would drop).
    const N: u64 = 2000;
    let w = std::thread::spawn(move || {
        for i in 0..N {
            let mut f = ex::pose_frame(1);
            f.frame_index = i;
            p.publish(&f).unwrap();
        }
    });
    let mut next = 0u64;
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while next < N && std::time::Instant::now() < deadline {
        match q.pop() {
            Some(f) => {
                assert_eq!(f.frame_index, next, "a frame was dropped or reordered");
                next += 1;
                if next.is_multiple_of(100) {
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
            None => inbox.wait(Duration::from_millis(50)),
        }
    }
    assert_eq!(next, N, "frames missing after 60 s");
    w.join().unwrap();
}

#[test]
fn an_invalid_message_is_counted_and_skipped_and_the_next_one_comes() {
    let ns = Namespace::unique("bad");
    let reader = IoxBus::new(&ns, "affordance", IoxOptions::default()).unwrap();
    let writer = IoxBus::new(&ns, "pose-replay", IoxOptions::default()).unwrap();
    let mut inbox = Inbox::new();
    let mut q = inbox
        .add(
            "pose-frames",
            reader.subscriber(topics::POSE_FRAMES).unwrap(),
            8,
        )
        .unwrap();
    let mut p = writer.publisher(topics::POSE_FRAMES).unwrap();
    // A writer that puts a NaN into a joint (a foreign or broken publisher).
    p.publish_with(|f| {
        *f = ex::pose_frame(1);
        f.joints[3][1] = f32::NAN;
    })
    .unwrap();
    let mut good = ex::pose_frame(2);
    good.frame_index = 7;
    p.publish(&good).unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let got = loop {
        if let Some(f) = q.pop() {
            break f;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the valid frame never came"
        );
        inbox.wait(Duration::from_millis(50));
    };
    assert_eq!(got.frame_index, 7);
    assert_eq!(q.decode_errors(), 1);
}
