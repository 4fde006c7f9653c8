"""A foreign Zenoh peer that writes junk into a pipeline's key space: a fault injector.

It is not a stage and shares no code with the pipeline but the Python package (`poserefer`:
the wire and the topic names, `pipeline.toml`): it connects to one explicit endpoint
(multicast scouting off), with the lab's TLS files when given, and for `--seconds` puts
invalid payloads on every topic key of the pipeline, round-robin, one every `--period-ms`:

- empty and short random payloads;
- a PoseFrame with the wrong magic, version or kind, truncated, with trailing bytes, a
  non-finite joint, a bad count, bad UTF-8 or padding, which on any key but `pose-frames` is
  also of the wrong kind or size.

No payload it sends is a valid message, so a pipeline that counts and skips them decides
exactly as without it. At the end it prints one JSON line: `{"sent": N, "per_key": {...}}`.
Used by `tests/tests/pipeline.rs` (`a_foreign_peer_writing_junk_...`).
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import time

import zenoh
from poserefer import pipeline, wire as w

# The pipeline's data topics (pipeline.toml, from the Rust runtime): the reliable ones and the
# latched scene; not health, metrics or the control replies.
TOPICS = [t.name for t in pipeline.TOPICS.values() if t.reliable or t.latched]


def _at(name: str) -> int:
    return next(f[1] for f in w.PoseFrame.LAYOUT if f[0] == name)


def malformed_frames(good: bytes):
    """(case, bytes): a valid frame with one thing wrong."""

    def patched(offset: int, fmt: str, *values) -> bytes:
        m = bytearray(good)
        struct.pack_into(fmt, m, offset, *values)
        return bytes(m)

    return [
        ("magic", b"XXXX" + good[4:]),
        ("version", patched(4, "<H", w.SCHEMA_VERSION + 1)),
        ("kind", patched(6, "<H", w.MessageKind.DECISION)),
        ("truncated", good[:-1]),
        ("trailing", good + b"\0"),
        ("joint_count", patched(_at("joint_count"), "<I", 56)),
        ("nan_joint", patched(_at("joints") + 13 * 4, "<f", float("nan"))),
        ("unused_joint", patched(_at("joints") + 54 * 12, "<f", -0.0)),
        ("recording_id_utf8", patched(_at("recording_id") + 4, "<B", 0xFF)),
        ("confidence", patched(_at("confidence"), "<f", 1.5)),
    ]


def payloads() -> list[bytes]:
    frame = w.PoseFrame(frame_index=0, recording_id="junk", joints=[(0.1 * j, 1.0, 2.0) for j in range(22)],
                        confidence=0.5)
    out = [b"", os.urandom(3), os.urandom(40)]
    for case, bad in malformed_frames(frame.encode()):
        # Each must fail the package's decoder too: nothing valid leaves here.
        try:
            w.PoseFrame.decode(bad)
        except w.WireError:
            out.append(bad)
        else:
            raise SystemExit(f"junk_peer: {case} decodes as a valid frame")
    return out


def config(a: argparse.Namespace) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([a.connect]))
    c.insert_json5("timestamping/enabled", "false")
    if a.ca:
        for k, v in [
            ("root_ca_certificate", a.ca),
            ("connect_certificate", a.cert),
            ("connect_private_key", a.key),
        ]:
            c.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
        c.insert_json5("transport/link/tls/enable_mtls", "true")
        c.insert_json5("transport/link/tls/verify_name_on_connect", "false")
    return c


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", required=True, help="a Zenoh endpoint, e.g. tls/10.0.0.2:7447")
    p.add_argument("--space", required=True, help="the pipeline's key prefix, poserefer/<pipeline>")
    p.add_argument("--ca")
    p.add_argument("--cert")
    p.add_argument("--key")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--period-ms", type=float, default=5.0)
    a = p.parse_args()
    if a.ca and not (a.cert and a.key):
        raise SystemExit("junk_peer: --ca needs --cert and --key")
    junk = payloads()
    session = zenoh.open(config(a))
    per_key = {t: 0 for t in TOPICS}
    sent = 0
    end = time.monotonic() + a.seconds
    print(json.dumps({"event": "ready"}), flush=True)
    while time.monotonic() < end:
        topic = TOPICS[sent % len(TOPICS)]
        session.put(f"{a.space}/{topic}", junk[(sent // len(TOPICS)) % len(junk)])
        per_key[topic] += 1
        sent += 1
        time.sleep(a.period_ms / 1000.0)
    session.close()
    print(json.dumps({"event": "done", "sent": sent, "per_key": per_key}), flush=True)


if __name__ == "__main__":
    main()
