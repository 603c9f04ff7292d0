"""Benchmark of one RPROP epoch of NN-L-H training: autograd on the full batch (the first
implementation) against ``train.ChunkedMLP`` with 1 and 2 threads, side by side in one run.

    python scripts/bench_dnn_train.py --data runs/dnn/data [--n 450000] [--arch 2x25]
        [--epochs 20] [--rounds 3] [--chunk 8192] [--json]

One epoch = the full-batch gradient and the ``torch.optim.Rprop`` step, float32, on the
standardised successful samples of ``--data``. ``--n`` resizes the training set: fewer
samples are a prefix, more are the data **replicated** (a timing-only set: its losses mean
nothing). Each variant runs ``--epochs`` epochs per round, the variants interleaved over
``--rounds`` rounds; printed are the medians of the per-epoch wall time and CPU time (all
threads of the process) and the ratios to autograd, with the machine's load average
before and after (other jobs on the cores inflate the wall time, less the CPU time).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np


def _load(data: str, n: int | None) -> tuple[np.ndarray, np.ndarray, bool]:
    from cryo_gym.controllers.dnn.dataset import ShardedDataset

    d = ShardedDataset(data).load()
    ok = np.asarray(d["success"], bool)
    Z, U = d["z"][ok], d["u"][ok]
    replicated = n is not None and n > len(Z)
    if n is not None:
        reps = -(-n // len(Z))
        Z, U = np.tile(Z, (reps, 1))[:n], np.tile(U, (reps, 1))[:n]
    return Z, U, replicated


def bench(Z: np.ndarray, U: np.ndarray, hidden: tuple[int, ...], epochs: int, rounds: int,
          chunk: int) -> dict[str, Any]:  # fmt: skip
    import torch

    from cryo_gym.controllers.dnn.train import ChunkedMLP, standardisation

    torch.set_num_threads(1)
    xm, xs = standardisation(Z)
    ym, ys = standardisation(U)
    X = torch.as_tensor((Z - xm) / xs, dtype=torch.float32).contiguous()
    Y = torch.as_tensor((U - ym) / ys, dtype=torch.float32).contiguous()
    sizes = [Z.shape[1], *hidden, U.shape[1]]

    torch.manual_seed(0)
    layers: list[Any] = []
    for a, b in zip(sizes[:-2], sizes[1:-1]):
        layers += [torch.nn.Linear(a, b), torch.nn.Sigmoid()]
    seq = torch.nn.Sequential(*layers, torch.nn.Linear(sizes[-2], sizes[-1]))
    opt_seq = torch.optim.Rprop(seq.parameters())

    def autograd_epoch() -> None:
        opt_seq.zero_grad(set_to_none=True)
        torch.nn.functional.mse_loss(seq(X), Y).backward()
        opt_seq.step()

    variants: dict[str, Any] = {"autograd, 1 thread": autograd_epoch}
    nets = []
    for threads in (1, 2):
        net = ChunkedMLP(sizes, torch.float32, 0, chunk, threads)
        opt = torch.optim.Rprop(net.params)
        nets.append(net)
        Xa = net.augment(X)

        def epoch(net: ChunkedMLP = net, opt: Any = opt, Xa: Any = Xa) -> None:
            net.gradient(Xa, Y)
            opt.step()

        variants[f"chunked, {threads} thread{'s' if threads > 1 else ''}"] = epoch
    wall: dict[str, list[float]] = {k: [] for k in variants}
    cpu: dict[str, list[float]] = {k: [] for k in variants}
    for f in variants.values():  # warm-up
        f()
    for _ in range(rounds):
        for k, f in variants.items():
            for _ in range(epochs):
                w, c = time.perf_counter(), time.process_time()
                f()
                wall[k].append(time.perf_counter() - w)
                cpu[k].append(time.process_time() - c)
    for net in nets:
        net.close()
    base = float(np.median(wall["autograd, 1 thread"]))
    return {
        k: {
            "wall_ms_median": 1e3 * float(np.median(wall[k])),
            "cpu_ms_median": 1e3 * float(np.median(cpu[k])),
            "speedup_vs_autograd": base / float(np.median(wall[k])),
            "minutes_per_10000_epochs": float(np.median(wall[k])) * 1e4 / 60,
        }
        for k in variants
    }


def main(argv: list[str] | None = None) -> int:
    from cryo_gym.controllers.dnn.train import parse_arch

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="data set folder (dnn generate)")
    ap.add_argument("--n", type=int, default=None, help="training samples (more: replicated)")
    ap.add_argument("--arch", default="2x25")
    ap.add_argument("--epochs", type=int, default=20, help="epochs per variant and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=8192)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.n is not None and args.n < 2:
        ap.error("--n must be >= 2")
    if args.epochs < 1 or args.rounds < 1 or args.chunk < 1:
        ap.error("--epochs, --rounds and --chunk must be >= 1")
    Z, U, replicated = _load(args.data, args.n)
    load0 = os.getloadavg()
    res = bench(Z, U, parse_arch(args.arch), args.epochs, args.rounds, args.chunk)
    rec = {
        "n_train": len(Z), "replicated_timing_only": replicated, "arch": args.arch,
        "chunk": args.chunk, "epochs_per_round": args.epochs, "rounds": args.rounds,
        "load_before": load0[0], "load_after": os.getloadavg()[0], "variants": res,
    }  # fmt: skip
    if args.json:
        print(json.dumps(rec))
        return 0
    tag = " (replicated: timing only)" if replicated else ""
    print(f"{len(Z):,} samples{tag}, NN {args.arch}, chunk {args.chunk}; load average "
          f"{rec['load_before']:.2f} before, {rec['load_after']:.2f} after")  # fmt: skip
    print("| variant | wall ms/epoch | CPU ms/epoch | speed-up | min per 10,000 epochs |")
    print("|---|---|---|---|---|")
    for k, v in res.items():
        print(
            f"| {k} | {v['wall_ms_median']:.1f} | {v['cpu_ms_median']:.1f} | "
            f"{v['speedup_vs_autograd']:.2f}x | {v['minutes_per_10000_epochs']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
