#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Live in the lab (issue 27), as real processes:
//! - a scene always arrives: the text-only pipeline on many motionless recordings over several
//!   rooms, at full speed, decides every reference from its scene, as `eval` does;
//! - what flows on a running pipeline: `poserefer topic list | echo | hz`.
//!
//! One stand-in dataset (and a copy without its motion) and one text bundle (1 epoch: the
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
    /// The stand-in without its motion files: every recording motionless.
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
        let standin = root.join("standin");
        let mut c = poserefer();
        c.args(["synth", "--out"]).arg(&standin);
        ok(&run(c, Duration::from_secs(300)), "synth (stand-in)");
        let motionless = root.join("motionless");
        copy_dir(&standin, &motionless, "motion");
        let bundle = root.join("bundle");
        let mut c = poserefer();
        c.args(["train", "--config", "T_minilm", "--epochs", "1", "--data"])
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

#[test]
fn every_scene_arrives_for_many_motionless_recordings_over_several_rooms() {
    let f = fixture();
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(f.motionless.join("metadata.json")).unwrap())
            .unwrap();
    let rooms: BTreeSet<&str> = meta["recording_rooms"]
        .as_object()
        .unwrap()
        .values()
        .map(|r| r.as_str().unwrap())
        .collect();
    let recordings = meta["recording_rooms"].as_object().unwrap().len();
    // What lost scenes before: more recordings than a reader kept (32) and than its queue
    // held (16), all sent at once, over several rooms.
    assert!(
        recordings > 32 && rooms.len() >= 3,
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
