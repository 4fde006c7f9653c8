"""The Python end of the interoperability test (`stages/runtime/tests/python.rs`): raw Zenoh
(`eclipse-zenoh` 1.10) and the package's wire (`poserefer.wire`), byte for byte, with
malformed payloads both ways. (The package's own ports, `Source` and `Listener`, are tested
by `python_zenoh.rs`; this peer declares its Zenoh entities itself.)

It connects as a Zenoh peer to one explicit endpoint (multicast scouting off, no listener),
declares a liveliness token, and then

1. subscribes to the frames and decisions keys, decodes what a Rust process publishes and
   reports every message (and every rejected payload) as one JSON line on stdout;
2. on the line `publish` on stdin, declares its publishers and waits until a subscriber
   matches both (saying `waiting_for_subscribers` while none does; a put that no subscriber
   matches is dropped, so this wait is what makes the first frame arrive), then publishes
   `--count` PoseFrames it writes itself, a series of malformed frames (each also rejected by
   this module's own decoder), one more valid frame, a Decision and a malformed Decision, and
   reports each as a JSON line;
3. exits on `bye` or end of stdin. `--deadline` seconds after starting it exits with status 3,
   whatever happens.

Key expressions come from the caller (the Rust `names` module), never from here.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import struct
import sys
import threading
import time

import zenoh
from poserefer import wire as w

JOINTS_AT = next(f[1] for f in w.PoseFrame.LAYOUT if f[0] == "joints")
CONFIDENCE_AT = next(f[1] for f in w.PoseFrame.LAYOUT if f[0] == "confidence")
JOINT_COUNT_AT = next(f[1] for f in w.PoseFrame.LAYOUT if f[0] == "joint_count")
RECORDING_ID_AT = next(f[1] for f in w.PoseFrame.LAYOUT if f[0] == "recording_id")
MODE_AT = next(f[1] for f in w.Decision.LAYOUT if f[0] == "mode")


def say(**kv) -> None:
    sys.stdout.write(json.dumps(kv) + "\n")
    sys.stdout.flush()


def die(msg: str, code: int = 1) -> None:
    sys.stderr.write(f"zenoh_interop: {msg}\n")
    sys.stderr.flush()
    os._exit(code)


def config(connect: str, lowlatency: bool) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([connect]))
    c.insert_json5("timestamping/enabled", "false")
    if lowlatency:
        # As the pipeline ships (ZenohOptions::default()). Without it the link still works:
        # Zenoh negotiates it down to the default transport, at some cost in latency.
        c.insert_json5("transport/unicast/lowlatency", "true")
        c.insert_json5("transport/unicast/qos/enabled", "false")
    return c


def matched(pub: zenoh.Publisher) -> bool:
    """Whether some subscriber (of any session) matches `pub`'s key. `Publisher.matching_status`
    is a `MatchingStatus` object, which is always truthy (eclipse-zenoh 1.10's stub types it
    `bool`): the answer is its `.matching`."""
    return pub.matching_status.matching


def flat(joints) -> list:
    return [c for j in joints for c in j]


def f32_bits(xs) -> list:
    """binary32 bit patterns, so the Rust side can compare exactly."""
    xs = list(xs)
    return list(struct.unpack(f"<{len(xs)}I", struct.pack(f"<{len(xs)}f", *xs)))


def python_frame(i: int) -> w.PoseFrame:
    """A 22-joint frame whose coordinates are not exact in binary32 (so rounding shows)."""
    joints = [(0.1 * j + 0.003 * i, 1.7 - 0.05 * j, -0.3 + 0.01 * (i % 7)) for j in range(22)]
    # The values as they travel (binary32), so the report matches the bytes exactly.
    joints = [tuple(struct.unpack("<3f", struct.pack("<3f", *j))) for j in joints]
    return w.PoseFrame(
        header=w.Header(sequence=i, event_time_ns=1_000_000_000 + i * 33_333_333, source=0x9000),
        frame_index=1000 + i,
        frame_rate_mhz=30000,
        recording_id="py-capture-ünïcode",
        joints=joints,
        confidence=0.5,
    )


def patched(b: bytes, offset: int, fmt: str, *values) -> bytes:
    m = bytearray(b)
    struct.pack_into(fmt, m, offset, *values)
    return bytes(m)


def malformed_frames(good: bytes):
    """(case, bytes, the Rust DecodeError variant it must raise)."""
    return [
        ("magic", b"XXXX" + good[4:], "Magic"),
        ("version", patched(good, 4, "<H", w.SCHEMA_VERSION + 1), "Version"),
        ("kind", patched(good, 6, "<H", w.MessageKind.DECISION), "Kind"),
        ("truncated", good[:-1], "Truncated"),
        ("trailing", good + b"\0", "TrailingBytes"),
        ("joint_count", patched(good, JOINT_COUNT_AT, "<I", 56), "Length"),
        # joint 4, y: flattened index 13
        ("nan_joint", patched(good, JOINTS_AT + 13 * 4, "<f", float("nan")), "NonFinite"),
        ("unused_joint", patched(good, JOINTS_AT + 54 * 12, "<f", -0.0), "NonZeroPadding"),
        ("recording_id_utf8", patched(good, RECORDING_ID_AT + 4, "<B", 0xFF), "Utf8"),
        ("confidence", patched(good, CONFIDENCE_AT, "<f", 1.5), "Range"),
    ]


def selftest() -> None:
    """The module against itself: round trips are exact, every malformed case raises the
    expected error. Fails loudly (the Rust test sees the exit status and stderr)."""
    f = python_frame(3)
    b = f.encode()
    assert len(b) == 776
    g = w.PoseFrame.decode(b)
    f.header.kind = w.MessageKind.POSE_FRAME  # stamped by encode
    assert g == f, (g, f)
    assert w.peek_kind(b) == w.MessageKind.POSE_FRAME
    for case, bad, want in malformed_frames(b):
        try:
            w.PoseFrame.decode(bad)
        except w.WireError as e:
            assert e.variant == want, (case, e.variant, want)
        else:
            raise AssertionError(f"{case}: accepted")
    d = python_decision()
    again = w.Decision.decode(d.encode())
    d.header.kind = w.MessageKind.DECISION
    assert again == d, (again, d)
    for bad_d in (
        w.Decision(**{**d.__dict__, "ranked_indices": [1, 1, 2]}),
        w.Decision(**{**d.__dict__, "confidence": float("inf")}),
        w.Decision(**{**d.__dict__, "reference_id": ""}),
    ):
        try:
            bad_d.encode()
        except w.WireError:
            pass
        else:
            raise AssertionError(f"accepted {bad_d}")


def python_decision() -> w.Decision:
    return w.Decision(
        header=w.Header(sequence=0, event_time_ns=5_000_000_000, source=0x9000),
        reference_id="py-ref-1",
        recording_id="py-capture",
        bundle_id="bundle-from-python",
        config="PT",
        mode=w.Mode.POSE_ONLY,
        confidence=0.625,
        ranked_indices=[4, 0, 9],
        ranked_ids=["lamp", "cup", "vase"],
        ranked_scores=[2.5, -0.25, -1.0],
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--frames-key", required=True)
    ap.add_argument("--decisions-key", required=True)
    ap.add_argument("--alive-key", required=True)
    ap.add_argument("--count", type=int, default=20, help="valid frames each way")
    ap.add_argument("--deadline", type=float, default=120.0)
    ap.add_argument("--lowlatency", action="store_true")
    a = ap.parse_args()

    # The hard timeout: no matter where it is stuck, the process goes.
    signal.signal(signal.SIGALRM, lambda *_: die("deadline reached", 3))
    signal.alarm(max(1, int(a.deadline)))

    selftest()
    say(event="selftest", ok=True)

    session = zenoh.open(config(a.connect, a.lowlatency))
    token = session.liveliness().declare_token(a.alive_key)
    inbox: "queue.Queue[tuple[str, bytes]]" = queue.Queue()
    subs = [
        session.declare_subscriber(a.frames_key, lambda s: inbox.put(("frame", s.payload.to_bytes()))),
        session.declare_subscriber(
            a.decisions_key, lambda s: inbox.put(("decision", s.payload.to_bytes()))
        ),
    ]
    say(event="ready", zid=str(session.info.zid()))

    # Phase 1: read what Rust publishes: count frames, one rejected payload, one decision.
    frames = rejected = decisions = 0
    while frames < a.count or rejected < 1 or decisions < 1:
        try:
            what, payload = inbox.get(timeout=30)
        except queue.Empty:
            die(f"phase 1: nothing for 30 s (frames {frames}, rejected {rejected}, decisions {decisions})")
        if what == "decision":
            d = w.Decision.decode(payload)
            decisions += 1
            say(event="decision", sequence=d.header.sequence, reference_id=d.reference_id,
                recording_id=d.recording_id, bundle_id=d.bundle_id, config=d.config, mode=d.mode,
                confidence=d.confidence, ranked_indices=d.ranked_indices,
                ranked_ids=d.ranked_ids, score_bits=f32_bits(d.ranked_scores))
            continue
        try:
            f = w.PoseFrame.decode(payload)
        except w.WireError as e:
            rejected += 1
            say(event="rejected", error=e.variant, field=e.field, bytes=len(payload))
            continue
        frames += 1
        say(event="frame", sequence=f.header.sequence, event_time_ns=f.header.event_time_ns,
            source=f.header.source,
            frame_index=f.frame_index, joint_count=f.joint_count,
            frame_rate_mhz=f.frame_rate_mhz, recording_id=f.recording_id,
            joint_bits=f32_bits(flat(f.joints)), confidence_bits=f32_bits([f.confidence])[0])
    for s in subs:
        s.undeclare()

    # Phase 2: wait for the word, then publish.
    line = sys.stdin.readline().strip()
    if line != "publish":
        die(f"expected 'publish' on stdin, got {line!r}")
    block = zenoh.CongestionControl.BLOCK
    pub_f = session.declare_publisher(a.frames_key, congestion_control=block)
    pub_d = session.declare_publisher(a.decisions_key, congestion_control=block)
    # Wait until a subscriber matches both: a put that none matches is dropped by this session,
    # and `publish` on stdin says nothing about the Zenoh link. The Rust test subscribes only
    # after the line below, so a wait that does not hold fails it every time, not by chance.
    t0 = time.monotonic()
    waiting = False
    while not (matched(pub_f) and matched(pub_d)):
        if not waiting:
            say(event="waiting_for_subscribers")
            waiting = True
        if time.monotonic() - t0 > 30:
            die("phase 2: no Rust subscriber matched within 30 s")
        time.sleep(0.02)

    for i in range(a.count):
        f = python_frame(i)
        pub_f.put(f.encode())
        say(event="sent_frame", sequence=f.header.sequence, frame_index=f.frame_index,
            event_time_ns=f.header.event_time_ns, recording_id=f.recording_id,
            joint_bits=f32_bits(flat(f.joints)), confidence=f.confidence)
    good = python_frame(a.count).encode()
    for case, bad, want in malformed_frames(good):
        pub_f.put(bad)
        say(event="sent_bad", case=case, error=want, bytes=len(bad))
    last = python_frame(a.count)
    pub_f.put(last.encode())
    say(event="sent_frame", sequence=last.header.sequence, frame_index=last.frame_index,
        event_time_ns=last.header.event_time_ns, recording_id=last.recording_id,
        joint_bits=f32_bits(flat(last.joints)), confidence=last.confidence)

    d = python_decision()
    pub_d.put(d.encode())
    say(event="sent_decision", reference_id=d.reference_id, mode=d.mode,
        confidence=d.confidence, ranked_indices=d.ranked_indices, ranked_ids=d.ranked_ids,
        score_bits=f32_bits(d.ranked_scores))
    bad_mode = patched(d.encode(), MODE_AT, "<I", 4)
    pub_d.put(bad_mode)
    say(event="sent_bad", case="decision_mode", error="Range", bytes=len(bad_mode))
    say(event="sent_all")

    # Stay connected until the Rust side has read everything.
    done = threading.Event()

    def wait_stdin() -> None:
        sys.stdin.readline()
        done.set()

    threading.Thread(target=wait_stdin, daemon=True).start()
    done.wait()
    token.undeclare()
    session.close()
    say(event="bye")


if __name__ == "__main__":
    main()
