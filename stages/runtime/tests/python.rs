#![allow(clippy::unwrap_used)]
//! Python interoperability (issue 5): a Python program using `eclipse-zenoh` 1.10 from PyPI
//! directly and the package's wire (`python/poserefer/wire.py`, plain `struct`) reads the
//! frames and a decision that this Rust process publishes, and publishes frames, malformed
//! frames and decisions that this process receives through the runtime's Zenoh subscriber and
//! the Rust decoder (`tests/peers/zenoh_interop.py`). The package's own ports are tested in
//! `python_zenoh.rs` and `python_iox.rs`.
//!
//! The venv lives in `target/py-venv` (made on first use, reused afterwards, the package
//! reinstalled when its sources change; `poserefer_test_support::python`). The test needs
//! python3 with venv and pip, and PyPI: it is marked ignored (a plain `cargo test` lists it
//! with that reason; the README's test command runs it) and fails, saying what is missing,
//! where they are not there. The Python process has a hard deadline of its own and is killed
//! and reaped by this test on every path.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use poserefer_runtime::messages::{DecodeError, MAGIC, SCHEMA_VERSION, example as ex, kind};
use poserefer_runtime::zen::{ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, BusError, Namespace, Publish, Subscribe, topics};
use poserefer_test_support::python::python_with_poserefer;
use poserefer_test_support::{Reaped, eventually, free_port, repo, require};
use serde_json::Value;
use zenoh::Wait;

/// Valid frames each way.
const N: usize = 20;
const T: Duration = Duration::from_secs(30);

/// The name of a `DecodeError` variant, as the Python module names its errors.
fn variant(e: &DecodeError) -> &'static str {
    match e {
        DecodeError::Truncated { .. } => "Truncated",
        DecodeError::TrailingBytes { .. } => "TrailingBytes",
        DecodeError::Misaligned { .. } => "Misaligned",
        DecodeError::Magic(_) => "Magic",
        DecodeError::Version { .. } => "Version",
        DecodeError::Kind { .. } => "Kind",
        DecodeError::Length { .. } => "Length",
        DecodeError::Utf8 { .. } => "Utf8",
        DecodeError::NonZeroPadding { .. } => "NonZeroPadding",
        DecodeError::NonFinite { .. } => "NonFinite",
        DecodeError::Range { .. } => "Range",
        DecodeError::Empty { .. } => "Empty",
    }
}

/// The Python child: JSON lines from its stdout, its stderr kept for failure messages.
struct Py {
    child: Reaped,
    stdin: std::process::ChildStdin,
    lines: mpsc::Receiver<Value>,
    stderr: std::sync::Arc<std::sync::Mutex<String>>,
}

impl Py {
    fn spawn(mut cmd: Command) -> Self {
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = Reaped(cmd.spawn().unwrap_or_else(|e| panic!("spawn {cmd:?}: {e}")));
        let stdin = child.0.stdin.take().unwrap();
        let out = child.0.stdout.take().unwrap();
        let err = child.0.stderr.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                match serde_json::from_str::<Value>(&line) {
                    Ok(v) => {
                        let _ = tx.send(v);
                    }
                    Err(_) => eprintln!("python: {line}"),
                }
            }
        });
        let stderr = std::sync::Arc::<std::sync::Mutex<String>>::default();
        let e2 = stderr.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if let Ok(mut s) = e2.lock() {
                    s.push_str(&line);
                    s.push('\n');
                }
            }
        });
        Self {
            child,
            stdin,
            lines,
            stderr,
        }
    }

    fn stderr(&self) -> String {
        std::thread::sleep(Duration::from_millis(200));
        self.stderr.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// The next JSON line, which must be `event`.
    fn expect(&self, event: &str) -> Value {
        let v = self.next();
        assert_eq!(
            v["event"],
            event,
            "python said {v}; stderr:\n{}",
            self.stderr()
        );
        v
    }

    fn next(&self) -> Value {
        match self.lines.recv_timeout(T) {
            Ok(v) => v,
            Err(_) => panic!(
                "no line from python within {T:?}; stderr:\n{}",
                self.stderr()
            ),
        }
    }

    fn say(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
        self.stdin.flush().unwrap();
    }
}

fn u64_of(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not an integer: {v}"))
}

/// `joint_bits`, `score_bits`...: binary32 bit patterns as Python reports them.
fn bits(v: &Value) -> Vec<u32> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a list: {v}"))
        .iter()
        .map(|x| u32::try_from(u64_of(x)).unwrap())
        .collect()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_owned())
        .collect()
}

#[test]
#[ignore = "needs python3 with venv and pip, and PyPI (the poserefer package's venv); the README's test command runs it"]
fn python_reads_and_publishes_frames_over_zenoh() {
    let py = require(
        "python3 with venv and pip, and PyPI (iceoryx2 0.10, eclipse-zenoh 1.10, the package from ./python)",
        python_with_poserefer(),
    );
    let ns = Namespace::unique("python");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let opts = ZenohOptions {
        listen: vec![ep.clone()],
        ..ZenohOptions::default()
    };
    let bus = ZenohBus::open(&ns, "rust-end", &opts).unwrap();
    let frames_key = ns.zenoh_key(topics::POSE_FRAMES.name());
    let decisions_key = ns.zenoh_key(topics::DECISIONS.name());

    let mut cmd = Command::new(&py);
    cmd.arg(repo().join("stages/runtime/tests/peers/zenoh_interop.py"))
        .args(["--connect", &ep])
        .args(["--frames-key", &frames_key])
        .args(["--decisions-key", &decisions_key])
        .args(["--alive-key", &ns.zenoh_alive("py-capture")])
        .args(["--count", &N.to_string(), "--deadline", "150"]);
    if opts.lowlatency {
        cmd.arg("--lowlatency");
    }
    let mut p = Py::spawn(cmd);
    assert_eq!(p.expect("selftest")["ok"], true);
    p.expect("ready");

    // Python's liveliness token is seen like a stage's.
    assert!(
        eventually(T, || bus
            .alive_stages()
            .unwrap()
            .contains(&"py-capture".to_owned())),
        "the Python peer's liveliness token never appeared; stderr:\n{}",
        p.stderr()
    );
    // Its subscribers have reached this session.
    let session = bus.session();
    for key in [&frames_key, &decisions_key] {
        let probe = session.declare_publisher(key.clone()).wait().unwrap();
        assert!(
            eventually(T, || probe.matching_status().wait().unwrap().matching()),
            "the Python subscriber on {key} never matched; stderr:\n{}",
            p.stderr()
        );
    }

    // --- Rust -> Python ------------------------------------------------------------------
    let mut pub_frames = bus.publisher(topics::POSE_FRAMES).unwrap();
    let sent: Vec<_> = (0..N as u64).map(|i| ex::pose_frame(10 + i)).collect();
    for f in &sent {
        pub_frames.publish(f).unwrap();
    }
    let mut bad = poserefer_runtime::messages::encode(&ex::pose_frame(99)).to_vec();
    bad[..4].copy_from_slice(b"JUNK");
    session.put(frames_key.clone(), bad).wait().unwrap();
    let decision = ex::decision(3);
    let mut pub_decisions = bus.publisher(topics::DECISIONS).unwrap();
    pub_decisions.publish(&decision).unwrap();

    let (mut frames, mut rejected, mut decisions) = (Vec::new(), Vec::new(), Vec::new());
    while frames.len() < N || rejected.is_empty() || decisions.is_empty() {
        let v = p.next();
        match v["event"].as_str() {
            Some("frame") => frames.push(v),
            Some("rejected") => rejected.push(v),
            Some("decision") => decisions.push(v),
            _ => panic!("unexpected line from python: {v}; stderr:\n{}", p.stderr()),
        }
    }
    let seqs: Vec<u64> = frames.iter().map(|f| u64_of(&f["sequence"])).collect();
    assert_eq!(seqs, (0..N as u64).collect::<Vec<_>>(), "sequence order");
    for (got, want) in frames.iter().zip(&sent) {
        assert_eq!(u64_of(&got["frame_index"]), want.frame_index);
        assert_eq!(
            u64_of(&got["event_time_ns"]),
            want.header.event_time_ns,
            "{got}"
        );
        assert_eq!(u64_of(&got["joint_count"]), u64::from(want.joint_count));
        assert_eq!(u64_of(&got["frame_rate_mhz"]), 30_000);
        assert_eq!(got["recording_id"], want.recording_id.as_str());
        let want_bits: Vec<u32> = want.joints.iter().flatten().map(|x| x.to_bits()).collect();
        assert_eq!(
            bits(&got["joint_bits"]),
            want_bits,
            "joints round-trip exactly"
        );
        assert_eq!(
            u32::try_from(u64_of(&got["confidence_bits"])).unwrap(),
            want.confidence.to_bits()
        );
    }
    assert_eq!(rejected.len(), 1);
    assert_eq!(rejected[0]["error"], "Magic", "{}", rejected[0]);
    let d = &decisions[0];
    assert_eq!(u64_of(&d["sequence"]), 0);
    assert_eq!(d["reference_id"], decision.reference_id.as_str());
    assert_eq!(d["recording_id"], decision.recording_id.as_str());
    assert_eq!(d["bundle_id"], decision.bundle_id.as_str());
    assert_eq!(d["config"], decision.config.as_str());
    assert_eq!(u64_of(&d["mode"]), u64::from(decision.mode));
    let n = decision.ranked_count as usize;
    let idx: Vec<u64> = d["ranked_indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(u64_of)
        .collect();
    let want_idx: Vec<u64> = decision.ranked_indices[..n]
        .iter()
        .map(|&i| u64::from(i))
        .collect();
    assert_eq!(idx, want_idx);
    let want_ids: Vec<String> = decision.ranked_ids[..n]
        .iter()
        .map(|t| t.as_str().to_owned())
        .collect();
    assert_eq!(strings(&d["ranked_ids"]), want_ids);
    let want_scores: Vec<u32> = decision.ranked_scores[..n]
        .iter()
        .map(|x| x.to_bits())
        .collect();
    assert_eq!(bits(&d["score_bits"]), want_scores);
    drop(pub_frames);
    drop(pub_decisions);

    // --- Python -> Rust ------------------------------------------------------------------
    // This side subscribes only once Python says that its publishers wait for a match. A put
    // that no subscriber matches is dropped by Python's session, and our subscribers reach it
    // over the Zenoh link while `publish` travels over stdin, in no order between the two:
    // Python's wait for a match is the handshake, and subscribing after it has begun makes
    // this fail every time that wait does not hold (it did not, and lost frames under load).
    p.say("publish");
    p.expect("waiting_for_subscribers");
    let mut sub_frames = bus.subscriber(topics::POSE_FRAMES).unwrap();
    let mut sub_decisions = bus.subscriber(topics::DECISIONS).unwrap();
    // What Python says it sent, in order, until `sent_all`.
    let mut sent_lines = Vec::new();
    loop {
        let v = p.next();
        if v["event"] == "sent_all" {
            break;
        }
        sent_lines.push(v);
    }
    let frame_lines: Vec<&Value> = sent_lines
        .iter()
        .filter(|v| {
            v["event"] == "sent_frame" || (v["event"] == "sent_bad" && v["case"] != "decision_mode")
        })
        .collect();
    assert_eq!(
        frame_lines
            .iter()
            .filter(|v| v["event"] == "sent_frame")
            .count(),
        N + 1
    );
    let mut valid_seqs = Vec::new();
    for line in &frame_lines {
        let got = sub_frames.recv(T);
        match line["event"].as_str() {
            Some("sent_frame") => {
                let f = match got {
                    Ok(Some(f)) => f,
                    other => panic!("for {line}: {other:?}; stderr:\n{}", p.stderr()),
                };
                valid_seqs.push(f.header.sequence);
                assert_eq!(f.header.sequence, u64_of(&line["sequence"]));
                assert_eq!(f.header.kind, kind::POSE_FRAME);
                assert_eq!(f.header.source, 0x9000);
                assert_eq!(f.header.event_time_ns, u64_of(&line["event_time_ns"]));
                assert_eq!(f.frame_index, u64_of(&line["frame_index"]));
                assert_eq!(f.joint_count, 22);
                assert_eq!(f.recording_id.as_str(), "py-capture-ünïcode");
                assert_eq!(line["recording_id"], f.recording_id.as_str());
                let got_bits: Vec<u32> = f.joints.iter().flatten().map(|x| x.to_bits()).collect();
                let mut want_bits = bits(&line["joint_bits"]);
                assert_eq!(want_bits.len(), 66);
                want_bits.resize(165, 0);
                assert_eq!(got_bits, want_bits, "joints round-trip exactly");
                assert_eq!(f.confidence, 0.5);
            }
            _ => {
                let e = match got {
                    Err(BusError::Decode(e)) => e,
                    other => panic!(
                        "{line}: the Rust decoder accepted or lost it: {other:?}; stderr:\n{}",
                        p.stderr()
                    ),
                };
                assert_eq!(variant(&e), line["error"], "{line}: {e}");
                let case = line["case"].as_str().unwrap();
                match (case, &e) {
                    ("magic", DecodeError::Magic(m)) => {
                        assert_eq!(*m, u32::from_le_bytes(*b"XXXX"));
                        assert_ne!(*m, MAGIC);
                    }
                    ("version", DecodeError::Version { got, want }) => {
                        assert_eq!((*got, *want), (SCHEMA_VERSION + 1, SCHEMA_VERSION))
                    }
                    ("kind", DecodeError::Kind { got, want, .. }) => {
                        assert_eq!((*got, *want), (kind::DECISION, kind::POSE_FRAME))
                    }
                    ("truncated", DecodeError::Truncated { got, want, .. }) => {
                        assert_eq!((*got, *want), (775, 776))
                    }
                    ("trailing", DecodeError::TrailingBytes { extra, want, .. }) => {
                        assert_eq!((*extra, *want), (1, 776))
                    }
                    ("joint_count", DecodeError::Length { field, len, cap }) => {
                        assert_eq!((*field, *len, *cap), ("joint_count", 56, 55))
                    }
                    ("nan_joint", DecodeError::NonFinite { field, index }) => {
                        assert_eq!((*field, *index), ("joints", 13))
                    }
                    ("unused_joint", DecodeError::NonZeroPadding { field }) => {
                        assert_eq!(*field, "joints")
                    }
                    ("recording_id_utf8", DecodeError::Utf8 { field, .. }) => {
                        assert_eq!(*field, "recording_id")
                    }
                    ("confidence", DecodeError::Range { field, .. }) => {
                        assert_eq!(*field, "confidence")
                    }
                    _ => panic!("{case}: unexpected {e:?}"),
                }
            }
        }
    }
    assert_eq!(valid_seqs, (0..=N as u64).collect::<Vec<_>>(), "in order");

    // The decision, then the malformed one.
    let want = sent_lines
        .iter()
        .find(|v| v["event"] == "sent_decision")
        .unwrap();
    let d = match sub_decisions.recv(T) {
        Ok(Some(d)) => d,
        other => panic!("decision from python: {other:?}; stderr:\n{}", p.stderr()),
    };
    assert_eq!(d.reference_id.as_str(), want["reference_id"]);
    assert_eq!(u64::from(d.mode), u64_of(&want["mode"]));
    assert_eq!(d.confidence, 0.625);
    let n = d.ranked_count as usize;
    assert_eq!(n, 3);
    let idx: Vec<u64> = d.ranked_indices[..n]
        .iter()
        .map(|&i| u64::from(i))
        .collect();
    assert_eq!(idx, vec![4, 0, 9]);
    let ids: Vec<String> = d.ranked_ids[..n]
        .iter()
        .map(|t| t.as_str().to_owned())
        .collect();
    assert_eq!(ids, strings(&want["ranked_ids"]));
    let got_bits: Vec<u32> = d.ranked_scores[..n].iter().map(|x| x.to_bits()).collect();
    assert_eq!(got_bits, bits(&want["score_bits"]));
    match sub_decisions.recv(T) {
        Err(BusError::Decode(DecodeError::Range { field, value })) => {
            assert_eq!((field, value), ("mode", 4))
        }
        other => panic!("malformed decision: {other:?}"),
    }

    p.say("bye");
    p.expect("bye");
    let start = Instant::now();
    let status = loop {
        if let Some(s) = p.child.0.try_wait().unwrap() {
            break s;
        }
        assert!(start.elapsed() < T, "python did not exit after bye");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "python exited with {status}");
}
