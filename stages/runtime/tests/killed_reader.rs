#![allow(clippy::unwrap_used)]
//! A reliable topic's reader is killed (`kill -9`) while its writer runs at full speed: the
//! writer goes on, and a reader that replaces it gets every frame from the first it sees,
//! in order (none dropped while it attaches).
//!
//! The readers are this test binary run again as a child (`ROLE=reader`), so that they can
//! be killed as a stage is.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::example as ex;
use poserefer_runtime::{Bus, Namespace, Publish, topics};
use poserefer_test_support::{Reaped, eventually};

const ROLE: &str = "POSEREFER_TEST_ROLE";
const NS: &str = "POSEREFER_TEST_NS";
const REPORT: &str = "POSEREFER_TEST_REPORT";

/// The child: reads pose frames slowly, and keeps `received first last gaps` in its report
/// file (a gap: a frame that is not the one after the last).
fn reader(ns: &str, report: &Path) -> ! {
    let ns = Namespace::new(ns).unwrap();
    let bus = IoxBus::new(&ns, "affordance", IoxOptions::default()).unwrap();
    let mut inbox = Inbox::new();
    let mut q = inbox
        .add(
            "pose-frames",
            bus.subscriber(topics::POSE_FRAMES).unwrap(),
            8,
        )
        .unwrap();
    std::fs::write(report, "0 0 0 0\n").unwrap();
    let (mut received, mut first, mut last, mut gaps) = (0u64, 0u64, 0u64, 0u64);
    loop {
        match q.pop() {
            Some(f) => {
                if received == 0 {
                    first = f.frame_index;
                } else if f.frame_index != last + 1 {
                    gaps += 1;
                }
                last = f.frame_index;
                received += 1;
                if received.is_multiple_of(50) {
                    let tmp = report.with_extension("tmp");
                    std::fs::write(&tmp, format!("{received} {first} {last} {gaps}\n")).unwrap();
                    std::fs::rename(&tmp, report).unwrap();
                    // Slower than the writer: its queue stays full and holds it back.
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
            None => inbox.wait(Duration::from_millis(20)),
        }
    }
}

fn report(path: &Path) -> [u64; 4] {
    let s = std::fs::read_to_string(path).unwrap_or_default();
    let v: Vec<u64> = s
        .split_whitespace()
        .filter_map(|x| x.parse().ok())
        .collect();
    v.try_into().unwrap_or([0; 4])
}

fn spawn_reader(ns: &Namespace, report: &Path) -> Reaped {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([
        "a_killed_reader_neither_stalls_its_writer_nor_costs_its_successor_a_frame",
        "--exact",
        "--nocapture",
    ])
    .env(ROLE, "reader")
    .env(NS, ns.as_str())
    .env(REPORT, report);
    Reaped(cmd.spawn().unwrap())
}

#[test]
fn a_killed_reader_neither_stalls_its_writer_nor_costs_its_successor_a_frame() {
    if std::env::var(ROLE).as_deref() == Ok("reader") {
        let ns = std::env::var(NS).unwrap();
        let report = PathBuf::from(std::env::var(REPORT).unwrap());
        reader(&ns, &report);
    }
    let dir = tempfile::tempdir().unwrap();
    let ns = Namespace::unique("kr");
    let (first_report, second_report) = (dir.path().join("a"), dir.path().join("b"));

    let mut first = spawn_reader(&ns, &first_report);
    assert!(
        eventually(Duration::from_secs(20), || first_report.exists()),
        "the first reader never subscribed"
    );

    // The writer: frames at full speed until told to stop.
    let writer = IoxBus::new(&ns, "pose-replay", IoxOptions::default()).unwrap();
    let mut p = writer.publisher(topics::POSE_FRAMES).unwrap();
    let sent = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    let w = {
        let (sent, stop) = (sent.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut i = 0u64;
            while !stop.load(Ordering::Relaxed) {
                let mut f = ex::pose_frame(1);
                f.frame_index = i;
                p.publish(&f).unwrap();
                i += 1;
                sent.store(i, Ordering::Relaxed);
            }
        })
    };

    // The first reader holds the writer back; kill it once it is past the history's size.
    assert!(
        eventually(Duration::from_secs(30), || report(&first_report)[0] >= 1500),
        "the first reader got {:?} (received first last gaps)",
        report(&first_report)
    );
    let [_, first_from, _, first_gaps] = report(&first_report);
    assert_eq!(
        (first_from, first_gaps),
        (0, 0),
        "the first reader missed frames"
    );
    first.kill_and_reap();

    // With its only reader dead, the writer goes on (it must not wait on the dead queue).
    let at_kill = sent.load(Ordering::Relaxed);
    let went_on = eventually(Duration::from_secs(5), || {
        sent.load(Ordering::Relaxed) >= at_kill + 20_000
    });
    assert!(
        went_on,
        "the writer stalled after its reader was killed: {} frames in 5 s",
        sent.load(Ordering::Relaxed) - at_kill
    );

    // A reader that replaces it, while the writer runs: every frame from its first one on.
    let _second = spawn_reader(&ns, &second_report);
    let start = Instant::now();
    assert!(
        eventually(Duration::from_secs(30), || report(&second_report)[0]
            >= 3000),
        "the second reader got {:?} in {:?}",
        report(&second_report),
        start.elapsed()
    );
    stop.store(true, Ordering::Relaxed);
    let [received, from, last, gaps] = report(&second_report);
    assert_eq!(
        gaps, 0,
        "the second reader lost frames: {received} received, {from}..={last}"
    );
    assert_eq!(last - from + 1, received);
    drop(_second);
    w.join().unwrap();
}
