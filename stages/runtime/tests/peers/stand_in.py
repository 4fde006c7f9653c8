"""The Python end of `stages/runtime/tests/python_iox.rs` and `python_zenoh.rs`: the package's
`Source` standing in for a stage, or its `Listener` reading a topic, against Rust ports.

    python stand_in.py source --pipeline NS --stage pose-replay [--transport zenoh --connect EP
        [--tls-dir DIR [--cert-name NAME]]] [--topics T,T] [--wait-topics T,T --wait-s S]

then commands on stdin, one a line, each answered by a JSON line on stdout:
`frames N [nowait]` (N PoseFrames of recording `take-1` at full speed, once the topic has a
subscriber unless `nowait`; joint j of frame i is (i % 1000 * 0.25 + j * 0.5, j * 0.125,
-(i % 7)), exact in binary32), `scene` (a scene of three objects), `cue K`, `end`, `alive`
(the stages it sees), `bye` (closes and exits).

    python stand_in.py listen --pipeline NS --topic decisions --count N [--slow-ms MS] ...

says `ready` once its subscriber is made, reads N messages (sleeping MS after each), then
says `done` with their header sequences and sources, the first message's fields and the
count of invalid ones, and exits.

Every run has a hard deadline (`--deadline`, default 240 s) after which it exits with status 3.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import time

from poserefer import Listener, Source, TlsFiles, wire


def say(**kv) -> None:
    sys.stdout.write(json.dumps(kv) + "\n")
    sys.stdout.flush()


def die(msg: str, code: int = 1) -> None:
    sys.stderr.write(f"stand_in: {msg}\n")
    sys.stderr.flush()
    os._exit(code)


def joints(i: int):
    return [((i % 1000) * 0.25 + j * 0.5, j * 0.125, -float(i % 7)) for j in range(22)]


def tls_of(a):
    if not a.tls_dir:
        return None
    return TlsFiles.from_dir(a.tls_dir, a.cert_name or a.stage)


def source(a) -> None:
    topics = a.topics.split(",") if a.topics else None
    src = Source(a.pipeline, a.stage, a.transport, connect=a.connect or (), tls=tls_of(a), topics=topics)
    say(event="ready", instance=src.instance, pid=os.getpid())
    if a.wait_topics:
        missing = src.wait_for_readers(a.wait_topics.split(","), timeout=a.wait_s)
        say(event="readers", missing=missing)
    for line in sys.stdin:
        cmd = line.split()
        if not cmd:
            continue
        if cmd[0] == "frames":
            n = int(cmd[1])
            if cmd[2:] != ["nowait"] and not src.wait_for_subscribers("pose-frames", 30.0):
                die("no subscriber of pose-frames within 30 s")
            t0 = time.monotonic()
            for i in range(n):
                src.send_frame(joints(i), frame_index=i, recording_id="take-1", confidence=0.5)
            say(event="sent_frames", n=n, seconds=time.monotonic() - t0, greeting=src.greeting("pose-frames"))
        elif cmd[0] == "scene":
            g = src.send_scene(scene_id="FloorPlan301", recording_id="take-1", objects=[
                ("Lamp_1", "lamp", (1.0, 0.5, 2.0), (0.25, 0.25, 1.25)),
                ("CoffeeTable_2", "coffee table", (-1.5, 0.25, 0.0), (1.25, 0.5, 0.75)),
                ("Vase_3", "vase", (0.5, 1.0, -0.5), (0.125, 0.25, 0.125)),
            ], event_time_ns=5)
            say(event="sent_scene", sequence=g.header.sequence)
        elif cmd[0] == "cue":
            k = int(cmd[1])
            c = src.send_cue(reference_id=f"ref-{k}", recording_id="take-1",
                             utterance="put it on that lamp", phrase="that lamp", phrase_window=(1.0, 2.0),
                             hold_frame=30, words=[("put", 0.5, 0.75), ("that", 1.0, 1.25), ("lamp", 1.5, 2.0)])
            say(event="sent_cue", sequence=c.header.sequence, event_time_ns=c.header.event_time_ns)
        elif cmd[0] == "end":
            e = src.end_recording("take-1")
            say(event="sent_end", frame_count=e.frame_count, next_sequence=e.next_sequence)
        elif cmd[0] == "alive":
            say(event="alive", stages=src.alive_stages())
        elif cmd[0] == "bye":
            break
        else:
            die(f"unknown command {line!r}")
    src.close()
    say(event="bye")


def listen(a) -> None:
    lis = Listener(a.pipeline, a.topic, a.transport, stage=a.stage, connect=a.connect or (), tls=tls_of(a))
    say(event="ready", attach_slot=getattr(lis._sub, "attach_slot", None))
    seqs, sources, first = [], set(), None
    while len(seqs) < a.count:
        m = lis.recv(60.0)
        if m is None:
            die(f"nothing for 60 s after {len(seqs)} messages")
        if first is None:
            first = dataclasses.asdict(m)
        seqs.append(m.header.sequence)
        sources.add(m.header.source)
        if a.slow_ms:
            time.sleep(a.slow_ms / 1000.0)
    say(event="done", sequences=seqs, sources=sorted(sources), first=first, decode_errors=lis.decode_errors)
    lis.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["source", "listen"])
    ap.add_argument("--pipeline", required=True)
    ap.add_argument("--stage")
    ap.add_argument("--transport", default="iceoryx2")
    ap.add_argument("--connect", action="append")
    ap.add_argument("--tls-dir")
    ap.add_argument("--cert-name", help="whose certificate to use (default: the stage's)")
    ap.add_argument("--topics")
    ap.add_argument("--wait-topics")
    ap.add_argument("--wait-s", type=float, default=30.0)
    ap.add_argument("--topic", default="decisions")
    ap.add_argument("--count", type=int, default=0)
    ap.add_argument("--slow-ms", type=float, default=0.0)
    ap.add_argument("--deadline", type=float, default=240.0)
    a = ap.parse_args()
    signal.signal(signal.SIGALRM, lambda *_: die("deadline reached", 3))
    signal.alarm(max(1, int(a.deadline)))
    if a.role == "source":
        if not a.stage:
            die("source needs --stage")
        source(a)
    else:
        listen(a)


if __name__ == "__main__":
    main()
