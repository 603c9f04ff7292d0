"""A trained control-law network as a small file, and its inference in numpy.

The file (``.npz``, no pickles) holds the weights of a fully connected network with sigmoid
hidden layers and a linear output layer, the standardisation of its inputs and outputs,
the names of both (``FeatureSpec``), the range of every input seen in the training data,
the output bounds it is projected on, and the manifest hash of the data set it was trained
on. ``DNNModel.load`` checks all of it and refuses a file that does not fit (wrong format,
another input or output layout, other data), naming what differs.

Inference is plain numpy, no torch: the standardisation is folded into the first and last
layers at load time, the work buffers are preallocated, so one evaluation is a handful of
numpy calls (``cryo-gym dnn bench`` measures it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import expit

from cryo_gym.fileio import atomic_write, quote

FORMAT = "cryo-gym-dnn/1"


@dataclass
class DNNModel:
    """A standardised MLP u = K_NN(z; theta).

    weights: [(W_l (n_{l+1}, n_l), b_l (n_{l+1},))] from input to output; x_mean, x_std
    (n_in,) and y_mean, y_std (n_out,) the standardisation; z_lo, z_hi (n_in,) the training
    data's input range; u_lo, u_hi (n_out,) the output bounds (plant units); meta: names,
    architecture, data hash, training record.
    """

    weights: list[tuple[np.ndarray, np.ndarray]]
    x_mean: np.ndarray
    x_std: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray
    z_lo: np.ndarray
    z_hi: np.ndarray
    u_lo: np.ndarray
    u_hi: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.weights = [(np.asarray(W, float), np.asarray(b, float)) for W, b in self.weights]
        for a in ("x_mean", "x_std", "y_mean", "y_std", "z_lo", "z_hi", "u_lo", "u_hi"):
            setattr(self, a, np.asarray(getattr(self, a), float).ravel())
        n_in, n_out = self.weights[0][0].shape[1], self.weights[-1][0].shape[0]
        sizes = {"x_mean": n_in, "x_std": n_in, "z_lo": n_in, "z_hi": n_in,
                 "y_mean": n_out, "y_std": n_out, "u_lo": n_out, "u_hi": n_out}  # fmt: skip
        for a, n in sizes.items():
            if getattr(self, a).size != n:
                raise ValueError(f"{a} has {getattr(self, a).size} entries, the network {n}")
        for (W, b), (W2, _) in zip(self.weights[:-1], self.weights[1:]):
            if b.size != W.shape[0] or W2.shape[1] != W.shape[0]:
                raise ValueError("layer shapes do not chain")
        for i, (W, b) in enumerate(self.weights):
            for name, a in ((f"W{i}", W), (f"b{i}", b)):
                if not np.all(np.isfinite(a)):
                    bad = int(np.count_nonzero(~np.isfinite(a)))
                    raise ValueError(f"{name} has {bad} non-finite entries of {a.size}")
        for a in ("x_mean", "x_std", "y_mean", "y_std", "z_lo", "z_hi", "u_lo", "u_hi"):
            if not np.all(np.isfinite(getattr(self, a))):
                raise ValueError(f"{a} has non-finite entries")
        if np.any(self.x_std <= 0) or np.any(self.y_std <= 0):
            raise ValueError("standard deviations must be positive")
        if np.any(self.u_lo > self.u_hi) or np.any(self.z_lo > self.z_hi):
            raise ValueError("a lower bound (u_lo or z_lo) lies above its upper bound")
        self._fold()

    # -- shape ----------------------------------------------------------------------------
    @property
    def n_in(self) -> int:
        return self.weights[0][0].shape[1]

    @property
    def n_out(self) -> int:
        return self.weights[-1][0].shape[0]

    @property
    def architecture(self) -> list[int]:
        """[n_in, hidden..., n_out]."""
        return [self.n_in] + [W.shape[0] for W, _ in self.weights]

    # -- inference ------------------------------------------------------------------------
    def _fold(self) -> None:
        """Fold the standardisation into the first and last layers; preallocate buffers."""
        W0, b0 = self.weights[0]
        W0f = W0 / self.x_std
        b0f = b0 - W0f @ self.x_mean
        layers = [(W0f, b0f)] + list(self.weights[1:])
        WL, bL = layers[-1]
        layers[-1] = (WL * self.y_std[:, None], bL * self.y_std + self.y_mean)
        # Each layer as one matrix acting on [a; 1] (bias as the last column).
        self._mats = [np.ascontiguousarray(np.hstack([W, b[:, None]])) for W, b in layers]
        self._bufs = [np.ones(self.n_in + 1)] + [np.ones(W.shape[0] + 1) for W, _ in layers[:-1]]
        self._views = [buf[:-1] for buf in self._bufs]
        self._out = np.empty(self.n_out)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """u (n_out,) for one argument z (n_in,), projected on [u_lo, u_hi]; a new array."""
        self._views[0][:] = z
        for i in range(len(self._mats) - 1):
            np.dot(self._mats[i], self._bufs[i], out=self._views[i + 1])
            expit(self._views[i + 1], out=self._views[i + 1])
        out = self._out
        np.dot(self._mats[-1], self._bufs[-1], out=out)
        np.minimum(out, self.u_hi, out=out)
        np.maximum(out, self.u_lo, out=out)
        return out.copy()

    def predict(self, Z: np.ndarray) -> np.ndarray:
        """Batch inference: (n, n_in) -> (n, n_out), unprojected (for validation)."""
        a = (np.asarray(Z, float) - self.x_mean) / self.x_std
        for W, b in self.weights[:-1]:
            a = expit(a @ W.T + b)
        W, b = self.weights[-1]
        return (a @ W.T + b) * self.y_std + self.y_mean

    def out_of_range(self, z: np.ndarray) -> bool:
        """True if any entry of z lies outside the training data's range."""
        return bool(np.any(z < self.z_lo) or np.any(z > self.z_hi))

    # -- JSON -----------------------------------------------------------------------------
    _ARRAYS = ("x_mean", "x_std", "y_mean", "y_std", "z_lo", "z_hi", "u_lo", "u_hi")

    def to_dict(self) -> dict[str, Any]:
        """The model as JSON-able lists (floats round-trip exactly): a data set's config
        carries the policy it was recorded with this way (``dnn generate --policy``)."""
        return {
            "weights": [[W.tolist(), b.tolist()] for W, b in self.weights],
            **{a: getattr(self, a).tolist() for a in self._ARRAYS},
            "meta": {k: v for k, v in self.meta.items() if k != "training"},
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DNNModel:
        """The model of ``to_dict``; ValueError naming what is missing or inconsistent."""
        missing = [k for k in ("weights", *cls._ARRAYS) if k not in d]
        if missing:
            raise ValueError(f"a DNN model as JSON needs {missing}")
        try:
            return cls([(W, b) for W, b in d["weights"]], meta=dict(d.get("meta") or {}),
                       **{a: d[a] for a in cls._ARRAYS})  # fmt: skip
        except (IndexError, TypeError, ValueError) as exc:  # layers not [W, b] pairs of arrays
            raise ValueError(f"a DNN model as JSON with malformed weights: {exc}") from None

    # -- file -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the model to ``path`` (``.npz``); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {**self.meta, "format": FORMAT, "architecture": self.architecture}
        arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps(meta))}
        for i, (W, b) in enumerate(self.weights):
            arrays[f"W{i}"], arrays[f"b{i}"] = W, b
        for a in ("x_mean", "x_std", "y_mean", "y_std", "z_lo", "z_hi", "u_lo", "u_hi"):
            arrays[a] = getattr(self, a)
        atomic_write(path, lambda fh: np.savez(fh, **arrays))  # never half a model file
        return path

    @classmethod
    def load(
        cls,
        path: str | Path,
        input_names: list[str] | None = None,
        output_names: list[str] | None = None,
        data_hash: str | None = None,
    ) -> DNNModel:
        """Read a model file; with ``input_names``/``output_names``/``data_hash`` given,
        refuse a model whose layout or training data differ (ValueError naming the field).
        FileNotFoundError for no file; ValueError naming the file for one that cannot be
        read (truncated, damaged, not a model file, inconsistent shapes)."""
        path = Path(path)
        if path.is_dir():
            raise ValueError(f"{path} is a directory, not a DNN model file")
        if not path.is_file():
            raise FileNotFoundError(f"no DNN model file at {path}")
        try:
            with np.load(path, allow_pickle=False) as f:
                meta = json.loads(str(f["meta"]))
                n_layers = len(meta["architecture"]) - 1
                weights = [(f[f"W{i}"], f[f"b{i}"]) for i in range(n_layers)]
                arrays = {a: f[a] for a in ("x_mean", "x_std", "y_mean", "y_std", "z_lo",
                                            "z_hi", "u_lo", "u_hi")}  # fmt: skip
        except Exception as exc:  # noqa: BLE001  (zip, zlib, npy, JSON errors of a damaged file)
            why = f"{type(exc).__name__}: {quote(str(exc), 200)}"
            raise ValueError(f"{path} is not a readable cryo-gym DNN model file ({why})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            found = meta.get("format") if isinstance(meta, dict) else meta
            raise ValueError(f"{path}: format {quote(found)}, expected {FORMAT!r}")
        try:
            model = cls(weights, meta=meta, **arrays)
        except (ValueError, IndexError, TypeError) as exc:
            raise ValueError(f"{path}: {exc}") from None
        for key, n in (("input_names", model.n_in), ("output_names", model.n_out)):
            names = meta.get(key)
            if names is not None and (not isinstance(names, list) or len(names) != n):
                raise ValueError(f"{path}: meta {key} holds {quote(names, 120)}, not the "
                                 f"{n} names of the network's {key.split('_')[0]}s")  # fmt: skip
        _check(path, "input_names", meta.get("input_names"), input_names)
        _check(path, "output_names", meta.get("output_names"), output_names)
        if data_hash is not None and meta.get("data_hash") != data_hash:
            raise ValueError(
                f"{path} was trained on data {quote(meta.get('data_hash'))}, not {quote(data_hash)}"
            )
        return model


def name_mismatch(what: str, stored: Any, expected: list[str]) -> str | None:
    """How the names ``stored`` in a model differ from those ``expected`` (the first
    differing position, the names missing and extra), or None if they are equal."""
    stored = list(stored or [])
    expected = list(expected)
    if stored == expected:
        return None
    missing = [n for n in expected if n not in stored]
    extra = [n for n in stored if n not in expected]
    detail = []
    if missing:
        detail.append(f"this problem's {quote(missing, 200)} not in the model")
    if extra:
        detail.append(f"the model's {quote(extra, 200)} not in this problem")
    if len(stored) != len(expected):
        return (f"the model has {len(stored)} {what}, this problem {len(expected)}: "
                f"{'; '.join(detail)} (was it trained on another plant or horizon?)")  # fmt: skip
    i = next(i for i, (a, b) in enumerate(zip(stored, expected)) if a != b)
    order = "; ".join(detail) or "the same names in another order"
    return f"{what}[{i}] is {quote(stored[i])}, this problem {quote(expected[i])} ({order})"


def _check(path: Path, what: str, stored: list[str] | None, expected: list[str] | None) -> None:
    if expected is None:
        return
    message = name_mismatch(what, stored, expected)
    if message is not None:
        raise ValueError(f"{path}: {message}")
