#!/usr/bin/env python3
"""Live latency benchmark (issue 27): the decision latency after the last needed frame with a
Python source at 30 fps against the replay-fed pipeline, side by side in one run.

    python3 scripts/live_latency.py --rounds 3 --out docs/results/live-latency

Each round runs, one after the other (interleaved, so the machine's noise hits both alike):

- **replay**: `launch/local.toml` at `--speed 1` on one recording (both replays with
  `recordings=1` from `start_recording`), as `poserefer bench`'s `realtime` runs it;
- **live**: `launch/live.toml` (pose-replay and speech-replay `external`, the affordance with
  `live=true window_s=60`) with a Python source streaming the same recording's session
  (`poserefer data session`) at its capture rate (30 fps): the scene, every frame on time,
  every cue at its phrase end, as `examples/live_source.py` does (its logic, copied here as
  the `source` sub-command, which runs in the venv that has the `poserefer` package).

Both are watched by `poserefer observe` on their own namespace (unique per run), which times
each decision's arrival after the arrival of the last frame its windows need. Both launches
run `--until-done` (the live source ends its stream) and are stopped with SIGINT, then killed,
if they outlive the recording.

Event times: `observe` finds a decision's last needed frame from the decision's event time
(`frame = event_time_s x fps`), which is the recording's own timeline for a replay. So the
live source stamps its frames and cues on *its own* clock started at the session's start
(`--clock session`, the default here), not the Unix wall clock: with wall-clock stamps
(`--clock wall`, what `examples/live_source.py` sends) every decision is `unmatched` in
`observe`. No stage compares event times with its own clock (fusion's deadlines and silence
run on arrival), so the pipeline's work is the same either way.

Writes `live_latency.json` (every run and the pooled figures) and `live_latency.md` (the table
`docs/PERFORMANCE.md` publishes) under `--out`; the runs' logs and decisions under `--work`.

`source` sub-command (also used by `scripts/soak_live.py`):

    python scripts/live_latency.py source SESSION.jsonl --pipeline NS [--clock wall|session]
        [--loop --seconds S] [--end-stream] [--stats FILE]

With `--loop` the session repeats as ONE open-ended session: frame indices and event times
keep increasing, and every pass's cues get fresh reference ids (`<id>_pNNNN`) with their
phrase windows, hold frames and word timings moved by the pass's offset.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV_PY = ROOT / "target/py-venv/bin/python"


# --- the source (runs in the venv with `poserefer` and `iceoryx2`) -------------------------


def read_session(path):
    """The scene, the frames and the cues of a session file, in its order (live_source.py's)."""
    scene, frames, cues = None, [], []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            item = json.loads(line)
            if "scene" in item:
                scene = item["scene"]
            elif "frame" in item:
                frames.append(item["frame"])
            elif "cue" in item:
                cues.append((item["cue"], item.get("truth")))
            else:
                sys.exit(f"{path}:{n}: neither a scene, a frame nor a cue: {sorted(item)}")
    if scene is None:
        sys.exit(f"{path}: no scene")
    return scene, frames, cues


class _Stop(Exception):
    pass


def source_main(argv):
    p = argparse.ArgumentParser(prog="live_latency.py source")
    p.add_argument("session")
    p.add_argument("--pipeline", required=True)
    p.add_argument("--clock", choices=["session", "wall"], default="session",
                   help="event times: the source's clock from the session's start, or the Unix wall clock")
    p.add_argument("--loop", action="store_true", help="repeat the session as one open-ended session")
    p.add_argument("--seconds", type=float, default=0.0, help="with --loop: stop after this long (0: on SIGINT/SIGTERM)")
    p.add_argument("--end-stream", action="store_true")
    p.add_argument("--no-truth", action="store_true")
    p.add_argument("--wait-s", type=float, default=120.0)
    p.add_argument("--stats", help="write what was sent here (JSON)")
    a = p.parse_args(argv)

    from poserefer import Source
    from poserefer.source import IOX

    def stop(*_):
        raise _Stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)

    scene, frames, cues = read_session(a.session)
    recording = scene["recording_id"]
    n_frames = len(frames)
    rate_hz = frames[0]["frame_rate_mhz"] / 1000.0 if frames else 30.0
    period_s = n_frames / rate_hz  # one pass of the session
    pose = Source(a.pipeline, "pose-replay", IOX)
    speech = Source(a.pipeline, "speech-replay", IOX)
    sent = {"frames": 0, "cues": 0, "passes": 0, "late_max_ms": 0.0, "late_over_5ms": 0, "references": []}
    keep_ids = not a.loop
    t_start = time.monotonic()
    try:
        for src in (pose, speech):
            missing = src.wait_for_readers(timeout=a.wait_s)
            if missing:
                print(f"{src.stage}: went on without {missing}", file=sys.stderr)
        t0_wall = time.time_ns() if a.clock == "wall" else 0
        pose.send_scene(
            scene_id=scene["scene_id"], recording_id=recording,
            objects=[(o["id"], o["category"], o["centre"], o["size"]) for o in scene["objects"]],
            event_time_ns=t0_wall,
        )
        timeline = [(f["frame_index"] / rate_hz, 0, i) for i, f in enumerate(frames)]
        timeline += [(c["phrase_end_s"], 1, i) for i, (c, _) in enumerate(cues)]
        timeline.sort()
        t0 = time.monotonic()
        sent["started_unix_s"] = time.time()
        p_ix = 0
        while True:
            shift_s = p_ix * period_s
            shift_f = p_ix * n_frames
            for at, kind, i in timeline:
                at_s = shift_s + at
                if a.loop and a.seconds > 0 and at_s > a.seconds:
                    raise _Stop()
                delay = t0 + at_s - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    late = -delay * 1000.0
                    sent["late_max_ms"] = max(sent["late_max_ms"], late)
                    sent["late_over_5ms"] += late > 5.0
                event = t0_wall + int(at_s * 1e9)
                if kind == 0:
                    f = frames[i]
                    pose.send_frame(f["joints"], frame_index=f["frame_index"] + shift_f, recording_id=recording,
                                    event_time_ns=event, rate_hz=rate_hz, confidence=f["confidence"])
                    sent["frames"] += 1
                    continue
                c, truth = cues[i]
                rid = c["reference_id"] if p_ix == 0 and keep_ids else f"{c['reference_id']}_p{p_ix:04d}"
                if truth is not None and not a.no_truth:
                    speech.send_ground_truth(reference_id=rid, recording_id=recording,
                                             target_object_id=truth["target_object_id"], event_time_ns=event)
                speech.send_cue(
                    reference_id=rid, recording_id=recording, utterance=c["utterance"],
                    phrase=c["phrase"],
                    phrase_window=(c["phrase_start_s"] + shift_s, c["phrase_end_s"] + shift_s),
                    hold_frame=None if c["hold_frame"] < 0 else c["hold_frame"] + shift_f,
                    words=[(w["word"], w["start_s"] + shift_s, w["end_s"] + shift_s) for w in c["words"]],
                    event_time_ns=event,
                )
                sent["cues"] += 1
                if not a.loop:
                    sent["references"].append(rid)
            sent["passes"] += 1
            p_ix += 1
            if not a.loop:
                break
        pose.end_recording(recording)
        speech.end_recording(recording)
        if a.end_stream:
            pose.end_stream()
            speech.end_stream()
    except _Stop:
        pass
    finally:
        sent["seconds"] = round(time.monotonic() - t_start, 1)
        sent["frames_per_s"] = round(sent["frames"] / max(time.monotonic() - t_start, 1e-9), 2)
        try:
            pose.close()
            speech.close()
        finally:
            if a.stats:
                Path(a.stats).write_text(json.dumps(sent) + "\n")
    print(f"source: sent {sent['frames']} frames and {sent['cues']} cues of {recording} "
          f"({sent['passes']} full passes) in {sent['seconds']} s; late at most {sent['late_max_ms']:.1f} ms",
          file=sys.stderr)
    return 0


# --- the benchmark (any python3) ------------------------------------------------------------


def stop_launcher(proc, wait_s):
    """Waits up to `wait_s` for the launcher to end by itself, then SIGINT, then kill."""
    try:
        proc.wait(timeout=wait_s)
        return
    except subprocess.TimeoutExpired:
        pass
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def decisions_of(path):
    out = []
    try:
        for line in Path(path).read_text().splitlines():
            if line.strip():
                out.append(json.loads(line))
    except OSError:
        pass
    return out


def one_run(kind, rnd, a, work, references, recording_s):
    name = f"lat{kind[0]}-{os.getpid()}-{rnd}"
    d = work / f"{kind}-{rnd}"
    d.mkdir(parents=True, exist_ok=True)
    decisions = d / "decisions.jsonl"
    observed = d / "observe.json"
    for f in (decisions, observed):
        if f.exists():
            f.unlink()
    common = ["--pipeline", name, "--speed", "1", "--until-done", "--bundle", a.bundle, "--config", a.config,
              "--decisions-out", str(decisions), "--log-dir", str(d / "logs")]
    if kind == "replay":
        cmd = [a.poserefer, "launch", str(ROOT / "launch/local.toml"), *common, "--data", a.data]
        for s in ("pose-replay", "speech-replay"):
            cmd += ["--set", f"{s}.recordings=1", "--set", f"{s}.start_recording={a.recording}"]
    else:
        cmd = [a.poserefer, "launch", str(ROOT / "launch/live.toml"), *common]
    t0 = time.monotonic()
    launch_log = open(d / "launch.log", "w")
    launcher = subprocess.Popen(cmd, stdout=launch_log, stderr=subprocess.STDOUT, cwd=ROOT)
    procs = [launcher]
    source = None
    try:
        observe = subprocess.Popen(
            [a.poserefer, "observe", "--pipeline", name, "--duration", str(recording_s + 120), "--out", str(observed)],
            stdout=subprocess.DEVNULL, stderr=open(d / "observe.log", "w"), cwd=ROOT)
        procs.append(observe)
        if kind == "live":
            source = subprocess.Popen(
                [str(a.python), str(Path(__file__).resolve()), "source", str(a.session_file), "--pipeline", name,
                 "--clock", a.clock, "--end-stream", "--stats", str(d / "source.json")],
                stdout=open(d / "source.log", "w"), stderr=subprocess.STDOUT, cwd=ROOT)
            procs.append(source)
        # The launch ends by itself (`--until-done`) once every reference has its decision;
        # observe may not see the decisions' end-of-stream mark, so it gets SIGINT (it writes
        # its figures on Ctrl-C) a few seconds after the launch is gone.
        stop_launcher(launcher, recording_s + 240)
        if source is not None:
            source.wait(timeout=60)
        try:
            observe.wait(timeout=5)
        except subprocess.TimeoutExpired:
            observe.send_signal(signal.SIGINT)
            observe.wait(timeout=30)
    finally:
        for p in procs:
            if p.poll() is None:
                if p is launcher:
                    p.send_signal(signal.SIGINT)
                    try:
                        p.wait(timeout=30)
                        continue
                    except subprocess.TimeoutExpired:
                        pass
                p.kill()
                p.wait()
    wall = time.monotonic() - t0
    obs = json.loads(observed.read_text())
    ds = decisions_of(decisions)
    modes = {}
    for x in ds:
        modes[x.get("mode", "?")] = modes.get(x.get("mode", "?"), 0) + 1
    ids = {x.get("reference_id") for x in ds}
    row = {
        "kind": kind, "round": rnd, "pipeline": name, "wall_s": round(wall, 1),
        "observed": obs["decisions"], "unmatched": obs["unmatched"],
        "ms": obs["after_last_needed_frame_ms"],
        "slowest": obs.get("slowest", []),
        "decisions": len(ds), "references": len(references),
        "decided": len(ids & set(references)), "missing": sorted(set(references) - ids),
        "modes": modes, "launcher_rc": launcher.returncode,
    }
    if source is not None:
        try:
            row["source"] = json.loads((d / "source.json").read_text())
            row["source"].pop("references", None)
        except (OSError, ValueError):
            row["source"] = None
        row["source_rc"] = source.returncode
    # Every latency sample, for the pooled figures: observe gives only p50/p99/max, so the
    # pooled line is the runs' median p50, median p99 and the max of max.
    print(f"{kind} round {rnd}: p50 {row['ms']['p50']:.2f} ms, p99 {row['ms']['p99']:.2f} ms, "
          f"max {row['ms']['max']:.2f} ms; {row['observed']} observed ({row['unmatched']} unmatched), "
          f"{row['decided']}/{row['references']} decided {modes} in {wall:.0f} s", file=sys.stderr)
    return row


def bench_main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--recording", default="hsi_1_0710_209_001")
    ap.add_argument("--data", default="data/standin")
    ap.add_argument("--bundle", default="runs/reproduce-e50/bundles/seed-0")
    ap.add_argument("--config", default="PT_minilm")
    ap.add_argument("--clock", choices=["session", "wall"], default="session")
    ap.add_argument("--out", default="docs/results/live-latency")
    ap.add_argument("--work", default="runs/live-latency")
    ap.add_argument("--poserefer", default=str(ROOT / "target/release/poserefer"))
    ap.add_argument("--python", default=str(VENV_PY), help="a Python with poserefer and iceoryx2")
    ap.add_argument("--only", choices=["replay", "live"], help="run one side only (a check, not the benchmark)")
    a = ap.parse_args(argv)
    out, work = ROOT / a.out, ROOT / a.work
    out.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    a.session_file = work / f"{a.recording}.session.jsonl"
    subprocess.run([a.poserefer, "data", "session", a.data, "--recording", a.recording, "--out",
                    str(a.session_file)], check=True, cwd=ROOT)
    _, frames, cues = read_session(a.session_file)
    references = [c["reference_id"] for c, _ in cues]
    recording_s = len(frames) / (frames[0]["frame_rate_mhz"] / 1000.0)
    fps = frames[0]["frame_rate_mhz"] / 1000.0
    kinds = [a.only] if a.only else ["replay", "live"]
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    load_before = os.getloadavg()
    runs = []
    for rnd in range(a.rounds):
        order = kinds if rnd % 2 == 0 else kinds[::-1]
        for kind in order:
            runs.append(one_run(kind, rnd, a, work, references, recording_s))
    load_after = os.getloadavg()
    side = {}
    for kind in kinds:
        rs = [r for r in runs if r["kind"] == kind]
        side[kind] = {
            "runs": len(rs),
            "p50_ms_median": round(statistics.median(r["ms"]["p50"] for r in rs), 3),
            "p99_ms_median": round(statistics.median(r["ms"]["p99"] for r in rs), 3),
            "p99_ms_worst": round(max(r["ms"]["p99"] for r in rs), 3),
            "max_ms": round(max(r["ms"]["max"] for r in rs), 3),
            "observed": sum(r["observed"] for r in rs),
            "unmatched": sum(r["unmatched"] for r in rs),
            "decided": sum(r["decided"] for r in rs),
            "references": sum(r["references"] for r in rs),
            "modes": {m: sum(r["modes"].get(m, 0) for r in rs) for m in sorted({m for r in rs for m in r["modes"]})},
        }
    ratio = None
    if "replay" in side and "live" in side:
        ratio = {k: round(side["live"][k] / side["replay"][k], 2) if side["replay"][k] else None
                 for k in ("p50_ms_median", "p99_ms_median", "max_ms")}
    summary = {
        "started": started, "recording": a.recording, "recording_s": round(recording_s, 1), "fps": fps,
        "references": len(references), "bundle": a.bundle, "config": a.config, "clock": a.clock,
        "rounds": a.rounds, "cpus": os.cpu_count(), "loadavg_before": load_before, "loadavg_after": load_after,
        "sides": side, "live_over_replay": ratio, "runs": runs,
    }
    (out / "live_latency.json").write_text(json.dumps(summary, indent=1) + "\n")
    md = [
        f"Decision latency after the last needed frame (`poserefer observe`), {a.recording} "
        f"({recording_s:.0f} s, {len(references)} references, {fps:g} fps), {a.rounds} rounds of each side "
        f"interleaved, `{a.config}`; load average {load_before[0]:.2f} before, {load_after[0]:.2f} after "
        f"({os.cpu_count()} CPUs).",
        "",
        "| run | p50 (ms) | p99 (ms) | max (ms) | decisions observed | decided / references | modes |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in runs:
        md.append(f"| {r['kind']} {r['round'] + 1} | {r['ms']['p50']:.2f} | {r['ms']['p99']:.2f} | {r['ms']['max']:.2f} | "
                  f"{r['observed']} | {r['decided']} / {r['references']} | "
                  + ", ".join(f"{m} {n}" for m, n in sorted(r["modes"].items())) + " |")
    md += ["", "| side | p50 (ms, median of runs) | p99 (ms, median of runs) | p99 (ms, worst run) | max (ms) | decisions observed | decided / references |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for kind, s in side.items():
        md.append(f"| {kind} | {s['p50_ms_median']:.2f} | {s['p99_ms_median']:.2f} | {s['p99_ms_worst']:.2f} | "
                  f"{s['max_ms']:.2f} | {s['observed']} | {s['decided']} / {s['references']} |")
    if ratio:
        md.append(f"| live / replay | {ratio['p50_ms_median']} | {ratio['p99_ms_median']} | | {ratio['max_ms']} | | |")
    md += ["", "The slowest decisions of each run (ms, and which decision of the run it was, in arrival order):", ""]
    for r in runs:
        md.append(f"- {r['kind']} {r['round'] + 1}: " + ", ".join(
            f"{x['ms']:.2f} (#{x['nth_decision']}, {x['reference']})" for x in r.get("slowest", [])))
    (out / "live_latency.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "source":
        sys.exit(source_main(sys.argv[2:]))
    sys.exit(bench_main(sys.argv[1:]))
