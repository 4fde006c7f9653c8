#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Real MM-Conv data end to end (issue 13), as a user with the published releases would try it:
//! a bundle trained only on the stand-in, evaluated on a dataset built from the published
//! evaluation records.
//!
//! What is real and what is made here: the 40 records (`method/tests/fixtures/
//! mmconv_eval_sample_209.json`: recordings, utterances, phrases, timings and object ids, as
//! published, copied unchanged) are real. The scene of room FloorPlan209 is made by this test:
//! the challenge's scene file is not in the repository, so the scene holds exactly the object
//! ids the records name, with made-up boxes and an empty `category` (the reader then takes the
//! category from the id). Text-only evaluation needs ids and categories, not geometry. There is
//! no motion: the public releases have none. Nothing is fitted to these records; the test
//! checks only what is scored and how, never how well.
//!
//! The bundle's stand-in is generated from the shipped catalogue without its `Fireplace` and
//! `FertilityStatue` kinds, so that the real room has categories the bundle never saw, as
//! real rooms have for any stand-in (1 epoch: the test needs a bundle, not a good one).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use poserefer_test_support::{poserefer, repo, run, shared_fixture_dir, small_synth_config};
use serde_json::Value;

const TIMEOUT: Duration = Duration::from_secs(900);

/// The categories of the real room that the bundle's stand-in lacks.
const UNSEEN: [&str; 2] = ["fertility statue", "fireplace"];

struct Fixture {
    root: PathBuf,
    standin: PathBuf,
    real: PathBuf,
    /// T_minilm, T and PT_minilm: five folds and the all-rooms model each.
    bundle: PathBuf,
    /// T_minilm: the five folds only.
    folds_only: PathBuf,
}

struct Out {
    ok: bool,
    stdout: String,
    stderr: String,
}

/// `poserefer ARGS`, with `stdin` on its standard input, under a hard timeout.
fn poserefer_run(args: &[&str], stdin: Option<&str>) -> Out {
    let mut cmd = poserefer();
    cmd.args(args);
    let o = match stdin {
        None => run(cmd, TIMEOUT),
        Some(text) => {
            use std::io::{Read, Write};
            use std::process::Stdio;
            let child = cmd
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            // Killed and reaped if the test fails on the way.
            let mut child = poserefer_test_support::Reaped(child);
            child
                .0
                .stdin
                .take()
                .unwrap()
                .write_all(text.as_bytes())
                .unwrap();
            let mut status = None;
            let exited = poserefer_test_support::eventually(TIMEOUT, || {
                status = child.0.try_wait().unwrap();
                status.is_some()
            });
            assert!(exited, "poserefer {args:?} did not finish in {TIMEOUT:?}");
            // The outputs are small: they fit the pipes, read once the child is gone.
            let (mut stdout, mut stderr) = (Vec::new(), Vec::new());
            child
                .0
                .stdout
                .take()
                .unwrap()
                .read_to_end(&mut stdout)
                .unwrap();
            child
                .0
                .stderr
                .take()
                .unwrap()
                .read_to_end(&mut stderr)
                .unwrap();
            poserefer_test_support::Output {
                status: status.unwrap(),
                stdout,
                stderr,
            }
        }
    };
    Out {
        ok: o.status.success(),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

fn ok(args: &[&str]) -> Out {
    let o = poserefer_run(args, None);
    assert!(o.ok, "poserefer {args:?} failed:\n{}", o.stderr);
    o
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn records() -> serde_json::Map<String, Value> {
    let path = repo().join("method/tests/fixtures/mmconv_eval_sample_209.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The real records as published, with a made scene of the ids they name, and no motion.
fn real_dataset(dir: &Path) -> PathBuf {
    let out = dir.join("mmconv-209");
    std::fs::create_dir_all(out.join("annotations")).unwrap();
    std::fs::create_dir_all(out.join("scenes")).unwrap();
    std::fs::copy(
        repo().join("method/tests/fixtures/mmconv_eval_sample_209.json"),
        out.join("annotations/mmconv_eval_sample_209.json"),
    )
    .unwrap();
    let mut scene = serde_json::Map::new();
    for (i, r) in records().values().enumerate() {
        let id = r["object_id"].as_str().unwrap();
        // Made-up geometry: boxes in a row (text-only scoring never reads it).
        scene.entry(id.to_string()).or_insert_with(|| {
            serde_json::json!({"bbox_center": [0.5 * i as f64, 0.5, 1.0], "bbox_size": [0.4, 0.4, 0.4], "volume_total": 0.064, "category": ""})
        });
    }
    std::fs::write(
        out.join("scenes/FloorPlan209.json"),
        Value::Object(scene).to_string(),
    )
    .unwrap();
    let meta = serde_json::json!({
        "dataset": "mmconv-eval-sample-209",
        "description": "the published evaluation records of room 209; scene made from their object ids; no motion",
        "fps": 30.0,
        "joint_layout": "smplx55",
        "rooms": [{"room_id": "FloorPlan209", "scene": "scenes/FloorPlan209.json"}],
        "annotations": [{"format": "mmconv_eval", "path": "annotations/mmconv_eval_sample_209.json"}],
    });
    std::fs::write(out.join("metadata.json"), meta.to_string()).unwrap();
    out
}

/// The shipped catalogue without the kinds whose first label is in `drop`.
fn catalogue_without(dir: &Path, drop: &[&str]) -> PathBuf {
    let text = std::fs::read_to_string(repo().join("configs/objects.toml")).unwrap();
    let mut blocks = text.split("[[object]]");
    let head = blocks.next().unwrap().to_string();
    let mut out = head;
    let mut dropped = 0;
    for b in blocks {
        if drop
            .iter()
            .any(|l| b.contains(&format!("labels = [\"{l}\"")))
        {
            dropped += 1;
            continue;
        }
        out.push_str("[[object]]");
        out.push_str(b);
    }
    assert_eq!(
        dropped,
        drop.len(),
        "configs/objects.toml lacks one of {drop:?}"
    );
    let path = dir.join("objects-without.toml");
    std::fs::write(&path, out).unwrap();
    path
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = shared_fixture_dir("real-data");
        let cfg = small_synth_config(&root, "small", 120, false);
        let objects = catalogue_without(&root, &["Fireplace", "FertilityStatue"]);
        let standin = root.join("standin");
        ok(&[
            "synth",
            "--out",
            s(&standin),
            "--seed",
            "7",
            "--config",
            s(&cfg),
            "--objects",
            s(&objects),
        ]);
        let bundle = root.join("bundle");
        ok(&[
            "train",
            "--config",
            "T_minilm",
            "T",
            "PT_minilm",
            "--data",
            s(&standin),
            "--out",
            s(&bundle),
            "--folds",
            "all",
            "--epochs",
            "1",
        ]);
        let folds_only = root.join("folds-only");
        ok(&[
            "train",
            "--config",
            "T_minilm",
            "--data",
            s(&standin),
            "--out",
            s(&folds_only),
            "--epochs",
            "1",
        ]);
        let real = real_dataset(&root);
        Fixture {
            root,
            standin,
            real,
            bundle,
            folds_only,
        }
    })
}

/// `poserefer eval` with `args`: the summary and the decision lines.
fn eval(f: &Fixture, name: &str, args: &[&str]) -> (Value, Vec<Value>, String) {
    let decisions = f.root.join(format!("{name}.jsonl"));
    let mut all = vec!["eval", "--bundle", s(&f.bundle)];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--decisions-out", s(&decisions)]);
    let o = ok(&all);
    let summary: Value = serde_json::from_str(o.stdout.trim()).unwrap();
    let lines = std::fs::read_to_string(&decisions)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (summary, lines, o.stderr)
}

/// The references a text-only evaluation of the real records must score: every record whose
/// target is an object (not the wall, the floor or the room) and that has text.
fn real_references() -> usize {
    let structure = ["Wall", "floor", "room"];
    let n = records()
        .values()
        .filter(|r| !structure.contains(&r["object_id"].as_str().unwrap()))
        .filter(|r| {
            !r["utterance"].as_str().unwrap().trim().is_empty()
                && !r["phrase"].as_str().unwrap().trim().is_empty()
        })
        .count();
    assert_eq!(n, 37, "the fixture changed");
    n
}

/// Candidates of the made scene: its ids, less the structure.
fn real_candidates() -> usize {
    let ids: BTreeSet<String> = records()
        .values()
        .map(|r| r["object_id"].as_str().unwrap().to_string())
        .collect();
    ids.iter()
        .filter(|id| !["Wall", "floor", "room"].contains(&id.as_str()))
        .count()
}

#[test]
fn vocab_normalises_every_real_id_of_the_issue_from_arguments_and_stdin() {
    let table = [
        ("Floor_Lamp_9", "floor lamp"),
        ("Tennis_Racquet_4", "tennis racquet"),
        ("Teddy_Bear_1", "teddy bear"),
        ("Dog_Statue_1", "dog statue"),
        ("Hand_Statue_2", "hand statue"),
        ("Painting1", "painting"),
        ("Window2_debaf983", "window"),
        ("HousePlant1Large", "house plant"),
        ("garbageCan1", "garbage can"),
        ("Windows", "window"),
    ];
    let ids: Vec<&str> = table.iter().map(|(id, _)| *id).collect();
    let mut args = vec!["vocab"];
    args.extend(&ids);
    let from_args = ok(&args).stdout;
    let stdin = format!("{}\n\n  Wall  \n", ids.join("\n"));
    let o = poserefer_run(&["vocab"], Some(&stdin));
    assert!(o.ok, "{}", o.stderr);
    let lines: Vec<Value> = o
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), table.len() + 1, "a blank line is skipped");
    assert_eq!(
        from_args.lines().count(),
        table.len(),
        "one line per argument"
    );
    for ((id, category), (line, arg_line)) in table.iter().zip(lines.iter().zip(from_args.lines()))
    {
        assert_eq!(line["id"], *id);
        assert_eq!(line["category"], *category, "{id}");
        assert_eq!(line["structure"], false, "{id}");
        assert_eq!(serde_json::from_str::<Value>(arg_line).unwrap(), *line);
    }
    let wall = &lines[table.len()];
    assert_eq!(
        (&wall["id"], &wall["category"], &wall["structure"]),
        (&"Wall".into(), &"wall".into(), &true.into()),
        "the id is trimmed"
    );
}

#[test]
fn a_standin_bundle_scores_every_real_reference_text_only_with_unseen_categories() {
    let f = fixture();
    let n = real_references();
    let (summary, lines, err) = eval(
        f,
        "real-T_minilm",
        &["--data", s(&f.real), "--config", "T_minilm"],
    );
    let r = &summary["results"][0];
    assert_eq!(r["config"], "T_minilm");
    assert_eq!(r["mode"], "text_only");
    assert_eq!(
        r["n"].as_u64(),
        Some(n as u64),
        "every reference scored: {summary}"
    );
    assert!(r["top1"].as_f64().is_some());
    assert_eq!(summary["unseen_categories"], serde_json::json!(UNSEEN));
    assert!(
        r.get("unseen_fallback").is_none(),
        "frozen MiniLM needs no fallback"
    );
    // Real data is not the bundle's training set: the all-rooms model, said and why.
    assert_eq!(r["model"], "all");
    assert!(
        r["model_reason"]
            .as_str()
            .unwrap()
            .contains("not the bundle's training set"),
        "{r}"
    );
    assert!(
        err.contains("T_minilm: scored by the model trained on every room")
            && err.contains("fireplace"),
        "{err}"
    );
    assert_eq!(lines.len(), n);
    let candidates = real_candidates();
    for l in &lines {
        assert_eq!(l["mode"], "text_only");
        assert_eq!(l["ranked"].as_array().unwrap().len(), candidates, "{l}");
        assert!(l.get("unseen_fallback").is_none());
    }
    // The unseen categories' candidates are scored like any other (the fireplace ranks).
    assert!(lines.iter().all(|l| {
        l["ranked"]
            .as_array()
            .unwrap()
            .contains(&"Fireplace".into())
    }));

    // A fused configuration scored by its text pathway alone needs no motion either.
    let (summary, _, _) = eval(
        f,
        "real-PT_minilm-text",
        &[
            "--data",
            s(&f.real),
            "--config",
            "PT_minilm",
            "--only",
            "text",
        ],
    );
    assert_eq!(summary["results"][0]["n"].as_u64(), Some(n as u64));
    // Its pose pathway does: without motion nothing is scored, and that is said.
    let (summary, lines, err) = eval(
        f,
        "real-PT_minilm",
        &["--data", s(&f.real), "--config", "PT_minilm"],
    );
    let r = &summary["results"][0];
    assert_eq!(r["n"].as_u64(), Some(0), "{summary}");
    assert!(r["top1"].is_null(), "no accuracy of nothing: {r}");
    assert!(lines.is_empty());
    assert!(
        err.contains("references have no motion") && err.contains("PT_minilm"),
        "{err}"
    );
}

#[test]
fn a_learned_table_refuses_unseen_categories_naming_each_unless_a_fallback_is_asked() {
    let f = fixture();
    let o = poserefer_run(
        &[
            "eval",
            "--bundle",
            s(&f.bundle),
            "--data",
            s(&f.real),
            "--config",
            "T",
        ],
        None,
    );
    assert!(!o.ok, "T scored categories it has no row for");
    for c in UNSEEN {
        assert!(o.stderr.contains(&format!("{c:?}")), "{c}: {}", o.stderr);
    }
    assert!(
        o.stderr.contains("text pathway") && o.stderr.contains("--unseen-fallback mean"),
        "{}",
        o.stderr
    );
    assert_eq!(
        o.stderr.lines().filter(|l| l.starts_with("error")).count(),
        1
    );

    let (summary, lines, err) = eval(
        f,
        "real-T-fallback",
        &[
            "--data",
            s(&f.real),
            "--config",
            "T",
            "--unseen-fallback",
            "mean",
        ],
    );
    let r = &summary["results"][0];
    assert_eq!(r["n"].as_u64(), Some(real_references() as u64));
    assert_eq!(
        r["unseen_fallback"]["pathways"],
        serde_json::json!(["text"])
    );
    assert_eq!(
        r["unseen_fallback"]["categories"],
        serde_json::json!(UNSEEN)
    );
    assert!(err.contains("--unseen-fallback mean"), "{err}");
    // One room, holding the unseen categories: every decision is marked.
    assert!(!lines.is_empty());
    assert!(lines.iter().all(|l| l["unseen_fallback"] == "mean"));

    // Every configuration of the bundle at once: each scores what it can, on its own terms.
    let (summary, lines, _) = eval(
        f,
        "real-all-configs",
        &["--data", s(&f.real), "--unseen-fallback", "mean"],
    );
    let by_config = |c: &str| {
        summary["results"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["config"] == c)
            .unwrap_or_else(|| panic!("no {c} in {summary}"))
            .clone()
    };
    let n = real_references() as u64;
    assert_eq!(by_config("T_minilm")["n"].as_u64(), Some(n));
    assert!(by_config("T_minilm").get("unseen_fallback").is_none());
    assert_eq!(by_config("T")["n"].as_u64(), Some(n));
    assert_eq!(by_config("PT_minilm")["n"].as_u64(), Some(0), "no motion");
    let marked = |c: &str| {
        lines
            .iter()
            .filter(|l| l["config"] == c && l["unseen_fallback"] == "mean")
            .count() as u64
    };
    assert_eq!((marked("T"), marked("T_minilm")), (n, 0));
}

#[test]
fn model_chooses_which_model_scores_and_the_default_follows_the_data() {
    let f = fixture();
    let data = ["--data", s(&f.standin), "--config", "T_minilm"];
    // The bundle's own training set: each reference by the fold that never saw its room.
    let (loro, loro_lines, err) = eval(f, "own-default", &data);
    let r = &loro["results"][0];
    assert_eq!(r["model"], "loro");
    assert!(
        r["model_reason"]
            .as_str()
            .unwrap()
            .contains("own training set"),
        "{r}"
    );
    assert!(
        err.contains("scored by the fold that never saw each reference's room"),
        "{err}"
    );
    let (explicit, explicit_lines, _) =
        eval(f, "own-loro", &[&data[..], &["--model", "loro"]].concat());
    assert_eq!(explicit["results"][0]["model"], "loro");
    assert_eq!(
        explicit_lines, loro_lines,
        "--model loro is the default here"
    );
    let (all, all_lines, err) = eval(f, "own-all", &[&data[..], &["--model", "all"]].concat());
    assert_eq!(all["results"][0]["model"], "all");
    assert!(err.contains("chosen with --model all"), "{err}");
    assert_eq!(all_lines.len(), loro_lines.len());
    assert_ne!(all_lines, loro_lines, "another model, other scores");
    let (one, one_lines, _) = eval(
        f,
        "own-fold",
        &[&data[..], &["--model", "fold:FloorPlan210"]].concat(),
    );
    assert_eq!(one["results"][0]["model"], "fold:FloorPlan210");
    assert_ne!(one_lines, all_lines);
    // In room 210 itself the fold that held out 210 is the leave-one-room-out model (the
    // stand-in's reference ids begin with their recording's, which names the room).
    let in_210 = |lines: &[Value]| -> Vec<Value> {
        lines
            .iter()
            .filter(|l| l["reference_id"].as_str().unwrap().contains("_210_"))
            .cloned()
            .collect()
    };
    let (a, b) = (in_210(&one_lines), in_210(&loro_lines));
    assert!(!a.is_empty(), "no reference of room 210");
    assert_eq!(a, b);
    assert!(a.len() < one_lines.len());

    // A fold the bundle does not have, and a value that is no choice, are refused clearly.
    let o = poserefer_run(
        &[
            &["eval", "--bundle", s(&f.bundle)][..],
            &data[..],
            &["--model", "fold:FloorPlan999"],
        ]
        .concat(),
        None,
    );
    assert!(!o.ok);
    assert!(
        o.stderr.contains("FloorPlan999") && o.stderr.contains("FloorPlan209"),
        "{}",
        o.stderr
    );
    let o = poserefer_run(
        &[
            &["eval", "--bundle", s(&f.bundle)][..],
            &data[..],
            &["--model", "everything"],
        ]
        .concat(),
        None,
    );
    assert!(!o.ok);
    assert!(o.stderr.contains("all, loro or fold:ROOM"), "{}", o.stderr);

    // Other data and no all-rooms model: the folds named after the rooms, said loudly.
    let o = ok(&[
        "eval",
        "--bundle",
        s(&f.folds_only),
        "--data",
        s(&f.real),
        "--config",
        "T_minilm",
    ]);
    let v: Value = serde_json::from_str(o.stdout.trim()).unwrap();
    assert_eq!(v["results"][0]["model"], "loro");
    assert!(
        o.stderr.contains("no model trained on every room")
            && o.stderr.contains("--folds all")
            && o.stderr.contains("another room"),
        "{}",
        o.stderr
    );
    let o = ok(&[
        "eval",
        "--bundle",
        s(&f.folds_only),
        "--data",
        s(&f.real),
        "--config",
        "T_minilm",
        "--model",
        "fold:FloorPlan209",
    ]);
    let v: Value = serde_json::from_str(o.stdout.trim()).unwrap();
    assert_eq!(
        v["results"][0]["n"].as_u64(),
        Some(real_references() as u64)
    );
    assert_eq!(v["results"][0]["model"], "fold:FloorPlan209");
}

/// The pipeline's text-only mode on the real records (no motion, categories the bundle never
/// saw): `launch/text-only.toml` runs speech-replay, the text-encoder, fusion and the scorer as
/// processes; every reference gets its one line, `text_only`, equal to `eval`'s decision by
/// the same model (the fold that held out the room: the stages' default), unseen categories
/// scored by the MiniLM vectors of their names.
#[test]
fn the_text_only_pipeline_decides_every_real_reference_as_eval_does() {
    let f = fixture();
    let (_, offline, _) = eval(
        f,
        "real-T_minilm-loro",
        &[
            "--data",
            s(&f.real),
            "--config",
            "T_minilm",
            "--model",
            "loro",
        ],
    );
    let out = f.root.join("text-only-online.jsonl");
    let pipeline = poserefer_test_support::unique_pipeline("text-only");
    let mut c = poserefer();
    c.arg("launch")
        .arg(repo().join("launch/text-only.toml"))
        .args(["--pipeline", &pipeline, "--speed", "0", "--until-done"])
        .args(["--config", "T_minilm", "--data", s(&f.real), "--bundle"])
        .arg(&f.bundle)
        .arg("--decisions-out")
        .arg(&out)
        .arg("--log-dir")
        .arg(f.root.join("text-only-logs"))
        .arg("--record")
        .arg(f.root.join("text-only.mcap"));
    let mut l = poserefer_test_support::Stoppable::spawn(c, &f.root, &pipeline);
    let status = l.wait(Duration::from_secs(300));
    assert!(status.success(), "launch failed:\n{}", l.stderr_text());
    let text = std::fs::read_to_string(&out).unwrap();
    let online: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(online.len(), real_references(), "one line per reference");
    let ids: BTreeSet<&str> = online
        .iter()
        .map(|d| d["reference_id"].as_str().unwrap())
        .collect();
    assert_eq!(ids.len(), online.len(), "a reference decided twice");
    for d in &online {
        let id = d["reference_id"].as_str().unwrap();
        assert_eq!(d["mode"], "text_only", "{id}: {d}");
        let o = offline
            .iter()
            .find(|o| o["reference_id"] == d["reference_id"])
            .unwrap_or_else(|| panic!("{id}: not in eval's decisions"));
        assert_eq!(
            d["ranked"], o["ranked"],
            "{id}: online ranks differ from eval's"
        );
    }
    // The run was recorded (real ids and categories in every channel, the Foxglove rendition
    // too); replayed into the text-only stages, it decides every reference the same.
    let replayed = f.root.join("text-only-replayed.jsonl");
    let mut c = poserefer();
    c.arg("replay")
        .arg(f.root.join("text-only.mcap"))
        .args(["--speed", "0", "--launch"])
        .arg(repo().join("launch/replay-text-only.toml"))
        .args(["--config", "T_minilm", "--until-done", "--bundle"])
        .arg(&f.bundle)
        .args([
            "--pipeline",
            &poserefer_test_support::unique_pipeline("text-replay"),
        ])
        .arg("--decisions-out")
        .arg(&replayed)
        .arg("--log-dir")
        .arg(f.root.join("text-only-replay-logs"));
    let o = poserefer_test_support::run(c, Duration::from_secs(300));
    assert!(
        o.status.success(),
        "replay failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let again: BTreeMap<String, Value> = std::fs::read_to_string(&replayed)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            (v["reference_id"].as_str().unwrap().to_string(), v)
        })
        .collect();
    assert_eq!(again.len(), online.len(), "one replayed line per reference");
    for d in &online {
        let id = d["reference_id"].as_str().unwrap();
        let r = &again[id];
        assert_eq!(
            r["ranked"], d["ranked"],
            "{id}: the replay ranks differently"
        );
        assert_eq!(r["mode"], "text_only", "{id}");
        assert_eq!(
            r["scores"], d["scores"],
            "{id}: the replay scores differently"
        );
    }
}

/// The zero-shot MiniLM baselines (`eval --zero-shot`, the realism check's: of the utterance,
/// and of the phrase) score every real reference with text, without a bundle or beside one,
/// and their decisions rank every candidate by the cosine of the text and the category name.
#[test]
fn the_zero_shot_baseline_scores_every_real_reference_with_or_without_a_bundle() {
    let f = fixture();
    let alone = ok(&["eval", "--zero-shot", "--data", s(&f.real)]);
    let v: Value = serde_json::from_str(alone.stdout.trim()).unwrap();
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 2, "{v}");
    for (r, name) in results
        .iter()
        .zip(["MiniLM_zero_shot", "MiniLM_zero_shot_phrase"])
    {
        assert_eq!(r["config"], name);
        assert_eq!(r["n"].as_u64().unwrap() as usize, real_references(), "{r}");
        let top1 = r["top1"].as_f64().unwrap();
        assert!(
            top1 > 100.0 / real_candidates() as f64 && top1 <= 100.0,
            "zero-shot top-1 {top1}: not above chance on real exact references"
        );
    }
    let (summary, lines, _) = eval(
        f,
        "zero-shot-beside",
        &["--data", s(&f.real), "--config", "T_minilm", "--zero-shot"],
    );
    let configs: Vec<&str> = summary["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["config"].as_str().unwrap())
        .collect();
    assert_eq!(
        configs,
        ["T_minilm", "MiniLM_zero_shot", "MiniLM_zero_shot_phrase"]
    );
    let zs: Vec<&Value> = lines
        .iter()
        .filter(|d| {
            d["config"]
                .as_str()
                .is_some_and(|c| c.starts_with("MiniLM_zero_shot"))
        })
        .collect();
    assert_eq!(zs.len(), 2 * real_references());
    for d in zs {
        assert_eq!(
            d["ranked"].as_array().unwrap().len(),
            real_candidates(),
            "{d}"
        );
        let scores: Vec<f64> = d["scores"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert!(
            scores.windows(2).all(|w| w[0] >= w[1]),
            "ranked best first: {d}"
        );
        assert!(
            scores.iter().all(|c| (-1.0..=1.0).contains(c)),
            "cosines: {d}"
        );
    }
}
