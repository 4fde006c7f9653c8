#!/usr/bin/env python3
"""Live memory soak (issue 27): `launch/live.toml` with a Python source sending ONE open-ended
session at 30 fps for a while, sampling every stage's resident memory and open files (and the
Python source's) and the host's iceoryx2 shared-memory files, as `scripts/soak.py` does (its
functions), to show they stay flat. A benchmark, not a test: run it on a quiet machine.

    python3 scripts/soak_live.py --minutes 10 --out docs/results/soak-live

The source (`scripts/live_latency.py source --loop --clock wall`, in the venv with the
`poserefer` package) streams one recorded session (`poserefer data session`) in real time and
loops it as one session that never ends: frame indices and wall-clock event times keep
increasing, and each pass's cues come again with fresh reference ids (and their ground truth,
for the scorer). The affordance runs with `live=true window_s=60` (launch/live.toml), so it
must keep only the last 60 s of frames. Growth is measured from the end of the warm-up
(`--warmup`, at least 90 s: the 60 s window must fill first) to the end. Writes `soak.csv`
(every sample), `soak.json` (the summary) and `soak.md` (the table).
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from soak import children, lines, open_files, rss_kib, shm_segments  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
STAGES = ["affordance", "text-encoder", "fusion", "scorer"]
SOURCE = "python-source"


def rss_parts(pid):
    """(RssAnon, RssShmem) in KiB: a stage's own heap against the iceoryx2 shared memory it
    has touched (a publisher's data segment is touched slot by slot, so at 30 fps its pages
    come in slowly and RSS rises until every slot has been used once)."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            k = line.split(":")[0]
            if k in ("RssAnon", "RssShmem"):
                out[k] = int(line.split()[1])
    except OSError:
        pass
    return out.get("RssAnon"), out.get("RssShmem")


def decision_modes(path):
    modes, ids = {}, set()
    try:
        for line in Path(path).read_text().splitlines():
            if line.strip():
                d = json.loads(line)
                modes[d.get("mode", "?")] = modes.get(d.get("mode", "?"), 0) + 1
                ids.add(d.get("reference_id"))
    except OSError:
        pass
    return modes, ids


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=120.0, help="seconds (at least 90)")
    ap.add_argument("--every", type=float, default=5.0, help="seconds between samples")
    ap.add_argument("--data", default="data/standin")
    ap.add_argument("--recording", default="hsi_1_0710_209_001")
    ap.add_argument("--bundle", default="runs/reproduce-e50/bundles/seed-0")
    ap.add_argument("--config", default="PT_minilm")
    ap.add_argument("--launch", default=str(ROOT / "launch/live.toml"),
                    help="the launch file (its settings must be the binary's: pass a copy of the one it was built with)")
    ap.add_argument("--out", default="runs/soak-live")
    ap.add_argument("--work", default="runs/soak-live-run")
    ap.add_argument("--poserefer", default=str(ROOT / "target/release/poserefer"))
    ap.add_argument("--python", default=str(ROOT / "target/py-venv/bin/python"))
    a = ap.parse_args()
    if a.warmup < 90:
        sys.exit("soak_live: the warm-up must be at least 90 s (the 60 s window fills first)")
    out, run = ROOT / a.out, ROOT / a.work
    out.mkdir(parents=True, exist_ok=True)
    run.mkdir(parents=True, exist_ok=True)
    session = run / f"{a.recording}.session.jsonl"
    subprocess.run([a.poserefer, "data", "session", a.data, "--recording", a.recording, "--out", str(session)],
                   check=True, cwd=ROOT)
    decisions = run / "decisions.jsonl"
    stats = run / "source.json"
    for f in (decisions, stats):
        if f.exists():
            f.unlink()
    pipeline = f"soaklive-{os.getpid()}"
    cmd = [
        a.poserefer, "launch", a.launch, "--pipeline", pipeline, "--speed", "1",
        "--bundle", a.bundle, "--config", a.config,
        "--decisions-out", str(decisions), "--log-dir", str(run / "logs"),
    ]
    log = open(run / "launch.log", "w")
    launcher = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    seconds = a.minutes * 60.0
    source = subprocess.Popen(
        [a.python, str(ROOT / "scripts/live_latency.py"), "source", str(session), "--pipeline", pipeline,
         "--clock", "wall", "--loop", "--seconds", str(seconds + 60), "--stats", str(stats)],
        stdout=open(run / "source.log", "w"), stderr=subprocess.STDOUT, cwd=ROOT)
    t0 = time.monotonic()
    samples = []
    stop_at = t0 + seconds
    try:
        while time.monotonic() < stop_at:
            if launcher.poll() is not None:
                sys.exit(f"soak_live: the launch exited early ({launcher.returncode}); see {run}/launch.log")
            if source.poll() is not None:
                sys.exit(f"soak_live: the source exited early ({source.returncode}); see {run}/source.log")
            t = time.monotonic() - t0
            kids = children(launcher.pid)
            kids[SOURCE] = source.pid
            row = {"t_s": round(t, 1), "decisions": lines(decisions), "shm": shm_segments()}
            for s in STAGES + [SOURCE]:
                pid = kids.get(s)
                row[f"{s}_pid"] = pid
                row[f"{s}_rss_kib"] = rss_kib(pid) if pid else None
                row[f"{s}_fds"] = open_files(pid) if pid else None
                row[f"{s}_anon_kib"], row[f"{s}_shmem_kib"] = rss_parts(pid) if pid else (None, None)
            samples.append(row)
            time.sleep(a.every)
    finally:
        if source.poll() is None:
            source.send_signal(signal.SIGINT)
            try:
                source.wait(timeout=20)
            except subprocess.TimeoutExpired:
                source.kill()
                source.wait()
        # Fusion decides a cue still pending once its pathways are gone: give the last one
        # its time before the stages stop.
        time.sleep(2)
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
        sys.exit("soak_live: too short for its warm-up")
    first, last = warm[0], warm[-1]
    stages = {}
    for s in STAGES + [SOURCE]:
        pids = {r[f"{s}_pid"] for r in samples if r[f"{s}_pid"]}
        rss = [r[f"{s}_rss_kib"] for r in warm if r[f"{s}_rss_kib"]]
        fds = [r[f"{s}_fds"] for r in warm if r[f"{s}_fds"] is not None]
        if not rss or not first[f"{s}_rss_kib"] or not last[f"{s}_rss_kib"]:
            stages[s] = {"processes": len(pids), "missing": True}
            continue
        stages[s] = {
            "processes": len(pids),
            "rss_mib_after_warmup": round(first[f"{s}_rss_kib"] / 1024, 1),
            "rss_mib_end": round(last[f"{s}_rss_kib"] / 1024, 1),
            "rss_mib_max": round(max(rss) / 1024, 1),
            "rss_growth_pct": round(100.0 * (last[f"{s}_rss_kib"] / first[f"{s}_rss_kib"] - 1.0), 2),
            "rss_growth_kib": last[f"{s}_rss_kib"] - first[f"{s}_rss_kib"],
            "anon_growth_kib": (last[f"{s}_anon_kib"] or 0) - (first[f"{s}_anon_kib"] or 0),
            "shmem_growth_kib": (last[f"{s}_shmem_kib"] or 0) - (first[f"{s}_shmem_kib"] or 0),
            "fds_after_warmup": first[f"{s}_fds"],
            "fds_end": last[f"{s}_fds"],
            "fds_max": max(fds),
        }
    try:
        sent = json.loads(stats.read_text())
    except (OSError, ValueError):
        sent = {}
    modes, ids = decision_modes(decisions)
    summary = {
        "minutes": a.minutes,
        "warmup_s": a.warmup,
        "recording": a.recording,
        "bundle": a.bundle,
        "config": a.config,
        "samples": len(samples),
        "loadavg_end": os.getloadavg(),
        "source": sent,
        "cues_sent": sent.get("cues"),
        "decisions": len(ids),
        "decision_modes": modes,
        "decisions_per_min": round(len(ids) / (samples[-1]["t_s"] / 60.0), 1),
        "shm_after_warmup": first["shm"],
        "shm_end": last["shm"],
        "shm_max": max(r["shm"] for r in warm),
        "stages": stages,
    }
    (out / "soak.json").write_text(json.dumps(summary, indent=1) + "\n")
    md = [
        f"{summary['minutes']:g} min live at {sent.get('frames_per_s', '?')} frames/s from one Python source "
        f"(one open-ended session: {sent.get('frames', '?')} frames, {sent.get('cues', '?')} cues), "
        f"{summary['decisions']} decisions ("
        + ", ".join(f"{m} {n}" for m, n in sorted(modes.items()))
        + f"); growth from {a.warmup:g} s to the end. iceoryx2 shared-memory files: "
        f"{summary['shm_after_warmup']} after the warm-up, {summary['shm_end']} at the end "
        f"(at most {summary['shm_max']}).",
        "",
        "| process | processes | RSS after warm-up (MiB) | RSS at the end (MiB) | RSS at most (MiB) | growth | of it heap (KiB) | of it shared memory (KiB) | open files after warm-up | at the end | at most |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s, x in stages.items():
        if x.get("missing"):
            md.append(f"| {s} | {x['processes']} | – | – | – | – | – | – | – | – | – |")
            continue
        md.append(
            f"| {s} | {x['processes']} | {x['rss_mib_after_warmup']} | {x['rss_mib_end']} | {x['rss_mib_max']} | "
            f"{x['rss_growth_pct']:+.2f}% | {x['anon_growth_kib']:+d} | {x['shmem_growth_kib']:+d} | {x['fds_after_warmup']} | {x['fds_end']} | {x['fds_max']} |"
        )
    (out / "soak.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    bad = [s for s, x in stages.items()
           if x.get("missing") or x["rss_growth_pct"] >= 5.0 or x["fds_end"] > x["fds_after_warmup"]]
    if bad or summary["shm_end"] > summary["shm_after_warmup"]:
        print(f"soak_live: growth in {bad or 'shared memory'}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
