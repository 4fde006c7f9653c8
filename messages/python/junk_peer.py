"""A foreign Zenoh peer that writes junk into a pipeline's key space: a fault injector.

It is not a stage and shares no code with the pipeline but the wire description
(`poserefer_wire.py`): it connects to one explicit endpoint (multicast scouting off), with the
lab's TLS files when given, and for `--seconds` puts invalid payloads on every topic key of
the pipeline, round-robin, one every `--period-ms`:

- empty and short random payloads;
- a PoseFrame with the wrong magic, version or kind, truncated, with trailing bytes, a
  non-finite joint, a bad count, bad UTF-8 or padding (`zenoh_interop.malformed_frames`),
  which on any key but `pose-frames` is also of the wrong kind or size.

No payload it sends is a valid message, so a pipeline that counts and skips them decides
exactly as without it. At the end it prints one JSON line: `{"sent": N, "per_key": {...}}`.
Used by `tests/tests/pipeline.rs` (`a_foreign_peer_writing_junk_...`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import poserefer_wire as w  # noqa: E402
import zenoh_interop as interop  # noqa: E402

import zenoh  # noqa: E402

# The pipeline's topics (stages/runtime/src/names.rs, `topics`).
TOPICS = [
    "pose-frames", "scene", "cues", "ground-truth", "pose-scores", "text-scores",
    "decisions", "end-of-recording", "pose-end", "cues-end", "pose-scores-end",
    "text-scores-end", "decisions-end", "control",
]


def payloads() -> list[bytes]:
    good = w.encode_pose_frame(interop.python_frame(0))
    out = [b"", os.urandom(3), os.urandom(40)]
    for _case, bad, _variant in interop.malformed_frames(good):
        # Each must fail this module's own decoder too: nothing valid leaves here.
        try:
            w.decode_pose_frame(bad)
        except w.WireError:
            out.append(bad)
        else:
            raise SystemExit(f"junk_peer: {_case} decodes as a valid frame")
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
