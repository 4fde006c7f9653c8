"""`python -m poserefer`: look at a pipeline from Python.

    python -m poserefer topics                         # topics, types, writers and readers
    python -m poserefer names --pipeline lab           # every service and key of namespace lab
    python -m poserefer echo decisions --pipeline lab  # decoded messages, one JSON line each
    python -m poserefer echo decisions --pipeline lab --zenoh tls/10.0.0.1:7447 \\
        --tls-dir lab-certs --as scorer                # across hosts, as the scorer may read
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

from . import pipeline as pl
from .source import IOX, ZENOH, Listener


def _topics(_a) -> int:
    for t in pl.TOPICS.values():
        flags = ",".join(f for f, on in (("latched", t.latched), ("lossy", t.lossy)) if on) or "reliable"
        print(f"{t.name:18} {t.type_name:30} {flags:15} history {t.history:5}  "
              f"writers {','.join(t.writers) or '-'}  readers {','.join(t.readers) or '-'}")
    return 0


def _names(a) -> int:
    n = pl.Names(a.pipeline)
    out = {
        t: {"iceoryx2": n.iox_service(t), "wake": n.iox_wake(t), "zenoh": n.zenoh_key(t)} for t in pl.TOPICS
    }
    out["alive"] = n.zenoh_alive_all()
    print(json.dumps(out, indent=2))
    return 0


def _echo(a) -> int:
    transport = ZENOH if a.zenoh else IOX
    tls = None
    if a.tls_dir:
        from .zen import TlsFiles

        tls = TlsFiles.from_dir(a.tls_dir, a.as_name or "scorer")
    listener = Listener(
        a.pipeline, a.topic, transport, stage=a.as_name, connect=a.zenoh or (), tls=tls,
    )
    n = 0
    deadline = None if a.timeout is None else time.monotonic() + a.timeout
    try:
        while a.count is None or n < a.count:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            m = listener.recv(0.2 if left is None else min(0.2, left))
            if m is None:
                continue
            n += 1
            print(json.dumps({"type": type(m).__name__, **dataclasses.asdict(m)}), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        errors = listener.decode_errors
        listener.close()
    if errors:
        print(f"{errors} invalid messages skipped", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m poserefer", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("topics", help="the pipeline's topics").set_defaults(run=_topics)
    n = sub.add_parser("names", help="every service and key of a namespace")
    n.add_argument("--pipeline", default="default")
    n.set_defaults(run=_names)
    e = sub.add_parser("echo", help="print a topic's messages as JSON lines")
    e.add_argument("topic", choices=sorted(pl.TOPICS))
    e.add_argument("--pipeline", default="default", help="the pipeline's namespace")
    e.add_argument("--zenoh", action="append", metavar="ENDPOINT", help="read over Zenoh from this endpoint")
    e.add_argument("--tls-dir", help="the lab's certificates (Zenoh mutual TLS)")
    e.add_argument("--as", dest="as_name", help="the name to appear as (and whose certificate to use)")
    e.add_argument("--count", type=int, help="stop after this many messages")
    e.add_argument("--timeout", type=float, help="stop after this many seconds")
    e.set_defaults(run=_echo)
    a = p.parse_args(argv)
    return a.run(a)


if __name__ == "__main__":
    sys.exit(main())
