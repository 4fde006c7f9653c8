#![allow(clippy::unwrap_used)]
//! End-to-end: `poserefer train`, `eval` and `reproduce` as processes on a small stand-in, with
//! the real MiniLM (provisioned by the project itself).

use std::path::{Path, PathBuf};
use std::time::Duration;

use poserefer_test_support::{poserefer, run};

const TIMEOUT: Duration = Duration::from_secs(900);

/// The shipped generator with 5 recordings of 24 references, optionally with renamed rooms.
fn small_data(dir: &Path, name: &str, seed: u64, rename_rooms: bool) -> PathBuf {
    let cfg = poserefer_test_support::small_synth_config(dir, name, 120, rename_rooms);
    let out = dir.join(name);
    let mut cmd = poserefer();
    cmd.args(["synth", "--out"])
        .arg(&out)
        .args(["--seed", &seed.to_string(), "--config"])
        .arg(&cfg);
    let o = run(cmd, TIMEOUT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

fn poserefer_ok(args: &[&str]) -> (String, String) {
    let mut cmd = poserefer();
    cmd.args(args);
    let o = run(cmd, TIMEOUT);
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(o.status.success(), "poserefer {args:?} failed:\n{err}");
    (out, err)
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

#[test]
fn short_reproduction_has_the_tables_and_is_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let data = small_data(tmp.path(), "small", 1, false);
    let d = data.to_str().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for out in [&a, &b] {
        poserefer_ok(&[
            "reproduce",
            "--data",
            d,
            "--seeds",
            "2",
            "--epochs",
            "2",
            "--realism",
            poserefer_test_support::repo()
                .join("method/tests/fixtures/mmconv_eval_sample_209.json")
                .to_str()
                .unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
    }
    let t1 = read_json(&a.join("table1.json"));
    let rows = t1["rows"].as_object().unwrap();
    let names: Vec<&str> = rows.keys().map(String::as_str).collect();
    assert_eq!(
        names,
        [
            "Random",
            "P",
            "P_cat",
            "T",
            "T_minilm",
            "MiniLM_zero_shot",
            "MiniLM_zero_shot_phrase",
            "PT_nocat",
            "PT",
            "PT_minilm",
            "PT_minilm_both",
            "PT_minilm_gated",
            "T_anchored",
            "PT_anchored"
        ]
    );
    // The recipe says what made the tables.
    let recipe = &t1["recipe"];
    assert_eq!(recipe["seeds"], 2);
    assert_eq!(recipe["epochs"], 2);
    assert!(
        recipe["dataset_hash"]
            .as_str()
            .is_some_and(|h| h.len() == 64),
        "{recipe}"
    );
    assert!(
        recipe["wall_s"].as_f64().is_some_and(|w| w > 0.0),
        "{recipe}"
    );
    // The zero-shot baselines are the same for every seed: their sd is 0.
    for z in ["MiniLM_zero_shot", "MiniLM_zero_shot_phrase"] {
        assert_eq!(rows[z]["top1"]["std"].as_f64(), Some(0.0), "{z}");
    }
    assert!(
        recipe["cpu_s"].as_f64().is_some_and(|c| c > 0.0),
        "{recipe}"
    );
    for (name, r) in rows {
        for k in ["top1", "top5"] {
            let m = r[k]["mean"].as_f64().unwrap();
            assert!((0.0..=100.0).contains(&m), "{name} {k} {m}");
            assert!(r[k]["std"].as_f64().is_some());
        }
        let fused = name.starts_with("PT");
        assert_eq!(
            r.get("alpha").is_some(),
            fused,
            "{name}: alpha only for fused configurations"
        );
        if fused {
            let folds = r["alpha"]["per_fold"].as_array().unwrap();
            assert_eq!(folds.len(), 5);
            assert!(
                folds
                    .iter()
                    .all(|a| (0.0..=1.0).contains(&a.as_f64().unwrap()))
            );
        }
    }
    assert_eq!(t1["seeds"].as_u64(), Some(2));
    assert_eq!(t1["epochs"].as_u64(), Some(2));
    assert!(t1["n_references"].as_u64().unwrap() > 80);
    // Random is computed: top-5 / top-1 is exactly 5 when every room has at least 5 candidates.
    let r = &rows["Random"];
    assert!(
        (r["top5"]["mean"].as_f64().unwrap() / r["top1"]["mean"].as_f64().unwrap() - 5.0).abs()
            < 1e-9
    );
    assert_eq!(r["top1"]["std"].as_f64(), Some(0.0));

    let t2 = read_json(&a.join("table2.json"));
    let tiers: Vec<&str> = t2["tiers"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(tiers, ["T1", "T2", "T3", "T4", "T5"]);
    let n: u64 = t2["tiers"]
        .as_object()
        .unwrap()
        .values()
        .map(|t| t["n"].as_u64().unwrap())
        .sum();
    assert_eq!(
        n,
        t1["n_references"].as_u64().unwrap(),
        "every reference in one tier"
    );
    let t3 = read_json(&a.join("table3.json"));
    let types: Vec<&str> = t3["types"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(types, ["exact", "pronominal", "part"]);
    let tt = read_json(&a.join("ttests.json"));
    let tests = tt["tests"].as_array().unwrap();
    assert_eq!(
        tests.len(),
        10,
        "the paper's four, the two the findings need and the anchored four"
    );
    let findings = read_json(&a.join("findings.json"));
    assert_eq!(findings["findings"].as_array().unwrap().len(), 9);
    assert!(
        std::fs::read_to_string(a.join("findings.md"))
            .unwrap()
            .contains("| fusion ≥ each singleton per type and tier |")
    );
    // The realism check on the real records: both zero-shot baselines and the two trained
    // text pathways, each seed's model trained on every room (in the bundle beside the folds).
    let realism = read_json(&a.join("realism.json"));
    let rows_r: Vec<&str> = realism["rows"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    assert_eq!(
        rows_r,
        [
            "MiniLM_zero_shot",
            "MiniLM_zero_shot_phrase",
            "T_minilm",
            "T_anchored"
        ]
    );
    assert_eq!(
        realism["rows"]["T_anchored"]["top1"]["per_seed"]
            .as_array()
            .unwrap()
            .len(),
        2
    );
    assert!(
        a.join("bundles/seed-0/T_anchored/all/text.safetensors")
            .exists()
    );
    assert!(
        !a.join("bundles/seed-0/PT_minilm/all").exists(),
        "only the realism check's configurations get the all-rooms model"
    );
    assert!(
        std::fs::read_to_string(a.join("realism.md"))
            .unwrap()
            .contains("| MiniLM zero-shot, the phrase (nothing trained) |")
    );
    assert!(
        std::fs::read_to_string(a.join("findings.md"))
            .unwrap()
            .contains("| gate flip |")
    );
    assert!(tests.iter().all(|t| t["df"].as_f64() == Some(1.0)));
    assert!(
        read_json(&a.join("oracle.json"))["top1"]["mean"]
            .as_f64()
            .is_some()
    );
    for plot in ["gate_per_fold.svg", "top1_by_tier.svg", "top1_by_type.svg"] {
        assert!(
            std::fs::read_to_string(a.join(plot))
                .unwrap()
                .starts_with("<svg"),
            "{plot}"
        );
    }
    // Same seeds, same tables and the same bundles, bit for bit (table 1 but for its recipe,
    // which has the run's wall time and output directory).
    let without_recipe = |p: &Path| {
        let mut t = read_json(&p.join("table1.json"));
        t.as_object_mut().unwrap().remove("recipe");
        t
    };
    assert_eq!(
        without_recipe(&a),
        without_recipe(&b),
        "table1.json differs"
    );
    for f in [
        "table2.json",
        "table3.json",
        "oracle.json",
        "ttests.json",
        "realism.json",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between two runs"
        );
    }
    let id = |p: &Path| {
        read_json(&p.join("bundles/seed-0/manifest.json"))["bundle_id"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_eq!(id(&a), id(&b));
    assert_eq!(
        std::fs::read(a.join("bundles/seed-1/PT_minilm/fold-FloorPlan210/pose.safetensors"))
            .unwrap(),
        std::fs::read(b.join("bundles/seed-1/PT_minilm/fold-FloorPlan210/pose.safetensors"))
            .unwrap()
    );
}

#[test]
fn train_then_eval_writes_decisions_and_scores_unseen_rooms() {
    let tmp = tempfile::tempdir().unwrap();
    let data = small_data(tmp.path(), "small", 2, false);
    let other = small_data(tmp.path(), "other", 3, true);
    let bundle = tmp.path().join("bundle");
    let (d, o, b) = (
        data.to_str().unwrap(),
        other.to_str().unwrap(),
        bundle.to_str().unwrap(),
    );
    poserefer_ok(&[
        "train",
        "--config",
        "PT_minilm",
        "PT",
        "--data",
        d,
        "--out",
        b,
        "--folds",
        "all",
        "--epochs",
        "1",
    ]);
    let manifest = read_json(&bundle.join("manifest.json"));
    for c in ["PT_minilm", "PT"] {
        let models = manifest["configs"][c]["models"].as_array().unwrap();
        assert_eq!(models.len(), 6, "five folds and the all-rooms model");
    }
    // Each pathway's parameters in its own file; the frozen vectors as a buffer beside them.
    let fold = bundle.join("PT_minilm/fold-FloorPlan209");
    for f in [
        "pose.safetensors",
        "text.safetensors",
        "gate.safetensors",
        "buffers.safetensors",
    ] {
        assert!(fold.join(f).exists(), "{f}");
    }

    let decisions = tmp.path().join("d.jsonl");
    let (out, _) = poserefer_ok(&[
        "eval",
        "--bundle",
        b,
        "--data",
        d,
        "--config",
        "PT_minilm",
        "--decisions-out",
        decisions.to_str().unwrap(),
    ]);
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["bundle_id"], manifest["bundle_id"]);
    let text = std::fs::read_to_string(&decisions).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        lines.len() as u64,
        summary["results"][0]["n"].as_u64().unwrap()
    );
    let ids: Vec<&str> = lines
        .iter()
        .map(|l| l["reference_id"].as_str().unwrap())
        .collect();
    let mut sorted = ids.clone();
    sorted.sort();
    assert_eq!(ids, sorted, "sorted by reference id");
    for l in &lines {
        assert_eq!(l["mode"], "fused");
        assert_eq!(l["config"], "PT_minilm");
        let ranked = l["ranked"].as_array().unwrap();
        let scores: Vec<f64> = l["scores"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_f64().unwrap())
            .collect();
        assert!(
            ranked.len() >= 42 && ranked.len() == scores.len(),
            "every candidate ranked"
        );
        assert!(scores.windows(2).all(|w| w[0] >= w[1]), "best first");
        let c = l["confidence"].as_f64().unwrap();
        assert!(c > 0.0 && c <= 1.0);
    }
    // --only pose: the pose pathway alone.
    let pose_out = tmp.path().join("p.jsonl");
    poserefer_ok(&[
        "eval",
        "--bundle",
        b,
        "--data",
        d,
        "--config",
        "PT_minilm",
        "--only",
        "pose",
        "--decisions-out",
        pose_out.to_str().unwrap(),
    ]);
    let first: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(&pose_out)
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(first["mode"], "pose_only");
    // A dataset with rooms the bundle never saw: scored by the all-rooms model.
    let (out, _) = poserefer_ok(&["eval", "--bundle", b, "--data", o, "--config", "PT"]);
    let s: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(s["results"][0]["n"].as_u64().unwrap() > 80);
}

#[test]
fn eval_with_an_unknown_configuration_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let data = small_data(tmp.path(), "small", 4, false);
    let bundle = tmp.path().join("bundle");
    poserefer_ok(&[
        "train",
        "--config",
        "P",
        "--data",
        data.to_str().unwrap(),
        "--out",
        bundle.to_str().unwrap(),
        "--epochs",
        "1",
    ]);
    let mut cmd = poserefer();
    cmd.args(["eval", "--bundle"])
        .arg(&bundle)
        .arg("--data")
        .arg(&data)
        .args(["--config", "Nope"]);
    let o = run(cmd, TIMEOUT);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no configuration \"Nope\"") && err.contains("P"),
        "{err}"
    );
}

#[test]
fn noise_sweep_reports_every_level() {
    let tmp = tempfile::tempdir().unwrap();
    let data = small_data(tmp.path(), "small", 5, false);
    let out = tmp.path().join("sweep");
    poserefer_ok(&[
        "reproduce",
        "--data",
        data.to_str().unwrap(),
        "--seeds",
        "1",
        "--epochs",
        "1",
        "--out",
        out.to_str().unwrap(),
        "--noise-sweep",
    ]);
    let v = read_json(&out.join("noise_sweep.json"));
    let levels: Vec<f64> = v["levels_cm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(levels.len(), 4);
    assert!((levels[3] - 10.0).abs() < 1e-4);
    for c in ["P", "PT_minilm"] {
        let row = v["top1"][c].as_array().unwrap();
        assert_eq!(row.len(), 4, "{c}");
        assert!(
            row.iter()
                .all(|m| (0.0..=100.0).contains(&m["mean"].as_f64().unwrap()))
        );
    }
}
