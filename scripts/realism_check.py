#!/usr/bin/env python3
"""How realistic is the stand-in's language? Check it on real MM-Conv utterances (issue 14).

On the 40 published evaluation records of room 209 (method/tests/fixtures/
mmconv_eval_sample_209.json), compare the zero-shot MiniLM baseline (nothing trained: cosine of
the utterance's vector and each candidate category name's) with T_minilm trained only on the
stand-in (the all-rooms model of a `--folds all` bundle, one per seed). If the stand-in's
language taught the text pathway something real, T_minilm beats zero-shot here.

The records are real; the scene is made from the ids they name (the challenge's scene file is
not in the repository), so the candidates are those ids, fewer than the real room holds, and
chance is higher than in the real room. n = 40, all exact references: a small check, never a
fit. Nothing in the generator is set from these records; this script only reports.

Usage: python3 scripts/realism_check.py [--data data/standin] [--seeds 3]
           [--out docs/results/standin-seed3-epochs50] [--work runs/realism]
Writes OUT/realism.json and OUT/realism.md from what `poserefer eval` printed, and
OUT/standin.json and OUT/standin.md: the stand-in beside MM-Conv's published figures, from
`poserefer data check` and the stand-in's files.
"""

import argparse
import json
import math
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE = os.path.join(ROOT, "method/tests/fixtures/mmconv_eval_sample_209.json")


def poserefer(bin_path, *args, stdin=None):
    p = subprocess.run([bin_path, *args], input=stdin, capture_output=True, text=True, timeout=3600)
    if p.returncode != 0:
        sys.exit(f"poserefer {' '.join(args)} failed ({p.returncode}):\n{p.stderr}")
    return p.stdout


def real_dataset(work):
    """The published records unchanged, a scene of the ids they name, no motion."""
    out = os.path.join(work, "mmconv-209")
    os.makedirs(os.path.join(out, "annotations"), exist_ok=True)
    os.makedirs(os.path.join(out, "scenes"), exist_ok=True)
    with open(FIXTURE) as f:
        text = f.read()
    records = json.loads(text)
    with open(os.path.join(out, "annotations/mmconv_eval_sample_209.json"), "w") as f:
        f.write(text)
    scene = {}
    for i, r in enumerate(records.values()):
        scene.setdefault(r["object_id"], {
            "bbox_center": [0.5 * i, 0.5, 1.0], "bbox_size": [0.4, 0.4, 0.4],
            "volume_total": 0.064, "category": ""})
    with open(os.path.join(out, "scenes/FloorPlan209.json"), "w") as f:
        json.dump(scene, f)
    meta = {
        "dataset": "mmconv-eval-sample-209",
        "description": "the published evaluation records of room 209; scene made from their object ids; no motion",
        "fps": 30.0, "joint_layout": "smplx55",
        "rooms": [{"room_id": "FloorPlan209", "scene": "scenes/FloorPlan209.json"}],
        "annotations": [{"format": "mmconv_eval", "path": "annotations/mmconv_eval_sample_209.json"}],
    }
    with open(os.path.join(out, "metadata.json"), "w") as f:
        json.dump(meta, f)
    return out, records, sorted(scene)


# MM-Conv's published figures (DATA.md and the paper; the category figures are of the public
# evaluation release's 513 exact references, as issue 14 counted them).
PAPER = {
    "records": "~4,200", "references": "3,764", "types": "1,433 / 521 / 1,810", "pointing": "55%",
    "auc": "0.97", "tiers": "1,344 / 558 / 153 / 1,543 / 166",
    "exact_categories": "63 in 513", "top5_share": "32% (sofa, television, rug, painting, floor lamp)",
    "rare": "25",
}


def standin_summary(bin_path, data):
    """The stand-in beside MM-Conv's published figures, from `data check` and the data's files."""
    check = json.loads(poserefer(bin_path, "data", "check", data))
    with open(os.path.join(data, "metadata.json")) as f:
        meta = json.load(f)
    scenes = {}
    for room in meta["rooms"]:
        with open(os.path.join(data, room["scene"])) as f:
            scenes[room["room_id"]] = json.load(f)
    labels = sorted({o["category"] for sc in scenes.values() for o in sc.values()})
    category = {v["id"]: v for v in map(json.loads, poserefer(bin_path, "vocab", *labels).splitlines())}
    counts = {}
    with open(os.path.join(data, "annotations/references.jsonl")) as f:
        for line in f:
            r = json.loads(line)
            room = "FloorPlan" + r["recording_id"].split("_")[3]
            o = scenes.get(room, {}).get(r.get("object_id") or "")
            if r["ref_type"] != "exact" or not r["utterance"].strip() or o is None:
                continue
            c = category[o["category"]]
            if not c["structure"]:
                counts[c["category"]] = counts.get(c["category"], 0) + 1
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    total = sum(counts.values())
    styles = {}
    pointing = n_truth = 0
    with open(os.path.join(data, meta["gesture_truth"])) as f:
        for line in f:
            t = json.loads(line)
            n_truth += 1
            if t["kind"] == "point":
                pointing += 1
                styles[t["style"]] = styles.get(t["style"], 0) + 1
    tiers = check["tiers"]
    summary = {
        "check": check,
        "exact_categories": len(counts), "exact_references": total,
        "top5": ranked[:5], "top5_share": sum(n for _, n in ranked[:5]) / total,
        "rare_categories": sum(1 for _, n in ranked if n <= 3),
        "pointing_share": pointing / n_truth, "pointing_styles": styles,
    }
    rt = check["ref_types"]
    md = ("| | paper (MM-Conv) | stand-in |\n|---|---|---|\n"
          f"| records / references after the filter | {PAPER['records']} / {PAPER['references']} | {check['records']:,} / {check['references']:,} |\n"
          f"| exact / partitive / pronominal | {PAPER['types']} | {rt['exact']:,} / {rt['part']:,} / {rt['pronominal']:,} |\n"
          f"| pointing (generator truth) | {PAPER['pointing']} | {100 * summary['pointing_share']:.0f}% ("
          + ", ".join(f"{k} {v:,}" for k, v in sorted(styles.items())) + ") |\n"
          f"| gesture classifier AUC, clear pointing vs none | {PAPER['auc']} | {check['gesture']['auc_clear_vs_none']:.2f} |\n"
          f"| tiers T1 / T2 / T3 / T4 / T5 | {PAPER['tiers']} | " + " / ".join(f"{tiers[t]:,}" for t in ["T1", "T2", "T3", "T4", "T5"]) + " |\n"
          f"| categories named by exact references | {PAPER['exact_categories']} | {len(counts)} in {total:,} |\n"
          f"| the five most named, share | {PAPER['top5_share']} | {100 * summary['top5_share']:.0f}% ("
          + ", ".join(c for c, _ in ranked[:5]) + ") |\n"
          f"| categories with three exact references or fewer | {PAPER['rare']} | {summary['rare_categories']} |\n")
    return summary, md


def mean_sd(v):
    m = sum(v) / len(v)
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return {"mean": m, "std": sd, "per_seed": v}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="data/standin")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--out", default="docs/results/standin-seed3-epochs50")
    ap.add_argument("--work", default="runs/realism")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/poserefer"))
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    os.makedirs(a.out, exist_ok=True)
    real, records, ids = real_dataset(a.work)
    vocab = [json.loads(l) for l in poserefer(a.bin, "vocab", *ids).splitlines()]
    candidates = [v["id"] for v in vocab if not v["structure"]]
    references = [r for r in records.values() if r["object_id"] in candidates and r["utterance"].strip()]
    t_minilm, zero = [], []
    t5_minilm, t5_zero = [], []
    for seed in range(a.seeds):
        bundle = os.path.join(a.work, f"t_minilm-seed{seed}")
        if not os.path.exists(os.path.join(bundle, "manifest.json")):
            poserefer(a.bin, "train", "--config", "T_minilm", "--data", a.data, "--out", bundle,
                      "--folds", "all", "--seed", str(seed), "--epochs", str(a.epochs))
        out = json.loads(poserefer(a.bin, "eval", "--bundle", bundle, "--data", real,
                                   "--config", "T_minilm", "--model", "all", "--zero-shot"))
        by = {r["config"]: r for r in out["results"]}
        t_minilm.append(by["T_minilm"]["top1"])
        t5_minilm.append(by["T_minilm"]["top5"])
        zero.append(by["MiniLM_zero_shot"]["top1"])
        t5_zero.append(by["MiniLM_zero_shot"]["top5"])
        n = by["T_minilm"]["n"]
    chance1 = 100.0 / len(candidates)
    chance5 = 100.0 * min(5, len(candidates)) / len(candidates)
    result = {
        "data": "the 40 published MM-Conv evaluation records of room 209 (method/tests/fixtures/mmconv_eval_sample_209.json), a scene made of the ids they name, no motion",
        "n": n,
        "references_with_a_candidate_target": len(references),
        "candidates": len(candidates),
        "chance": {"top1": chance1, "top5": chance5},
        "ref_types": sorted({r["ref_type"] for r in records.values()}),
        "seeds": a.seeds, "epochs": a.epochs, "trained_on": a.data,
        "T_minilm": {"top1": mean_sd(t_minilm), "top5": mean_sd(t5_minilm),
                     "model": "the all-rooms model of `poserefer train --config T_minilm --folds all` on the stand-in"},
        "MiniLM_zero_shot": {"top1": mean_sd(zero), "top5": mean_sd(t5_zero)},
        "note": "n is small (40, all exact references) and the made scene has fewer candidates than the real room: a check of direction, not a measurement; nothing is fitted to these records",
    }
    with open(os.path.join(a.out, "realism.json"), "w") as f:
        json.dump(result, f, indent=2)
        f.write("\n")
    fmt = lambda m: f"{m['mean']:.1f} ± {m['std']:.1f}"
    md = (f"| on the {n} real records of room 209 ({len(candidates)} candidates) | top-1 (%) | top-5 (%) |\n"
          f"|---|---|---|\n"
          f"| chance | {chance1:.1f} | {chance5:.1f} |\n"
          f"| MiniLM zero-shot (nothing trained) | {fmt(result['MiniLM_zero_shot']['top1'])} | {fmt(result['MiniLM_zero_shot']['top5'])} |\n"
          f"| T_minilm trained on the stand-in ({a.seeds} seeds, {a.epochs} epochs) | {fmt(result['T_minilm']['top1'])} | {fmt(result['T_minilm']['top5'])} |\n")
    with open(os.path.join(a.out, "realism.md"), "w") as f:
        f.write(md)
    sys.stdout.write(md)
    summary, smd = standin_summary(a.bin, a.data)
    with open(os.path.join(a.out, "standin.json"), "w") as f:
        json.dump(summary, f, indent=2)
        f.write("\n")
    with open(os.path.join(a.out, "standin.md"), "w") as f:
        f.write(smd)
    sys.stdout.write(smd)


if __name__ == "__main__":
    main()
