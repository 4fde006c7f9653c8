#!/usr/bin/env python3
"""Times one training epoch of PT_minilm as a plain PyTorch loop of the paper's layers, and the
project's candle training of the same configuration in the same run, and prints the ratio.

The PyTorch side uses inputs of the stand-in's shape (3,000 samples; rooms of 47, 53, 42, 61 and 50
candidates; batches of 32 drawn within a room, as the project does), the unsplit layers (pose MLP
on [6 affordance features, 16-D category]; text MLP on [128-D projection, 384-D MiniLM category
vector]), z-normalisation, the scalar gate, cross-entropy, AdamW. Usage, from the repository root
after `cargo build --release -p poserefer-method --example train_epoch`:

    python scripts/bench_train_torch.py [DATA_DIR] [EPOCHS] [ROUNDS]

(needs torch; any venv with it). With ROUNDS > 1 (default 3) the two alternate, round by round, so
both see the same load on a shared machine; it prints every round, the ratio of the medians and the
ratio of the best times. The candle side runs single-threaded (CANDLE_NUM_THREADS=1, as poserefer
trains: one job per core), PyTorch on 2 threads.
"""
import os
import statistics
import subprocess
import sys
import time

import torch
import torch.nn as nn

torch.manual_seed(0)
# PyTorch's threads (default 2, the setting). Its two threads wait for each other at every
# op, so when the other core is busy (another build, say) an epoch can take ten times as long:
# compare on a quiet machine, or with BENCH_TORCH_THREADS=1, which such load does not distort.
TORCH_THREADS = int(os.environ.get("BENCH_TORCH_THREADS", "2"))
torch.set_num_threads(TORCH_THREADS)
ROOMS = [47, 53, 42, 61, 50]
N, H, E, D = 3000, 128, 16, 384


class PT(nn.Module):
    def __init__(self, n_cat=50):
        super().__init__()
        self.pose_cat = nn.Embedding(n_cat, E)
        self.pose = nn.Sequential(nn.Linear(6 + E, H), nn.ReLU(), nn.Dropout(0.3), nn.Linear(H, H), nn.ReLU(),
                                  nn.Dropout(0.3), nn.Linear(H, H), nn.ReLU(), nn.Dropout(0.3), nn.Linear(H, 1))
        self.proj = nn.Linear(D, H)
        self.text = nn.Sequential(nn.Linear(H + D, H), nn.ReLU(), nn.Dropout(0.3), nn.Linear(H, 1))
        self.register_buffer("text_cat", torch.randn(n_cat, D))
        self.w = nn.Parameter(torch.zeros(1))

    def forward(self, feats, cats, utt):
        b, n, _ = feats.shape
        sp = self.pose(torch.cat([feats, self.pose_cat(cats)], -1)).squeeze(-1)
        p = self.proj(utt).unsqueeze(1).expand(b, n, H)
        st = self.text(torch.cat([p, self.text_cat[cats]], -1)).squeeze(-1)
        z = lambda s: (s - s.mean(1, keepdim=True)) / torch.sqrt(s.var(1, unbiased=False, keepdim=True) + 1e-5)
        a = torch.sigmoid(self.w)
        return a * z(sp) + (1 - a) * z(st)


def torch_data():
    per_room = N // len(ROOMS)
    data = []
    for n in ROOMS:
        cats = torch.randint(0, 50, (n,))
        for start in range(0, per_room, 32):
            b = min(32, per_room - start)
            data.append((torch.rand(b, n, 6), cats.expand(b, n), torch.randn(b, D), torch.randint(0, n, (b,))))
    return data


def torch_epoch_seconds(model, opt, data, epochs):
    loss_fn = nn.CrossEntropyLoss()
    t = time.perf_counter()
    for _ in range(epochs):
        for feats, cats, utt, target in data:
            opt.zero_grad()
            loss = loss_fn(model(feats, cats, utt), target)
            loss.backward()
            opt.step()
    return (time.perf_counter() - t) / epochs


def candle_epoch_seconds(data_dir, epochs):
    env = dict(os.environ, CANDLE_NUM_THREADS="1")
    out = subprocess.run(["target/release/examples/train_epoch", data_dir, "PT_minilm", str(epochs)],
                         check=True, capture_output=True, text=True, env=env).stdout
    for line in out.splitlines():
        if "s/epoch" in line:
            return float(line.split("(")[1].split(" s/epoch")[0])
    raise RuntimeError(out)


if __name__ == "__main__":
    data_dir = sys.argv[1] if len(sys.argv) > 1 else "data/standin"
    epochs = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 3
    model = PT()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
    data = torch_data()
    pts, cds = [], []
    for r in range(rounds):
        pts.append(torch_epoch_seconds(model, opt, data, epochs))
        cds.append(candle_epoch_seconds(data_dir, epochs))
        print(f"round {r + 1}: PyTorch {pts[-1]:.3f} s/epoch, poserefer {cds[-1]:.3f} s/epoch, "
              f"ratio {pts[-1] / cds[-1]:.2f}x", flush=True)
    pt, cd = statistics.median(pts), statistics.median(cds)
    print(f"PyTorch plain loop, PT_minilm: {pt:.3f} s/epoch median, {min(pts):.3f} best "
          f"(torch {torch.__version__}, {TORCH_THREADS} threads)")
    print(f"poserefer (candle), PT_minilm: {cd:.3f} s/epoch median, {min(cds):.3f} best (1 thread)")
    print(f"ratio torch / candle: {pt / cd:.2f}x of the medians, {min(pts) / min(cds):.2f}x of the best")
