"""Training of the control-law networks NN-L-25 (paper, section 4 and Table 2).

Fully connected, sigmoid hidden layers, linear output; inputs and outputs standardised by
the training set's mean and standard deviation; the loss is the mean squared error on the
standardised outputs (the paper's J_NN up to a constant factor); full-batch RPROP
(``torch.optim.Rprop``, Riedmiller and Braun 1993) for ``epochs`` epochs; the weights with
the lowest validation MSE seen (checked every ``eval_every`` epochs) are kept. Only the
samples whose local solve succeeded are used; the split into training and validation is a
seeded permutation (the paper: 450,000 and 450,000 from one pool, ``val_fraction=0.5``).

``val_mse`` is the mean over outputs and samples of the squared error in standardised
units (1.0 = predicting the mean); ``val_rmse`` gives the error per output in plant units.

Speed (``ChunkedMLP``): RPROP needs one exact full-batch gradient per epoch. It is computed
by hand-written backpropagation (no autograd graph), in place in preallocated buffers,
over chunks of ``chunk`` samples that fit the CPU cache, and summed: the same gradient as
autograd's on the whole batch, up to float rounding (tested). The chunks form ``BLOCKS``
fixed blocks summed in block order, and ``threads`` Python threads (one torch intra-op
thread each; torch releases the GIL in its kernels) take the next block as they finish
one (a thread slowed by another process on its core does less), so the result is the
same for any thread count and scheduling (tested). Validation is a forward pass only, over the same
chunks.
"""

from __future__ import annotations

import os
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from cryo_gym.controllers.dnn.model import DNNModel
from cryo_gym.extras import require

STRUCTURES = {"1x25": (25,), "2x25": (25, 25), "3x25": (25, 25, 25)}
BLOCKS = 16  # fixed partial sums of the gradient: the same result for 1 to 16 threads


MAX_WIDTH = 4096  # neurons per hidden layer at most (the paper's are 25)


def parse_arch(arch: str) -> tuple[int, ...]:
    """Hidden layer sizes from ``"LxH"`` (e.g. ``"2x25"``) or ``"25,25"``."""
    m = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", arch)
    if m:
        sizes = (int(m.group(2)),) * int(m.group(1))
    else:
        try:
            sizes = tuple(int(s) for s in arch.split(","))
        except ValueError:
            sizes = ()
    if not sizes or min(sizes) < 1 or len(sizes) > 10 or max(sizes) > MAX_WIDTH:
        raise ValueError(f"--arch must be like 2x25 or 25,25 (1-10 layers of 1-{MAX_WIDTH} "
                         f"neurons), got {arch!r}")  # fmt: skip
    return sizes


@dataclass
class TrainConfig:
    """hidden: hidden layer sizes; epochs (RPROP, full batch); val_fraction in (0, 1);
    seed; eval_every [epochs]; threads: worker threads sharing each epoch's gradient, one
    torch thread each, 1 to ``BLOCKS`` (0: the machine's cores, at most ``BLOCKS``);
    time_budget_s: stop after the first epoch that ends past this wall time [s] (None: run
    all ``epochs``; the record's ``epochs`` is then the number of epochs run); chunk:
    samples per chunk of the gradient's accumulation (a cache-sized piece; it changes the
    float rounding only)."""

    hidden: tuple[int, ...] = (25, 25)
    epochs: int = 10_000
    val_fraction: float = 0.5
    seed: int = 0
    eval_every: int = 20
    threads: int = 0
    time_budget_s: float | None = None
    chunk: int = 8192

    def __post_init__(self) -> None:
        if int(self.epochs) < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if not 0.0 < float(self.val_fraction) < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if int(self.eval_every) < 1:
            raise ValueError(f"eval_every must be >= 1, got {self.eval_every}")
        if self.time_budget_s is not None and not float(self.time_budget_s) > 0:
            raise ValueError(f"time_budget_s must be > 0 s, got {self.time_budget_s}")
        if not 0 <= int(self.threads) <= BLOCKS:
            raise ValueError(f"threads must be in [0, {BLOCKS}], got {self.threads}")
        if not 1 <= int(self.chunk) <= 10**7:
            raise ValueError(f"chunk must be in [1, 1e7] samples, got {self.chunk}")

    @property
    def n_threads(self) -> int:
        """The worker threads used: ``threads``, or for 0 the cores (at most ``BLOCKS``)."""
        return int(self.threads) or max(1, min(BLOCKS, os.cpu_count() or 1))


def split(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded (train, validation) index arrays over n samples."""
    perm = np.random.default_rng(seed).permutation(n)
    n_val = int(round(n * val_fraction))
    if n_val < 1 or n - n_val < 1:
        raise ValueError(f"{n} samples cannot be split into training and validation")
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def standardisation(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation per column; a constant column gets a std of 1."""
    mean = a.mean(axis=0)
    std = a.std(axis=0)
    std = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)
    return mean, std


class ChunkedMLP:
    """The network's parameters and its exact full-batch MSE and gradient, without autograd.

    sizes: [n_in, hidden..., n_out]; the parameters are initialised as ``torch.nn.Linear``
    layers created in order after ``torch.manual_seed(seed)`` (the same initial weights as
    ``torch.nn.Sequential`` of those layers), in ``dtype``.

    Layout: layer l is one matrix M_l = [W_l b_l] acting on its input with a column of ones
    appended (the data: ``augment(X)``), so that a layer is one matrix product, with no
    separate bias pass. A hidden layer's matrix has one more row, (0 ... 0 BIAS_UNIT), whose
    unit's pre-activation is BIAS_UNIT and sigmoid exactly 1.0 (float32 and float64): the
    next layer's column of ones, for free; its delta is exactly 0 (sigmoid' = 1 (1 - 1)).
    ``params`` are the [W_l b_l] rows of each M_l (contiguous views, what the optimiser
    steps in place); ``W`` and ``b`` view them; ``gradient`` writes the params' ``.grad``.
    """

    BIAS_UNIT = 40.0  # sigmoid(40) rounds to 1.0 in float32 and float64; exp(-40) is normal

    def __init__(self, sizes: list[int], dtype: Any, seed: int, chunk: int, threads: int) -> None:
        import torch

        torch.manual_seed(seed)
        lins = [torch.nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:])]
        L = len(lins)
        self.M, self.params = [], []
        for l, lin in enumerate(lins):
            n_out, n_in = lin.weight.shape
            M = torch.zeros(n_out + (l < L - 1), n_in + 1, dtype=dtype)
            M[:n_out, :n_in] = lin.weight.detach()
            M[:n_out, n_in] = lin.bias.detach()
            if l < L - 1:
                M[n_out, n_in] = self.BIAS_UNIT
            self.M.append(M)
            self.params.append(M[:n_out])  # contiguous rows [W_l b_l]
        self.W = [P[:, :-1] for P in self.params]
        self.b = [P[:, -1] for P in self.params]
        self._MT = [M.t() for M in self.M]  # views: they follow the optimiser's in-place steps
        self.n_in = sizes[0]
        self.dtype, self.chunk, self.threads = dtype, int(chunk), int(threads)
        self._sigmoid_backward = torch.ops.aten.sigmoid_backward.grad_input
        # Per thread: activations and deltas of one chunk.
        self._bufs = [self._buffers() for _ in range(self.threads)]
        # Per block: the gradient partial of every M_l, one flat vector; summed in block
        # order into _sum, whose [W_l b_l] rows become the params' .grad.
        numel = [M.numel() for M in self.M]
        self._partials = torch.zeros(BLOCKS, sum(numel), dtype=dtype)
        self._sum = torch.zeros(sum(numel), dtype=dtype)
        shape = [M.shape for M in self.M]
        self._parts = [[g.view(sh) for g, sh in zip(torch.split(self._partials[k], numel), shape)]
                       for k in range(BLOCKS)]  # fmt: skip
        self._sum_views = [g.view(sh) for g, sh in zip(torch.split(self._sum, numel), shape)]
        for P in self.params:
            P.grad = torch.zeros_like(P)
        # One intra-op thread in every worker thread too: a new thread otherwise starts with
        # the OpenMP/MKL default (all cores), and its matrix products slow down many times.
        self._pool = (
            ThreadPoolExecutor(self.threads - 1, initializer=torch.set_num_threads, initargs=(1,))
            if self.threads > 1
            else None
        )

    def augment(self, X: Any) -> Any:
        """X (n, n_in) with a column of ones appended, contiguous: the data ``gradient``
        and ``mse`` take."""
        import torch

        if X.ndim != 2 or X.shape[1] != self.n_in:
            raise ValueError(f"X must be (n, {self.n_in}), got {tuple(X.shape)}")
        out = torch.ones(X.shape[0], self.n_in + 1, dtype=self.dtype)
        out[:, : self.n_in] = X
        return out

    def _buffers(self) -> dict[int, Any]:
        """Per chunk length m (the full chunk; others made when met): the activations a_l
        and deltas d_l (m, rows of M_l), and the deltas transposed."""
        return {self.chunk: self._views(self.chunk, None)}

    def _views(self, m: int, full: Any) -> tuple[list[Any], list[Any], list[Any]]:
        import torch

        if full is None:
            A = [torch.empty(m, M.shape[0], dtype=self.dtype) for M in self.M]
            D = [torch.empty(m, M.shape[0], dtype=self.dtype) for M in self.M]
        else:
            A, D = [t[:m] for t in full[0]], [t[:m] for t in full[1]]
        return A, D, [t.t() for t in D]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _blocks(self, n: int) -> list[tuple[int, int]]:
        """BLOCKS (lo, hi) sample ranges, each a whole number of chunks (some may be empty)."""
        n_chunks = -(-n // self.chunk)
        edges = np.linspace(0, n_chunks, BLOCKS + 1).round().astype(int) * self.chunk
        return [(min(int(lo), n), min(int(hi), n)) for lo, hi in zip(edges[:-1], edges[1:])]

    def _run(self, Xa: Any, Y: Any, lo: int, hi: int, bufs: Any, part: Any) -> float:
        """Forward (and with ``part``, backward) over samples [lo, hi) of the augmented
        data in chunks; returns the sum of squared errors; ``part`` (one tensor per M_l)
        receives the unscaled gradient sum."""
        import torch

        L = len(self.M)
        MT = self._MT
        if part is not None:
            for g in part:
                g.zero_()
        sse = 0.0
        with torch.no_grad():
            for s in range(lo, hi, self.chunk):
                e = min(s + self.chunk, hi)
                m = e - s
                if m not in bufs:
                    bufs[m] = self._views(m, bufs[self.chunk])
                a, d, dT = bufs[m]
                x = Xa[s:e]
                inp = x
                for l in range(L):
                    torch.mm(inp, MT[l], out=a[l])
                    if l < L - 1:
                        a[l].sigmoid_()
                    inp = a[l]
                err = torch.sub(a[-1], Y[s:e], out=d[-1]).view(-1)
                sse += float(torch.dot(err, err))
                if part is None:
                    continue
                for l in range(L - 1, -1, -1):
                    part[l].addmm_(dT[l], a[l - 1] if l else x)
                    if l:
                        torch.mm(d[l], self.M[l], out=d[l - 1])
                        self._sigmoid_backward(d[l - 1], a[l - 1], grad_input=d[l - 1])
        return sse

    def _sweep(self, Xa: Any, Y: Any, backward: bool) -> float:
        """The sum of squared errors over all blocks; the threads take the blocks in turn
        (the next free one), each block's partial is summed in block order."""
        if Xa.ndim != 2 or Xa.shape[1] != self.n_in + 1:
            raise ValueError(f"X must be augment()ed, (n, {self.n_in + 1}), got {tuple(Xa.shape)}")
        blocks = self._blocks(len(Xa))
        sse = [0.0] * BLOCKS
        todo = iter(range(BLOCKS))
        lock = threading.Lock()

        def work(t: int) -> None:
            while True:
                with lock:
                    k = next(todo, None)
                if k is None:
                    return
                part = self._parts[k] if backward else None
                sse[k] = self._run(Xa, Y, *blocks[k], self._bufs[t], part)

        pool = self._pool
        futures = [pool.submit(work, t) for t in range(1, self.threads)] if pool else []
        work(0)
        for f in futures:
            f.result()
        return float(sum(sse))

    def gradient(self, Xa: Any, Y: Any) -> float:
        """The MSE over (Xa, Y) (Xa from ``augment``; the mean over samples and outputs);
        sets every parameter's ``.grad`` to the MSE's exact gradient."""
        import torch

        sse = self._sweep(Xa, Y, backward=True)
        g = self._sum
        g.copy_(self._partials[0])
        for k in range(1, BLOCKS):  # in block order: the same sum for any thread count
            g.add_(self._partials[k])
        scale = 2.0 / (Xa.shape[0] * Y.shape[1])
        for P, G in zip(self.params, self._sum_views):
            torch.mul(G[: P.shape[0]], scale, out=P.grad)
        return sse / (Xa.shape[0] * Y.shape[1])

    def mse(self, Xa: Any, Y: Any) -> float:
        """The MSE over (Xa, Y) (Xa from ``augment``), forward only."""
        return self._sweep(Xa, Y, backward=False) / (Xa.shape[0] * Y.shape[1])


def train(
    Z: np.ndarray,
    U: np.ndarray,
    config: TrainConfig,
    u_lo: np.ndarray,
    u_hi: np.ndarray,
    meta: dict[str, Any] | None = None,
    progress: bool = False,
) -> tuple[DNNModel, dict[str, Any]]:
    """Train on arguments Z (n, n_in) and targets U (n, n_out); returns (model, record).

    The record holds ``val_mse``, ``train_mse``, ``val_rmse`` (n_out,), ``train_time_s``,
    ``ms_per_epoch``, ``cpu_time_s``, ``threads``, ``n_train``, ``n_val``, ``epochs``,
    ``best_epoch`` and the config.
    """
    torch = require("torch", "dnn train")

    Z, U = np.asarray(Z, float), np.asarray(U, float)
    if Z.ndim != 2 or U.ndim != 2 or len(Z) != len(U):
        raise ValueError(f"Z (n, n_in) and U (n, n_out) needed, got {Z.shape} and {U.shape}")
    if not (np.all(np.isfinite(Z)) and np.all(np.isfinite(U))):
        raise ValueError("training data contain non-finite values")
    i_tr, i_va = split(len(Z), config.val_fraction, config.seed)
    x_mean, x_std = standardisation(Z[i_tr])
    y_mean, y_std = standardisation(U[i_tr])
    # float64 for small sets (exact comparisons in tests), float32 for large ones (speed).
    dt = torch.float64 if len(Z) < 20_000 else torch.float32
    sizes = [Z.shape[1], *config.hidden, U.shape[1]]
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)  # one intra-op thread per worker thread
    net = ChunkedMLP(sizes, dt, config.seed, config.chunk, config.n_threads)
    Xt = net.augment(torch.as_tensor((Z[i_tr] - x_mean) / x_std, dtype=dt))
    Yt = torch.as_tensor((U[i_tr] - y_mean) / y_std, dtype=dt).contiguous()
    Xv = net.augment(torch.as_tensor((Z[i_va] - x_mean) / x_std, dtype=dt))
    Yv = torch.as_tensor((U[i_va] - y_mean) / y_std, dtype=dt).contiguous()
    try:
        record = _fit(net, Xt, Yt, Xv, Yv, config, progress)
    finally:
        net.close()
        torch.set_num_threads(threads_before)
    record["n_train"], record["n_val"] = int(len(i_tr)), int(len(i_va))
    weights = [(W.double().numpy().copy(), b.double().numpy().copy()) for W, b in zip(net.W, net.b)]
    model = DNNModel(
        weights, x_mean, x_std, y_mean, y_std,
        z_lo=Z[i_tr].min(axis=0), z_hi=Z[i_tr].max(axis=0), u_lo=u_lo, u_hi=u_hi,
        meta={**(meta or {}), "training": {k: v for k, v in record.items() if k != "history"}},
    )  # fmt: skip
    err = model.predict(Z[i_va]) - U[i_va]
    record["val_rmse"] = np.sqrt(np.mean(err**2, axis=0)).tolist()
    model.meta["training"]["val_rmse"] = record["val_rmse"]
    return model, record


def _fit(
    net: ChunkedMLP, Xt: Any, Yt: Any, Xv: Any, Yv: Any, config: TrainConfig, progress: bool
) -> dict[str, Any]:
    """RPROP epochs on ``net``; its parameters end as the best validation weights; returns
    the training record."""
    import torch

    opt = torch.optim.Rprop(net.params)
    best = (np.inf, 0, [p.clone() for p in net.params])
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.epochs, desc=f"NN-{len(config.hidden)}-{config.hidden[0]}",
                   unit="epoch")  # fmt: skip
    t0, c0 = time.perf_counter(), time.process_time()
    history = []
    budget = float(config.time_budget_s) if config.time_budget_s else np.inf
    epoch = 0
    for epoch in range(1, config.epochs + 1):
        loss = net.gradient(Xt, Yt)
        opt.step()
        out_of_time = time.perf_counter() - t0 > budget
        if epoch % config.eval_every == 0 or epoch == config.epochs or out_of_time:
            v = net.mse(Xv, Yv)
            history.append((epoch, loss, v))
            if v < best[0]:
                best = (v, epoch, [p.clone() for p in net.params])
            if bar is not None:
                bar.update(epoch - bar.n)
                bar.set_postfix(train=f"{loss:.4f}", val=f"{v:.4f}")
        if out_of_time:
            break
    train_time = time.perf_counter() - t0
    cpu_time = time.process_time() - c0
    if bar is not None:
        bar.close()
    with torch.no_grad():
        for p, q in zip(net.params, best[2]):
            p.copy_(q)
    record = {
        "val_mse": best[0],
        "train_mse": net.mse(Xt, Yt),
        "best_epoch": best[1],
        "epochs": int(epoch),
        "epochs_requested": int(config.epochs),
        "train_time_s": train_time,
        "ms_per_epoch": 1e3 * train_time / max(int(epoch), 1),
        # CPU time of all threads of the process: with other jobs on the cores, the wall
        # time grows but this stays near the work done (an idle machine's wall time is
        # about cpu_time_s / threads).
        "cpu_time_s": cpu_time,
        "threads": net.threads,
        "dtype": str(net.dtype).removeprefix("torch."),
        "history": history,
        "config": {**asdict(config), "hidden": list(config.hidden)},
    }
    return record
