#!/usr/bin/env python3
"""What watching a running pipeline costs it (issue 27, "see what flows ... must not slow the
pipeline down: measure it"). A benchmark, not a test: run it on a quiet machine.

    python3 scripts/topic_cost.py --rounds 3 --out docs/results/topic-cost

Each round runs the whole stand-in through `launch/local.toml` at `--speed 0` twice, in
alternating order: once alone and once watched by `poserefer topic echo pose-frames` (every
frame decoded to a JSON line, the heaviest topic) and `poserefer topic hz decisions`, both
started with the launch. The figure is the launch's wall time until every reference has its
decision (`--until-done`), start-up included, as `poserefer bench`'s `--speed 0` row; the
taps' own counts show that they saw the run. Writes `topic_cost.json` and `topic_cost.md`.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run_once(a, watched: bool, n: int) -> dict:
    pipeline = f"topic-cost-{os.getpid()}-{n}"
    out = Path(a.work) / f"{pipeline}.jsonl"
    cmd = [a.poserefer, "launch", str(ROOT / "launch/local.toml"), "--pipeline", pipeline,
           "--speed", "0", "--until-done", "--config", a.config, "--bundle", a.bundle,
           "--data", a.data, "--decisions-out", str(out)]
    taps = []
    started = time.monotonic()
    launch = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if watched:
        for verb, topic in (t.split(":") for t in a.taps.split(",")):
            f = open(Path(a.work) / f"{pipeline}.{verb}.jsonl", "w")
            taps.append((verb, topic, f, subprocess.Popen(
                [a.poserefer, "topic", verb, topic, "--pipeline", pipeline],
                stdout=f, stderr=subprocess.DEVNULL)))
    try:
        _, err = launch.communicate(timeout=a.timeout)
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait()
    wall = time.monotonic() - started
    seen = {}
    for verb, topic, f, p in taps:
        p.terminate()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        f.close()
        seen[f"{verb} {topic}"] = sum(1 for _ in open(f.name))
    decisions = sum(1 for _ in open(out)) if out.exists() else 0
    if launch.returncode != 0:
        sys.exit(f"the launch failed ({launch.returncode}):\n{err[-2000:]}")
    r = {"watched": watched, "wall_s": wall, "decisions": decisions, "tap_lines": seen}
    print(json.dumps(r), file=sys.stderr)
    return r


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--taps", default="echo:pose-frames,hz:decisions",
                   help="the taps that watch, VERB:TOPIC,... (echo or hz)")
    p.add_argument("--data", default=str(ROOT / "data/standin"))
    p.add_argument("--bundle", default=str(ROOT / "runs/reproduce-e50/bundles/seed-0"))
    p.add_argument("--config", default="PT_minilm")
    p.add_argument("--poserefer", default=str(ROOT / "target/release/poserefer"))
    p.add_argument("--work", default="/tmp/topic-cost")
    p.add_argument("--timeout", type=float, default=600.0)
    p.add_argument("--out", default=str(ROOT / "docs/results/topic-cost"))
    a = p.parse_args()
    Path(a.work).mkdir(parents=True, exist_ok=True)
    runs = []
    for n in range(a.rounds):
        # Alternating order, so that a drift of the machine meets both alike.
        order = (False, True) if n % 2 == 0 else (True, False)
        for w in order:
            runs.append(run_once(a, w, len(runs)))
    alone = [r["wall_s"] for r in runs if not r["watched"]]
    watched = [r["wall_s"] for r in runs if r["watched"]]
    summary = {
        "runs": runs,
        "alone_median_s": statistics.median(alone),
        "watched_median_s": statistics.median(watched),
        "ratio_watched_to_alone": statistics.median(watched) / statistics.median(alone),
        "taps": a.taps,
        "what": "the whole stand-in at --speed 0 through launch/local.toml, wall time to the last decision "
                "(start-up included), alone and watched by the taps",
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "topic_cost.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = ["| run | watched | wall (s) | decisions | tap lines |", "|---:|---|---:|---:|---|"]
    for i, r in enumerate(runs, 1):
        taps = ", ".join(f"{k}: {v}" for k, v in r["tap_lines"].items()) or "-"
        lines.append(f"| {i} | {'yes' if r['watched'] else 'no'} | {r['wall_s']:.2f} | {r['decisions']} | {taps} |")
    lines.append("")
    lines.append(f"Taps: {a.taps}. Median wall time alone {summary['alone_median_s']:.2f} s, watched "
                 f"{summary['watched_median_s']:.2f} s: watched / alone = {summary['ratio_watched_to_alone']:.3f}.")
    (out / "topic_cost.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
