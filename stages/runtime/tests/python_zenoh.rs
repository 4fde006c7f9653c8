#![allow(clippy::unwrap_used)]
//! The Python package on Zenoh against the Rust runtime, with real processes: the package's
//! `Source` standing in for pose-replay and its `Listener` reading decisions as the scorer
//! (`tests/peers/stand_in.py`, eclipse-zenoh 1.10) connect to a Rust session that listens, as
//! a host's router does.
//!
//! The same traffic as on iceoryx2 (`python_iox.rs`): frames at full speed into a slow Rust
//! reader, none lost; a latched scene to a Rust subscriber that comes later (its query);
//! decisions at full speed to a slow Python listener, none lost; the Python source's
//! liveliness token seen by Rust, and the Rust reader's heartbeats by Python. Once in plain
//! TCP, once with mutual TLS and the access control derived from the graph on the listening
//! side (`acl.rs`, as `tls_acl.rs`), each Python peer holding the certificate of the stage it
//! stands in for; and there a source holding another stage's certificate (speech-replay's,
//! standing in for pose-replay) is refused: its frames and its token do not get through,
//! while speech-replay's own topic does.
//!
//! Needs python3 with venv and pip, and PyPI (the package's venv): ignored by a plain
//! `cargo test`, run by the README's command, failing where the environment is missing.

mod common;

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use common::free_port;
use common::py::{Py, u64_of};
use poserefer_runtime::acl::Member;
use poserefer_runtime::certs::write_lab;
use poserefer_runtime::messages::{self as msg, example as ex};
use poserefer_runtime::zen::{Acl, ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, topics};
use poserefer_test_support::python::python_with_poserefer;
use poserefer_test_support::{eventually, repo, require};
use zenoh::Wait;

const NEEDS: &str = "python3 with venv and pip, and PyPI (iceoryx2 0.10, eclipse-zenoh 1.10, the package from ./python)";
const T: Duration = Duration::from_secs(60);

/// The listening Rust side: a session as `affordance` (a reader of the frames), and for TLS
/// the lab's directory and the access control on it.
struct Hub {
    ns: Namespace,
    ep: String,
    certs: Option<tempfile::TempDir>,
    bus: Arc<ZenohBus>,
}

impl Hub {
    fn new(tls: bool) -> Self {
        let ns = Namespace::unique(if tls { "pyzentls" } else { "pyzen" });
        let port = free_port();
        let (ep, certs, opts) = if tls {
            let dir = tempfile::tempdir().unwrap();
            let names: Vec<String> = ["affordance", "pose-replay", "speech-replay", "scorer"]
                .iter()
                .map(|s| s.to_string())
                .collect();
            let files = write_lab(dir.path(), &names, &[]).unwrap();
            let mine = files
                .iter()
                .find(|(n, _)| n == "affordance")
                .unwrap()
                .1
                .clone();
            let ep = format!("tls/localhost:{port}");
            let opts = ZenohOptions {
                listen: vec![ep.clone()],
                tls: Some(mine),
                acl: Some(Acl {
                    members: vec![
                        Member::stage("pose-replay"),
                        Member::stage("speech-replay"),
                        Member::stage("scorer"),
                    ],
                }),
                ..ZenohOptions::default()
            };
            (ep, Some(dir), opts)
        } else {
            let ep = format!("tcp/127.0.0.1:{port}");
            let opts = ZenohOptions {
                listen: vec![ep.clone()],
                ..ZenohOptions::default()
            };
            (ep, None, opts)
        };
        let bus = Arc::new(ZenohBus::open(&ns, "affordance", &opts).unwrap());
        Self { ns, ep, certs, bus }
    }

    fn stand_in(&self, args: &[&str]) -> Py {
        let py = require(NEEDS, python_with_poserefer());
        let mut cmd = Command::new(py);
        cmd.arg(repo().join("stages/runtime/tests/peers/stand_in.py"))
            .args(args)
            .args(["--pipeline", self.ns.as_str()])
            .args(["--transport", "zenoh", "--connect", &self.ep]);
        if let Some(d) = &self.certs {
            cmd.arg("--tls-dir").arg(d.path());
        }
        Py::spawn(cmd)
    }

    /// Says RUNNING on health as `affordance` every 50 ms until dropped.
    fn heartbeat(&self) -> Heartbeat {
        let mut p = self.bus.publisher(topics::HEALTH).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let t = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                let _ = p.publish_with(|h| {
                    h.stage = msg::ShortText::new("affordance").unwrap();
                    h.state = msg::health::RUNNING;
                    h.header.source = 77;
                });
                std::thread::sleep(Duration::from_millis(50));
            }
        });
        Heartbeat(stop, Some(t))
    }
}

struct Heartbeat(Arc<AtomicBool>, Option<std::thread::JoinHandle<()>>);

impl Drop for Heartbeat {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
        if let Some(t) = self.1.take() {
            let _ = t.join();
        }
    }
}

fn joint(i: u64, j: usize) -> [f32; 3] {
    [
        ((i % 1000) as f64 * 0.25 + j as f64 * 0.5) as f32,
        (j as f64 * 0.125) as f32,
        -((i % 7) as f64) as f32,
    ]
}

fn frames_scene_and_liveliness(hub: &Hub) {
    const N: u64 = 2000;
    let mut frames = hub.bus.subscriber(topics::POSE_FRAMES).unwrap();
    let _beat = hub.heartbeat();
    let reader = std::thread::spawn(move || {
        let mut got = Vec::new();
        while (got.len() as u64) < N {
            match frames.recv(T) {
                Ok(Some(f)) => got.push(f),
                other => return Err(format!("after {} frames: {other:?}", got.len())),
            }
            if got.len() % 8 == 0 {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
        Ok((got, frames.missed()))
    });
    let mut p = hub.stand_in(&[
        "source",
        "--stage",
        "pose-replay",
        "--wait-topics",
        "pose-frames",
    ]);
    let source = u32::try_from(u64_of(&p.expect("ready")["instance"])).unwrap();
    assert_eq!(
        p.expect("readers")["missing"],
        serde_json::json!([]),
        "the Python source did not hear the reader's heartbeat"
    );
    assert!(
        eventually(T, || hub
            .bus
            .alive_stages()
            .unwrap()
            .contains(&"pose-replay".to_owned())),
        "the Python source's liveliness token never appeared; python:\n{}",
        p.stderr()
    );
    p.say(&format!("frames {N}"));
    assert_eq!(u64_of(&p.expect("sent_frames")["n"]), N);
    let (got, missed) = reader
        .join()
        .unwrap()
        .unwrap_or_else(|e| panic!("{e}; python:\n{}", p.stderr()));
    assert_eq!(missed, 0);
    for (i, f) in got.iter().enumerate() {
        let i = i as u64;
        assert_eq!(
            (f.header.sequence, f.header.source, f.frame_index),
            (i, source, i)
        );
        assert_eq!(f.recording_id.as_str(), "take-1");
        assert_eq!(f.joint_count, 22);
        for j in 0..22 {
            assert_eq!(f.joints[j], joint(i, j), "frame {i} joint {j}");
        }
    }
    // The scene, latched: a subscriber made after it was sent asks for it.
    p.say("scene");
    p.expect("sent_scene");
    let mut scene = hub.bus.subscriber(topics::SCENE).unwrap();
    let g = scene
        .recv(T)
        .unwrap()
        .unwrap_or_else(|| panic!("no latched scene; python:\n{}", p.stderr()));
    assert_eq!(g.header.source, source);
    assert_eq!(
        (g.scene_id.as_str(), g.recording_id.as_str(), g.object_count),
        ("FloorPlan301", "take-1", 3)
    );
    assert_eq!(g.objects()[1].category.as_str(), "coffee table");
    p.say("bye");
    p.expect("bye");
    p.finish();
    assert!(
        eventually(T, || !hub
            .bus
            .alive_stages()
            .unwrap()
            .contains(&"pose-replay".to_owned())),
        "the closed source's token is still there"
    );
}

fn decisions_to_a_python_listener(hub: &Hub) {
    const N: u64 = 1500;
    let p = hub.stand_in(&[
        "listen",
        "--topic",
        "decisions",
        "--stage",
        "scorer",
        "--count",
        &N.to_string(),
        "--slow-ms",
        "0.5",
    ]);
    p.expect("ready");
    // A put that no subscriber matches is dropped: wait for the listener's subscription.
    let key = hub.ns.zenoh_key(topics::DECISIONS.name());
    let probe = hub.bus.session().declare_publisher(key).wait().unwrap();
    assert!(
        eventually(T, || probe.matching_status().wait().unwrap().matching()),
        "the Python listener's subscription never matched; python:\n{}",
        p.stderr()
    );
    let mut out = hub.bus.publisher(topics::DECISIONS).unwrap();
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
    assert_eq!(
        done["first"]["reference_id"],
        ex::decision(0).reference_id.as_str()
    );
    p.finish();
}

#[test]
#[ignore = "needs python3 with venv and pip, and PyPI (the poserefer package's venv); the README's test command runs it"]
fn python_ports_carry_the_pipeline_over_zenoh() {
    let hub = Hub::new(false);
    frames_scene_and_liveliness(&hub);
    decisions_to_a_python_listener(&hub);
}

#[test]
#[ignore = "needs python3 with venv and pip, and PyPI (the poserefer package's venv); the README's test command runs it"]
fn python_ports_carry_the_pipeline_over_zenoh_with_tls_and_access_control() {
    let hub = Hub::new(true);
    frames_scene_and_liveliness(&hub);
    decisions_to_a_python_listener(&hub);

    // Speech-replay's certificate, standing in for pose-replay: connected (its own topic,
    // the cues, gets through), but pose-replay's frames and token do not.
    let mut frames = hub.bus.subscriber(topics::POSE_FRAMES).unwrap();
    let mut cues = hub.bus.subscriber(topics::CUES).unwrap();
    let mut p = hub.stand_in(&[
        "source",
        "--stage",
        "pose-replay",
        "--cert-name",
        "speech-replay",
        "--topics",
        "pose-frames,cues",
    ]);
    p.expect("ready");
    let mut cue = None;
    for k in 0..100 {
        p.say(&format!("cue {k}"));
        p.expect("sent_cue");
        cue = cues.recv(Duration::from_millis(100)).unwrap();
        if cue.is_some() {
            break;
        }
    }
    let cue = cue.unwrap_or_else(|| panic!("the cues never arrived; python:\n{}", p.stderr()));
    assert_eq!(cue.phrase.as_str(), "that lamp");
    assert_eq!(cue.utterance.as_str(), "put it on that lamp");
    assert_eq!(cue.word_count, 3);
    assert_eq!(cue.hold_frame, 30);
    p.say("frames 50 nowait");
    p.expect("sent_frames");
    assert!(
        frames.recv(Duration::from_secs(2)).unwrap().is_none(),
        "frames written with speech-replay's certificate reached a reader"
    );
    assert!(
        !hub.bus
            .alive_stages()
            .unwrap()
            .contains(&"pose-replay".to_owned()),
        "speech-replay's certificate declared pose-replay's token"
    );
    p.say("bye");
    p.expect("bye");
    p.finish();
}
