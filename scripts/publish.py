#!/usr/bin/env python3
"""Copies every published file into the documents that publish it.

A block `<!-- published: FILE -->` ... `<!-- end published -->` in one of DOCS (README.md
and the guide's chapters that quote results) is FILE as a command wrote it; `tests/tests/published.rs` fails when one
differs. This rewrites each block from its file, so a new run is published by running it, then
this. Usage: python3 scripts/publish.py [--check]
"""

import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = ["README.md", "docs/PERFORMANCE.md", "docs/MODEL.md", "docs/STANDIN.md"]
BLOCK = re.compile(r"(<!-- published: (?P<name>[^ ]+) -->\n)(?P<body>.*?)(<!-- end published -->)", re.S)


def main():
    check = "--check" in sys.argv[1:]
    stale = []
    for doc in DOCS:
        path = os.path.join(ROOT, doc)
        with open(path) as f:
            text = f.read()

        def fill(m):
            with open(os.path.join(ROOT, m.group("name"))) as f:
                body = f.read().strip() + "\n"
            if body.strip() != m.group("body").strip():
                stale.append(f"{doc}: {m.group('name')}")
            return m.group(1) + body + m.group(4)

        new = BLOCK.sub(fill, text)
        if not check and new != text:
            with open(path, "w") as f:
                f.write(new)
    for s in stale:
        print(("stale: " if check else "updated: ") + s)
    sys.exit(1 if check and stale else 0)


if __name__ == "__main__":
    main()
