#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Live in the lab (issue 27), as real processes:
//! - a scene always arrives: the text-only pipeline on many motionless recordings over several
//!   rooms, at full speed, decides every reference from its scene, as `eval` does;
//! - what flows on a running pipeline: `poserefer topic list | echo | hz`;
//! - a lab's Python sources and listener (`examples/live_source.py`, `examples/listener.py`)
//!   with `launch/live.toml`: one session streamed in real time with wall-clock event times
//!   is decided as `eval` decides it, and the listener prints every decision as it comes.
//!
//! One stand-in dataset of many short recordings (and a copy without its motion) and one text bundle (1 epoch: the
//! comparisons do not need a good model) are made once for the file. Every process runs
//! under a hard timeout and is reaped.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use poserefer_test_support::{Stoppable, poserefer, repo, run, unique_pipeline};
use serde_json::Value;

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    standin: PathBuf,
    /// The same without its motion files: every recording motionless.
    motionless: PathBuf,
    bundle: PathBuf,
}

fn ok(out: &std::process::Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn copy_dir(from: &Path, to: &Path, skip: &str) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let name = e.file_name();
        if name.to_string_lossy() == skip {
            continue;
        }
        let (src, dst) = (e.path(), to.join(&name));
        if e.file_type().unwrap().is_dir() {
            copy_dir(&src, &dst, skip);
        } else {
            std::fs::copy(&src, &dst).unwrap();
        }
    }
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        // Many short recordings (40 sessions x 5 rooms x 2 takes, five references each):
        // a text-only replay at full speed sends hundreds of scenes at once.
        let shipped = std::fs::read_to_string(repo().join("configs/synth.toml")).unwrap();
        let mut cfg = shipped.clone();
        for (from, to) in [
            ("records = 4200", "records = 2000"),
            ("sessions = 8", "sessions = 40"),
        ] {
            assert!(cfg.contains(from), "configs/synth.toml: no `{from}`");
            cfg = cfg.replace(from, to);
        }
        let cfg_path = root.join("many.toml");
        std::fs::write(&cfg_path, cfg).unwrap();
        let standin = root.join("standin");
        let mut c = poserefer();
        c.args(["synth", "--out"])
            .arg(&standin)
            .arg("--config")
            .arg(&cfg_path);
        ok(&run(c, Duration::from_secs(300)), "synth (stand-in)");
        let motionless = root.join("motionless");
        copy_dir(&standin, &motionless, "motion");
        let bundle = root.join("bundle");
        let mut c = poserefer();
        c.args([
            "train",
            "--config",
            "T_minilm",
            "PT_minilm",
            "--epochs",
            "1",
            "--data",
        ])
        .arg(&standin)
        .arg("--out")
        .arg(&bundle);
        ok(&run(c, Duration::from_secs(1800)), "train");
        Fixture {
            _dir: dir,
            root,
            standin,
            motionless,
            bundle,
        }
    })
}

fn decision_lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

/// Held by every test of this file. Two run in real time (fusion's silence rule decides a
/// stage starved past 200 ms as absent, and the Python test asserts every decision fused), and
/// the third loads both cores at full speed with 400 recordings: on a shared 2-core machine
/// they take turns, as the real-time tests of `pipeline.rs` do.
fn timing_sensitive() -> std::sync::MutexGuard<'static, ()> {
    static ALONE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    ALONE
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn every_scene_arrives_for_many_motionless_recordings_over_several_rooms() {
    let f = fixture();
    let _alone = timing_sensitive();
    // The recordings are the stand-in's motion files (`hsi_S_DATE_ROOM_TAKE.npy`).
    let ids: Vec<String> = std::fs::read_dir(f.standin.join("motion"))
        .unwrap()
        .map(|e| {
            e.unwrap()
                .path()
                .file_stem()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    let rooms: BTreeSet<&str> = ids.iter().filter_map(|id| id.split('_').nth(3)).collect();
    let recordings = ids.len();
    // What lost scenes before: far more recordings than a reader kept (32) and than its
    // queues held (16 in the stage, 64 in iceoryx2, overwritten when full), all sent at once,
    // over several rooms.
    assert!(
        recordings >= 200 && rooms.len() >= 3,
        "{recordings} recordings, {rooms:?}"
    );
    assert!(!f.motionless.join("motion").exists());
    let offline = f.root.join("motionless-eval.jsonl");
    let mut c = poserefer();
    c.args(["eval", "--bundle"])
        .arg(&f.bundle)
        .arg("--data")
        .arg(&f.motionless)
        .args(["--config", "T_minilm", "--model", "loro", "--decisions-out"])
        .arg(&offline);
    ok(&run(c, Duration::from_secs(900)), "eval");
    let offline: BTreeMap<String, Value> = decision_lines(&offline)
        .into_iter()
        .map(|d| (d["reference_id"].as_str().unwrap().to_string(), d))
        .collect();
    assert!(offline.len() > 1000, "{} references", offline.len());

    let out = f.root.join("motionless-online.jsonl");
    let pipeline = unique_pipeline("motionless");
    let mut c = poserefer();
    c.arg("launch")
        .arg(repo().join("launch/text-only.toml"))
        .args(["--pipeline", &pipeline, "--speed", "0", "--until-done"])
        .args(["--config", "T_minilm", "--data"])
        .arg(&f.motionless)
        .arg("--bundle")
        .arg(&f.bundle)
        .arg("--decisions-out")
        .arg(&out)
        .arg("--log-dir")
        .arg(f.root.join("motionless-logs"));
    let mut l = Stoppable::spawn(c, &f.root, &pipeline);
    let status = l.wait(Duration::from_secs(900));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    let online = decision_lines(&out);
    assert_eq!(online.len(), offline.len(), "one line per reference");
    let mut seen = BTreeSet::new();
    for d in &online {
        let id = d["reference_id"].as_str().unwrap();
        assert!(seen.insert(id.to_string()), "{id} decided twice");
        assert_eq!(
            d["mode"], "text_only",
            "{id}: no reference may go without its scene: {d}"
        );
        let o = offline
            .get(id)
            .unwrap_or_else(|| panic!("{id}: not in eval's decisions"));
        assert_eq!(
            d["ranked"], o["ranked"],
            "{id}: online ranks differ from eval's"
        );
        assert!(
            d["ranked"].as_array().is_some_and(|r| !r.is_empty()),
            "{id}: a valid target ranked"
        );
    }
}

#[test]
fn topic_list_echo_and_hz_show_what_flows_on_a_running_pipeline() {
    let f = fixture();
    let _alone = timing_sensitive();
    // One recording in real time: frames at 30 Hz for about a minute of recording.
    let out = f.root.join("topics-online.jsonl");
    let pipeline = unique_pipeline("topics");
    let mut c = poserefer();
    c.arg("launch")
        .arg(repo().join("launch/text-only.toml"))
        .args(["--pipeline", &pipeline, "--speed", "1"])
        .args(["--config", "T_minilm", "--data"])
        .arg(&f.standin)
        .arg("--bundle")
        .arg(&f.bundle)
        .arg("--decisions-out")
        .arg(&out)
        .args(["--set", "speech-replay.recordings=1"])
        .args(["--set", "pose-replay.recordings=1"])
        .arg("--log-dir")
        .arg(f.root.join("topics-logs"));
    let mut l = Stoppable::spawn(c, &f.root, &pipeline);
    // The list: every topic with its type, and the scene's writer on it once it is up.
    let listed = poserefer_test_support::eventually(Duration::from_secs(60), || {
        let mut c = poserefer();
        c.args(["topic", "list", "--pipeline", &pipeline]);
        let o = run(c, Duration::from_secs(30));
        let rows: Vec<Value> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        rows.iter().any(|r| {
            r["topic"] == "cues"
                && r["type"] == <poserefer_runtime::messages::ReferenceCue as poserefer_runtime::messages::Wire>::TYPE_NAME
                && r["iceoryx2"]["publishers"].as_u64() == Some(1)
        }) && rows.len() == 16
    });
    assert!(
        listed,
        "topic list never showed the running pipeline:\n{}",
        l.stderr_text()
    );
    // Echo: the next decisions, decoded.
    let mut c = poserefer();
    c.args([
        "topic",
        "echo",
        "decisions",
        "--count",
        "2",
        "--duration",
        "120",
    ])
    .args(["--pipeline", &pipeline]);
    let o = run(c, Duration::from_secs(150));
    ok(&o, "topic echo");
    let echoed: Vec<Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(echoed.len(), 2, "{echoed:?}");
    for d in &echoed {
        assert_eq!(d["topic"], "decisions");
        assert_eq!(d["mode"], "text_only", "{d}");
        assert!(d["reference_id"].as_str().is_some_and(|r| !r.is_empty()));
    }
    let summary: Value = serde_json::from_str(
        String::from_utf8_lossy(&o.stderr)
            .lines()
            .last()
            .unwrap_or("{}"),
    )
    .unwrap();
    assert_eq!(summary["printed"], 2, "{summary}");
    // Hz: health is lossy and steady (each stage's heartbeat every 50 ms).
    let mut c = poserefer();
    c.args(["topic", "hz", "health", "--count", "3"])
        .args(["--pipeline", &pipeline]);
    let o = run(c, Duration::from_secs(60));
    ok(&o, "topic hz");
    let lines: Vec<Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "{lines:?}");
    // Heartbeats come all the time; how fast is for `bench` to say, not a test.
    let last = &lines[2];
    assert!(
        last["messages"].as_u64().unwrap() > 0 && last["hz"].as_f64().unwrap() > 0.0,
        "{last}"
    );
    // An unknown topic is refused by name.
    let mut c = poserefer();
    c.args(["topic", "echo", "no-such", "--pipeline", &pipeline]);
    let o = run(c, Duration::from_secs(30));
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no topic \"no-such\""),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    l.stop();
}

/// The lab's path (issue 27): `launch/live.toml` (pose and speech external) with the two
/// Python examples. `examples/live_source.py` streams one recording, exported by `poserefer
/// data session`, in real time with this host's wall clock as event times, standing in for
/// both replays; `examples/listener.py` prints each decision as it comes. Every reference of
/// the recording is decided once, fused, as `eval` decides it (the same ranking, scores within
/// the online tolerance), and the listener printed each with its mode and top three.
#[test]
#[ignore = "needs Python 3 with pip and PyPI (the iceoryx2 binding); run by the README's test command"]
fn a_python_source_streams_a_live_session_and_a_python_listener_prints_its_decisions() {
    let f = fixture();
    let _alone = timing_sensitive();
    let python = poserefer_test_support::python::python_with_poserefer()
        .unwrap_or_else(|e| panic!("no Python with the poserefer package: {e}"));
    let recording = "hsi_1_0710_209_001";
    let session = f.root.join("session.jsonl");
    let mut c = poserefer();
    c.args(["data", "session"])
        .arg(&f.standin)
        .args(["--recording", recording, "--out"])
        .arg(&session);
    ok(&run(c, Duration::from_secs(120)), "data session");
    // The references the session cues (the ones the validity filter keeps).
    let cued: BTreeSet<String> = std::fs::read_to_string(&session)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            v["cue"]["reference_id"].as_str().map(str::to_string)
        })
        .collect();
    assert!(cued.len() >= 3, "{} references cued", cued.len());
    // Offline: eval's decisions of that recording.
    let all = f.root.join("live-eval.jsonl");
    let mut c = poserefer();
    c.args(["eval", "--bundle"])
        .arg(&f.bundle)
        .arg("--data")
        .arg(&f.standin)
        .args([
            "--config",
            "PT_minilm",
            "--model",
            "loro",
            "--decisions-out",
        ])
        .arg(&all);
    ok(&run(c, Duration::from_secs(900)), "eval");
    let offline: BTreeMap<String, Value> = decision_lines(&all)
        .into_iter()
        .filter(|d| cued.contains(d["reference_id"].as_str().unwrap()))
        .map(|d| (d["reference_id"].as_str().unwrap().to_string(), d))
        .collect();
    assert_eq!(
        offline.keys().cloned().collect::<BTreeSet<_>>(),
        cued,
        "eval decides what the session cues"
    );

    let pipeline = unique_pipeline("live");
    let out = f.root.join("live-online.jsonl");
    let mut c = poserefer();
    c.arg("launch")
        .arg(repo().join("launch/live.toml"))
        .args(["--pipeline", &pipeline, "--speed", "1", "--until-done"])
        .args(["--config", "PT_minilm", "--bundle"])
        .arg(&f.bundle)
        .arg("--decisions-out")
        .arg(&out)
        .arg("--log-dir")
        .arg(f.root.join("live-logs"));
    let mut l = Stoppable::spawn(c, &f.root, &pipeline);
    let mut lc = std::process::Command::new(&python);
    lc.arg(repo().join("examples/listener.py"))
        .args(["--pipeline", &pipeline, "--json", "--count"])
        .arg(offline.len().to_string())
        .args(["--timeout", "600"]);
    let mut listener = Stoppable::spawn(lc, &f.root, &format!("{pipeline}-listener"));
    let mut sc = std::process::Command::new(&python);
    sc.arg(repo().join("examples/live_source.py"))
        .arg(&session)
        .args(["--pipeline", &pipeline, "--end-stream", "--wait-s", "120"]);
    let mut source = Stoppable::spawn(sc, &f.root, &format!("{pipeline}-source"));
    let status = l.wait(Duration::from_secs(600));
    let source_status = source.wait(Duration::from_secs(60));
    let listener_status = listener.wait(Duration::from_secs(60));
    let err = l.stderr_text();
    assert!(
        status.success(),
        "launch failed:\n{err}\nsource:\n{}",
        source.stderr_text()
    );
    assert!(source_status.success(), "source:\n{}", source.stderr_text());
    assert!(err.contains("pose-replay (external) came"), "{err}");
    assert!(err.contains("speech-replay (external) came"), "{err}");

    let online = decision_lines(&out);
    assert_eq!(
        online.len(),
        offline.len(),
        "one line per reference:\n{err}"
    );
    for d in &online {
        let id = d["reference_id"].as_str().unwrap();
        let o = offline
            .get(id)
            .unwrap_or_else(|| panic!("{id}: not one of eval's"));
        assert_eq!(d["mode"], "fused", "{id}: {d}");
        assert_eq!(
            d["ranked"], o["ranked"],
            "{id}: online ranks differ from eval's"
        );
    }
    // The listener printed each decision as it came: the reference, the mode, the top three.
    assert!(
        listener_status.success(),
        "listener:\n{}",
        listener.stderr_text()
    );
    let printed: Vec<Value> = listener
        .stdout_text()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    assert_eq!(printed.len(), offline.len(), "{printed:?}");
    for p in &printed {
        let id = p["reference_id"].as_str().unwrap();
        let o = &offline[id];
        assert_eq!(p["mode"], "fused", "{p}");
        let top3: Vec<&Value> = o["ranked"].as_array().unwrap().iter().take(3).collect();
        assert_eq!(
            p["top3"].as_array().unwrap().iter().collect::<Vec<_>>(),
            top3,
            "{id}"
        );
    }
}
