#!/usr/bin/env python3
"""Soak benchmark (issue 12): the local pipeline on a looped replay at full speed for a while,
sampling each stage's resident memory, open files and the host's iceoryx2 shared-memory
segments, to show they stay flat. A benchmark, not a test: run it on a quiet machine.

    python3 scripts/soak.py --minutes 10 --out docs/results/soak

It starts `poserefer launch launch/local.toml` with both replays looping (`passes = 0`: each
pass after the first gets fresh ids, so every stage does the whole work again), samples every
`--every` seconds, stops the launch with SIGINT, and writes `soak.csv` (every sample),
`soak.json` (the summary) and `soak.md` (the table `docs/PERFORMANCE.md` publishes).
Growth is measured from the end of the warm-up (`--warmup` seconds: the first passes fill
caches, queues and the topics' history) to the end.
"""

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STAGES = ["pose-replay", "speech-replay", "affordance", "text-encoder", "fusion", "scorer"]


def children(pid):
    """The launcher's stage processes: stage name -> pid."""
    out = {}
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return out
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in cmd]
        if "stage" in args:
            i = args.index("stage")
            if i + 1 < len(args):
                out[args[i + 1]] = int(k)
    return out


def rss_kib(pid):
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def open_files(pid):
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def shm_segments():
    try:
        return len([n for n in os.listdir("/dev/shm") if "iox2" in n])
    except OSError:
        return None


def lines(path):
    try:
        with open(path, "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=120.0, help="seconds")
    ap.add_argument("--every", type=float, default=5.0, help="seconds between samples")
    ap.add_argument("--data", default="data/standin")
    ap.add_argument("--bundle", default="bundles/standin-seed0")
    ap.add_argument("--out", default="runs/soak")
    ap.add_argument("--poserefer", default=str(ROOT / "target/release/poserefer"))
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    run = Path("runs/soak-run")
    run.mkdir(parents=True, exist_ok=True)
    decisions = run / "decisions.jsonl"
    if decisions.exists():
        decisions.unlink()
    cmd = [
        a.poserefer, "launch", str(ROOT / "launch/local.toml"),
        "--pipeline", f"soak-{os.getpid()}",
        "--data", a.data, "--bundle", a.bundle, "--speed", "0",
        "--decisions-out", str(decisions), "--log-dir", str(run / "logs"),
        "--set", "pose-replay.passes=0", "--set", "speech-replay.passes=0",
    ]
    log = open(run / "launch.log", "w")
    launcher = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    t0 = time.monotonic()
    samples = []
    stop_at = t0 + a.minutes * 60.0
    try:
        while time.monotonic() < stop_at:
            if launcher.poll() is not None:
                sys.exit(f"soak: the launch exited early ({launcher.returncode}); see {run}/launch.log")
            t = time.monotonic() - t0
            kids = children(launcher.pid)
            row = {"t_s": round(t, 1), "decisions": lines(decisions), "shm": shm_segments()}
            for s in STAGES:
                pid = kids.get(s)
                row[f"{s}_pid"] = pid
                row[f"{s}_rss_kib"] = rss_kib(pid) if pid else None
                row[f"{s}_fds"] = open_files(pid) if pid else None
            samples.append(row)
            time.sleep(a.every)
    finally:
        launcher.send_signal(signal.SIGINT)
        try:
            launcher.wait(timeout=30)
        except subprocess.TimeoutExpired:
            launcher.kill()
            launcher.wait()
    with open(out / "soak.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(samples[0].keys()))
        w.writeheader()
        w.writerows(samples)
    warm = [r for r in samples if r["t_s"] >= a.warmup]
    if len(warm) < 2:
        sys.exit("soak: too short for its warm-up")
    first, last = warm[0], warm[-1]
    stages = {}
    for s in STAGES:
        pids = {r[f"{s}_pid"] for r in samples if r[f"{s}_pid"]}
        rss = [r[f"{s}_rss_kib"] for r in warm if r[f"{s}_rss_kib"]]
        fds = [r[f"{s}_fds"] for r in warm if r[f"{s}_fds"] is not None]
        stages[s] = {
            "processes": len(pids),
            "rss_mib_after_warmup": round(first[f"{s}_rss_kib"] / 1024, 1),
            "rss_mib_end": round(last[f"{s}_rss_kib"] / 1024, 1),
            "rss_mib_max": round(max(rss) / 1024, 1),
            "rss_growth_pct": round(100.0 * (last[f"{s}_rss_kib"] / first[f"{s}_rss_kib"] - 1.0), 2),
            "fds_after_warmup": first[f"{s}_fds"],
            "fds_end": last[f"{s}_fds"],
            "fds_max": max(fds),
        }
    summary = {
        "minutes": a.minutes,
        "warmup_s": a.warmup,
        "samples": len(samples),
        "decisions": samples[-1]["decisions"],
        "decisions_per_s": round(samples[-1]["decisions"] / samples[-1]["t_s"], 1),
        "shm_after_warmup": first["shm"],
        "shm_end": last["shm"],
        "shm_max": max(r["shm"] for r in warm),
        "stages": stages,
    }
    (out / "soak.json").write_text(json.dumps(summary, indent=1) + "\n")
    md = [
        f"{summary['minutes']:g} min at full speed, {summary['decisions']} decisions "
        f"({summary['decisions_per_s']}/s); growth from {a.warmup:g} s to the end. iceoryx2 "
        f"shared-memory files: {summary['shm_after_warmup']} after the warm-up, "
        f"{summary['shm_end']} at the end (at most {summary['shm_max']}).",
        "",
        "| stage | processes | RSS after warm-up (MiB) | RSS at the end (MiB) | growth | open files after warm-up | at the end | at most |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s, x in stages.items():
        md.append(
            f"| {s} | {x['processes']} | {x['rss_mib_after_warmup']} | {x['rss_mib_end']} | "
            f"{x['rss_growth_pct']:+.2f}% | {x['fds_after_warmup']} | {x['fds_end']} | {x['fds_max']} |"
        )
    (out / "soak.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    bad = [s for s, x in stages.items() if x["rss_growth_pct"] >= 5.0 or x["fds_end"] > x["fds_after_warmup"]]
    if bad or summary["shm_end"] > summary["shm_after_warmup"]:
        print(f"soak: growth in {bad or 'shared memory'}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
