#!/usr/bin/env python3
"""A lab's live sources in one script: a mocap bridge and a streaming speech recogniser.

It stands in for the pipeline's two replays (`pose-replay` and `speech-replay`, marked
`external = true` in `launch/live.toml`) and streams one recorded session in real time: the
room's scene first (latched), then every pose frame at the capture's rate and every referring
cue when its phrase has been spoken, with its words and their timings. Event times are this
host's wall clock (the session's start plus the frame's or phrase end's offset), as a capture
system and a recogniser stamp theirs; the frame indices and the phrase window stay the
session's own.

In a lab, replace `session()` with your sensors: each frame is 1..=55 (x, y, z) joints in
metres in the scene's frame, each cue the utterance, the referring phrase ("that lamp") and
its window in seconds of the session, and the word timings the recogniser gives.

The session file is what `poserefer data session DIR --recording ID --out FILE` writes (the
replays' own messages, as JSON lines).

    python3 examples/live_source.py SESSION.jsonl --pipeline lab                 # one host
    python3 examples/live_source.py SESSION.jsonl --pipeline lab --zenoh tls/10.0.0.1:7447 \\
        --tls-dir certs/lab --client                                              # across hosts

Across hosts the script is a Zenoh client of the robot's router (`--client`), as a stage of a
host without a launcher of its own is (`[hosts.sensors] via = "robot"` in the launch file):
each source holds the certificate of the stage it stands in for.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from poserefer import Source
from poserefer.source import IOX, ZENOH


def session(path):
    """The scene, the frames and the cues of a session file, in its order."""
    scene, frames, cues = None, [], []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            try:
                item = json.loads(line)
            except json.JSONDecodeError as e:
                sys.exit(f"{path}:{n}: not JSON: {e}")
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


def sources(a):
    """The two sources, each as the stage it stands in for (over Zenoh, with its certificate)."""
    out = []
    for stage in ("pose-replay", "speech-replay"):
        if a.zenoh:
            from poserefer import TlsFiles

            tls = TlsFiles.from_dir(a.tls_dir, stage) if a.tls_dir else None
            mode = "client" if a.client else "peer"
            out.append(Source(a.pipeline, stage, ZENOH, connect=a.zenoh, tls=tls, mode=mode))
        else:
            out.append(Source(a.pipeline, stage, IOX))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("session", help="a session file (poserefer data session)")
    p.add_argument("--pipeline", default="lab", help="the pipeline's namespace")
    p.add_argument("--zenoh", action="append", metavar="ENDPOINT", help="across hosts: this router")
    p.add_argument("--tls-dir", help="the lab's certificates (poserefer certs)")
    p.add_argument("--client", action="store_true",
                   help="across hosts, from a host without a launcher: a client of the router dialled")
    p.add_argument("--no-truth", action="store_true", help="send no ground truth (no scorer runs)")
    p.add_argument("--end-stream", action="store_true",
                   help="after the session, say no more sessions follow (an --until-done launch ends)")
    p.add_argument("--wait-s", type=float, default=30.0, help="how long to wait for the stages")
    a = p.parse_args()

    scene, frames, cues = session(a.session)
    recording = scene["recording_id"]
    pose, speech = sources(a)
    try:
        for src in (pose, speech):
            missing = src.wait_for_readers(timeout=a.wait_s)
            if missing:
                print(f"{src.stage}: went on without {missing}", file=sys.stderr)
        pose.send_scene(
            scene_id=scene["scene_id"], recording_id=recording,
            objects=[(o["id"], o["category"], o["centre"], o["size"]) for o in scene["objects"]],
            event_time_ns=time.time_ns(),
        )
        rate_hz = frames[0]["frame_rate_mhz"] / 1000.0 if frames else 30.0
        t0_wall = time.time_ns()
        t0 = time.monotonic()
        # One timeline: every frame at frame_index / rate, every cue at its phrase's end.
        timeline = [(f["frame_index"] / rate_hz, 0, i) for i, f in enumerate(frames)]
        timeline += [(c["phrase_end_s"], 1, i) for i, (c, _) in enumerate(cues)]
        timeline.sort()
        for at, kind, i in timeline:
            delay = t0 + at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            event = t0_wall + int(at * 1e9)
            if kind == 0:
                f = frames[i]
                pose.send_frame(f["joints"], frame_index=f["frame_index"], recording_id=recording,
                                event_time_ns=event, rate_hz=rate_hz, confidence=f["confidence"])
                continue
            c, truth = cues[i]
            if truth is not None and not a.no_truth:
                speech.send_ground_truth(reference_id=c["reference_id"], recording_id=recording,
                                         target_object_id=truth["target_object_id"], event_time_ns=event)
            speech.send_cue(
                reference_id=c["reference_id"], recording_id=recording, utterance=c["utterance"],
                phrase=c["phrase"], phrase_window=(c["phrase_start_s"], c["phrase_end_s"]),
                hold_frame=None if c["hold_frame"] < 0 else c["hold_frame"],
                words=[(w["word"], w["start_s"], w["end_s"]) for w in c["words"]],
                event_time_ns=event,
            )
        pose.end_recording(recording)
        speech.end_recording(recording)
        if a.end_stream:
            pose.end_stream()
            speech.end_stream()
        print(f"sent {len(frames)} frames and {len(cues)} cues of {recording} in "
              f"{time.monotonic() - t0:.1f} s", file=sys.stderr)
    finally:
        pose.close()
        speech.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
