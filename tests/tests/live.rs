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

use poserefer_test_support::{
    Stoppable, poserefer, repo, run, shared_fixture_dir, unique_pipeline,
};
use serde_json::Value;

struct Fixture {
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
        let root = shared_fixture_dir("live");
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
    let session = session_of(f, "hsi_1_0710_209_001", "live");
    let offline = eval_of_session(f, &session);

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
    let l = Stoppable::spawn(c, &f.root, &pipeline);
    let mut lc = std::process::Command::new(&python);
    lc.arg(repo().join("examples/listener.py"))
        .args(["--pipeline", &pipeline, "--json", "--count"])
        .arg(offline.len().to_string())
        .args(["--timeout", "600"]);
    let listener = Stoppable::spawn(lc, &f.root, &format!("{pipeline}-listener"));
    let mut sc = std::process::Command::new(&python);
    sc.arg(repo().join("examples/live_source.py"))
        .arg(&session)
        .args(["--pipeline", &pipeline, "--end-stream", "--wait-s", "120"]);
    let source = Stoppable::spawn(sc, &f.root, &format!("{pipeline}-source"));
    let log = every_reference_fused_and_printed(l, source, listener, &out, &offline);
    // One host: no other host's clock to compare.
    assert!(!log.contains("clock of host"), "{log}");
}

/// Waits for a live run (the launcher with `--until-done`, its source and its listener) and
/// checks it: the launcher saw both external sources come, every reference of the session is
/// decided once, fused, with eval's ranking, and the listener printed each as it came with its
/// mode and eval's top three.
fn every_reference_fused_and_printed(
    mut l: Stoppable,
    mut source: Stoppable,
    mut listener: Stoppable,
    out: &Path,
    offline: &BTreeMap<String, Value>,
) -> String {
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

    let online = decision_lines(out);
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
    err
}

/// One misbehaving live session (`tests/peers/bad_live_source.py`) through `launch/live.toml`,
/// run once for the bad-input tests below: junk bytes, a frame of another schema version, a
/// NaN joint, a frame with 17 joints, a cue of a recording never described, then the source
/// dies mid-session and a restarted one resumes it.
struct BadRun {
    /// The decisions file, by reference.
    online: BTreeMap<String, Value>,
    /// eval's decisions of the session's references.
    offline: BTreeMap<String, Value>,
    /// Every stage's log (`--log-dir`), by stage.
    logs: BTreeMap<String, String>,
    /// The stages' exit summaries (the launcher's stdout), by stage.
    summaries: BTreeMap<String, Value>,
    launcher_err: String,
    first: Value,
    second: Value,
    first_exit: Option<i32>,
    launch_ok: bool,
}

fn eval_of_session(f: &Fixture, session: &Path) -> BTreeMap<String, Value> {
    let cued: BTreeSet<String> = std::fs::read_to_string(session)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            v["cue"]["reference_id"].as_str().map(str::to_string)
        })
        .collect();
    // eval's decisions of the whole stand-in, made once for the file.
    static ALL: OnceLock<Vec<Value>> = OnceLock::new();
    let all = ALL.get_or_init(|| {
        let all = f.root.join("eval.jsonl");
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
        decision_lines(&all)
    });
    let offline: BTreeMap<String, Value> = all
        .iter()
        .filter(|d| cued.contains(d["reference_id"].as_str().unwrap()))
        .map(|d| (d["reference_id"].as_str().unwrap().to_string(), d.clone()))
        .collect();
    assert!(cued.len() >= 3, "{} references cued", cued.len());
    assert_eq!(
        offline.keys().cloned().collect::<BTreeSet<_>>(),
        cued,
        "eval decides what the session cues"
    );
    offline
}

/// One recording of the fixture's stand-in as a session file (`poserefer data session`).
fn session_of(f: &Fixture, recording: &str, name: &str) -> PathBuf {
    let session = f.root.join(format!("{name}-session.jsonl"));
    let mut c = poserefer();
    c.args(["data", "session"])
        .arg(&f.standin)
        .args(["--recording", recording, "--out"])
        .arg(&session);
    ok(&run(c, Duration::from_secs(120)), "data session");
    session
}

fn bad_run() -> &'static BadRun {
    static R: OnceLock<BadRun> = OnceLock::new();
    R.get_or_init(|| {
        let f = fixture();
        let python = poserefer_test_support::python::python_with_poserefer()
            .unwrap_or_else(|e| panic!("no Python with the poserefer package: {e}"));
        let peer = repo().join("tests/peers/bad_live_source.py");
        // The longest recording of the stand-in's first session: room for the injections
        // (14 s) before the source dies.
        let session = session_of(f, "hsi_1_0710_209_001", "bad");
        let mut c = std::process::Command::new(&python);
        c.arg(&peer)
            .arg(&session)
            .args(["--pipeline", "unused", "--items"]);
        let o = run(c, Duration::from_secs(60));
        ok(&o, "the peer's timeline");
        let shape: Value = serde_json::from_slice(&o.stdout).unwrap();
        let (items, duration) = (
            shape["items"].as_u64().unwrap(),
            shape["duration_s"].as_f64().unwrap(),
        );
        assert!(
            duration > 20.0,
            "a session of {duration} s: too short to inject and die"
        );
        // Dies at the item 70% through the timeline, past the injections (14 s in).
        let die_after = (items as f64 * 0.7) as u64;
        let offline = eval_of_session(f, &session);

        let pipeline = unique_pipeline("bad");
        let out = f.root.join("bad-online.jsonl");
        let logs_dir = f.root.join("bad-logs");
        let mut c = poserefer();
        c.arg("launch")
            .arg(repo().join("launch/live.toml"))
            .args(["--pipeline", &pipeline, "--speed", "1", "--until-done"])
            .args(["--config", "PT_minilm", "--bundle"])
            .arg(&f.bundle)
            .arg("--decisions-out")
            .arg(&out)
            .arg("--log-dir")
            .arg(&logs_dir);
        let mut l = Stoppable::spawn(c, &f.root, &pipeline);
        let mut sc = std::process::Command::new(&python);
        sc.arg(&peer).arg(&session).args([
            "--pipeline",
            &pipeline,
            "--inject",
            "--die-after",
            &die_after.to_string(),
        ]);
        let mut first = Stoppable::spawn(sc, &f.root, &format!("{pipeline}-first"));
        let first_status = first.wait(Duration::from_secs(600));
        // A crashed bridge comes back after a while: once the launcher has seen it go.
        assert!(
            poserefer_test_support::eventually(Duration::from_secs(60), || l
                .stderr_text()
                .contains("pose-replay (external) went")),
            "the launcher never saw the dead source go:\n{}",
            l.stderr_text()
        );
        let mut sc = std::process::Command::new(&python);
        sc.arg(&peer).arg(&session).args([
            "--pipeline",
            &pipeline,
            "--resume-after",
            &die_after.to_string(),
            "--end-stream",
        ]);
        let mut second = Stoppable::spawn(sc, &f.root, &format!("{pipeline}-second"));
        let second_status = second.wait(Duration::from_secs(600));
        assert!(
            second_status.success(),
            "the restarted source:\n{}",
            second.stderr_text()
        );
        let status = l.wait(Duration::from_secs(600));
        let json_line = |s: &Stoppable| -> Value {
            s.stdout_text()
                .lines()
                .rev()
                .find_map(|l| serde_json::from_str(l).ok())
                .unwrap_or(Value::Null)
        };
        let logs = std::fs::read_dir(&logs_dir)
            .unwrap()
            .map(|e| {
                let p = e.unwrap().path();
                let stage = p.file_stem().unwrap().to_string_lossy().to_string();
                let text = std::fs::read_to_string(&p).unwrap_or_default();
                (stage, strip_ansi(&text))
            })
            .collect();
        let summaries = l
            .stdout_text()
            .lines()
            .filter_map(|line| serde_json::from_str::<Value>(line).ok())
            .filter_map(|v| Some((v["stage"].as_str()?.to_string(), v)))
            .collect();
        BadRun {
            online: decision_lines(&out)
                .into_iter()
                .map(|d| (d["reference_id"].as_str().unwrap().to_string(), d))
                .collect(),
            offline,
            logs,
            summaries,
            launcher_err: l.stderr_text(),
            first: json_line(&first),
            second: json_line(&second),
            first_exit: first_status.code(),
            launch_ok: status.success(),
        }
    })
}

/// The text without terminal colour codes (`ESC [ ... m`), as tracing writes them.
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

impl BadRun {
    /// Every reference of the session decided once, fused, as `eval` decides it; no stage
    /// crashed (the launcher restarted none) and the run ended.
    fn no_other_decision_changed(&self) {
        assert!(self.launch_ok, "launch failed:\n{}", self.launcher_err);
        for (id, o) in &self.offline {
            let d = self
                .online
                .get(id)
                .unwrap_or_else(|| panic!("{id}: not decided online\n{}", self.launcher_err));
            assert_eq!(d["mode"], "fused", "{id}: {d}");
            assert_eq!(
                d["ranked"], o["ranked"],
                "{id}: online ranks differ from eval's"
            );
        }
        let extra: Vec<&String> = self
            .online
            .keys()
            .filter(|k| !self.offline.contains_key(*k) && *k != "unknown-recording-cue")
            .collect();
        assert!(extra.is_empty(), "decided but never cued: {extra:?}");
        for stage in ["affordance", "text-encoder", "fusion", "scorer"] {
            let log = self.logs.get(stage).map_or("", String::as_str);
            assert!(!log.contains("panicked"), "{stage} panicked:\n{log}");
            assert!(
                !self.launcher_err.contains(&format!("{stage} exited")),
                "{stage} exited:\n{}",
                self.launcher_err
            );
        }
    }

    fn log(&self, stage: &str) -> &str {
        self.logs.get(stage).map_or("", String::as_str)
    }

    fn decode_errors(&self, stage: &str) -> u64 {
        self.summaries
            .get(stage)
            .and_then(|s| s["decode_errors"].as_u64())
            .unwrap_or_else(|| panic!("no summary of {stage}: {:?}", self.summaries.keys()))
    }
}

#[test]
#[ignore = "needs Python 3 with pip and PyPI (the iceoryx2 binding); run by the README's test command"]
fn junk_bytes_from_a_live_source_are_counted_and_change_no_decision() {
    let _alone = timing_sensitive();
    let r = bad_run();
    r.no_other_decision_changed();
    assert!(
        r.first["injected"].to_string().contains("junk"),
        "{}",
        r.first
    );
    // Junk on `cues`: every reader of the topic says so, with its topic, and counts it.
    for stage in ["affordance", "text-encoder", "fusion"] {
        let log = r.log(stage);
        assert!(
            log.lines().any(|l| l.contains("skipped an invalid message")
                && l.contains("cues")
                && l.contains("magic")),
            "{stage}:\n{log}"
        );
        assert!(
            r.decode_errors(stage) >= 1,
            "{stage}: {:?}",
            r.summaries.get(stage)
        );
    }
}

#[test]
#[ignore = "needs Python 3 with pip and PyPI (the iceoryx2 binding); run by the README's test command"]
fn a_frame_of_another_schema_version_is_counted_and_changes_no_decision() {
    let _alone = timing_sensitive();
    let r = bad_run();
    r.no_other_decision_changed();
    let log = r.log("affordance");
    assert!(
        log.lines().any(|l| l.contains("skipped an invalid message")
            && l.contains("pose-frames")
            && l.contains("schema version 4, this build reads version 3")),
        "{log}"
    );
    // With the NaN frame: two invalid frames and the junk cue.
    assert!(
        r.decode_errors("affordance") >= 3,
        "{:?}",
        r.summaries.get("affordance")
    );
}

#[test]
#[ignore = "needs Python 3 with pip and PyPI (the iceoryx2 binding); run by the README's test command"]
fn nan_joints_are_counted_and_change_no_decision() {
    let _alone = timing_sensitive();
    let r = bad_run();
    r.no_other_decision_changed();
    let log = r.log("affordance");
    assert!(
        log.lines().any(|l| l.contains("skipped an invalid message")
            && l.contains("pose-frames")
            && l.contains("joints[0]: not a finite number")),
        "{log}"
    );
}

#[test]
#[ignore = "needs Python 3 with pip and PyPI (the iceoryx2 binding); run by the README's test command"]
fn a_frame_with_a_wrong_joint_count_is_counted_and_changes_no_decision() {
    let _alone = timing_sensitive();
    let r = bad_run();
    r.no_other_decision_changed();
    let log = r.log("affordance");
    assert!(
        log.lines().any(|l| l.contains("another joint count")
            && l.contains("joints=17")
            && l.contains("recording_joints=55")),
        "{log}"
    );
    let dropped = r.summaries["affordance"]["dropped"].as_u64().unwrap();
    assert!(dropped >= 1, "{:?}", r.summaries["affordance"]);
}

#[test]
#[ignore = "needs Python 3 with pip and PyPI (the iceoryx2 binding); run by the README's test command"]
fn a_cue_of_an_unknown_recording_is_decided_none_and_holds_back_no_other() {
    let _alone = timing_sensitive();
    let r = bad_run();
    r.no_other_decision_changed();
    let d = r
        .online
        .get("unknown-recording-cue")
        .unwrap_or_else(|| panic!("not decided:\n{}", r.log("fusion")));
    assert_eq!(d["mode"], "none", "{d}");
    assert_eq!(d["reason"], "its recording's scene graph never came", "{d}");
    assert!(
        r.log("fusion").contains("did not come within scene_wait_s"),
        "{}",
        r.log("fusion")
    );
    assert!(
        r.log("text-encoder")
            .contains("did not come within scene_wait_s"),
        "{}",
        r.log("text-encoder")
    );
}

#[test]
#[ignore = "needs Python 3 with pip and PyPI (the iceoryx2 binding); run by the README's test command"]
fn a_source_that_dies_mid_session_crashes_no_stage() {
    let _alone = timing_sensitive();
    let r = bad_run();
    // It died as a crash does: exit status 3, no end marks, its ports never closed.
    assert_eq!(r.first_exit, Some(3), "{}", r.first);
    assert!(r.first["died_after"].as_u64().is_some(), "{}", r.first);
    assert!(
        r.launcher_err.contains("pose-replay (external) went"),
        "the launcher saw it go:\n{}",
        r.launcher_err
    );
    r.no_other_decision_changed();
}

#[test]
#[ignore = "needs Python 3 with pip and PyPI (the iceoryx2 binding); run by the README's test command"]
fn a_restarted_source_resumes_its_session() {
    let _alone = timing_sensitive();
    let r = bad_run();
    // Both halves sent something, and together the whole session.
    let frames = |v: &Value| v["frames"].as_u64().unwrap_or(0);
    let cues = |v: &Value| v["cues"].as_u64().unwrap_or(0);
    assert!(
        frames(&r.first) > 0 && frames(&r.second) > 0,
        "{} {}",
        r.first,
        r.second
    );
    assert!(
        cues(&r.second) > 0,
        "the resumed half cues nothing: {}",
        r.second
    );
    assert_eq!(
        (cues(&r.first) + cues(&r.second)) as usize,
        r.offline.len(),
        "every cue of the session once"
    );
    assert!(
        r.launcher_err
            .matches("pose-replay (external) came")
            .count()
            >= 2,
        "the launcher saw it come back:\n{}",
        r.launcher_err
    );
    // The references cued after the restart are decided as the others.
    r.no_other_decision_changed();
}

/// The lab across two hosts (issue 27): the robot (a network namespace) runs the launcher with
/// the pathways, fusion and the scorer, and the robot controller's Python listener over
/// iceoryx2; the sensors' host (a second namespace, no launcher: `[hosts.sensors] via =
/// "robot"`) runs `examples/live_source.py` as a Zenoh client of the robot's router, over
/// mutual TLS, each source with the certificate of the stage it stands in for, so that the
/// router's access control admits it as that stage. Every reference of the session is decided
/// once, fused, as `eval` decides it, and the listener printed each.
#[test]
#[ignore = "needs root and iproute2 (network namespaces), Python 3 with pip and PyPI; run by the README's test command"]
fn a_python_source_on_another_host_streams_over_zenoh_with_tls_and_the_acl() {
    use poserefer_launcher::netns::HostPair;
    let f = fixture();
    let _alone = timing_sensitive();
    let python = poserefer_test_support::python::python_with_poserefer()
        .unwrap_or_else(|e| panic!("no Python with the poserefer package: {e}"));
    let hosts = HostPair::create("lz").unwrap_or_else(|e| panic!("network namespaces: {e}"));
    let (robot, sensors) = (hosts.a.clone(), hosts.b.clone());
    let endpoint = format!("tls/{}:7447", hosts.ip_a);
    let id = unique_pipeline("xhost");
    let certs = f.root.join(format!("certs-{id}"));
    let mut text = format!(
        "pipeline = \"lab\"\ntls_dir = {:?}\n[hosts.robot]\nzenoh = \"{endpoint}\"\n\
         [hosts.sensors]\nvia = \"robot\"\n",
        certs.display().to_string()
    );
    // launch/live.toml's stages, placed on the two hosts.
    let live: toml::Table =
        toml::from_str(&std::fs::read_to_string(repo().join("launch/live.toml")).unwrap()).unwrap();
    for st in live["stages"].as_array().unwrap() {
        let name = st["name"].as_str().unwrap();
        let external = st.get("external").and_then(toml::Value::as_bool) == Some(true);
        text.push_str(&format!(
            "[[stages]]\nname = \"{name}\"\nhost = \"{}\"\n",
            if external { "sensors" } else { "robot" }
        ));
        if external {
            text.push_str("external = true\n");
        }
        if let Some(args) = st.get("args") {
            text.push_str(&format!("args = {args}\n"));
        }
    }
    let file = f.root.join(format!("{id}.toml"));
    std::fs::write(&file, &text).unwrap();
    let mut c = poserefer();
    c.args(["certs", "--out"])
        .arg(&certs)
        .arg("--launch")
        .arg(&file);
    ok(&run(c, Duration::from_secs(60)), "certs");

    let session = session_of(f, "hsi_1_0710_209_001", "xhost");
    let offline = eval_of_session(f, &session);

    let pipeline = unique_pipeline("xhost");
    let out = f.root.join("xhost-online.jsonl");
    let bin = poserefer_test_support::bin_dir().join("poserefer");
    let mut c = HostPair::exec(&robot, &bin);
    c.envs(poserefer_test_support::paths::cache_env())
        .arg("launch")
        .arg(&file)
        .args(["--host", "robot", "--pipeline", &pipeline, "--speed", "1"])
        .args(["--until-done", "--config", "PT_minilm", "--bundle"])
        .arg(&f.bundle)
        .arg("--decisions-out")
        .arg(&out)
        .arg("--log-dir")
        .arg(f.root.join("xhost-logs"));
    let l = Stoppable::spawn(c, &f.root, &pipeline);
    // The robot controller, on the robot: iceoryx2.
    let mut lc = HostPair::exec(&robot, &python);
    lc.arg(repo().join("examples/listener.py"))
        .args(["--pipeline", &pipeline, "--json", "--count"])
        .arg(offline.len().to_string())
        .args(["--timeout", "600"]);
    let listener = Stoppable::spawn(lc, &f.root, &format!("{pipeline}-listener"));
    // The sensors: a Zenoh client of the robot's router, with the sources' certificates.
    let mut sc = HostPair::exec(&sensors, &python);
    sc.arg(repo().join("examples/live_source.py"))
        .arg(&session)
        .args(["--pipeline", &pipeline, "--zenoh", &endpoint, "--tls-dir"])
        .arg(&certs)
        .args(["--client", "--end-stream", "--wait-s", "120"]);
    let source = Stoppable::spawn(sc, &f.root, &format!("{pipeline}-source"));
    let log = every_reference_fused_and_printed(l, source, listener, &out, &offline);
    // The robot's launcher measured the sensors' clock from the source's heartbeats: the two
    // namespaces share this machine's clock, so it is within the bound and not warned of.
    let (ms, warned) = poserefer_test_support::clock_of_host(&log, "sensors")
        .unwrap_or_else(|| panic!("the robot's launcher gave no clock of host sensors:\n{log}"));
    assert!(ms.abs() < 10.0 && !warned, "{ms} ms:\n{log}");
}
