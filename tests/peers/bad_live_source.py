#!/usr/bin/env python3
"""A lab's live source that misbehaves, for `tests/tests/live.rs` (issue 27, bad input).

It streams one session file (`poserefer data session`) in real time as
`examples/live_source.py` does, standing in for pose-replay and speech-replay over iceoryx2,
and on the way does what a foreign client may do:

- `--inject`: early in the session, at least `LogLimit::PERIOD` (5 s) apart per topic so that
  each gets its own log line in the stages, it sends
  - junk bytes (random, the message's size) on `cues` and a frame of another schema version on
    `pose-frames`;
  - 6 s later, a frame with a NaN joint on `pose-frames` and a well-formed frame with 17
    joints (the session's have 55);
  - 6 s later, a cue of a recording whose scene it never sends (`UNKNOWN_RECORDING`).
  Each bad frame carries the index of the next real frame, so that a stage which took it
  would then drop the real one as a repeat, and decide differently.
- `--die-after N`: after the timeline's item N it dies (`os._exit`, no close, no end marks),
  as a crashed bridge does.
- `--resume-after N`: a restarted source, it sends the scene again and the timeline's items
  after N, the event times going on from where they were.

Prints one JSON line on stdout with what it sent.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import struct
import sys
import time
from pathlib import Path

from poserefer import Source, wire
from poserefer.source import IOX

ROOT = Path(__file__).resolve().parents[2]
UNKNOWN_RECORDING = "zz_recording_never_described"
UNKNOWN_REFERENCE = "unknown-recording-cue"
# `LogLimit::PERIOD` plus a margin: one log line per topic every 5 s.
SPACING_S = 6.0


def load_example():
    spec = importlib.util.spec_from_file_location("live_source", ROOT / "examples" / "live_source.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def raw(src: Source, topic: str, payload: bytes) -> None:
    """Bytes straight onto a topic's port, past the encoder's checks (a foreign writer)."""
    src._out(topic).port.send(payload)


def frame_message(f, recording, rate_hz, event, joints=None) -> wire.PoseFrame:
    return wire.PoseFrame(
        header=wire.Header(event_time_ns=event),
        frame_index=f["frame_index"],
        frame_rate_mhz=round(rate_hz * 1000),
        recording_id=recording,
        joints=[tuple(j) for j in (joints if joints is not None else f["joints"])],
        confidence=f["confidence"],
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("session")
    p.add_argument("--pipeline", required=True)
    p.add_argument("--inject", action="store_true")
    p.add_argument("--die-after", type=int)
    p.add_argument("--resume-after", type=int, default=-1)
    p.add_argument("--end-stream", action="store_true")
    p.add_argument("--wait-s", type=float, default=120.0)
    p.add_argument("--items", action="store_true", help="print the timeline's length and exit")
    a = p.parse_args()

    scene, frames, cues = load_example().session(a.session)
    recording = scene["recording_id"]
    rate_hz = frames[0]["frame_rate_mhz"] / 1000.0
    timeline = [(f["frame_index"] / rate_hz, 0, i) for i, f in enumerate(frames)]
    timeline += [(c["phrase_end_s"], 1, i) for i, (c, _) in enumerate(cues)]
    timeline.sort()
    if a.items:
        print(json.dumps({"items": len(timeline), "frames": len(frames), "cues": len(cues),
                          "duration_s": timeline[-1][0]}))
        return 0

    pose = Source(a.pipeline, "pose-replay", IOX)
    speech = Source(a.pipeline, "speech-replay", IOX)
    sent = {"frames": 0, "cues": 0, "injected": []}
    for src in (pose, speech):
        missing = src.wait_for_readers(timeout=a.wait_s)
        if missing:
            print(f"{src.stage}: went on without {missing}", file=sys.stderr)
    pose.send_scene(
        scene_id=scene["scene_id"], recording_id=recording,
        objects=[(o["id"], o["category"], o["centre"], o["size"]) for o in scene["objects"]],
        event_time_ns=time.time_ns(),
    )
    start = a.resume_after + 1
    at0 = timeline[start][0] if start < len(timeline) else 0.0
    t0 = time.monotonic() - at0
    t0_wall = time.time_ns() - int(at0 * 1e9)
    # Injections: (session time, what), in the first run only.
    plan = [(2.0, "junk+version"), (2.0 + SPACING_S, "nan+joints"), (2.0 + 2 * SPACING_S, "unknown")]
    plan = [x for x in plan if a.inject]

    def inject(what: str, next_frame, event: int) -> None:
        if what == "junk+version":
            raw(speech, "cues", os.urandom(wire.ReferenceCue.SIZE))
            m = frame_message(next_frame, recording, rate_hz, event)
            b = bytearray(m.encode())
            struct.pack_into("<H", b, 4, wire.SCHEMA_VERSION + 1)
            raw(pose, "pose-frames", bytes(b))
        elif what == "nan+joints":
            m = frame_message(next_frame, recording, rate_hz, event)
            b = bytearray(m.encode())
            struct.pack_into("<f", b, 112, math.nan)  # joints[0].x (LAYOUT.md: joints at 112)
            raw(pose, "pose-frames", bytes(b))
            pose.send(
                "pose-frames",
                frame_message(next_frame, recording, rate_hz, event, joints=next_frame["joints"][:17]),
            )
        elif what == "unknown":
            speech.send_cue(
                reference_id=UNKNOWN_REFERENCE, recording_id=UNKNOWN_RECORDING,
                utterance="put it on that one", phrase="that one", phrase_window=(0.0, 0.5),
                event_time_ns=event,
            )
        sent["injected"].append(what)

    for n in range(start, len(timeline)):
        at, kind, i = timeline[n]
        delay = t0 + at - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        event = t0_wall + int(at * 1e9)
        if kind == 0:
            f = frames[i]
            while plan and at >= plan[0][0]:
                inject(plan.pop(0)[1], f, event)
            pose.send_frame(f["joints"], frame_index=f["frame_index"], recording_id=recording,
                            event_time_ns=event, rate_hz=rate_hz, confidence=f["confidence"])
            sent["frames"] += 1
        else:
            c, truth = cues[i]
            if truth is not None:
                speech.send_ground_truth(reference_id=c["reference_id"], recording_id=recording,
                                         target_object_id=truth["target_object_id"], event_time_ns=event)
            speech.send_cue(
                reference_id=c["reference_id"], recording_id=recording, utterance=c["utterance"],
                phrase=c["phrase"], phrase_window=(c["phrase_start_s"], c["phrase_end_s"]),
                hold_frame=None if c["hold_frame"] < 0 else c["hold_frame"],
                words=[(w["word"], w["start_s"], w["end_s"]) for w in c["words"]],
                event_time_ns=event,
            )
            sent["cues"] += 1
        if a.die_after is not None and n >= a.die_after:
            print(json.dumps({**sent, "died_after": n}), flush=True)
            os._exit(3)
    pose.end_recording(recording, frame_count=len(frames))
    speech.end_recording(recording)
    if a.end_stream:
        pose.end_stream()
        speech.end_stream()
    print(json.dumps(sent), flush=True)
    pose.close()
    speech.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
