#![allow(clippy::unwrap_used)]
//! End-to-end: `poserefer synth` and `poserefer data check` as processes, on the stand-in,
//! on the real MM-Conv fixture, and on every kind of malformed input.

use std::path::{Path, PathBuf};
use std::time::Duration;

use poserefer_test_support::{poserefer, repo, run, tree_hash};

const TIMEOUT: Duration = Duration::from_secs(240);

/// A small generator configuration: 5 recordings of 12 references.
fn small_config(dir: &Path) -> PathBuf {
    poserefer_test_support::small_synth_config(dir, "synth-small", 60, false)
}

fn synth(out: &Path, seed: u64, config: Option<&Path>, threads: &str) {
    let mut cmd = poserefer();
    cmd.args(["synth", "--out"])
        .arg(out)
        .args(["--seed", &seed.to_string()])
        .env("RAYON_NUM_THREADS", threads);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    let o = run(cmd, TIMEOUT);
    assert!(
        o.status.success(),
        "synth failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Runs `data check`; returns (success, stdout, stderr).
fn check(dir: &Path) -> (bool, String, String) {
    let mut cmd = poserefer();
    cmd.args(["data", "check"]).arg(dir);
    let o = run(cmd, TIMEOUT);
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn small_dataset() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small_config(tmp.path());
    let data = tmp.path().join("data");
    synth(&data, 3, Some(&cfg), "2");
    (tmp, data)
}

#[test]
fn synth_is_deterministic_across_thread_counts_and_seeds_differ() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    synth(&a, 7, None, "1");
    synth(&b, 7, None, "2");
    synth(&c, 8, None, "2");
    let (ha, hb, hc) = (tree_hash(&a), tree_hash(&b), tree_hash(&c));
    assert_eq!(ha, hb, "same seed, same bytes, whatever the thread count");
    assert_ne!(ha, hc, "another seed, another dataset");
}

#[test]
fn standin_passes_check_with_the_published_proportions() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("standin");
    synth(&data, 0, None, "2");
    let (ok, out, err) = check(&data);
    assert!(ok, "data check failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let rooms = v["rooms"].as_array().unwrap();
    assert_eq!(rooms.len(), 5);
    for r in rooms {
        let n = r["objects"].as_u64().unwrap();
        assert!((42..=61).contains(&n), "{r}");
    }
    let records = v["records"].as_u64().unwrap();
    let refs = v["references"].as_u64().unwrap();
    assert!((4100..=4300).contains(&records), "records {records}");
    // MM-Conv: 3,764 of about 4,200 pass the filter.
    assert!((3650..=3880).contains(&refs), "references {refs}");
    let dropped: u64 = v["filtered"]
        .as_object()
        .unwrap()
        .values()
        .map(|x| x.as_u64().unwrap())
        .sum();
    assert_eq!(dropped + refs, records);
    for reason in ["no_valid_target", "no_text", "window_outside_recording"] {
        assert!(
            v["filtered"][reason].as_u64().unwrap_or(0) > 0,
            "{reason} never happens"
        );
    }
    let share = |k: &str| v["ref_types"][k].as_u64().unwrap() as f64 / refs as f64;
    assert!(
        (share("exact") - 0.38).abs() < 0.03,
        "exact {}",
        share("exact")
    );
    assert!(
        (share("part") - 0.14).abs() < 0.03,
        "part {}",
        share("part")
    );
    assert!(
        (share("pronominal") - 0.48).abs() < 0.03,
        "pronominal {}",
        share("pronominal")
    );
    let tiers: u64 = v["tiers"]
        .as_object()
        .unwrap()
        .values()
        .map(|x| x.as_u64().unwrap())
        .sum();
    assert_eq!(tiers, refs, "every passing reference has a tier");
    assert!(
        v["tiers"]["T5"].as_u64().unwrap() > 0,
        "two-arm pointing shows up as T5"
    );
    assert_eq!(v["fps"].as_f64(), Some(30.0));
    assert_eq!(v["joints"].as_u64(), Some(55));
    let auc = v["gesture"]["auc_clear_vs_none"].as_f64().unwrap();
    assert!(
        auc > 0.9,
        "the forest separates clear pointing from no gesture: {auc}"
    );

    // About 55% of the references come with pointing (from the generator's truth).
    let truth = std::fs::read_to_string(data.join("truth/gestures.jsonl")).unwrap();
    let (mut n, mut point) = (0, 0);
    for line in truth.lines() {
        let t: serde_json::Value = serde_json::from_str(line).unwrap();
        n += 1;
        point += usize::from(t["kind"] == "point");
    }
    let p = point as f64 / n as f64;
    assert!((p - 0.55).abs() < 0.03, "pointing share {p}");
    // Every record has a hold frame and word timings; motion is continuous 55-joint at 30 fps.
    let ann = std::fs::read_to_string(data.join("annotations/references.jsonl")).unwrap();
    for line in ann.lines() {
        let r: serde_json::Value = serde_json::from_str(line).unwrap();
        assert!(r["hold_frame"].as_u64().is_some(), "{r}");
        if !r["utterance"].as_str().unwrap().is_empty() {
            assert!(!r["words"].as_array().unwrap().is_empty(), "{r}");
        }
    }
    // A second check reads the cached tiers and says the same.
    let (ok2, out2, _) = check(&data);
    assert!(ok2 && out2 == out, "cached tiers give the same report");
}

/// Rewrites `path` through `f`.
fn edit(path: &Path, f: impl FnOnce(Vec<u8>) -> Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    std::fs::write(path, f(bytes)).unwrap();
}

fn first_motion(data: &Path) -> PathBuf {
    let mut files: Vec<PathBuf> = std::fs::read_dir(data.join("motion"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files.remove(0)
}

/// A minimal `.npy` file with the given dtype and shape, filled with zeros.
fn npy(descr: &str, shape: [usize; 3], elem: usize) -> Vec<u8> {
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': ({}, {}, {}), }}",
        shape[0], shape[1], shape[2]
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.extend(vec![0u8; shape.iter().product::<usize>() * elem]);
    out
}

fn assert_fails(data: &Path, needles: &[&str]) {
    let (ok, _, err) = check(data);
    assert!(!ok, "data check should fail");
    for n in needles {
        assert!(err.contains(n), "stderr lacks {n:?}:\n{err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.lines().count(), 1, "one clear line: {err}");
}

#[test]
fn small_dataset_passes() {
    let (_t, data) = small_dataset();
    let (ok, out, err) = check(&data);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["records"].as_u64(), Some(60));
}

#[test]
fn truncated_motion_is_named() {
    let (_t, data) = small_dataset();
    let m = first_motion(&data);
    edit(&m, |mut b| {
        b.truncate(b.len() - 100);
        b
    });
    let name = m.file_name().unwrap().to_string_lossy().into_owned();
    assert_fails(&data, &[&name, "truncated"]);
}

#[test]
fn wrong_dtype_is_named() {
    let (_t, data) = small_dataset();
    let m = first_motion(&data);
    std::fs::write(&m, npy("<f8", [10, 55, 3], 8)).unwrap();
    assert_fails(
        &data,
        &[&m.file_name().unwrap().to_string_lossy(), "dtype is <f8"],
    );
}

#[test]
fn wrong_joint_count_is_named() {
    let (_t, data) = small_dataset();
    let m = first_motion(&data);
    std::fs::write(&m, npy("<f4", [10, 22, 3], 4)).unwrap();
    assert_fails(
        &data,
        &[
            &m.file_name().unwrap().to_string_lossy(),
            "expected (T, 55, 3)",
        ],
    );
}

#[test]
fn nan_in_motion_is_located() {
    let (_t, data) = small_dataset();
    let m = first_motion(&data);
    edit(&m, |mut b| {
        let n = b.len();
        b[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
        b
    });
    assert_fails(
        &data,
        &[
            &m.file_name().unwrap().to_string_lossy(),
            "non-finite value NaN",
            "joint 54, axis 2",
        ],
    );
}

fn edit_first_record(data: &Path, f: impl FnOnce(&mut serde_json::Value)) -> String {
    let path = data.join("annotations/references.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut v: serde_json::Value = serde_json::from_str(&lines[0]).unwrap();
    let id = v["reference_id"].as_str().unwrap().to_string();
    f(&mut v);
    lines[0] = v.to_string();
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    id
}

#[test]
fn unknown_object_id_names_record_and_field() {
    let (_t, data) = small_dataset();
    let id = edit_first_record(&data, |v| v["object_id"] = "Ghost_deadbeef".into());
    assert_fails(
        &data,
        &[
            "references.jsonl",
            &format!("record {id}"),
            "field `object_id`",
            "unknown object id \"Ghost_deadbeef\"",
        ],
    );
}

#[test]
fn duplicate_reference_id_is_named() {
    let (_t, data) = small_dataset();
    let path = data.join("annotations/references.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let first = text.lines().next().unwrap().to_string();
    std::fs::write(&path, format!("{text}{first}\n")).unwrap();
    assert_fails(&data, &["references.jsonl", "duplicate id"]);
}

#[test]
fn duplicate_scene_object_id_is_named() {
    let (_t, data) = small_dataset();
    let scene = data.join("scenes/FloorPlan209.json");
    edit(&scene, |b| {
        let s = String::from_utf8(b).unwrap();
        let s = s.replacen("{", "{\n  \"Dup_1\": {\"bbox_center\": [0, 0, 0], \"bbox_size\": [1, 1, 1], \"volume_total\": 1, \"category\": \"Box\"},\n  \"Dup_1\": {\"bbox_center\": [0, 0, 0], \"bbox_size\": [1, 1, 1], \"volume_total\": 1, \"category\": \"Box\"},", 1);
        s.into_bytes()
    });
    assert_fails(
        &data,
        &[
            "FloorPlan209.json",
            "record Dup_1",
            "duplicate id \"Dup_1\"",
        ],
    );
}

#[test]
fn non_utf8_text_names_the_line() {
    let (_t, data) = small_dataset();
    let path = data.join("annotations/references.jsonl");
    edit(&path, |b| {
        let text = String::from_utf8(b).unwrap();
        let mut lines: Vec<Vec<u8>> = text.lines().map(|l| l.as_bytes().to_vec()).collect();
        let l = &mut lines[2];
        let pos = l.windows(9).position(|w| w == b"utterance").unwrap() + 13;
        l.insert(pos, 0xff);
        lines.join(&b"\n"[..])
    });
    assert_fails(&data, &["references.jsonl", "not valid UTF-8 at line 3"]);
}

#[test]
fn missing_metadata_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    assert_fails(tmp.path(), &["metadata.json", "cannot read"]);
}

#[test]
fn real_mmconv_fixture_reads() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let fixture = repo().join("method/tests/fixtures/mmconv_eval_sample_209.json");
    std::fs::create_dir_all(dir.join("annotations")).unwrap();
    std::fs::create_dir_all(dir.join("scenes")).unwrap();
    std::fs::create_dir_all(dir.join("motion")).unwrap();
    std::fs::copy(
        &fixture,
        dir.join("annotations/mmconv_eval_sample_209.json"),
    )
    .unwrap();
    // A scene holding every object the real records name.
    let records: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&fixture).unwrap()).unwrap();
    let mut scene = serde_json::Map::new();
    for r in records.values() {
        if let Some(id) = r["object_id"].as_str().filter(|s| !s.is_empty()) {
            scene.insert(id.to_string(), serde_json::json!({"bbox_center": [1.0, 0.5, 2.0], "bbox_size": [0.5, 1.0, 0.5], "volume_total": 0.25, "category": ""}));
        }
    }
    std::fs::write(
        dir.join("scenes/FloorPlan209.json"),
        serde_json::Value::Object(scene).to_string(),
    )
    .unwrap();
    // Motion (all zeros: no gesture, so the hold rule takes the phrase middle) for one recording.
    let rec = "hsi_5_0718_209_002";
    std::fs::write(
        dir.join(format!("motion/{rec}.npy")),
        npy("<f4", [30 * 400, 55, 3], 4),
    )
    .unwrap();
    let meta = serde_json::json!({
        "dataset": "mmconv-sample",
        "fps": 30.0,
        "joint_layout": "smplx55",
        "rooms": [{"room_id": "FloorPlan209", "scene": "scenes/FloorPlan209.json"}],
        "annotations": [{"format": "mmconv_eval", "path": "annotations/mmconv_eval_sample_209.json"}],
    });
    std::fs::write(dir.join("metadata.json"), meta.to_string()).unwrap();
    let (ok, out, err) = check(dir);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["records"].as_u64(), Some(40));
    let with_motion = records
        .values()
        .filter(|r| r["recording_id"] == rec)
        .count() as u64;
    let refs = v["references"].as_u64().unwrap();
    assert!(refs >= 1 && refs <= with_motion, "{refs} of {with_motion}");
    assert!(v["filtered"]["no_motion"].as_u64().unwrap() > 0);
    assert_eq!(
        v["tiers"],
        serde_json::json!({}),
        "no gesture labels, no tiers"
    );
}

#[test]
fn main_job_generates_checks_trains_and_runs_the_pipeline() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("standin");
    let bundle = tmp.path().join("bundle");
    let decisions = tmp.path().join("run/decisions.jsonl");
    let mut cmd = poserefer();
    cmd.args(["run", "--epochs", "1", "--data"])
        .arg(&data)
        .arg("--bundle")
        .arg(&bundle)
        .arg("--decisions-out")
        .arg(&decisions)
        .arg("--launch")
        .arg(poserefer_test_support::repo().join("launch/local.toml"));
    let o = run(cmd, Duration::from_secs(1800));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // stdout: the data check, then the scorer's results and each stage's figures.
    let values: Vec<serde_json::Value> = serde_json::Deserializer::from_slice(&o.stdout)
        .into_iter()
        .collect::<Result<_, _>>()
        .unwrap();
    let check = &values[0];
    assert_eq!(check["rooms"].as_array().map(Vec::len), Some(5));
    assert!(data.join("metadata.json").exists());
    assert!(bundle.join("manifest.json").exists());
    let refs = check["references"].as_u64().unwrap();
    let scorer = values
        .iter()
        .find_map(|v| v.get("scorer"))
        .expect("no online results");
    assert_eq!(
        scorer["decisions"].as_u64(),
        Some(refs),
        "one decision per reference"
    );
    assert_eq!(scorer["complete"], true);
    for st in [
        "pose-replay",
        "speech-replay",
        "affordance",
        "text-encoder",
        "fusion",
        "scorer",
    ] {
        let m = values
            .iter()
            .find(|v| v["stage"] == st)
            .unwrap_or_else(|| panic!("no figures from {st}"));
        assert!(m["latency_p99_us"].is_number(), "{st}: {m}");
    }
    let lines = std::fs::read_to_string(&decisions).unwrap();
    assert_eq!(lines.lines().count() as u64, refs);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("online results") && err.contains("top-1") && err.contains("pipeline done"),
        "no table for a person: {err}"
    );

    // Again, with a launch file whose fusion cannot start: the data and the bundle are reused,
    // and the job fails, says which step, and does not claim results.
    let shipped = std::fs::read_to_string(repo().join("launch/local.toml")).unwrap();
    let broken = shipped.replace(
        "name = \"fusion\"",
        "name = \"fusion\"\nrestart = \"never\"\nargs = [\"--set\", \"config=NoSuchConfig\"]",
    );
    assert_ne!(
        broken, shipped,
        "launch/local.toml has no fusion entry to break"
    );
    let bad = tmp.path().join("broken.toml");
    std::fs::write(&bad, broken).unwrap();
    let mut cmd = poserefer();
    cmd.args(["run", "--epochs", "1", "--data"])
        .arg(&data)
        .arg("--bundle")
        .arg(&bundle)
        .arg("--decisions-out")
        .arg(&decisions)
        .arg("--launch")
        .arg(&bad);
    let o = run(cmd, Duration::from_secs(600));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a failed pipeline exited 0: {err}");
    assert!(
        err.contains("reusing the stand-in") && err.contains("reusing the bundle"),
        "{err}"
    );
    assert!(
        err.contains("fusion failed") && err.contains("the pipeline failed"),
        "the failure is not named: {err}"
    );
    assert!(!err.contains("pipeline done"), "{err}");
    let left = std::fs::read_to_string(&decisions).unwrap_or_default();
    assert_eq!(
        left.lines().count(),
        0,
        "the earlier run's decisions were left to look like this one's"
    );
}
