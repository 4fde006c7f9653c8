#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The pipeline as real processes (`poserefer launch` and the six stages, each its own
//! `poserefer stage NAME` process, on iceoryx2), against the offline evaluator:
//! - online equals offline on the whole stand-in at `--speed 0`, and in real time (`--speed
//!   1`) on a short recording: the same references, the same full ranking, scores within
//!   1e-5, mode `fused`;
//! - swapping and ablating a pathway by restarting one stage (`poserefer ctl`): every decision
//!   equals `poserefer eval --config C [--only pose]` for its own configuration and mode;
//! - `launch/two-hosts.toml` across two network namespaces joined by a veth pair (the text
//!   pathway on the second "host", Zenoh with mutual TLS between the hosts' routers), again
//!   equal to the offline decisions. It needs root and iproute2: it is marked ignored (so a
//!   plain `cargo test` lists it with the reason) and fails, never skips, where it cannot set up.
//!
//! One dataset and one bundle (PT_minilm and PT, 1 epoch: the comparison does not need a good
//! model) are made once for the file. Every process runs under a hard timeout and is reaped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use poserefer_launcher::netns::HostPair;
use poserefer_test_support::paths::cache_env;
use poserefer_test_support::python::{python_with_mcap, python_with_poserefer};
use poserefer_test_support::{
    Stoppable, bin_dir, eventually, placement_of, poserefer, repo, require, run,
    shared_fixture_dir, small_synth_config, unique_pipeline,
};
use serde_json::Value;

struct Fixture {
    root: PathBuf,
    standin: PathBuf,
    short: PathBuf,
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

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = shared_fixture_dir("pipeline");
        let standin = root.join("standin");
        let mut c = poserefer();
        c.args(["synth", "--out"]).arg(&standin);
        ok(&run(c, Duration::from_secs(300)), "synth (stand-in)");
        // A short dataset: one recording per room of five references (about 20 s each).
        let cfg = small_synth_config(&root, "short", 25, false);
        let short = root.join("short");
        let mut c = poserefer();
        c.args(["synth", "--out"])
            .arg(&short)
            .arg("--config")
            .arg(&cfg);
        ok(&run(c, Duration::from_secs(300)), "synth (short)");
        let bundle = root.join("bundle");
        let mut c = poserefer();
        c.args([
            "train",
            "--config",
            "PT_minilm",
            "PT",
            "PT_anchored",
            "T_anchored",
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
            short,
            bundle,
        }
    })
}

/// `poserefer eval` decisions, by reference id.
fn eval(f: &Fixture, data: &Path, config: &str, only_pose: bool) -> BTreeMap<String, Value> {
    eval_only(f, data, config, only_pose.then_some("pose"))
}

/// `poserefer eval [--only pose|text]` decisions, by reference id.
fn eval_only(
    f: &Fixture,
    data: &Path,
    config: &str,
    only: Option<&str>,
) -> BTreeMap<String, Value> {
    let name = format!(
        "eval-{}-{config}-{}.jsonl",
        data.file_name().unwrap().to_string_lossy(),
        only.unwrap_or("fused")
    );
    let path = f.root.join(name);
    if !path.exists() {
        let mut c = poserefer();
        c.args(["eval", "--bundle"])
            .arg(&f.bundle)
            .arg("--data")
            .arg(data)
            .args(["--config", config, "--decisions-out"])
            .arg(&path);
        if let Some(o) = only {
            c.args(["--only", o]);
        }
        ok(&run(c, Duration::from_secs(600)), "eval");
    }
    lines(&path)
}

/// The decision lines of a file, by reference id; fails on a reference with two lines (the
/// lines are counted as a multiset first, so a duplicate cannot hide in the map).
fn lines(path: &Path) -> BTreeMap<String, Value> {
    let all: Vec<Value> = std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    let mut by_id: BTreeMap<String, Value> = BTreeMap::new();
    for v in all {
        let id = v["reference_id"].as_str().unwrap().to_string();
        if let Some(first) = by_id.insert(id.clone(), v.clone()) {
            panic!(
                "{}: two decision lines for {id}:\n{first}\n{v}",
                path.display()
            );
        }
    }
    by_id
}

/// One online decision equals the offline one: same ranking, scores and confidence within
/// 1e-5, same configuration and mode.
fn same(online: &Value, offline: &Value) {
    let id = &online["reference_id"];
    assert_eq!(
        online["ranked"], offline["ranked"],
        "{id}: the ranking differs"
    );
    assert_eq!(online["config"], offline["config"], "{id}");
    assert_eq!(online["mode"], offline["mode"], "{id}");
    let (a, b) = (
        online["scores"].as_array().unwrap(),
        offline["scores"].as_array().unwrap(),
    );
    assert_eq!(a.len(), b.len(), "{id}");
    for (x, y) in a.iter().zip(b) {
        let d = (x.as_f64().unwrap() - y.as_f64().unwrap()).abs();
        assert!(d <= 1e-5, "{id}: scores differ by {d}");
    }
    let d =
        (online["confidence"].as_f64().unwrap() - offline["confidence"].as_f64().unwrap()).abs();
    assert!(d <= 1e-5, "{id}: confidence differs by {d}");
    assert!(
        !online["bundle_id"].as_str().unwrap_or("").is_empty(),
        "{id}: no bundle id"
    );
}

fn launch(
    f: &Fixture,
    pipeline: &str,
    data: &Path,
    speed: &str,
    out: &Path,
    extra: &[&str],
) -> Stoppable {
    let local = poserefer_test_support::repo().join("launch/local.toml");
    launch_file(f, &local, pipeline, data, speed, out, extra)
}

fn launch_file(
    f: &Fixture,
    file: &Path,
    pipeline: &str,
    data: &Path,
    speed: &str,
    out: &Path,
    extra: &[&str],
) -> Stoppable {
    launch_config(f, file, pipeline, data, speed, out, "PT_minilm", extra)
}

/// [`launch_file`] under configuration `config` (the text-encoder's and fusion's).
#[allow(clippy::too_many_arguments)]
fn launch_config(
    f: &Fixture,
    file: &Path,
    pipeline: &str,
    data: &Path,
    speed: &str,
    out: &Path,
    config: &str,
    extra: &[&str],
) -> Stoppable {
    let mut c = poserefer();
    c.arg("launch")
        .arg(file)
        .args(["--pipeline", pipeline, "--speed", speed, "--config", config])
        .arg("--data")
        .arg(data)
        .arg("--bundle")
        .arg(&f.bundle)
        .arg("--decisions-out")
        .arg(out)
        .arg("--log-dir")
        .arg(out.with_extension("logs"))
        .args(extra);
    Stoppable::spawn(c, &f.root, pipeline)
}

/// The anchored configurations (issue 29) online equal offline: T_anchored (the text pathway
/// alone, reading the cue's phrase) and PT_anchored (fusion's evidence gate reads the two
/// pathways' scores), on the short data at full speed.
#[test]
fn the_anchored_configurations_online_equal_offline() {
    let f = fixture();
    let local = poserefer_test_support::repo().join("launch/local.toml");
    for (config, mode) in [("T_anchored", "text_only"), ("PT_anchored", "fused")] {
        let offline = eval(f, &f.short, config, false);
        let out = f.root.join(format!("anchored-{config}.jsonl"));
        let mut l = launch_config(
            f,
            &local,
            &unique_pipeline("e2e-anch"),
            &f.short,
            "0",
            &out,
            config,
            &["--until-done"],
        );
        let status = l.wait(Duration::from_secs(600));
        assert!(status.success(), "launch failed:\n{}", l.stderr_text());
        let online = lines(&out);
        assert_eq!(
            online.keys().collect::<Vec<_>>(),
            offline.keys().collect::<Vec<_>>(),
            "{config}: the online references are not the offline ones"
        );
        assert!(!online.is_empty());
        for (id, d) in &online {
            assert_eq!(d["mode"], mode, "{config} {id}");
            assert_eq!(d["config"], config, "{id}");
            same(d, &offline[id]);
        }
    }
}

#[test]
fn online_equals_offline_on_the_whole_standin_at_speed_0() {
    let f = fixture();
    let offline = eval(f, &f.standin, "PT_minilm", false);
    let out = f.root.join("speed0.jsonl");
    let mut l = launch(
        f,
        &unique_pipeline("e2e0"),
        &f.standin,
        "0",
        &out,
        &["--until-done"],
    );
    let status = l.wait(Duration::from_secs(600));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    let online = lines(&out);
    assert_eq!(
        online.keys().collect::<Vec<_>>(),
        offline.keys().collect::<Vec<_>>(),
        "the online references are not the offline ones"
    );
    assert!(online.len() > 3000, "{} references", online.len());
    for (id, d) in &online {
        assert_eq!(d["mode"], "fused", "{id}");
        same(d, &offline[id]);
    }
    // The file is sorted by reference id, as eval's.
    let text = std::fs::read_to_string(&out).unwrap();
    let ids: Vec<&str> = text
        .lines()
        .map(|l| l.split('"').nth(3).unwrap_or(""))
        .collect();
    assert!(
        ids.windows(2).all(|w| w[0] <= w[1]),
        "not sorted by reference id"
    );
}

/// In real time a starved stage can be decided without (fusion's silence rule): the test
/// takes its turn with the other timing-sensitive ones.
#[test]
fn online_equals_offline_in_real_time_on_a_short_recording() {
    let _alone = timing_sensitive();
    let f = fixture();
    let offline = eval(f, &f.short, "PT_minilm", false);
    let out = f.root.join("speed1.jsonl");
    let mut l = launch(
        f,
        &unique_pipeline("e2e1"),
        &f.short,
        "1",
        &out,
        &[
            "--until-done",
            "--set",
            "pose-replay.recordings=1",
            "--set",
            "speech-replay.recordings=1",
        ],
    );
    let status = l.wait(Duration::from_secs(300));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    let online = lines(&out);
    // The first recording in id order is the one replayed; its references are its id's.
    let first = online.keys().next().expect("no decision").clone();
    let rec = first.rsplit_once("_r").map(|(r, _)| r.to_string()).unwrap();
    let want: Vec<&String> = offline
        .keys()
        .filter(|k| k.starts_with(&format!("{rec}_r")))
        .collect();
    assert_eq!(online.keys().collect::<Vec<_>>(), want);
    assert!(!want.is_empty());
    for (id, d) in &online {
        assert_eq!(d["mode"], "fused", "{id}");
        same(d, &offline[id]);
    }
}

fn ctl(pipeline: &str, args: &[&str]) -> String {
    let mut c = poserefer();
    c.args(["ctl", "--pipeline", pipeline]).args(args);
    let out = run(c, Duration::from_secs(60));
    ok(&out, &format!("ctl {args:?}"));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Waits until the decisions file holds `n` decisions that satisfy `pred`.
fn wait_for(path: &Path, n: usize, pred: impl Fn(&Value) -> bool, l: &Stoppable, what: &str) {
    let start = Instant::now();
    loop {
        let got = lines(path).values().filter(|v| pred(v)).count();
        if got >= n {
            return;
        }
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "{what}: {got} of {n} after 240 s\n{}",
            l.stderr_text()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn swap_and_ablate_by_restarting_the_text_encoder() {
    // At 20 times real time: a pathway starved past fusion's silence rule would be decided
    // without (a mode no offline table below has).
    let _alone = timing_sensitive();
    let f = fixture();
    let pipeline = unique_pipeline("e2e-swap");
    let out = f.root.join("swap.jsonl");
    // Three recordings (about 15 min of data) at 20x: about 45 s, long enough to act in.
    let mut l = launch(
        f,
        &pipeline,
        &f.standin,
        "20",
        &out,
        &[
            "--until-done",
            "--set",
            "pose-replay.recordings=3",
            "--set",
            "speech-replay.recordings=3",
            "--set",
            "scorer.report_period_s=0.2",
        ],
    );
    let mode =
        |m: &'static str, c: &'static str| move |v: &Value| v["mode"] == m && v["config"] == c;
    wait_for(
        &out,
        5,
        mode("fused", "PT_minilm"),
        &l,
        "fused under PT_minilm",
    );
    let settings = ctl(&pipeline, &["settings", "text-encoder"]);
    assert!(settings.contains("config = \"PT_minilm\""), "{settings}");
    ctl(&pipeline, &["stop", "text-encoder"]);
    assert!(ctl(&pipeline, &["status"]).contains("text-encoder stopped"));
    wait_for(
        &out,
        5,
        mode("pose_only", "PT_minilm"),
        &l,
        "pose only while the text-encoder is down",
    );
    // Swapped to the anchored configuration (issue 29): the affordance already serves its
    // pose part, fusion its evidence gate.
    ctl(
        &pipeline,
        &["start", "text-encoder", "--set", "config=PT_anchored"],
    );
    let status = l.wait(Duration::from_secs(600));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    let online = lines(&out);
    let fused_pt = online
        .values()
        .filter(|v| mode("fused", "PT_anchored")(v))
        .count();
    assert!(
        fused_pt >= 5,
        "{fused_pt} fused decisions under PT_anchored after the restart"
    );
    // Every decision is the offline one of its own configuration and mode.
    let offline: BTreeMap<(&str, &str), BTreeMap<String, Value>> = [
        (
            ("PT_minilm", "fused"),
            eval(f, &f.standin, "PT_minilm", false),
        ),
        (
            ("PT_minilm", "pose_only"),
            eval(f, &f.standin, "PT_minilm", true),
        ),
        (
            ("PT_anchored", "fused"),
            eval(f, &f.standin, "PT_anchored", false),
        ),
        (
            ("PT_anchored", "pose_only"),
            eval(f, &f.standin, "PT_anchored", true),
        ),
    ]
    .into_iter()
    .collect();
    let all = eval(f, &f.standin, "PT_minilm", false);
    let first_three: std::collections::BTreeSet<String> = {
        let mut recs: Vec<String> = all
            .keys()
            .filter_map(|k| k.rsplit_once("_r").map(|(r, _)| r.to_string()))
            .collect();
        recs.sort();
        recs.dedup();
        recs.into_iter().take(3).collect()
    };
    let want: Vec<&String> = all
        .keys()
        .filter(|k| {
            k.rsplit_once("_r")
                .is_some_and(|(r, _)| first_three.contains(r))
        })
        .collect();
    assert_eq!(
        online.keys().collect::<Vec<_>>(),
        want,
        "one decision per reference"
    );
    for (id, d) in &online {
        let key = (d["config"].as_str().unwrap(), d["mode"].as_str().unwrap());
        let table = offline
            .get(&key)
            .unwrap_or_else(|| panic!("{id}: unexpected {key:?}"));
        same(d, &table[id]);
    }
}

/// Two "hosts" (network namespaces) running `launch/two-hosts.toml` with this test's
/// addresses and a fresh lab CA: the robot (everything but the text-encoder) and the
/// workstation (the text-encoder), on Zenoh with mutual TLS between them.
struct TwoHosts {
    hosts: HostPair,
    file: PathBuf,
    /// The lab's CA and certificates (`poserefer certs`): the stages', the hosts', and
    /// `visitor`'s, a valid lab certificate with no stage's name.
    certs: PathBuf,
    pipeline: String,
    id: String,
}

impl TwoHosts {
    fn new(f: &Fixture, tag: &str) -> Self {
        let hosts = require(
            "root and iproute2 (network namespaces)",
            HostPair::create(tag),
        );
        let (ip_a, ip_b) = (hosts.ip_a.clone(), hosts.ip_b.clone());
        let id = format!("{tag}-{}", std::process::id());
        let certs = f.root.join(format!("certs-{id}"));
        let shipped =
            std::fs::read_to_string(poserefer_test_support::repo().join("launch/two-hosts.toml"))
                .unwrap();
        let file = f.root.join(format!("two-hosts-{id}.toml"));
        std::fs::write(
            &file,
            shipped
                .replace("192.168.1.10", &ip_a)
                .replace("192.168.1.20", &ip_b)
                .replace(
                    "tls_dir = \"certs/lab\"",
                    &format!("tls_dir = {:?}", certs.display().to_string()),
                ),
        )
        .unwrap();
        // The lab's certificates, as the launch file's comment says to make them: from the
        // launch file (each host's valid for its endpoint, each stage's by its name), and
        // `visitor`, a valid lab certificate with no stage's name.
        let mut c = poserefer();
        c.args(["certs", "--out"])
            .arg(&certs)
            .arg("--launch")
            .arg(&file)
            .args(["--name", "visitor"]);
        ok(&run(c, Duration::from_secs(60)), "certs");
        Self {
            hosts,
            file,
            certs,
            pipeline: unique_pipeline("e2e-2h"),
            id,
        }
    }

    /// `poserefer launch` of one host, inside its namespace.
    fn launch(
        &self,
        f: &Fixture,
        robot: bool,
        data: &Path,
        speed: &str,
        extra: &[&str],
    ) -> Stoppable {
        let (netns, host) = if robot {
            (&self.hosts.a, "robot")
        } else {
            (&self.hosts.b, "workstation")
        };
        let mut c = HostPair::exec(netns, &bin_dir().join("poserefer"));
        c.envs(cache_env())
            .arg("launch")
            .arg(&self.file)
            .args([
                "--host",
                host,
                "--pipeline",
                &self.pipeline,
                "--speed",
                speed,
                "--config",
                "PT_minilm",
            ])
            .arg("--data")
            .arg(data)
            .arg("--bundle")
            .arg(&f.bundle)
            .arg("--log-dir")
            .arg(f.root.join(format!("two-hosts-{}-{host}.logs", self.id)))
            .args(extra);
        Stoppable::spawn(c, &f.root, &format!("{}-{host}", self.pipeline))
    }

    /// What the stages of both hosts logged of gaps in their Zenoh subscriptions (a writer's
    /// sequence that skipped): the evidence, when a reference lost a pathway, that a message
    /// was lost between the hosts rather than never sent.
    fn zenoh_gaps(&self, f: &Fixture) -> String {
        let mut out = Vec::new();
        for host in ["robot", "workstation"] {
            let dir = f.root.join(format!("two-hosts-{}-{host}.logs", self.id));
            for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
                let text = std::fs::read_to_string(e.path()).unwrap_or_default();
                for l in text.lines().filter(|l| l.contains("messages missing")) {
                    out.push(format!("{host}/{}: {l}", e.file_name().to_string_lossy()));
                }
            }
        }
        if out.is_empty() {
            "no stage logged a gap in a Zenoh subscription".into()
        } else {
            out.join("\n")
        }
    }
}

#[test]
#[ignore = "needs root and iproute2 (network namespaces); the README's test command runs it"]
fn two_hosts_over_zenoh_with_tls_equal_offline() {
    let f = fixture();
    let two = TwoHosts::new(f, "e2e");
    let out = f.root.join(format!("two-hosts-{}.jsonl", two.id));
    // With the shipped settings: fusion counts a remote pathway as there while its heartbeats
    // come, however far its liveliness trails on a loaded machine (issue 28).
    let mut ws = two.launch(f, false, &f.short, "0", &[]);
    let out_s = out.display().to_string();
    let mut robot = two.launch(
        f,
        true,
        &f.short,
        "0",
        &["--until-done", "--decisions-out", &out_s],
    );
    let status = robot.wait(Duration::from_secs(300));
    assert!(
        status.success(),
        "robot's launch failed:\n{}\nworkstation:\n{}",
        robot.stderr_text(),
        ws.stderr_text()
    );
    ws.stop();
    // The routers make one link, dialled by one side: when both dialled, the second link was
    // refused and redialled twice a second for the whole run, an ERROR line each time.
    for (host, text) in [
        ("robot", robot.stderr_text()),
        ("workstation", ws.stderr_text()),
    ] {
        let errors: Vec<&str> = text.lines().filter(|l| l.contains("ERROR")).collect();
        assert!(
            errors.is_empty(),
            "{host}'s launcher logged errors:\n{}",
            errors.join("\n")
        );
    }
    // The robot's launcher measured the workstation's clock from the text-encoder's
    // heartbeats (issue 28): the namespaces share this machine's clock, so it is within the
    // bound (10 ms) and not warned of.
    let log = robot.stderr_text();
    let (ms, warned) = poserefer_test_support::clock_of_host(&log, "workstation")
        .unwrap_or_else(|| panic!("the robot's launcher gave no clock of the workstation:\n{log}"));
    assert!(ms.abs() < 10.0 && !warned, "{ms} ms:\n{log}");
    let offline = eval(f, &f.short, "PT_minilm", false);
    let online = lines(&out);
    assert_eq!(
        online.keys().collect::<Vec<_>>(),
        offline.keys().collect::<Vec<_>>()
    );
    for (id, d) in &online {
        assert_eq!(
            d["mode"],
            "fused",
            "{id}: the text pathway on the other host was not used; {}",
            two.zenoh_gaps(f)
        );
        same(d, &offline[id]);
    }
}

/// The link between the hosts goes down for 5 s in the middle of a real-time replay, then up:
/// while it is down the decisions are made without the text pathway on the other host, after
/// it they are fused again, and nothing is lost or decided twice.
#[test]
#[ignore = "needs root and iproute2 (network namespaces); the README's test command runs it"]
fn a_cut_link_degrades_while_it_is_down_and_loses_nothing() {
    use poserefer_runtime::Bus;
    // Real time, and windows of wall-clock time around the cut.
    let _alone = timing_sensitive();
    let f = fixture();
    let two = TwoHosts::new(f, "cut");
    let out = f.root.join(format!("two-hosts-{}.jsonl", two.id));
    // The decisions as they come, timed by this process (iceoryx2: the shared memory of
    // the robot's host is this machine's).
    let ns = poserefer_runtime::Namespace::new(&two.pipeline).unwrap();
    let bus = poserefer_runtime::iox::IoxBus::new(
        &ns,
        "observer",
        poserefer_runtime::iox::IoxOptions::default(),
    )
    .unwrap();
    let mut inbox = poserefer_runtime::inbox::Inbox::new();
    let mut decisions = inbox
        .add(
            "decisions",
            bus.subscriber(poserefer_runtime::topics::DECISIONS)
                .unwrap(),
            4096,
        )
        .unwrap();
    let mut ws = two.launch(f, false, &f.standin, "20", &[]);
    let out_s = out.display().to_string();
    let mut robot = two.launch(
        f,
        true,
        &f.standin,
        "20",
        &[
            "--until-done",
            "--decisions-out",
            &out_s,
            "--set",
            "pose-replay.recordings=1",
            "--set",
            "speech-replay.recordings=1",
        ],
    );
    let mut seen: Vec<(Instant, u32)> = Vec::new();
    let start = Instant::now();
    let (mut cut, mut healed) = (None, None);
    while robot.running() && start.elapsed() < Duration::from_secs(300) {
        while let Some(d) = decisions.pop() {
            seen.push((Instant::now(), d.mode));
        }
        let fused_so_far = seen.iter().filter(|(_, m)| *m == 0).count();
        if cut.is_none() && fused_so_far >= 3 {
            two.hosts.set_link(false).unwrap();
            cut = Some(Instant::now());
        }
        if let Some(c) = cut
            && healed.is_none()
            && c.elapsed() >= Duration::from_secs(5)
        {
            two.hosts.set_link(true).unwrap();
            healed = Some(Instant::now());
        }
        inbox.wait(Duration::from_millis(20));
    }
    let status = robot.wait(Duration::from_secs(120));
    assert!(
        status.success(),
        "robot's launch failed:\n{}\nworkstation:\n{}",
        robot.stderr_text(),
        ws.stderr_text()
    );
    ws.stop();
    let (cut, healed) = (cut.expect("never cut"), healed.expect("never healed"));
    let during: Vec<u32> = seen
        .iter()
        .filter(|(t, _)| *t > cut + Duration::from_millis(500) && *t < healed)
        .map(|(_, m)| *m)
        .collect();
    let after: Vec<u32> = seen
        .iter()
        .filter(|(t, _)| *t > healed + Duration::from_secs(3))
        .map(|(_, m)| *m)
        .collect();
    assert!(
        during.iter().any(|&m| m != 0),
        "no degraded decision while the link was down: {during:?}"
    );
    // Fused again: the decisions after the link came back are fused, but for at most one in
    // ten that a loaded machine (this suite runs pipelines side by side on two cores) may
    // decide without a stage it starved past fusion's `absent_after_ms` (200 ms): the silence
    // rule cannot tell a starved process from a hung one, and rightly decides without it.
    let fused_after = after.iter().filter(|&&m| m == 0).count();
    assert!(
        !after.is_empty() && fused_after * 10 >= after.len() * 9 && after.last() == Some(&0),
        "not fused again after the link came back: {after:?}"
    );
    // Nothing lost, nothing twice: every reference of the recording has one line.
    let online = lines(&out);
    let all = eval(f, &f.standin, "PT_minilm", false);
    let want = first_recordings(&all, 1);
    assert_eq!(online.keys().cloned().collect::<Vec<_>>(), want);
    for (id, d) in &online {
        if d["mode"] == "fused" {
            same(d, &all[id]);
        }
    }
}

/// A foreign Zenoh peer (Python) with a stolen stage certificate (speech-replay's) writes junk
/// on every topic key of the pipeline for as long as it runs, through the robot's router.
/// Access control lets through only what speech-replay may write: the text-encoder, which
/// reads the cues over Zenoh, counts the junk and logs it at a limited rate and carries on;
/// fusion, whose Zenoh input (the text scores) only the workstation may write, sees none of
/// it. Every reference is decided once, fused, as the offline evaluator decides it.
#[test]
#[ignore = "needs root and iproute2 (network namespaces), and python3 with eclipse-zenoh from PyPI; the README's test command runs it"]
fn a_foreign_peer_writing_junk_into_the_key_space_is_counted_and_changes_no_decision() {
    let py = require(
        "python3 with venv and pip, and PyPI (eclipse-zenoh 1.10 and the package from ./python)",
        python_with_poserefer(),
    );
    // At 10 times real time every decision must be fused: fusion's silence rule applies.
    let _alone = timing_sensitive();
    let f = fixture();
    let two = TwoHosts::new(f, "junk");
    let out = f.root.join(format!("two-hosts-{}.jsonl", two.id));
    // The peer, on the robot's host, dials its router as speech-replay does.
    let mut peer = HostPair::exec(&two.hosts.a, &py);
    peer.arg(repo().join("tests/peers/junk_peer.py"))
        .args(["--connect", &format!("tls/{}:7447", two.hosts.ip_a)])
        .args(["--space", &format!("poserefer/{}", two.pipeline)])
        .arg("--ca")
        .arg(two.certs.join("ca.pem"))
        .arg("--cert")
        .arg(two.certs.join("speech-replay.pem"))
        .arg("--key")
        .arg(two.certs.join("speech-replay.key"))
        .args(["--seconds", "600", "--period-ms", "2"]);
    let mut peer = Stoppable::spawn(peer, &f.root, &format!("junk-peer-{}", two.id));
    let mut ws = two.launch(f, false, &f.short, "10", &[]);
    let out_s = out.display().to_string();
    let mut robot = two.launch(
        f,
        true,
        &f.short,
        "10",
        &["--until-done", "--decisions-out", &out_s],
    );
    let status = robot.wait(Duration::from_secs(300));
    let peer_alive = peer.running();
    peer.stop();
    ws.stop();
    assert!(
        status.success(),
        "robot's launch failed:\n{}\nworkstation:\n{}",
        robot.stderr_text(),
        ws.stderr_text()
    );
    assert!(
        peer_alive && peer.stdout_text().contains("\"ready\""),
        "the junk peer did not run along: {}\n{}",
        peer.stdout_text(),
        peer.stderr_text()
    );
    // Counted: each reading stage's summary (printed on exit) has its decode errors.
    let summaries = stage_summaries(&[&robot, &ws]);
    let errors = |stage: &str| {
        summaries
            .iter()
            .filter(|v| v["stage"] == stage)
            .map(|v| v["decode_errors"].as_u64().unwrap_or(0))
            .sum::<u64>()
    };
    assert_eq!(
        errors("fusion"),
        0,
        "junk from speech-replay's certificate reached fusion's text scores: {summaries:?}"
    );
    let (stage, host) = ("text-encoder", "workstation");
    let n = errors(stage);
    assert!(
        n >= 20,
        "{stage} counted {n} invalid messages: {summaries:?}"
    );
    // Logged at a limited rate: a line per topic every 5 s at most, with the count.
    let log = f
        .root
        .join(format!("two-hosts-{}-{host}.logs/{stage}.log", two.id));
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let lines_logged = text.matches("skipped an invalid message").count() as u64;
    eprintln!("{stage}: {n} invalid messages counted, {lines_logged} log lines");
    assert!(
        lines_logged >= 1 && lines_logged * 10 <= n,
        "{stage}: {lines_logged} log lines for {n} invalid messages ({})",
        log.display()
    );
    // Changed nothing: one line per reference, all fused, equal to the offline evaluator.
    let online = lines(&out);
    let offline = eval(f, &f.short, "PT_minilm", false);
    assert_eq!(
        online.keys().collect::<Vec<_>>(),
        offline.keys().collect::<Vec<_>>()
    );
    for (id, d) in &online {
        assert_eq!(d["mode"], "fused", "{id}");
        same(d, &offline[id]);
    }
}

/// Everyone who is not a stage, or who writes what is not theirs, is refused by the hosts'
/// routers while the two-hosts pipeline runs: intruders in each network namespace dial the
/// routers for the whole run and put junk on the cues. A TLS client without a certificate, a
/// client whose certificate another CA signed (with a stage's name), and a plain Zenoh peer
/// get no session; a valid lab certificate with no stage's name (`visitor`), and a stage's
/// certificate writing another stage's topic (affordance's, on the cues), get a session but
/// nothing they put arrives: no stage counts a single invalid message, and every reference is
/// decided once, fused, as the offline evaluator decides it.
#[test]
#[ignore = "needs root and iproute2 (network namespaces); the README's test command runs it"]
fn intruders_are_refused_and_change_no_decision() {
    let f = fixture();
    let two = TwoHosts::new(f, "acl");
    // Another lab's CA, with a certificate named like one of ours.
    let other = f.root.join(format!("certs-other-{}", two.id));
    let mut c = poserefer();
    c.args(["certs", "--out"])
        .arg(&other)
        .args(["--name", "fusion"]);
    ok(&run(c, Duration::from_secs(60)), "certs of another CA");
    let ca = two.certs.join("ca.pem").display().to_string();
    let lab = |n: &str| {
        format!(
            "{ca},{},{}",
            two.certs.join(format!("{n}.pem")).display(),
            two.certs.join(format!("{n}.key")).display()
        )
    };
    let foreign = format!(
        "{ca},{},{}",
        other.join("fusion.pem").display(),
        other.join("fusion.key").display()
    );
    let (ep_a, ep_b) = (
        format!("tls/{}:7447", two.hosts.ip_a),
        format!("tls/{}:7447", two.hosts.ip_b),
    );
    // (what, namespace, endpoint, credentials, whether the router lets it in at all)
    let cases: Vec<(&str, &str, String, Vec<String>, bool)> = vec![
        (
            "TLS without a certificate",
            two.hosts.b.as_str(),
            ep_b.clone(),
            vec!["--tls-no-cert".into(), ca.clone()],
            false,
        ),
        (
            "a certificate of another CA",
            two.hosts.b.as_str(),
            ep_b.clone(),
            vec!["--tls".into(), foreign.clone()],
            false,
        ),
        (
            "a plain Zenoh peer",
            two.hosts.b.as_str(),
            format!("tcp/{}:7447", two.hosts.ip_b),
            vec![],
            false,
        ),
        (
            "a lab certificate with no stage's name",
            two.hosts.a.as_str(),
            ep_a.clone(),
            vec!["--tls".into(), lab("visitor")],
            true,
        ),
        (
            "a stage's certificate on another stage's topic",
            two.hosts.a.as_str(),
            ep_a.clone(),
            vec!["--tls".into(), lab("affordance")],
            true,
        ),
        (
            "a lab certificate at the other host",
            two.hosts.b.as_str(),
            ep_b.clone(),
            vec!["--tls".into(), lab("visitor")],
            true,
        ),
    ];
    let mut intruders: Vec<(&str, bool, Stoppable)> = Vec::new();
    for (i, (what, netns, ep, creds, admitted)) in cases.iter().enumerate() {
        let mut c = HostPair::exec(netns, &bin_dir().join("poserefer"));
        c.args(["bus-peer", "intrude", "--connect", ep])
            .args(["--ns", &two.pipeline, "--topic", "cues"])
            .args(["--seconds", "600", "--period-ms", "20"])
            .args(creds);
        intruders.push((
            what,
            *admitted,
            Stoppable::spawn(c, &f.root, &format!("intruder-{}-{i}", two.id)),
        ));
    }
    let out = f.root.join(format!("two-hosts-{}.jsonl", two.id));
    // At full speed: decisions then depend on event time and liveness alone, not on how the
    // intruders' load delays a heartbeat, so they must equal the offline evaluator's. The
    // intruders dial (and retry) from before the routers exist, so they are connected before
    // the replays start.
    // With the shipped settings: fusion counts a remote pathway as there while its heartbeats
    // come, however far its liveliness trails on a loaded machine (issue 28).
    let mut ws = two.launch(f, false, &f.short, "0", &[]);
    let out_s = out.display().to_string();
    let mut robot = two.launch(
        f,
        true,
        &f.short,
        "0",
        &["--until-done", "--decisions-out", &out_s],
    );
    let status = robot.wait(Duration::from_secs(300));
    // What each intruder had seen by the time the run ended (a line a second): an admitted
    // one had its session during the run, not only after it.
    let by_the_end: Vec<String> = intruders.iter().map(|(_, _, p)| p.stdout_text()).collect();
    ws.stop();
    assert!(
        status.success(),
        "robot's launch failed:\n{}\nworkstation:\n{}",
        robot.stderr_text(),
        ws.stderr_text()
    );
    for ((what, admitted, _), seen) in intruders.iter().zip(&by_the_end) {
        assert_eq!(
            seen.contains("\"connected\":true"),
            *admitted,
            "{what}: by the end of the run it had said: {seen}"
        );
    }
    for (what, admitted, mut p) in intruders {
        assert!(
            p.running(),
            "{what}: the intruder stopped early: {}",
            p.stderr_text()
        );
        p.stop();
        // Its last line: what it saw and did over the whole run.
        let text = p.stdout_text();
        let last = text.lines().last().unwrap_or_default().to_string();
        let v: Value = serde_json::from_str(&last)
            .unwrap_or_else(|e| panic!("{what}: {e}: {text}{}", p.stderr_text()));
        assert_eq!(v["connected"], admitted, "{what}: {v}");
        assert!(
            v["sent"].as_u64().unwrap() >= 20,
            "{what}: it did not put: {v}"
        );
    }
    // Nothing got through: no stage read a single invalid message.
    let summaries = stage_summaries(&[&robot, &ws]);
    assert!(
        summaries.iter().any(|v| v["stage"] == "text-encoder"),
        "no text-encoder summary: {summaries:?}"
    );
    for v in &summaries {
        assert_eq!(v["decode_errors"], 0, "junk got through: {v}");
    }
    let online = lines(&out);
    let offline = eval(f, &f.short, "PT_minilm", false);
    assert_eq!(
        online.keys().collect::<Vec<_>>(),
        offline.keys().collect::<Vec<_>>()
    );
    for (id, d) in &online {
        assert_eq!(d["mode"], "fused", "{id}");
        same(d, &offline[id]);
    }
}

/// The exit summaries (one JSON line each, with `decode_errors`) the launchers printed of
/// their stages.
fn stage_summaries(launchers: &[&Stoppable]) -> Vec<Value> {
    launchers
        .iter()
        .flat_map(|l| {
            l.stdout_text()
                .lines()
                .map(str::to_owned)
                .collect::<Vec<_>>()
        })
        .filter_map(|l| serde_json::from_str::<Value>(&l).ok())
        .filter(|v| v.get("decode_errors").is_some())
        .collect()
}

/// The references of the first `n` recordings (in id order) of a dataset's offline decisions.
fn first_recordings(all: &BTreeMap<String, Value>, n: usize) -> Vec<String> {
    let rec = |k: &str| k.rsplit_once("_r").map(|(r, _)| r.to_string());
    let mut recs: Vec<String> = all.keys().filter_map(|k| rec(k)).collect();
    recs.sort();
    recs.dedup();
    recs.truncate(n);
    all.keys()
        .filter(|k| rec(k).is_some_and(|r| recs.contains(&r)))
        .cloned()
        .collect()
}

/// `ctl status`'s pid of a stage (0 when it is not running).
/// The shared-memory files a process maps (from /proc), with their permission bits.
fn shared_memory_of(pid: u32) -> Vec<(String, u32)> {
    use std::os::unix::fs::PermissionsExt;
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).unwrap();
    let mut files: Vec<String> = maps
        .lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| p.starts_with("/dev/shm/"))
        .map(str::to_owned)
        .collect();
    files.sort();
    files.dedup();
    files
        .into_iter()
        .filter_map(|p| {
            let mode = std::fs::metadata(&p).ok()?.permissions().mode() & 0o777;
            Some((p, mode))
        })
        .collect()
}

fn pid_of(status: &str, stage: &str) -> u32 {
    status
        .lines()
        .find(|l| l.starts_with(&format!("{stage} ")))
        .and_then(|l| l.split("pid ").nth(1))
        .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|p| p.parse().ok())
        .unwrap_or(0)
}

/// At 20 times real time fusion's silence rule applies, and a stage starved past it is
/// decided without: the 90% fused bound holds on a loaded machine only when this test takes
/// its turn with the other timing-sensitive ones.
#[test]
fn a_killed_stage_is_respawned_and_every_reference_still_gets_one_decision() {
    let _alone = timing_sensitive();
    let f = fixture();
    let pipeline = unique_pipeline("e2e-kill");
    let out = f.root.join("kill.jsonl");
    // The affordance placed on CPU 0 at nice 5: its respawn is placed the same.
    let local =
        std::fs::read_to_string(poserefer_test_support::repo().join("launch/local.toml")).unwrap();
    let placed = local.replace(
        "name = \"affordance\"\n",
        "name = \"affordance\"\ncpus = [0]\nnice = 5\n",
    );
    assert_ne!(placed, local);
    let file = f.root.join("kill-placed.toml");
    std::fs::write(&file, placed).unwrap();
    let mut l = launch_file(
        f,
        &file,
        &pipeline,
        &f.standin,
        "20",
        &out,
        &[
            "--until-done",
            "--set",
            "pose-replay.recordings=2",
            "--set",
            "speech-replay.recordings=2",
            "--set",
            "scorer.report_period_s=0.2",
        ],
    );
    let fused = |v: &Value| v["mode"] == "fused";
    wait_for(&out, 5, fused, &l, "fused decisions before the kill");
    let before = pid_of(&ctl(&pipeline, &["status"]), "affordance");
    assert!(before > 0);
    // The shared memory it maps (iceoryx2's segments of its topics) is the launching user's
    // only: the launcher's file-creation mask is inherited by every stage.
    let shared = shared_memory_of(before);
    assert!(
        shared.len() >= 3,
        "affordance maps {} shared-memory files",
        shared.len()
    );
    for (path, mode) in &shared {
        assert_eq!(
            mode & 0o077,
            0,
            "{path}: mode {mode:o} lets others than the launching user in"
        );
    }
    assert_eq!(
        placement_of(before).unwrap(),
        ("0".to_string(), 5),
        "the placed stage"
    );
    let killed = std::process::Command::new("kill")
        .args(["-KILL", &before.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    // The launcher reaps it and starts it again (the policy of launch/local.toml).
    let start = Instant::now();
    loop {
        let after = pid_of(&ctl(&pipeline, &["status"]), "affordance");
        if after != 0 && after != before {
            assert_eq!(
                placement_of(after).unwrap(),
                ("0".to_string(), 5),
                "the respawned stage"
            );
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "affordance was not respawned"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let status = l.wait(Duration::from_secs(600));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    assert!(
        l.stderr_text().contains("affordance exited"),
        "{}",
        l.stderr_text()
    );
    let online = lines(&out);
    let all = eval(f, &f.standin, "PT_minilm", false);
    let want = first_recordings(&all, 2);
    assert_eq!(
        online.keys().cloned().collect::<Vec<_>>(),
        want,
        "one decision per reference"
    );
    let offline: BTreeMap<&str, BTreeMap<String, Value>> = [
        ("fused", all.clone()),
        (
            "pose_only",
            eval_only(f, &f.standin, "PT_minilm", Some("pose")),
        ),
        (
            "text_only",
            eval_only(f, &f.standin, "PT_minilm", Some("text")),
        ),
    ]
    .into_iter()
    .collect();
    for (id, d) in &online {
        assert_eq!(d["config"], "PT_minilm", "{id}");
        same(d, &offline[d["mode"].as_str().unwrap()][id]);
    }
    // The kill costs no fused decision (fusion waits `rejoin_grace_ms` for the respawned
    // affordance, which scores what came meanwhile; `poserefer faults` measures it and the
    // fault test asserts it): whatever is not fused was decided by the silence rule under load.
    let n = online.len();
    let fused_n = online.values().filter(|v| fused(v)).count();
    assert!(fused_n * 10 >= n * 9, "{fused_n} of {n} fused");
}

#[test]
fn a_bad_launch_file_is_refused_with_what_is_wrong() {
    let f = fixture();
    let bad = f.root.join("bad-launch.toml");
    std::fs::write(&bad, "pipeline = \"x\"\n[[stages]]\nname = \"afordance\"\n").unwrap();
    let mut c = poserefer();
    c.arg("launch").arg(&bad);
    let o = run(c, Duration::from_secs(60));
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("afordance") && e.contains("stages[0]") && e.contains("bad-launch.toml"),
        "{e}"
    );
    // A placement this host cannot give: refused by the stage's name before anything starts.
    let placed = f.root.join("bad-placement.toml");
    std::fs::write(
        &placed,
        "pipeline = \"x\"\n[[stages]]\nname = \"fusion\"\ncpus = [999]\n",
    )
    .unwrap();
    let mut c = poserefer();
    c.arg("launch").arg(&placed);
    let o = run(c, Duration::from_secs(60));
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("\"fusion\"") && e.contains("CPU 999") && e.contains("bad-placement.toml"),
        "{e}"
    );
    let mut c = poserefer();
    c.arg("launch")
        .arg(poserefer_test_support::repo().join("launch/local.toml"))
        .args(["--set", "nosuchstage.x=1"]);
    let o = run(c, Duration::from_secs(60));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nosuchstage"));
}

/// A setting a stage refuses (here a key fusion does not have) refuses the launch before any
/// stage starts: one line names the stage, the key and the reason; no stage wrote a log, no
/// decision file was made, and nothing was restarted (before, the stage was restarted five
/// times before the launch gave up). The bound is the run's hard timeout.
#[test]
fn a_refused_setting_refuses_the_launch_before_any_stage_starts() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("refused.jsonl");
    let mut c = poserefer();
    c.arg("launch")
        .arg(repo().join("launch/local.toml"))
        .args([
            "--pipeline",
            &unique_pipeline("e2e-refused"),
            "--until-done",
        ])
        .args(["--set", "fusion.report_period_s=2"])
        .arg("--decisions-out")
        .arg(&out)
        .arg("--log-dir")
        .arg(out.with_extension("logs"));
    let o = run(c, Duration::from_secs(120));
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    let errors: Vec<&str> = e.lines().filter(|l| l.starts_with("error: ")).collect();
    assert_eq!(errors.len(), 1, "{e}");
    assert!(
        errors[0].contains("fusion refuses its settings")
            && errors[0].contains("\"report_period_s\"")
            && errors[0].contains("no such setting")
            && errors[0].contains("nothing was started"),
        "{e}"
    );
    for never in ["launch: pipeline", "restarting", "exited"] {
        assert!(!e.contains(never), "{never:?}: {e}");
    }
    assert!(!out.exists(), "a decision file was made");
    assert!(!out.with_extension("logs").exists(), "a stage wrote a log");
}

/// Waits until the launcher's status line shows an external stage waiting for its source.
fn until_external_waits(l: &mut Stoppable, stage: &str) {
    let start = Instant::now();
    while !l
        .stderr_text()
        .contains(&format!("{stage} external waiting"))
    {
        assert!(
            l.running() && start.elapsed() < Duration::from_secs(120),
            "no status line with {stage} external waiting:\n{}",
            l.stderr_text()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `source` (an external pose-replay of the short data's first recording) started, the
/// launch run to its end: it saw the source come, and its decisions equal the offline
/// evaluator's, every one fused.
fn run_with_source(f: &Fixture, l: &mut Stoppable, mut source: std::process::Command, out: &Path) {
    source
        .args(["--speed", "0", "--set", "recordings=1", "--data"])
        .arg(&f.short);
    let name = out.file_stem().unwrap().to_string_lossy();
    let mut source = Stoppable::spawn(source, &f.root, &format!("{name}-source"));
    let status = l.wait(Duration::from_secs(300));
    source.stop();
    let err = l.stderr_text();
    assert!(
        status.success(),
        "launch failed:\n{err}\nsource:\n{}",
        source.stderr_text()
    );
    assert!(err.contains("launch: pose-replay (external) came"), "{err}");
    let offline = eval(f, &f.short, "PT_minilm", false);
    let online = lines(out);
    assert_eq!(
        online.keys().cloned().collect::<Vec<_>>(),
        first_recordings(&offline, 1)
    );
    for (id, d) in &online {
        assert_eq!(d["mode"], "fused", "{id}");
        same(d, &offline[id]);
    }
}

/// A launch file's `pose-replay` marked external (a lab's own source stands in for it): the
/// launcher does not start it but waits for it, showing it waiting, says when it comes, and
/// the run it feeds equals the offline evaluator's. The source here is the real stage,
/// started by the test outside the launcher with the same `--pipeline`.
#[test]
fn an_external_source_is_waited_for_and_the_run_it_feeds_equals_offline() {
    let f = fixture();
    let pipeline = unique_pipeline("e2e-ext");
    let out = f.root.join("external.jsonl");
    let local = std::fs::read_to_string(repo().join("launch/local.toml")).unwrap();
    let external = local.replace(
        "name = \"pose-replay\"\n",
        "name = \"pose-replay\"\nexternal = true\n",
    );
    assert_ne!(external, local);
    let file = f.root.join("external.toml");
    std::fs::write(&file, external).unwrap();
    let mut l = launch_file(
        f,
        &file,
        &pipeline,
        &f.short,
        "0",
        &out,
        &[
            "--until-done",
            "--status-period",
            "0.2",
            "--set",
            "speech-replay.recordings=1",
        ],
    );
    until_external_waits(&mut l, "pose-replay");
    let status = ctl(&pipeline, &["status"]);
    assert!(
        status.contains("pose-replay external waiting (pid 0, came 0 times)"),
        "{status}"
    );
    let mut source = poserefer();
    source.args(["stage", "pose-replay", "--pipeline", &pipeline]);
    run_with_source(f, &mut l, source, &out);
}

/// An external source on a host that runs no launcher (`[hosts.sensors] via = "robot"`): it
/// connects to the robot's router as a Zenoh client with its own stage certificate, the
/// router's access control admits it as that stage, the robot's stages take its topics over
/// Zenoh (mutual TLS), and the robot's launcher sees it come (its liveliness token, its
/// heartbeats over Zenoh). On loopback: "sensors" is this machine too, but every edge from it
/// is Zenoh, as from another host.
#[test]
fn an_external_source_without_a_launcher_feeds_the_pipeline_through_a_router() {
    const ON_ROBOT: [&str; 5] = [
        "scorer",
        "fusion",
        "affordance",
        "text-encoder",
        "speech-replay",
    ];
    let f = fixture();
    let id = unique_pipeline("via");
    let pipeline = unique_pipeline("e2e-via");
    let endpoint = format!("tls/127.0.0.1:{}", poserefer_test_support::free_port());
    let certs = f.root.join(format!("certs-{id}"));
    let mut text = format!(
        "pipeline = \"lab\"\ntls_dir = {:?}\n[hosts.robot]\nzenoh = \"{endpoint}\"\n\
         [hosts.sensors]\nvia = \"robot\"\n",
        certs.display().to_string()
    );
    for st in ON_ROBOT {
        text.push_str(&format!("[[stages]]\nname = \"{st}\"\nhost = \"robot\"\n"));
    }
    text.push_str("[[stages]]\nname = \"pose-replay\"\nhost = \"sensors\"\nexternal = true\n");
    let file = f.root.join(format!("{id}.toml"));
    std::fs::write(&file, text).unwrap();
    let mut c = poserefer();
    c.args(["certs", "--out"])
        .arg(&certs)
        .arg("--launch")
        .arg(&file);
    ok(&run(c, Duration::from_secs(60)), "certs");
    assert!(certs.join("pose-replay.pem").exists() && !certs.join("sensors.pem").exists());
    let out = f.root.join(format!("{id}.jsonl"));
    let mut l = launch_file(
        f,
        &file,
        &pipeline,
        &f.short,
        "0",
        &out,
        &[
            "--host",
            "robot",
            "--until-done",
            "--status-period",
            "0.2",
            "--set",
            "speech-replay.recordings=1",
        ],
    );
    until_external_waits(&mut l, "pose-replay");
    // A client of the robot's router, as a stage of a host without a router of its own is.
    let mut source = poserefer();
    source
        .args(["stage", "pose-replay", "--pipeline", &pipeline])
        .args(["--host", "sensors", "--zenoh-client"])
        .args(["--zenoh-connect", &endpoint, "--tls-dir"])
        .arg(&certs);
    for st in ON_ROBOT {
        source.args(["--place", &format!("{st}=robot")]);
    }
    run_with_source(f, &mut l, source, &out);
}

/// A non-finite, negative or absurd duration in a stage's settings is refused before the stage
/// starts, in one line naming the key, instead of panicking in `Duration::from_secs_f64`.
#[test]
fn a_non_finite_setting_is_refused_with_its_key() {
    for (stage, set) in [
        ("scorer", "report_period_s=inf"),
        ("fusion", "absent_after_ms=nan"),
        ("fusion", "rejoin_grace_ms=-1"),
        ("speech-replay", "wait_for_readers_s=1e12"),
    ] {
        let mut c = poserefer();
        c.args(["stage", stage, "--set", set]);
        let o = run(c, Duration::from_secs(60));
        let e = String::from_utf8_lossy(&o.stderr);
        let key = set.split('=').next().unwrap();
        assert!(!o.status.success(), "{stage} --set {set}: started");
        // A configuration error, which the launcher never restarts (sysexits' EX_CONFIG).
        assert_eq!(o.status.code(), Some(78), "{stage} --set {set}: {e}");
        assert!(!e.contains("panicked"), "{stage} --set {set}: {e}");
        assert!(e.contains(key), "{stage} --set {set}: {e}");
    }
}

/// Held by the tests whose outcome depends on the machine's time: the fault test, the quick
/// benchmark (which loads a core on purpose), and every test that runs in real time (where
/// fusion's silence rule decides a stage starved past 200 ms without it) or asserts a
/// wall-clock bound. Run together on two cores, each starved the other (0 decisions in the
/// benchmark's loaded window; a respawned affordance silent for 200 ms in its start-up), so
/// they take turns; the tests at full speed, decided by event time alone, still run beside
/// them.
fn timing_sensitive() -> std::sync::MutexGuard<'static, ()> {
    static ALONE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    ALONE
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The six stages `poserefer faults` faults by default.
const FAULTED: [&str; 6] = [
    "pose-replay",
    "speech-replay",
    "affordance",
    "text-encoder",
    "fusion",
    "scorer",
];

/// `poserefer faults --json` with `flags` on the fixture's stand-in and bundle, writing under
/// `out`: its report, and the process's output.
fn faults_report(f: &Fixture, out: &Path, flags: &[&str]) -> (Value, std::process::Output) {
    faults_report_of(f, "launch/local.toml", out, flags)
}

/// [`faults_report`] of another launch file of the repository.
fn faults_report_of(
    f: &Fixture,
    launch: &str,
    out: &Path,
    flags: &[&str],
) -> (Value, std::process::Output) {
    let mut c = poserefer();
    c.arg("faults")
        .args(flags)
        .arg("--json")
        .arg("--data")
        .arg(&f.standin)
        .arg("--bundle")
        .arg(&f.bundle)
        .arg("--launch")
        .arg(poserefer_test_support::repo().join(launch))
        .arg("--out")
        .arg(out);
    let o = run(c, Duration::from_secs(1200));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let report: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("{e}: {stdout}\n{}", String::from_utf8_lossy(&o.stderr)));
    (report, o)
}

/// One trial's row of a fault report: nothing lost, twice or differing (nor any of
/// `also_zero`), its faults of `kinds` in order, each noticed and recovered from.
fn assert_row_recovered(row: &str, r: &Value, kinds: &[&str], also_zero: &[&str]) {
    assert_eq!(r["trials"], 1, "{row}: {r}");
    let counts = [
        "decisions_lost",
        "decisions_duplicated",
        "decisions_differing",
    ];
    for k in counts.iter().chain(also_zero) {
        assert_eq!(r[*k], 0, "{row}: {k}: {r}");
    }
    let faults = r["faults"].as_array().unwrap();
    let got: Vec<&str> = faults
        .iter()
        .map(|g| g["kind"].as_str().unwrap_or_default())
        .collect();
    assert_eq!(got, kinds, "{row}: {r}");
    for fault in faults {
        assert!(
            fault["notice_ms"].is_number() && fault["recover_ms"].is_number(),
            "{row}: a fault not noticed or not recovered from: {fault}"
        );
    }
}

/// The stages' logs of every trial under `out` (`<trial>/logs/*.log`), each with no ERROR
/// line: how many there were.
fn logs_without_errors(out: &Path) -> usize {
    let mut scanned = 0;
    for trial in std::fs::read_dir(out).unwrap() {
        let logs = trial.unwrap().path().join("logs");
        for log in std::fs::read_dir(&logs).into_iter().flatten() {
            let log = log.unwrap().path();
            scanned += 1;
            let text = std::fs::read_to_string(&log).unwrap();
            let errors: Vec<&str> = text.lines().filter(|l| l.contains("ERROR")).collect();
            assert!(errors.is_empty(), "{}: {errors:#?}", log.display());
        }
    }
    scanned
}

/// Kill and hang every stage of a running pipeline (`poserefer faults`, one trial each, real
/// processes): nothing lost, nothing twice, no fused decision that differs from the offline
/// evaluator's, every fault noticed and recovered from, and a kill costs no fused decision (the
/// stage is respawned, rejoins, and scores what came meanwhile).
///
/// Fusion's rejoin grace is 10 s here, not the shipped 1 s: how long a respawned stage takes
/// to start is the machine's (on two cores shared with the other tests, a text-encoder's
/// start took up to 1.4 s), and that time is the benchmark's to measure against its target
/// (`poserefer faults --trials 3`, in docs/PERFORMANCE.md), never a test's.
#[test]
fn every_stage_killed_and_hung_loses_nothing_and_comes_back() {
    let _alone = timing_sensitive();
    let f = fixture();
    let out = f.root.join("faults");
    let (report, o) = faults_report(
        f,
        &out,
        &[
            "--trials",
            "1",
            "--seed",
            "7",
            "--speed",
            "20",
            "--set",
            "fusion.rejoin_grace_ms=10000",
        ],
    );
    assert_eq!(
        report["set"],
        serde_json::json!(["fusion.rejoin_grace_ms=10000"])
    );
    for st in FAULTED {
        let r = &report["stages"][st];
        assert_row_recovered(st, r, &["kill", "hang"], &[]);
        for fault in r["faults"].as_array().unwrap() {
            if fault["kind"] == "kill" {
                assert_eq!(
                    fault["degraded"], 0,
                    "{st}: decided without the killed stage: {fault}"
                );
            }
        }
    }
    // Nothing a fault does to one stage is an error in another's log (a hang's SIGSTOP and
    // SIGCONT cut the stages' waits short, and that was logged as a failed receive).
    let scanned = logs_without_errors(&out);
    assert!(
        scanned >= 6 * 6,
        "six trials of six stages' logs: {scanned}"
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// `poserefer faults` across two hosts (`launch/two-hosts.toml`, each host a network
/// namespace that the command makes), one trial each, with the shipped settings: every stage
/// of either host killed and hung, and the link between them cut for 5 s. Nothing lost,
/// nothing twice, no fused decision that differs from the offline evaluator's, and every fault
/// noticed and recovered from. How fast is the benchmark's to say (`--trials 3`, in
/// docs/PERFORMANCE.md), never this test's.
#[test]
#[ignore = "needs root and iproute2 (network namespaces); the README's test command runs it"]
fn faults_across_two_hosts_lose_nothing_and_come_back() {
    let _alone = timing_sensitive();
    let f = fixture();
    let out = f.root.join("faults-two-hosts");
    let (report, o) = faults_report_of(
        f,
        "launch/two-hosts.toml",
        &out,
        &["--trials", "1", "--seed", "7", "--speed", "20"],
    );
    assert_eq!(report["hosts"], serde_json::json!(["robot", "workstation"]));
    let rows: Vec<&String> = report["stages"].as_object().unwrap().keys().collect();
    let mut want: Vec<String> = FAULTED
        .iter()
        .map(|st| {
            let host = if *st == "text-encoder" {
                "workstation"
            } else {
                "robot"
            };
            format!("{st}@{host}")
        })
        .chain(["link".to_string()])
        .collect();
    want.sort();
    assert_eq!(rows, want.iter().collect::<Vec<_>>(), "{report}");
    for row in &want {
        let kinds: &[&str] = if row == "link" {
            &["cut"]
        } else {
            &["kill", "hang"]
        };
        assert_row_recovered(row, &report["stages"][row], kinds, &[]);
    }
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A batch run across two hosts (`poserefer faults --speed 0 --launch launch/two-hosts.toml`)
/// with each stage of either host killed in turn, once, part way through: every run ends, with
/// one decision per reference, none twice and none differing from the offline evaluator. The
/// robot's launcher restarts its run from the first recording fusion has not decided whole;
/// the workstation's text-encoder, not restarted with it, gets the cues sent again and scores
/// them (before, cues that had come before their scene filled its queue, and the run stalled).
/// Degraded decisions are the table's to show: a text-encoder killed on the other host is
/// restarted alone, and what it missed is decided without it (docs/FAULTS.md).
#[test]
#[ignore = "needs root and iproute2 (network namespaces); the README's test command runs it"]
fn a_batch_run_across_two_hosts_with_any_stage_killed_loses_nothing() {
    let f = fixture();
    let out = f.root.join("faults-two-hosts-batch");
    let (report, o) = faults_report_of(
        f,
        "launch/two-hosts.toml",
        &out,
        &["--trials", "1", "--seed", "3", "--speed", "0"],
    );
    assert_eq!(report["speed"], 0.0, "{report}");
    let rows: Vec<&String> = report["stages"].as_object().unwrap().keys().collect();
    assert_eq!(rows.len(), FAULTED.len(), "every stage, no link: {report}");
    for (row, r) in report["stages"].as_object().unwrap() {
        assert_row_recovered(row, r, &["kill"], &[]);
    }
    // Clean by faults' own measure too: nothing lost, twice or differing, every kill noticed.
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The namespaces of ours that process `pid` made (`ip netns list`).
fn namespaces_made_by(pid: u32) -> Vec<String> {
    let o = run(
        {
            let mut c = std::process::Command::new("ip");
            c.args(["netns", "list"]);
            c
        },
        Duration::from_secs(10),
    );
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| poserefer_launcher::netns::maker_of(n) == Some(pid))
        .map(str::to_string)
        .collect()
}

/// `poserefer faults` across hosts ended by a signal in the middle of a trial leaves no
/// pipeline running and, at the latest once the next pair of hosts is made, no namespace:
/// - SIGTERM ends it between two steps: it stops the trial's launchers (which stop their
///   stages) and removes its namespaces on the way out;
/// - SIGKILL cannot be handled: its launchers die with it (a parent-death signal) and stop
///   their stages, and the namespaces it left are removed when a pair is next made, since
///   their names carry the id of a process that has ended.
#[test]
#[ignore = "needs root and iproute2 (network namespaces); the README's test command runs it"]
fn faults_across_hosts_ended_by_a_signal_leaves_no_pipeline_and_no_namespace() {
    let f = fixture();
    for signal in ["TERM", "KILL"] {
        let out = f.root.join(format!("faults-sig{signal}"));
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).unwrap();
        let mut c = poserefer();
        c.args(["faults", "--stages", "pose-replay", "--trials", "1"])
            .args(["--speed", "20", "--json", "--data"])
            .arg(&f.standin)
            .arg("--bundle")
            .arg(&f.bundle)
            .arg("--launch")
            .arg(repo().join("launch/two-hosts.toml"))
            .arg("--out")
            .arg(&out);
        let mut faults = Stoppable::spawn(c, &f.root, &format!("faults-sig{signal}"));
        let pid = faults.child.id();
        // The trial's pipeline is up once its first decision is written.
        let decisions = out.join(format!("faults-{pid}-pose-replay-0/decisions.jsonl"));
        assert!(
            eventually(Duration::from_secs(600), || {
                std::fs::metadata(&decisions).is_ok_and(|m| m.len() > 0) || !faults.running()
            }) && faults.running(),
            "SIG{signal}: no decision of the trial: {}",
            faults.stderr_text()
        );
        let pipeline = poserefer_test_support::descendants(pid);
        // Two launchers, the stages of each.
        assert!(pipeline.len() >= 4, "SIG{signal}: {pipeline:?}");
        let made = namespaces_made_by(pid);
        assert_eq!(made.len(), 2, "SIG{signal}: {made:?}");
        let st = std::process::Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(pid.to_string())
            .status()
            .unwrap();
        assert!(st.success());
        let status = faults.wait(Duration::from_secs(120));
        assert!(!status.success(), "SIG{signal}: {status}");
        let left = || -> Vec<u32> {
            pipeline
                .iter()
                .copied()
                .filter(|&p| poserefer_test_support::alive(p))
                .collect()
        };
        assert!(
            eventually(Duration::from_secs(60), || left().is_empty()),
            "SIG{signal}: still running after faults ended: {:?}",
            left()
        );
        if signal == "TERM" {
            assert!(
                faults.stderr_text().contains("interrupted"),
                "{}",
                faults.stderr_text()
            );
            assert_eq!(namespaces_made_by(pid), Vec::<String>::new());
        } else {
            assert_eq!(namespaces_made_by(pid), made, "SIGKILL drops nothing");
            drop(HostPair::create("sw").unwrap_or_else(|e| panic!("namespaces: {e}")));
            assert_eq!(
                namespaces_made_by(pid),
                Vec::<String>::new(),
                "making a pair removes those of ended processes"
            );
        }
    }
}

/// A batch run (`--speed 0`, the whole stand-in) with each stage killed in turn, once, part
/// way through (`poserefer faults --speed 0`): the run restarts whole, the replays go back
/// to the first recording fusion has not decided whole, and the decisions are the fault-free
/// run's: none lost, none twice, none degraded, none differing from the offline evaluator.
/// Decided by the decisions alone (the kill comes after a share of them), so it needs no
/// timing lock.
#[test]
fn a_batch_run_with_any_stage_killed_decides_what_a_clean_one_does() {
    let f = fixture();
    let out = f.root.join("faults-batch");
    let (report, o) = faults_report(f, &out, &["--trials", "1", "--seed", "3", "--speed", "0"]);
    assert_eq!(report["speed"], 0.0, "{report}");
    for st in FAULTED {
        assert_row_recovered(
            st,
            &report["stages"][st],
            &["kill"],
            &["decisions_degraded"],
        );
    }
    // Each trial's launcher said it restarted the run, and no stage logged an error.
    let mut restarts = 0;
    for trial in std::fs::read_dir(&out).unwrap() {
        let log = trial.unwrap().path().join("launch.log");
        if let Ok(log) = std::fs::read_to_string(log) {
            restarts += log.lines().filter(|l| l.contains("batch run: ")).count();
        }
    }
    assert_eq!(restarts, 6, "one restart of the run per trial");
    assert!(logs_without_errors(&out) >= 6 * 6, "six trials of six logs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// `poserefer bench --quick` measures every section it has (the transports, paced hops, the
/// pipeline at --speed 0 and in real time) into `bench.json`, and `bench.md` is that file's
/// report.
#[test]
fn bench_quick_writes_every_section_and_its_report() {
    let _alone = timing_sensitive();
    const STAGES: [&str; 5] = [
        "pose-replay",
        "speech-replay",
        "affordance",
        "text-encoder",
        "fusion",
    ];
    let f = fixture();
    let out = f.root.join("bench");
    let mut c = poserefer();
    c.args(["bench", "--quick", "--out"])
        .arg(&out)
        .arg("--data")
        .arg(&f.standin)
        .arg("--bundle")
        .arg(&f.bundle)
        .arg("--launch")
        .arg(repo().join("launch/local.toml"));
    let o = run(c, Duration::from_secs(600));
    ok(&o, "bench --quick");
    let doc: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    for section in ["transport", "paced", "stages", "pipeline"] {
        assert!(doc.get(section).is_some(), "bench.json has no {section}");
    }
    // Each stage alone, with the figures the issue names, and its distribution for the plot.
    for stage in STAGES {
        let st = &doc["stages"][stage];
        for k in ["p50_us", "p99_us", "per_s"] {
            assert!(st[k].as_f64().unwrap() > 0.0, "stages.{stage}.{k}: {st}");
        }
        assert!(
            st["p99_us"].as_f64() >= st["p50_us"].as_f64(),
            "{stage}: {st}"
        );
        assert!(
            st["quantiles_us"].as_array().unwrap().len() > 2,
            "{stage}: {st}"
        );
    }
    let uncached = &doc["stages"]["text-encoder"]["uncached"];
    assert!(
        uncached["p50_us"].as_f64() > doc["stages"]["text-encoder"]["p50_us"].as_f64(),
        "MiniLM costs more than the cache: {uncached}"
    );
    assert_eq!(
        doc["stages"]["fusion"]["items"], doc["stages_inputs"]["references"],
        "fusion decided every reference fed"
    );
    // The launches ran on the host's CPUs, not on the one the transport driver pins itself to.
    let cpus = doc["pipeline"]["cpus"].as_array().unwrap().len();
    let host = std::thread::available_parallelism().map_or(1, |n| n.get());
    assert_eq!(
        cpus, host,
        "the pipeline ran with {cpus} of the host's {host} CPUs"
    );
    assert_eq!(doc["paced"]["rows"].as_array().unwrap().len(), 4);
    let all = eval(f, &f.standin, "PT_minilm", false);
    let fast = &doc["pipeline"]["speed0"];
    assert_eq!(
        fast["decisions"].as_u64().unwrap() as usize,
        all.len(),
        "one decision per reference at --speed 0"
    );
    assert!(fast["times_real_time"].as_f64().unwrap() > 1.0, "{fast}");
    // Where the time goes: every stage's own figures, from its exit summary.
    for stage in STAGES {
        let st = &fast["stages"][stage];
        assert!(st["work_items"].as_u64().unwrap() > 0, "{stage}: {st}");
        assert!(st["busy_fraction"].as_f64().is_some(), "{stage}: {st}");
    }
    let live = &doc["pipeline"]["speed1"];
    assert!(live["decisions"].as_u64().unwrap() >= 1, "{live}");
    assert!(live["p50_ms"].as_f64().unwrap() > 0.0, "{live}");
    // Under a competing load with the stages placed away from it (this host has 2 CPUs).
    let loaded = &doc["pipeline"]["speed1_under_load"]["placed"];
    assert!(loaded["decisions"].as_u64().unwrap() >= 1, "{loaded}");
    assert!(
        loaded["placement"].as_str().unwrap().contains("busy loop"),
        "{loaded}"
    );
    let counted = fast["decisions_over_time"].as_array().unwrap();
    assert_eq!(
        counted.last().unwrap()[1].as_f64(),
        fast["decisions"].as_f64(),
        "the throughput series ends at every decision"
    );
    for plot in ["stages-latency.svg", "pipeline-throughput.svg"] {
        let svg = std::fs::read_to_string(out.join(plot)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("</svg>"), "{plot}");
    }
    let mut c = poserefer();
    c.arg("bench")
        .arg("--markdown-of")
        .arg(out.join("bench.json"));
    let md = run(c, Duration::from_secs(60));
    ok(&md, "bench --markdown-of");
    let written = std::fs::read_to_string(out.join("bench.md")).unwrap();
    assert_eq!(String::from_utf8_lossy(&md.stdout), written);
    for heading in [
        "## Each stage alone",
        "## The pipeline as processes",
        "## Plots",
    ] {
        assert!(written.contains(heading), "{heading}: {written}");
    }
}

/// `poserefer show` draws the paper's Figure 1 for a reference: the room's boxes with their
/// categories, the skeleton, both arms' rays and the head's, the utterance with its phrase
/// marked, the target, and with a bundle the five best candidates with each pathway's scores.
/// Bad input is refused with what was wrong.
#[test]
fn show_draws_figure_one_for_a_reference() {
    let f = fixture();
    let decided = eval(f, &f.standin, "PT_minilm", false);
    let (id, decision) = decided.iter().next().unwrap();
    let record: Value = std::fs::read_to_string(f.standin.join("annotations/references.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|r| r["reference_id"] == id.as_str())
        .unwrap();
    let out = f.root.join("figure1.svg");
    let mut c = poserefer();
    c.args(["show", "--data"])
        .arg(&f.standin)
        .args(["--ref", id, "--config", "PT_minilm", "--bundle"])
        .arg(&f.bundle)
        .arg("--out")
        .arg(&out);
    ok(&run(c, Duration::from_secs(300)), "show");
    let svg = std::fs::read_to_string(&out).unwrap();
    assert!(
        svg.starts_with("<svg") || svg.contains("<svg"),
        "not an SVG"
    );
    let target = record["object_id"].as_str().unwrap();
    for needle in [
        id.as_str(),
        &format!("target: {target}"),
        &format!("[{}]", record["phrase"].as_str().unwrap()),
        "top-5 of PT_minilm",
        "left arm",
        "right arm",
        "head",
        "from above",
        "in perspective",
    ] {
        assert!(
            svg.contains(&xml_escaped(needle)),
            "the picture lacks {needle:?}"
        );
    }
    // The five it lists are the fused model's first five, as eval ranks them.
    let ranked: Vec<&str> = decision["ranked"]
        .as_array()
        .unwrap()
        .iter()
        .take(5)
        .map(|v| v.as_str().unwrap())
        .collect();
    for (i, cand) in ranked.iter().enumerate() {
        assert!(
            svg.contains(&xml_escaped(&format!("{}. ", i + 1)))
                && svg.contains(&xml_escaped(&format!("({cand}):"))),
            "rank {} ({cand}) missing",
            i + 1
        );
    }
    // Bones, rays and box edges are lines: many of them.
    assert!(
        svg.matches("<polyline").count() > 100,
        "too few lines drawn"
    );

    // Without a bundle: the scene alone, saying how to get the scores.
    let bare = f.root.join("figure1-bare.svg");
    let mut c = poserefer();
    c.args(["show", "--data"])
        .arg(&f.standin)
        .args(["--ref", id, "--out"])
        .arg(&bare);
    ok(&run(c, Duration::from_secs(120)), "show without a bundle");
    assert!(
        std::fs::read_to_string(&bare)
            .unwrap()
            .contains("pass --bundle")
    );

    // Bad input: named, never a panic.
    for (args, needle) in [
        (vec!["--ref", "no-such-reference"], "no record has this id"),
        (
            vec![
                "--ref",
                id.as_str(),
                "--config",
                "NoSuchConfig",
                "--bundle",
                f.bundle.to_str().unwrap(),
            ],
            "NoSuchConfig",
        ),
    ] {
        let mut c = poserefer();
        c.args(["show", "--data"])
            .arg(&f.standin)
            .args(&args)
            .arg("--out")
            .arg(f.root.join("bad.svg"));
        let o = run(c, Duration::from_secs(120));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(needle) && !err.contains("panicked"),
            "{err}"
        );
    }
    let mut c = poserefer();
    c.args(["show", "--data"])
        .arg(&f.standin)
        .args(["--ref", id, "--out"])
        .arg(f.root.join("figure1.gif"));
    let o = run(c, Duration::from_secs(120));
    assert!(
        !o.status.success()
            && String::from_utf8_lossy(&o.stderr).contains("SVG (.svg) or PNG (.png)")
    );

    // The same picture as a PNG: 1600 x 940, and far from blank (a white PNG of that size
    // compresses to a few kilobytes).
    let png = f.root.join("figure1.png");
    let mut c = poserefer();
    c.args(["show", "--data"])
        .arg(&f.standin)
        .args(["--ref", id, "--bundle"])
        .arg(&f.bundle)
        .args(["--config", "PT_minilm", "--out"])
        .arg(&png);
    ok(&run(c, Duration::from_secs(300)), "show as PNG");
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    assert_eq!((be(16), be(20)), (1600, 940), "the PNG's size");
    assert!(bytes.len() > 60_000, "{} bytes: nearly blank", bytes.len());
}

/// Text as an SVG file holds it.
fn xml_escaped(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

/// What a recording holds, read with this project's reader: each topic's schema name,
/// encoding and count; the decisions (decoded) and the Foxglove JSON messages.
#[derive(Default)]
struct Recording {
    topics: BTreeMap<String, (String, String, usize)>,
    decisions: Vec<String>,
    foxglove: BTreeMap<String, Vec<Value>>,
    last_log_time: u64,
    scan: poserefer_recorder::read::Scan,
}

fn read_recording(path: &Path) -> Recording {
    use poserefer_runtime::messages as msg;
    let mut r = Recording::default();
    let scan = poserefer_recorder::read::scan(path, |m| {
        let e = r
            .topics
            .entry(m.topic.to_string())
            .or_insert_with(|| (m.schema.to_string(), m.encoding.to_string(), 0));
        e.2 += 1;
        r.last_log_time = r.last_log_time.max(m.log_time);
        if m.topic == "decisions" {
            let d = msg::decode_box::<msg::Decision>(m.data)
                .unwrap_or_else(|e| panic!("a recorded decision: {e}"));
            r.decisions.push(d.reference_id.as_str().to_string());
        }
        if m.encoding == "json" {
            let v: Value = serde_json::from_slice(m.data)
                .unwrap_or_else(|e| panic!("{}: not JSON: {e}", m.topic));
            r.foxglove.entry(m.topic.to_string()).or_default().push(v);
        }
        std::ops::ControlFlow::Continue(())
    })
    .unwrap_or_else(|e| panic!("{e}"));
    r.scan = scan;
    r
}

/// The decisions in `out` are `expected`'s, reference by reference (`same`), each once.
fn same_decisions(
    out: &Path,
    expected: &BTreeMap<String, Value>,
    what: &str,
) -> BTreeMap<String, Value> {
    let got = lines(out);
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        expected.keys().collect::<Vec<_>>(),
        "{what}: not the expected references"
    );
    for (id, d) in &got {
        same(d, &expected[id]);
    }
    got
}

/// `poserefer replay` of `recs` (one run's files, in order) with the rest of the pipeline.
fn replay(f: &Fixture, recs: &[&Path], speed: &str, out: &Path) -> std::process::Output {
    let mut c = poserefer();
    c.arg("replay")
        .args(recs)
        .args(["--speed", speed, "--launch"])
        .arg(repo().join("launch/replay.toml"))
        .arg("--bundle")
        .arg(&f.bundle)
        .args(["--config", "PT_minilm", "--until-done", "--pipeline"])
        .arg(unique_pipeline("e2e-replay"))
        .arg("--decisions-out")
        .arg(out)
        .arg("--log-dir")
        .arg(out.with_extension("logs"));
    run(c, Duration::from_secs(600))
}

#[test]
fn a_recorded_run_replays_to_the_same_decisions() {
    use poserefer_runtime::messages::{self as msg, Wire};
    let f = fixture();
    let out = f.root.join("recorded.jsonl");
    let rec = f.root.join("recorded.mcap");
    let mut l = launch(
        f,
        &unique_pipeline("e2e-rec"),
        &f.standin,
        "0",
        &out,
        &[
            "--until-done",
            "--set",
            "pose-replay.recordings=3",
            "--set",
            "speech-replay.recordings=3",
            "--record",
            rec.to_str().unwrap(),
        ],
    );
    let status = l.wait(Duration::from_secs(600));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    let recorded_run = lines(&out);
    assert!(recorded_run.len() >= 20, "{} decisions", recorded_run.len());

    // The file is whole, has every edge of the graph as a wire channel with its type's
    // schema, and every decision of the run.
    let r = read_recording(&rec);
    assert!(
        r.scan.complete && r.scan.tail.is_none(),
        "the recording is not whole: {:?}",
        r.scan
    );
    for (topic, _, _) in poserefer_runtime::stage::GRAPH {
        let (schema, encoding, n) = r
            .topics
            .get(*topic)
            .unwrap_or_else(|| panic!("no channel {topic} in the recording"));
        assert_eq!(encoding, poserefer_recorder::file::WIRE_ENCODING, "{topic}");
        assert!(schema.starts_with("poserefer/"), "{topic}: schema {schema}");
        assert!(*n > 0, "{topic}: no message");
    }
    assert_eq!(r.topics["pose-frames"].0, msg::PoseFrame::TYPE_NAME);
    assert_eq!(r.topics["decisions"].0, msg::Decision::TYPE_NAME);
    let mut ids = r.decisions.clone();
    ids.sort();
    assert_eq!(
        ids,
        recorded_run.keys().cloned().collect::<Vec<_>>(),
        "the recording's decisions are the run's, each once"
    );
    // The Foxglove rendition: a room per recording, the speaker, a log line per decision.
    let fox = |t: &str| r.foxglove.get(t).map_or(&[][..], Vec::as_slice);
    assert_eq!(fox("/foxglove/decisions").len(), recorded_run.len());
    for log in fox("/foxglove/decisions") {
        let m = log["message"].as_str().unwrap();
        let id = m.split(' ').next().unwrap();
        assert!(
            recorded_run.contains_key(id),
            "a log line of no decision: {m}"
        );
        let top = recorded_run[id]["ranked"][0].as_str().unwrap();
        assert!(m.contains(top), "{m}: not its top choice {top}");
    }
    assert!(fox("/foxglove/scene").len() >= 3);
    assert!(
        fox("/foxglove/scene")
            .iter()
            .all(|s| s["entities"].as_array().is_some_and(|e| !e.is_empty()))
    );
    assert!(fox("/foxglove/skeleton").len() > 100);
    assert!(fox("/foxglove/decision").len() == recorded_run.len());

    // The MCAP project's own reader opens it too, with the same channels and counts.
    let py = require("python3 with pip and PyPI (mcap)", python_with_mcap());
    let mut c = std::process::Command::new(py);
    c.arg(repo().join("stages/recorder/python/mcap_summary.py"))
        .arg(&rec);
    let o = run(c, Duration::from_secs(120));
    ok(&o, "mcap_summary.py");
    let theirs: Value = serde_json::from_slice(&o.stdout).unwrap();
    for (topic, (schema, encoding, n)) in &r.topics {
        let c = &theirs["channels"][topic];
        assert_eq!(c["messages"].as_u64(), Some(*n as u64), "{topic}");
        assert_eq!(c["schema_name"], schema.as_str(), "{topic}");
        assert_eq!(c["message_encoding"], encoding.as_str(), "{topic}");
    }
    assert_eq!(
        theirs["channels"]["/foxglove/scene"]["schema_encoding"],
        "jsonschema"
    );
    assert_eq!(
        theirs["statistics"]["messages"].as_u64(),
        Some(r.scan.messages)
    );

    // Replayed in place of the two replays, as fast as the stages take it and at the
    // recorded pace: the same decisions, reference by reference.
    for speed in ["0", "1"] {
        let rout = f.root.join(format!("replayed-{speed}.jsonl"));
        // At the recorded pace fusion's silence rule applies, and every decision must be fused.
        let _alone = (speed == "1").then(timing_sensitive);
        let o = replay(f, &[&rec], speed, &rout);
        ok(&o, &format!("replay --speed {speed}"));
        let replayed = same_decisions(&rout, &recorded_run, &format!("--speed {speed}"));
        for (id, d) in &replayed {
            assert_eq!(d["mode"], "fused", "--speed {speed}: {id}");
        }
    }

    // A file that is not a recording is refused by name, and nothing starts.
    let bad = f.root.join("not-a-recording.mcap");
    std::fs::write(&bad, b"PREF and then nothing of MCAP").unwrap();
    let o = replay(f, &[&bad], "0", &f.root.join("never.jsonl"));
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("not-a-recording.mcap") && err.contains("not an MCAP file"),
        "{err}"
    );
    assert!(!f.root.join("never.jsonl").exists());
}

/// A recording this build cannot replay is refused with its path and what is wrong, before
/// the launch starts anything: another version's schema on a replayed topic, and files that
/// hold nothing for one of the two replays (its stages would wait for ever).
#[test]
fn a_recording_this_build_cannot_replay_is_refused_before_anything_starts() {
    use poserefer_recorder::file::McapFile;
    use poserefer_runtime::messages::{self as msg, example as ex};
    let f = fixture();
    let write = |name: &str, fill: &dyn Fn(&mut McapFile)| -> PathBuf {
        let mut file = McapFile::create(&f.root.join(name), 1 << 16, &BTreeMap::new()).unwrap();
        fill(&mut file);
        file.finish().unwrap()
    };
    let scene = |file: &mut McapFile| {
        let c = file.add_wire::<msg::SceneGraph>("scene").unwrap();
        let m = ex::scene_graph(1, 4);
        file.write(c, 1, 1, msg::encode(&m)).unwrap();
    };
    let cue = |file: &mut McapFile| {
        let c = file.add_wire::<msg::ReferenceCue>("cues").unwrap();
        file.write(c, 2, 2, msg::encode(&ex::reference_cue(2)))
            .unwrap();
    };
    // Frames of another layout: a wire type that is not this build's PoseFrame on their topic.
    let foreign = write("foreign-schema.mcap", &|file| {
        scene(file);
        cue(file);
        let c = file.add_wire::<msg::Decision>("pose-frames").unwrap();
        file.write(c, 3, 3, msg::encode(&ex::decision(3))).unwrap();
    });
    // The same, cut short as a killed recorder leaves a file: no summary, so read through.
    let foreign_cut = f.root.join("foreign-schema-cut.mcap");
    std::fs::copy(&foreign, &foreign_cut).unwrap();
    let cut = std::fs::OpenOptions::new()
        .write(true)
        .open(&foreign_cut)
        .unwrap();
    cut.set_len(cut.metadata().unwrap().len() - 100).unwrap();
    // The replay judges the whole file by its summary and the cut one by reading it through.
    use poserefer_recorder::read::channel_counts;
    let frames = channel_counts(&foreign).unwrap().expect("a summary");
    assert!(
        frames
            .iter()
            .any(|c| c.topic == "pose-frames" && c.messages == 1)
    );
    assert_eq!(channel_counts(&foreign_cut).unwrap(), None);
    // Nothing of speech-replay's topics: only a scene.
    let speechless = write("speechless.mcap", &|file| scene(file));
    // Both replays' messages, but the frames' end mark in Foxglove's JSON, not the wire.
    let json = write("json-marks.mcap", &|file| {
        scene(file);
        cue(file);
        let c = file
            .add_json("pose-end", "poserefer/EndOfRecording/v1", "{}")
            .unwrap();
        file.write(c, 4, 4, b"{}").unwrap();
    });
    let wrong_frames = format!(
        "topic \"pose-frames\" has schema {:?}, this build replays {:?}",
        <msg::Decision as msg::Wire>::TYPE_NAME,
        <msg::PoseFrame as msg::Wire>::TYPE_NAME
    );
    let cases = [
        (&foreign, wrong_frames.clone()),
        (&foreign_cut, wrong_frames),
        (
            &speechless,
            "no message of speech-replay (cues, ground-truth, cues-end)".to_string(),
        ),
        (
            &json,
            "topic \"pose-end\" has message encoding \"json\"".to_string(),
        ),
    ];
    for (file, why) in cases {
        let out = f.root.join("refused.jsonl");
        let o = replay(f, &[file], "0", &out);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success(),
            "{} was replayed: {err}",
            file.display()
        );
        assert!(
            err.contains(&file.display().to_string()) && err.contains(&why),
            "{}: wanted {why:?} in:\n{err}",
            file.display()
        );
        // Refused before the launch: no stage wrote a log, no decision file was made.
        assert!(!out.exists(), "{}", file.display());
        assert!(!out.with_extension("logs").exists(), "{}", file.display());
    }
}

#[test]
fn a_killed_recorder_loses_at_most_its_last_chunk_and_a_new_file_records_the_rest() {
    // Real time, and the killed file's end within 2 s of the kill.
    let _alone = timing_sensitive();
    let f = fixture();
    let pipeline = unique_pipeline("e2e-reckill");
    let out = f.root.join("reckill.jsonl");
    let rec = f.root.join("reckill.mcap");
    // In real time, so that the run lasts well past the kill.
    let mut l = launch(
        f,
        &pipeline,
        &f.short,
        "1",
        &out,
        &[
            "--until-done",
            "--set",
            "pose-replay.recordings=1",
            "--set",
            "speech-replay.recordings=1",
            "--record",
            rec.to_str().unwrap(),
        ],
    );
    wait_for(
        &out,
        2,
        |_| true,
        &l,
        "decisions before the recorder's kill",
    );
    let before = pid_of(&ctl(&pipeline, &["status"]), "recorder");
    assert!(before > 0);
    let killed_at = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let killed = std::process::Command::new("kill")
        .args(["-KILL", &before.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = l.wait(Duration::from_secs(300));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    let run_decisions = lines(&out);

    // The killed recorder's file: no summary, read up to its partial last chunk, and what it
    // holds reaches to within a chunk's time (flush_ms, 500 ms) of the kill (2 s allowed: the
    // kill and the last flush race, and CI is loaded).
    let first = read_recording(&rec);
    assert!(
        !first.scan.complete,
        "a killed recorder cannot have finished"
    );
    assert!(first.topics.contains_key("pose-frames"));
    let lost_ms = killed_at.saturating_sub(first.last_log_time) as f64 / 1e6;
    assert!(
        lost_ms < 2000.0,
        "the killed file ends {lost_ms:.0} ms before the kill"
    );
    // The respawned recorder wrote a new file beside it, whole, which begins with the recent
    // past its inputs keep: between the two, every decision of the run.
    let second = read_recording(&f.root.join("reckill.1.mcap"));
    assert!(second.scan.complete, "{:?}", second.scan);
    let mut both: Vec<String> = first.decisions.clone();
    both.extend(second.decisions.iter().cloned());
    both.sort();
    both.dedup();
    assert_eq!(
        both,
        run_decisions.keys().cloned().collect::<Vec<_>>(),
        "the two files hold every decision"
    );

    // Given both files, in order, the replay sends each recorded message once (the second
    // file begins with what the first holds) and the run replays to the same decisions.
    let second_path = f.root.join("reckill.1.mcap");
    let rout = f.root.join("reckill-replayed.jsonl");
    let o = replay(f, &[&rec, &second_path], "0", &rout);
    ok(&o, "replay of both files");
    let summaries: Vec<Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|s| s.get("files").is_some())
        .collect();
    assert_eq!(summaries.len(), 2, "one summary per replay: {summaries:?}");
    for s in &summaries {
        assert_eq!(s["files"].as_array().map(Vec::len), Some(2), "{s}");
        assert!(
            s["repeated"].as_u64() > Some(0),
            "the second file repeats none of the first: {s}"
        );
        // An `--until-done` run stops once every reference is decided, mostly before the
        // replays' end marks: what the files do not close, the replay closes (the recording
        // and the stream), or `--until-done` would never end.
        let mark = if s["stage"] == "pose-replay" {
            "pose-end"
        } else {
            "cues-end"
        };
        let recorded = first.topics.contains_key(mark) || second.topics.contains_key(mark);
        if !recorded {
            assert_eq!(s["marks_added"].as_u64(), Some(2), "{s}");
        }
    }
    same_decisions(&rout, &run_decisions, "the two files replayed");
}

#[test]
fn the_live_view_sends_the_room_the_speaker_and_every_decision() {
    use poserefer_recorder::viewer::Viewer;
    let f = fixture();
    let pipeline = unique_pipeline("e2e-live");
    let out = f.root.join("live.jsonl");
    let port = poserefer_test_support::free_port();
    let addr = format!("127.0.0.1:{port}");
    // The recorder waits for a viewer before it says it is running, so the replays (which wait
    // for their readers) start once the viewer watches: every decision is seen live.
    let mut l = launch(
        f,
        &pipeline,
        &f.short,
        "0",
        &out,
        &[
            "--until-done",
            "--set",
            "pose-replay.recordings=2",
            "--set",
            "speech-replay.recordings=2",
            "--live",
            &addr,
            "--set",
            "recorder.wait_for_viewer_s=120",
        ],
    );
    let mut v = Viewer::connect(&format!("ws://{addr}"), Duration::from_secs(120))
        .unwrap_or_else(|e| panic!("{e}\n{}", l.stderr_text()));
    let mut got: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    let start = Instant::now();
    loop {
        match v.next(Duration::from_millis(200)) {
            Ok(Some(m)) => got.entry(m.topic).or_default().push(m.json),
            Ok(None) => {}
            // The launch ended and the recorder with it.
            Err(_) => break,
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "the live view did not end"
        );
    }
    let status = l.wait(Duration::from_secs(60));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    let decisions = lines(&out);
    assert!(!decisions.is_empty());
    let mut topics: Vec<&str> = v.topics();
    topics.sort_unstable();
    assert_eq!(
        topics,
        [
            "/foxglove/decision",
            "/foxglove/decisions",
            "/foxglove/scene",
            "/foxglove/skeleton"
        ]
    );
    let seen = |t: &str| got.get(t).map_or(0, Vec::len);
    // Every decision, as a log line naming its reference and a highlight of its choices.
    let mut logged: Vec<String> = got
        .get("/foxglove/decisions")
        .into_iter()
        .flatten()
        .map(|v| {
            let m = v["message"].as_str().unwrap_or_default();
            m.split(' ').next().unwrap_or_default().to_string()
        })
        .collect();
    logged.sort();
    assert_eq!(logged, decisions.keys().cloned().collect::<Vec<_>>());
    assert_eq!(seen("/foxglove/decision"), decisions.len());
    // The rooms (the first is sent again when the viewer subscribes), and the speaker.
    assert!(seen("/foxglove/scene") >= 2, "{}", seen("/foxglove/scene"));
    for s in &got["/foxglove/scene"] {
        assert!(s["entities"].as_array().is_some_and(|e| !e.is_empty()));
    }
    assert!(
        seen("/foxglove/skeleton") > 10,
        "{}",
        seen("/foxglove/skeleton")
    );
    let lines_of_speaker = &got["/foxglove/skeleton"][0]["entities"][0]["lines"];
    assert!(lines_of_speaker.as_array().is_some_and(|l| l.len() >= 3));
}
