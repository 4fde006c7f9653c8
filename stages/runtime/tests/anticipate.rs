#![allow(clippy::unwrap_used)]
//! A subscriber that anticipates its input's cadence (`IoxOptions::anticipate`) still gets
//! every message, in order, when the cadence breaks: a burst, a pause, a new period.

use std::time::{Duration, Instant};

use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::example as ex;
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, topics};

#[test]
fn an_anticipating_reader_gets_every_frame_through_bursts_pauses_and_a_new_period() {
    let ns = Namespace::unique("ahead");
    let opts = IoxOptions {
        anticipate: Some(Duration::from_micros(500)),
        ..IoxOptions::default()
    };
    let reader = IoxBus::new(&ns, "affordance", opts).unwrap();
    let writer = IoxBus::new(&ns, "pose-replay", IoxOptions::default()).unwrap();
    let mut sub = reader.subscriber(topics::POSE_FRAMES).unwrap();
    let mut p = writer.publisher(topics::POSE_FRAMES).unwrap();
    // (messages, gap before each): steady at 2 ms, a burst, a pause, steady at 5 ms, a burst.
    let plan: [(u64, Duration); 5] = [
        (40, Duration::from_millis(2)),
        (20, Duration::ZERO),
        (1, Duration::from_millis(40)),
        (20, Duration::from_millis(5)),
        (20, Duration::ZERO),
    ];
    let total: u64 = plan.iter().map(|(n, _)| n).sum();
    let w = std::thread::spawn(move || {
        let mut i = 0u64;
        for (n, gap) in plan {
            for _ in 0..n {
                std::thread::sleep(gap);
                let mut f = ex::pose_frame(1);
                f.frame_index = i;
                p.publish(&f).unwrap();
                i += 1;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut next = 0u64;
    while next < total && Instant::now() < deadline {
        if let Some(i) = sub
            .recv_with(Duration::from_secs(1), |f| f.frame_index)
            .unwrap()
        {
            assert_eq!(i, next, "frames out of order or lost");
            next += 1;
        }
    }
    w.join().unwrap();
    assert_eq!(next, total, "the reader got {next} of {total} frames");
}
