"""Training throughput of the default network (18-20-20-20-2, batch 1000) vs the thesis.

    python benchmarks/train.py [--samples 200000] [--repeats 5] [--threads 1,2] [--baseline]

Times single epochs (shuffle + optimizer steps) on synthetic data after one warm-up epoch,
reports the median wall-clock rate, the rate per second of process CPU time (the thesis
timed with Python's process time; on a busy machine it shows what an idle core would give),
and the rate including the per-epoch cost evaluation that `nnsph train` does (train set + a
15 % test set). ``--baseline`` also times a plain autograd +
torch.optim.Adam loop, the obvious implementation the hand-written one replaces.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
import torch.nn.functional as F

from nnsph.models.mlp import MLP, xavier_init_
from nnsph.train.mlp import FlatAdam, mean_c0, train_epoch

# Thesis chapter 5: samples x 300 epochs in the measured minutes (Intel i7 3770, TensorFlow).
THESIS = (
    ("5.1 randomized", 941_260, 29.803),
    ("5.2 rotated", 4_123_891, 98.169),
    ("5.3 actual p", 4_273_956, 118.759),
)


def synthetic(n: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.cat([torch.rand(n, 9, generator=g), (torch.rand(n, 9, generator=g) > 0.1).float()], dim=1)
    y = torch.stack([x[:, 1] - x[:, 7], x[:, 3] - x[:, 5]], dim=1) * 0.5
    return x, y


def time_ours(x, y, batch_size, repeats):
    net = MLP(x.shape[1])
    g = torch.Generator().manual_seed(0)
    xavier_init_(net, g)
    trainer = FlatAdam(net, 1e-3, 1e-3, x.shape[0])
    train_epoch(trainer, x, y, batch_size, g)  # warm-up: allocator, caches
    steps, evals, cpu = [], [], []
    n_test = int(0.15 * x.shape[0])
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        train_epoch(trainer, x, y, batch_size, g)
        c1, t1 = time.process_time(), time.perf_counter()
        mean_c0(net, x, y)
        mean_c0(net, x[:n_test], y[:n_test])
        steps.append(t1 - t0)
        cpu.append(c1 - c0)
        evals.append(time.perf_counter() - t1)
    return statistics.median(steps), statistics.median(evals), statistics.median(cpu)


def time_baseline(x, y, batch_size, repeats):
    net = MLP(x.shape[1])
    g = torch.Generator().manual_seed(0)
    xavier_init_(net, g)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    weights = [lin.weight for lin in net.linears]
    lam_over_2n = 1e-3 / (2 * x.shape[0])

    def epoch():
        perm = torch.randperm(x.shape[0], generator=g)
        for start in range(0, x.shape[0], batch_size):
            idx = perm[start : start + batch_size]
            xb, yb = x[idx], y[idx]
            loss = 0.5 * F.mse_loss(net(xb), yb, reduction="sum") / xb.shape[0]
            loss = loss + lam_over_2n * sum(w.square().sum() for w in weights)
            opt.zero_grad()
            loss.backward()
            opt.step()

    epoch()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        epoch()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--batch-size", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts to try")
    ap.add_argument("--baseline", action="store_true", help="also time plain autograd + torch.optim.Adam")
    args = ap.parse_args()

    x, y = synthetic(args.samples)
    n = args.samples
    print(f"torch {torch.__version__}, {os.cpu_count()} CPUs, {n:,} samples, batch {args.batch_size}, "
          f"median of {args.repeats} epochs; load average {os.getloadavg()[0]:.2f} at start")
    best = 0.0
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        step_s, eval_s, cpu_s = time_ours(x, y, args.batch_size, args.repeats)
        best = max(best, n / step_s)
        line = (f"threads={threads}: {n / step_s:>11,.0f} samples/s optimizer steps "
                f"({n / cpu_s:,.0f} per CPU second), "
                f"{n / (step_s + eval_s):>11,.0f} samples/s incl. per-epoch evaluation")
        if args.baseline:
            base_s = time_baseline(x, y, args.batch_size, args.repeats)
            line += f"; plain autograd+Adam {n / base_s:,.0f} samples/s"
        print(line)
    print(f"load average {os.getloadavg()[0]:.2f} at end (other processes slow the numbers down)\n")
    print(f"{'thesis run':<16}{'samples':>11}{'minutes':>9}{'samples/s':>12}{'ours / thesis':>15}")
    for name, samples, minutes in THESIS:
        rate = samples * 300 / (minutes * 60)
        print(f"{name:<16}{samples:>11,}{minutes:>9.1f}{rate:>12,.0f}{best / rate:>14.1f}x")
    print(f"{'ours (best wall)':<16}{'':>11}{'':>9}{best:>12,.0f}")


if __name__ == "__main__":
    main()
