#!/usr/bin/env python3
"""What a clock skew between the pose host and the speech host does to the decisions (issue 28,
"say what a skew does to decisions"). A measurement, not a test.

    python3 scripts/clock_skew.py --out docs/results/clock-skew

Live sources stamp event times with their host's wall clock (docs/LIVE.md). When the speech
comes from a host whose clock is `skew` ahead of the pose host's, every cue's phrase window
reaches the affordance `skew` late against the frames of the same moment. This makes a copy of
the dataset per skew with every word and phrase time shifted by it (the motion, scenes and
ground truth untouched: links), and with the annotated hold frame removed, as live input has
none: the hold frame is then found by the hold-frame rule in the shifted window, as the stages
find it. Each copy is evaluated with `poserefer eval` (the same bundle, configuration and
model), and the change against the unshifted copy is the skew's cost. Writes
`clock_skew.json` and `clock_skew.md`.
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def shifted_copy(data: Path, out: Path, skew_s: float) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for entry in data.iterdir():
        if entry.name in ("annotations", "cache"):
            continue
        link = out / entry.name
        if not link.exists():
            link.symlink_to(entry.resolve())
    (out / "annotations").mkdir(exist_ok=True)
    with open(data / "annotations/references.jsonl") as src, \
            open(out / "annotations/references.jsonl", "w") as dst:
        for line in src:
            r = json.loads(line)
            r["timing"] = {k: v + skew_s for k, v in r["timing"].items()}
            for w in r.get("words") or []:
                w["start"] += skew_s
                w["end"] += skew_s
            r["hold_frame"] = None
            dst.write(json.dumps(r) + "\n")


def evaluate(a, data: Path, config: str) -> dict:
    cmd = [a.poserefer, "eval", "--bundle", a.bundle, "--data", str(data), "--config", config,
           "--model", a.model]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--poserefer", default=str(ROOT / "target/release/poserefer"))
    p.add_argument("--data", default=str(ROOT / "data/standin"))
    p.add_argument("--bundle", default=str(ROOT / "bundles/standin-seed0"))
    p.add_argument("--configs", default="PT_minilm,PT")
    p.add_argument("--model", default="loro")
    p.add_argument("--skews-ms", default="0,10,33,100,300,1000,-100,-300")
    p.add_argument("--work", default=str(ROOT / "target/clock-skew"))
    p.add_argument("--out", required=True)
    a = p.parse_args()
    rows = []
    for ms in [float(s) for s in a.skews_ms.split(",")]:
        copy = Path(a.work) / f"skew-{ms:+.0f}ms"
        shifted_copy(Path(a.data), copy, ms / 1e3)
        for config in a.configs.split(","):
            r = evaluate(a, copy, config)["results"][0]
            rows.append({"skew_ms": ms, "config": config, "n": r["n"], "top1": r["top1"],
                         "top5": r["top5"], "model": r["model"]})
            print(f"skew {ms:+.0f} ms, {config}: top-1 {r['top1']:.1f}%", file=sys.stderr)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"command": " ".join(["python3", "scripts/clock_skew.py"] + sys.argv[1:]),
            "data": a.data, "bundle": a.bundle, "model": a.model,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    (out / "clock_skew.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    base = {r["config"]: r for r in rows if r["skew_ms"] == 0}
    md = [f"Measured {meta['date']} with `{meta['command']}` (bundle `{Path(a.bundle).name}`, "
          f"`--model {a.model}`, every reference of `{Path(a.data).name}`, hold frames found by "
          "the rule as live input's are).", "",
          "| speech host's clock ahead of the pose host's | configuration | top-1 | change | top-5 | change |",
          "|---:|---|---:|---:|---:|---:|"]
    for r in rows:
        b = base.get(r["config"])
        d1 = f"{r['top1'] - b['top1']:+.1f}" if b else ""
        d5 = f"{r['top5'] - b['top5']:+.1f}" if b else ""
        md.append(f"| {r['skew_ms']:+.0f} ms | {r['config']} | {r['top1']:.1f}% | {d1} | "
                  f"{r['top5']:.1f}% | {d5} |")
    (out / "clock_skew.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))

if __name__ == "__main__":
    main()
