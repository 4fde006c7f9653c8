#![allow(clippy::unwrap_used)]
//! The Python package on iceoryx2 against the Rust runtime, with real processes: the
//! package's `Source` standing in for pose-replay and its `Listener` reading decisions
//! (`tests/peers/stand_in.py`, iceoryx2's own Python binding) on the services `IoxBus` makes.
//!
//! - frames from Python at full speed into a Rust subscriber that was there first and reads
//!   slowly: none lost, in order, exact (the back-pressure works; the Python publisher, made
//!   at its first frame, rang hello and greeted the subscriber), the Python source having
//!   waited for the Rust reader's RUNNING, with its own heartbeats heard;
//! - a latched scene (and the frames' history) from Python reach Rust subscribers made later;
//! - a Python listener answers a hello with its attach slot; decisions from a Rust publisher
//!   at full speed reach it, slow: none lost, in order;
//! - a Rust stage's liveness check (`Endpoints::is_alive`) sees the Python node, and sees it
//!   gone once the process is killed.
//!
//! Needs python3 with venv and pip, and PyPI (the package's venv): ignored by a plain
//! `cargo test`, run by the README's command, failing where the environment is missing.

mod common;

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use common::py::{Py, u64_of};
use iceoryx2::prelude::*;
use poserefer_runtime::iox::{ATTACH_SLOTS, EVENT_DATA, EVENT_HELLO, IoxBus, IoxOptions};
use poserefer_runtime::messages::{self as msg, example as ex};
use poserefer_runtime::stage::{BusArgs, Endpoints};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, topics};
use poserefer_test_support::python::python_with_poserefer;
use poserefer_test_support::{eventually, repo, require};

const NEEDS: &str = "python3 with venv and pip, and PyPI (iceoryx2 0.10, eclipse-zenoh 1.10, the package from ./python)";
const T: Duration = Duration::from_secs(60);

fn stand_in(ns: &Namespace, args: &[&str]) -> Py {
    let py = require(NEEDS, python_with_poserefer());
    let mut cmd = Command::new(py);
    cmd.arg(repo().join("stages/runtime/tests/peers/stand_in.py"))
        .args(args)
        .args(["--pipeline", ns.as_str()]);
    Py::spawn(cmd)
}

/// Says RUNNING on health as `stage` every 50 ms until dropped, as a stage's metrics do.
struct Heartbeat(Arc<AtomicBool>, Option<std::thread::JoinHandle<()>>);

impl Heartbeat {
    fn start(bus: &IoxBus, stage: &'static str) -> Self {
        let mut p = bus.publisher(topics::HEALTH).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let t = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                p.publish_with(|h| {
                    h.stage = msg::ShortText::new(stage).unwrap();
                    h.state = msg::health::RUNNING;
                    h.header.source = 77;
                })
                .unwrap();
                std::thread::sleep(Duration::from_millis(50));
            }
        });
        Self(stop, Some(t))
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
        if let Some(t) = self.1.take() {
            let _ = t.join();
        }
    }
}

/// A topic's event service, opened as the runtime opens it (`max_id`: the `attached` one's).
fn events(
    bus: &IoxBus,
    name: &str,
    max_id: Option<usize>,
) -> iceoryx2::service::port_factory::event::PortFactory<ipc_threadsafe::Service> {
    let b = bus
        .node()
        .service_builder(&ServiceName::new(name).unwrap())
        .event();
    match max_id {
        Some(m) => b.event_id_max_value(m).open_or_create().unwrap(),
        None => b.open_or_create().unwrap(),
    }
}

/// The event ids a listener has collected so far.
fn drain(l: &iceoryx2::port::listener::Listener<ipc_threadsafe::Service>) -> Vec<usize> {
    let mut ids = Vec::new();
    l.try_wait(|a| ids.push(a.id.as_value())).unwrap();
    ids
}

/// Joint `j` of frame `i` as the stand-in writes it (exact in binary32).
fn joint(i: u64, j: usize) -> [f32; 3] {
    [
        ((i % 1000) as f64 * 0.25 + j as f64 * 0.5) as f32,
        (j as f64 * 0.125) as f32,
        -((i % 7) as f64) as f32,
    ]
}

fn check_frame(f: &msg::PoseFrame, i: u64, source: u32) {
    assert_eq!(f.header.sequence, i, "sequence");
    assert_eq!(f.header.source, source, "the source's instance id");
    assert_eq!(f.header.kind, msg::kind::POSE_FRAME);
    assert_eq!(f.frame_index, i);
    assert_eq!(f.header.event_time_ns, (i as f64 / 30.0 * 1e9) as u64);
    assert_eq!(f.frame_rate_mhz, 30_000);
    assert_eq!(f.recording_id.as_str(), "take-1");
    assert_eq!(f.joint_count, 22);
    for j in 0..22 {
        assert_eq!(f.joints[j], joint(i, j), "frame {i} joint {j}");
    }
    assert!(f.joints[22..].iter().flatten().all(|&x| x.to_bits() == 0));
    assert_eq!(f.confidence, 0.5);
}

#[test]
#[ignore = "needs python3 with venv and pip, and PyPI (the poserefer package's venv); the README's test command runs it"]
fn a_python_source_at_full_speed_loses_no_frame_to_a_slow_rust_reader() {
    const N: u64 = 3000; // the subscriber's queue holds 1024 (the topic's history)
    let ns = Namespace::unique("pyiox");
    let bus = IoxBus::new(&ns, "affordance", IoxOptions::default()).unwrap();
    // The reader is there first, waiting: the Python publisher's hello must make it attach.
    let mut frames = bus.subscriber(topics::POSE_FRAMES).unwrap();
    // What rings on the topic's wake service: the Python publisher's hello, then data.
    let wake = events(&bus, &ns.iox_wake("pose-frames"), None)
        .listener_builder()
        .create()
        .unwrap();
    let mut health = bus.subscriber(topics::HEALTH).unwrap();
    let _beat = Heartbeat::start(&bus, "affordance");
    let reader = std::thread::spawn(move || {
        let mut got = Vec::new();
        while (got.len() as u64) < N {
            match frames.recv(T) {
                Ok(Some(f)) => got.push(f),
                other => return Err(format!("after {} frames: {other:?}", got.len())),
            }
            // Slower than the source: it is held back.
            if got.len() % 8 == 0 {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        Ok(got)
    });

    // `--topics health`: its frames' publisher is made at the first frame, and sends at once.
    let mut p = stand_in(
        &ns,
        &[
            "source",
            "--stage",
            "pose-replay",
            "--topics",
            "health",
            "--wait-topics",
            "pose-frames",
        ],
    );
    let source = u32::try_from(u64_of(&p.expect("ready")["instance"])).unwrap();
    assert_ne!(source, 0);
    // It waited for the reader's RUNNING (the Rust heartbeat) and found it.
    assert_eq!(p.expect("readers")["missing"], serde_json::json!([]));
    // It is alive to a stage, as pose-replay.
    let ends = Endpoints::open(
        "fusion",
        &BusArgs {
            pipeline: ns.as_str().to_owned(),
            host: Some("here".into()),
            place: Vec::new(),
            zenoh_connect: Vec::new(),
            zenoh_listen: Vec::new(),
            tls_dir: None,
            zenoh_client: false,
        },
    )
    .unwrap();
    assert!(ends.is_alive("pose-replay").unwrap());

    p.say(&format!("frames {N}"));
    let sent = p.expect("sent_frames");
    assert_eq!(u64_of(&sent["n"]), N);
    // Its publisher greeted the one subscriber (the answer is bounded by the 100 ms settle,
    // so whether it came in time is shown, not asserted).
    assert_eq!(sent["greeting"]["subscribers"], 1, "{sent}");
    eprintln!("python's greeting: {}", sent["greeting"]);
    let got = reader
        .join()
        .unwrap()
        .unwrap_or_else(|e| panic!("{e}; python:\n{}", p.stderr()));
    for (i, f) in got.iter().enumerate() {
        check_frame(f, i as u64, source);
    }
    let rung = drain(&wake);
    assert!(
        rung.contains(&EVENT_HELLO.as_value()) && rung.contains(&EVENT_DATA.as_value()),
        "the Python publisher rang {rung:?} on the wake service"
    );
    p.say("end");
    let end = p.expect("sent_end");
    assert_eq!(
        (u64_of(&end["frame_count"]), u64_of(&end["next_sequence"])),
        (N, N)
    );

    // Its heartbeats: RUNNING as pose-replay, with the same instance id.
    let mut heard = false;
    for _ in 0..200 {
        match health.recv(Duration::from_millis(100)).unwrap() {
            Some(h) if h.stage.as_str() == "pose-replay" => {
                assert_eq!(h.header.source, source);
                assert_eq!(h.state, msg::health::RUNNING);
                assert!(h.pid > 0);
                heard = true;
                break;
            }
            _ => {}
        }
    }
    assert!(heard, "no heartbeat from the Python source");
    p.say("bye");
    p.expect("bye");
    p.finish();
    assert!(
        eventually(T, || !ends.is_alive("pose-replay").unwrap()),
        "the closed source's node is still alive"
    );
}

#[test]
#[ignore = "needs python3 with venv and pip, and PyPI (the poserefer package's venv); the README's test command runs it"]
fn a_latched_scene_from_python_reaches_a_rust_subscriber_that_comes_later() {
    let ns = Namespace::unique("pylatch");
    let mut p = stand_in(&ns, &["source", "--stage", "pose-replay"]);
    let source = u32::try_from(u64_of(&p.expect("ready")["instance"])).unwrap();
    p.say("scene");
    p.expect("sent_scene");
    // Some frames too, with no reader at all: history for the one that comes.
    let bus = IoxBus::new(&ns, "text-encoder", IoxOptions::default()).unwrap();
    let probe = bus.subscriber(topics::POSE_FRAMES).unwrap();
    p.say("frames 10");
    p.expect("sent_frames");
    drop(probe);

    let mut scene = bus.subscriber(topics::SCENE).unwrap();
    let g = scene
        .recv(T)
        .unwrap()
        .unwrap_or_else(|| panic!("no latched scene; python:\n{}", p.stderr()));
    assert_eq!(g.header.source, source);
    assert_eq!(g.header.event_time_ns, 5);
    assert_eq!(g.scene_id.as_str(), "FloorPlan301");
    assert_eq!(g.recording_id.as_str(), "take-1");
    let objects: Vec<(&str, &str, [f32; 3], [f32; 3])> = g
        .objects()
        .iter()
        .map(|o| (o.id.as_str(), o.category.as_str(), o.centre, o.size))
        .collect();
    assert_eq!(
        objects,
        [
            ("Lamp_1", "lamp", [1.0, 0.5, 2.0], [0.25, 0.25, 1.25]),
            (
                "CoffeeTable_2",
                "coffee table",
                [-1.5, 0.25, 0.0],
                [1.25, 0.5, 0.75]
            ),
            ("Vase_3", "vase", [0.5, 1.0, -0.5], [0.125, 0.25, 0.125]),
        ]
    );
    // A late frame reader gets the frames' history (the topic keeps 1024).
    let mut frames = bus.subscriber(topics::POSE_FRAMES).unwrap();
    for i in 0..10 {
        let f = frames
            .recv(T)
            .unwrap()
            .unwrap_or_else(|| panic!("history frame {i} missing"));
        check_frame(&f, i, source);
    }
    p.say("bye");
    p.expect("bye");
    p.finish();
}

#[test]
#[ignore = "needs python3 with venv and pip, and PyPI (the poserefer package's venv); the README's test command runs it"]
fn a_rust_publisher_at_full_speed_reaches_a_slow_python_listener_with_none_lost() {
    const N: u64 = 1500; // the subscriber's queue holds 256 (the topic's history)
    let ns = Namespace::unique("pylisten");
    let p = stand_in(
        &ns,
        &[
            "listen",
            "--topic",
            "decisions",
            "--stage",
            "scorer",
            "--count",
            &N.to_string(),
            "--slow-ms",
            "0.5",
        ],
    );
    let ready = p.expect("ready");
    let slot = ready["attach_slot"]
        .as_u64()
        .unwrap_or_else(|| panic!("{ready}")) as usize;
    assert!(slot < ATTACH_SLOTS);
    // The handshake, by hand: a hello on the wake service is answered on `attached` with the
    // listener's slot, by its thread (nobody is reading it now).
    let bus = IoxBus::new(&ns, "fusion", IoxOptions::default()).unwrap();
    let answers = events(&bus, &ns.iox_attached("decisions"), Some(ATTACH_SLOTS - 1))
        .listener_builder()
        .create()
        .unwrap();
    let hello = events(&bus, &ns.iox_wake("decisions"), None)
        .notifier_builder()
        .create()
        .unwrap();
    hello.notify_with_custom_event_id(EVENT_HELLO).unwrap();
    let mut answered = Vec::new();
    answers
        .timed_wait(|a| answered.push(a.id.as_value()), T)
        .unwrap();
    assert_eq!(answered, [slot], "the Python listener's answer to a hello");
    // The publisher comes after the listener: its hello is answered by the listener's
    // thread, and its full-speed sends are held back, never dropped.
    let mut out = bus.publisher(topics::DECISIONS).unwrap();
    for i in 0..N {
        let mut d = ex::decision(i);
        d.header.source = 4242;
        out.publish(&d).unwrap();
    }
    let done = p.expect("done");
    let seqs: Vec<u64> = done["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .map(u64_of)
        .collect();
    assert_eq!(seqs, (0..N).collect::<Vec<_>>(), "every decision, in order");
    assert_eq!(done["sources"], serde_json::json!([4242]));
    assert_eq!(done["decode_errors"], 0);
    let first = &done["first"];
    let d = ex::decision(0);
    assert_eq!(first["reference_id"], d.reference_id.as_str());
    assert_eq!(first["mode"], d.mode);
    assert_eq!(
        first["ranked_ids"],
        serde_json::json!(["obj2", "obj0", "obj1"])
    );
    p.finish();
}

#[test]
#[ignore = "needs python3 with venv and pip, and PyPI (the poserefer package's venv); the README's test command runs it"]
fn a_stage_sees_the_python_node_alive_and_then_dead_when_it_is_killed() {
    let ns = Namespace::unique("pykill");
    let mut p = stand_in(&ns, &["source", "--stage", "speech-replay"]);
    p.expect("ready");
    let ends = Endpoints::open(
        "fusion",
        &BusArgs {
            pipeline: ns.as_str().to_owned(),
            host: Some("here".into()),
            place: Vec::new(),
            zenoh_connect: Vec::new(),
            zenoh_listen: Vec::new(),
            tls_dir: None,
            zenoh_client: false,
        },
    )
    .unwrap();
    assert!(ends.is_alive("speech-replay").unwrap());
    assert!(ends.alive().unwrap().contains(&"speech-replay".to_owned()));
    p.say("alive");
    let alive = p.expect("alive");
    assert!(
        alive["stages"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s == "fusion"),
        "Python sees the Rust node too: {alive}"
    );
    // Killed: its node stays behind until a liveness check finds it dead and cleans it up.
    p.child.kill_and_reap();
    assert!(
        eventually(T, || !ends.is_alive("speech-replay").unwrap()),
        "the killed Python source still counts as alive"
    );
}
