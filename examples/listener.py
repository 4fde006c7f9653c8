#!/usr/bin/env python3
"""A robot controller's end of the pipeline: print each decision as it comes.

One line per reference: its id, the mode (`fused`, `pose_only`, `text_only`, `none`) and the
three objects ranked first with their scores. Add `--json` for one JSON object a line.

    python3 examples/listener.py --pipeline lab                                   # one host
    python3 examples/listener.py --pipeline lab --zenoh tls/10.0.0.1:7447 \\
        --tls-dir certs/lab                                  # across hosts, as the scorer may read
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from poserefer import Listener
from poserefer.source import IOX, ZENOH


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pipeline", default="lab", help="the pipeline's namespace")
    p.add_argument("--zenoh", action="append", metavar="ENDPOINT", help="across hosts: this router")
    p.add_argument("--tls-dir", help="the lab's certificates (poserefer certs)")
    p.add_argument("--client", action="store_true",
                   help="across hosts, from a host without a launcher: a client of the router dialled")
    p.add_argument("--count", type=int, help="stop after this many decisions")
    p.add_argument("--timeout", type=float, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="one JSON object a line")
    a = p.parse_args()

    if a.zenoh:
        from poserefer import TlsFiles

        # A reader of decisions must hold a certificate that may read them: the scorer's.
        tls = TlsFiles.from_dir(a.tls_dir, "scorer") if a.tls_dir else None
        listener = Listener(a.pipeline, "decisions", ZENOH, stage="scorer", connect=a.zenoh, tls=tls,
                            mode="client" if a.client else "peer")
    else:
        listener = Listener(a.pipeline, "decisions", IOX)
    deadline = None if a.timeout is None else time.monotonic() + a.timeout
    n = 0
    try:
        while a.count is None or n < a.count:
            if deadline is not None and time.monotonic() >= deadline:
                break
            d = listener.recv(0.2)
            if d is None:
                continue
            n += 1
            top = list(zip(d.ranked_ids, d.ranked_scores))[:3]
            if a.json:
                print(json.dumps({"reference_id": d.reference_id, "mode": d.mode_name,
                                  "top3": [i for i, _ in top], "scores": [s for _, s in top]}), flush=True)
            else:
                shown = "  ".join(f"{i} ({s:+.2f})" for i, s in top)
                print(f"{d.reference_id}  {d.mode_name:9}  {shown}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        listener.close()
    if listener.decode_errors:
        print(f"{listener.decode_errors} invalid messages skipped", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
