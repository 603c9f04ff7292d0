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
"""

from __future__ import annotations

import re
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from controllers.dnn.model import DNNModel

STRUCTURES = {"1x25": (25,), "2x25": (25, 25), "3x25": (25, 25, 25)}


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
    if not sizes or min(sizes) < 1 or len(sizes) > 10:
        raise ValueError(f"--arch must be like 2x25 or 25,25 (1-10 layers), got {arch!r}")
    return sizes


@dataclass
class TrainConfig:
    """hidden: hidden layer sizes; epochs (RPROP, full batch); val_fraction in (0, 1);
    seed; eval_every [epochs]; threads: torch intra-op threads (0: torch's default);
    time_budget_s: stop after the first epoch that ends past this wall time [s] (None: run
    all ``epochs``; the record's ``epochs`` is then the number of epochs run)."""

    hidden: tuple[int, ...] = (25, 25)
    epochs: int = 10_000
    val_fraction: float = 0.5
    seed: int = 0
    eval_every: int = 20
    threads: int = 0
    time_budget_s: float | None = None

    def __post_init__(self) -> None:
        if int(self.epochs) < 1:
            raise ValueError(f"epochs must be >= 1, got {self.epochs}")
        if not 0.0 < float(self.val_fraction) < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if int(self.eval_every) < 1:
            raise ValueError(f"eval_every must be >= 1, got {self.eval_every}")
        if self.time_budget_s is not None and not float(self.time_budget_s) > 0:
            raise ValueError(f"time_budget_s must be > 0 s, got {self.time_budget_s}")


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
    ``n_train``, ``n_val``, ``epochs``, ``best_epoch`` and the config.
    """
    import torch

    Z, U = np.asarray(Z, float), np.asarray(U, float)
    if Z.ndim != 2 or U.ndim != 2 or len(Z) != len(U):
        raise ValueError(f"Z (n, n_in) and U (n, n_out) needed, got {Z.shape} and {U.shape}")
    if not (np.all(np.isfinite(Z)) and np.all(np.isfinite(U))):
        raise ValueError("training data contain non-finite values")
    i_tr, i_va = split(len(Z), config.val_fraction, config.seed)
    x_mean, x_std = standardisation(Z[i_tr])
    y_mean, y_std = standardisation(U[i_tr])
    if config.threads:
        torch.set_num_threads(int(config.threads))
    torch.manual_seed(config.seed)
    # float64 for small sets (exact comparisons in tests), float32 for large ones (speed).
    dt = torch.float64 if len(Z) < 20_000 else torch.float32
    Xt = torch.as_tensor((Z[i_tr] - x_mean) / x_std, dtype=dt)
    Yt = torch.as_tensor((U[i_tr] - y_mean) / y_std, dtype=dt)
    Xv = torch.as_tensor((Z[i_va] - x_mean) / x_std, dtype=dt)
    Yv = torch.as_tensor((U[i_va] - y_mean) / y_std, dtype=dt)
    sizes = [Z.shape[1], *config.hidden, U.shape[1]]
    layers: list[torch.nn.Module] = []
    for a, b in zip(sizes[:-2], sizes[1:-1]):
        layers += [torch.nn.Linear(a, b), torch.nn.Sigmoid()]
    layers.append(torch.nn.Linear(sizes[-2], sizes[-1]))
    net = torch.nn.Sequential(*layers).to(dt)
    opt = torch.optim.Rprop(net.parameters())
    loss_fn = torch.nn.MSELoss()
    best = (np.inf, 0, [p.detach().clone() for p in net.parameters()])
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.epochs, desc=f"NN-{len(config.hidden)}-{config.hidden[0]}",
                   unit="epoch")  # fmt: skip
    t0 = time.perf_counter()
    history = []
    budget = float(config.time_budget_s) if config.time_budget_s else np.inf
    epoch = 0
    for epoch in range(1, config.epochs + 1):
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(net(Xt), Yt)
        loss.backward()
        opt.step()
        out_of_time = time.perf_counter() - t0 > budget
        if epoch % config.eval_every == 0 or epoch == config.epochs or out_of_time:
            with torch.no_grad():
                v = float(loss_fn(net(Xv), Yv))
            history.append((epoch, float(loss.detach()), v))
            if v < best[0]:
                best = (v, epoch, [p.detach().clone() for p in net.parameters()])
            if bar is not None:
                bar.update(epoch - bar.n)
                bar.set_postfix(train=f"{history[-1][1]:.4f}", val=f"{v:.4f}")
        if out_of_time:
            break
    train_time = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    with torch.no_grad():
        for p, q in zip(net.parameters(), best[2]):
            p.copy_(q)
        train_mse = float(loss_fn(net(Xt), Yt))
    params = [p.detach().double().numpy() for p in net.parameters()]
    weights = [(params[i], params[i + 1]) for i in range(0, len(params), 2)]
    record = {
        "val_mse": best[0],
        "train_mse": train_mse,
        "best_epoch": best[1],
        "epochs": int(epoch),
        "epochs_requested": int(config.epochs),
        "train_time_s": train_time,
        "n_train": int(len(i_tr)),
        "n_val": int(len(i_va)),
        "history": history,
        "config": {**asdict(config), "hidden": list(config.hidden)},
    }
    model = DNNModel(
        weights, x_mean, x_std, y_mean, y_std,
        z_lo=Z[i_tr].min(axis=0), z_hi=Z[i_tr].max(axis=0), u_lo=u_lo, u_hi=u_hi,
        meta={**(meta or {}), "training": {k: v for k, v in record.items() if k != "history"}},
    )  # fmt: skip
    err = model.predict(Z[i_va]) - U[i_va]
    record["val_rmse"] = np.sqrt(np.mean(err**2, axis=0)).tolist()
    model.meta["training"]["val_rmse"] = record["val_rmse"]
    return model, record
