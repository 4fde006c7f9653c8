//! What an erased port costs per message against a typed one (issue 30: a stage's ports are
//! made in `erased`, so that a stage crate does not compile iceoryx2's code again).
//!
//! One process, one thread: a PoseFrame published over iceoryx2 and taken by a subscriber,
//! one message at a time, through the typed ports (`Publish`, `Subscribe`) and through the
//! erased ones (`AnyPublisher`, `AnySubscriber`: a vtable call and a downcast each way), in
//! alternating rounds so that both see the same machine. Prints each round's nanoseconds per
//! message and the ratio of the medians.
//!
//! `cargo run --release -p poserefer-runtime --example erased_ports -- [MESSAGES] [ROUNDS]`

use std::any::TypeId;
use std::time::{Duration, Instant};

use poserefer_messages as msg;
use poserefer_runtime::erased;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, Topic};

const WAIT: Duration = Duration::from_secs(5);
/// A reliable topic without history, as the frames' own is on one host; the erased ports name
/// it untyped, as `Endpoints` does.
const FRAMES: Topic<msg::PoseFrame> = Topic::new("erased-bench-frames");
const FRAMES_UNTYPED: Topic<()> = Topic::new("erased-bench-frames");

fn typed(a: &IoxBus, b: &IoxBus, n: u64) -> anyhow::Result<f64> {
    let mut p = a.publisher(FRAMES)?;
    let mut s = b.subscriber(FRAMES)?;
    let sent = msg::example::pose_frame(7);
    let mut check = 0u64;
    let t = Instant::now();
    for i in 0..n {
        p.publish_with(|m| {
            *m = sent;
            m.frame_index = i;
        })?;
        let got = s.recv_with(WAIT, |m| m.frame_index)?;
        check += got.ok_or_else(|| anyhow::anyhow!("typed: message {i} did not come"))?;
    }
    let ns = t.elapsed().as_nanos() as f64 / n as f64;
    anyhow::ensure!(check == n * (n - 1) / 2, "typed: frames out of order");
    Ok(ns)
}

fn erased(a: &IoxBus, b: &IoxBus, n: u64) -> anyhow::Result<f64> {
    let want = TypeId::of::<msg::PoseFrame>();
    let mut p = erased::iox_publisher(a, want, FRAMES_UNTYPED)?;
    let mut s = erased::iox_subscriber(b, want, FRAMES_UNTYPED)?;
    let sent = msg::example::pose_frame(7);
    let mut check = 0u64;
    let t = Instant::now();
    for i in 0..n {
        p.publish_any(&mut |m| {
            if let Some(m) = m.downcast_mut::<msg::PoseFrame>() {
                *m = sent;
                m.frame_index = i;
            }
        })?;
        let mut got = None;
        let came = s.recv_any(WAIT, &mut |m| {
            got = m.downcast_ref::<msg::PoseFrame>().map(|m| m.frame_index);
        })?;
        anyhow::ensure!(came, "erased: message {i} did not come");
        check += got.ok_or_else(|| anyhow::anyhow!("erased: message {i} of another type"))?;
    }
    let ns = t.elapsed().as_nanos() as f64 / n as f64;
    anyhow::ensure!(check == n * (n - 1) / 2, "erased: frames out of order");
    Ok(ns)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let rounds: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(7);
    let (mut t, mut e) = (Vec::new(), Vec::new());
    for r in 0..rounds {
        // A fresh namespace for each measurement: each pair of ports is a new service.
        let run = |f: fn(&IoxBus, &IoxBus, u64) -> anyhow::Result<f64>| {
            let ns = Namespace::unique("erased-bench");
            let a = IoxBus::new(&ns, "pose-replay", IoxOptions::default())?;
            let b = IoxBus::new(&ns, "affordance", IoxOptions::default())?;
            f(&a, &b, n)
        };
        // Alternate which goes first.
        let (x, y) = if r % 2 == 0 {
            let x = run(typed)?;
            (x, run(erased)?)
        } else {
            let y = run(erased)?;
            (run(typed)?, y)
        };
        println!("round {r}: typed {x:.0} ns, erased {y:.0} ns per message");
        t.push(x);
        e.push(y);
    }
    let (mt, me) = (median(&mut t), median(&mut e));
    println!(
        "{n} PoseFrames per round, {rounds} rounds: median typed {mt:.0} ns, erased {me:.0} ns \
         per message (publish and take); erased / typed = {:.3}",
        me / mt
    );
    Ok(())
}
