#!/usr/bin/env python3
"""Times sentence-transformers (PyTorch, CPU) on the Rust benchmark's utterances, then runs the
Rust benchmark in the same run and prints the ratio (issue 3).

    /path/to/venv/bin/python scripts/bench_minilm_torch.py [--model-dir DIR] [--iters N]

Needs sentence-transformers and torch; the model directory defaults to
$POSEREFER_MINILM_DIR or the project cache (~/.cache/poserefer/models/all-MiniLM-L6-v2, which
`cargo test -p poserefer-minilm` fills). The Rust side is
`target/release/examples/bench --json` (built here if missing).
"""

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import time

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"

ROOT = pathlib.Path(__file__).resolve().parent.parent
UTTERANCES = ROOT / "minilm" / "examples" / "bench_utterances.txt"


def default_model_dir() -> pathlib.Path:
    if os.environ.get("POSEREFER_MINILM_DIR"):
        return pathlib.Path(os.environ["POSEREFER_MINILM_DIR"])
    cache = os.environ.get("POSEREFER_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "poserefer"
    )
    return pathlib.Path(cache) / "models" / "all-MiniLM-L6-v2"


def percentile(xs, p):
    xs = sorted(xs)
    return xs[round((len(xs) - 1) * p)]


def torch_bench(model_dir, texts, iters, batch):
    import torch
    from sentence_transformers import SentenceTransformer

    model = SentenceTransformer(str(model_dir), device="cpu")
    for t in texts * 2:
        model.encode(t)
    ms = []
    for i in range(iters):
        t = texts[i % len(texts)]
        start = time.perf_counter()
        model.encode(t)
        ms.append((time.perf_counter() - start) * 1e3)
    varied = []
    for i in range(batch):
        words = texts[i % len(texts)].split(" ")
        varied.append(" ".join(words[: len(words) - (i % 4)]))
    model.encode(varied[:64], batch_size=32)
    # Median of several runs, as the Rust side: the machine is shared.
    rates = []
    for _ in range(5):
        start = time.perf_counter()
        model.encode(varied, batch_size=32)
        rates.append(batch / (time.perf_counter() - start))
    per_s = statistics.median(rates)
    return {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "single_p50_ms": statistics.median(ms),
        "single_p90_ms": percentile(ms, 0.9),
        "batched_utt_per_s": per_s,
    }


def rust_bench(iters, batch):
    exe = ROOT / "target" / "release" / "examples" / "bench"
    if not exe.exists():
        subprocess.run(
            ["cargo", "build", "--release", "-p", "poserefer-minilm", "--example", "bench"],
            cwd=ROOT,
            check=True,
        )
    out = subprocess.run(
        [str(exe), "--json", "--iters", str(iters), "--batch", str(batch)],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model-dir", type=pathlib.Path, default=None)
    parser.add_argument("--iters", type=int, default=400)
    parser.add_argument("--batch", type=int, default=512)
    args = parser.parse_args()
    texts = [l for l in UTTERANCES.read_text(encoding="utf-8").splitlines() if l]
    t = torch_bench(args.model_dir or default_model_dir(), texts, args.iters, args.batch)
    r = rust_bench(args.iters, args.batch)
    print(
        f"sentence-transformers (torch {t['torch']}, {t['threads']} threads): "
        f"single p50 {t['single_p50_ms']:.2f} ms (p90 {t['single_p90_ms']:.2f}), "
        f"batched {t['batched_utt_per_s']:.0f} utt/s"
    )
    print(
        f"candle (poserefer-minilm): single p50 {r['single_p50_ms']:.2f} ms "
        f"(p90 {r['single_p90_ms']:.2f}), batched {r['batched_utt_per_s']:.0f} utt/s"
    )
    print(
        f"ratio torch/candle: single p50 {t['single_p50_ms'] / r['single_p50_ms']:.2f}x, "
        f"batched {r['batched_utt_per_s'] / t['batched_utt_per_s']:.2f}x"
    )


if __name__ == "__main__":
    main()
