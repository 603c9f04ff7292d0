"""hier-dnn: the hierarchical controller with S1's NMPC replaced by its DNN (paper, sec. 5).

The coordinator, the fixed-point iteration, the set-point optimiser and S4's NMPC are those
of ``hier-fg``; only S1's agent is a ``DNNAgent``. The default model is the NN-2-25 shipped
in ``cryo_gym/data/dnn/nn-2-25.npz`` (rebuilt by the commands in docs/dnn.md); ``model``
names another file, or a shipped model by name (``model=nn-2-25``). The control
period is an option (``period``, the paper: 2 s and 0.7 s).
``fallback="fg"`` answers the calls outside the training data's range by S1's
fast-gradient NMPC (the ``hier-fg`` agent) instead of the network; the default,
``fallback="none"``, is the pure network, as in the paper. ``statistics()`` adds ``dnn``:
calls, calls outside the training data's range (per input too), fallback calls and their
time, and the inference time.

A network imitates S1's NMPC in the hierarchy its data were recorded in: the model file's
``meta["hierarchy"]`` (the recorded hierarchy options, written by ``dnn train``) are the
defaults of the coordinator it runs in, and options given here override them. The shipped
NN-2-25 was recorded in the hierarchy's earlier search without tails (``budget=4``,
``cyclic=1``, ``fg_iters=0``, ``m_out_local=0``, ``tail=0``, ``desired=0``); a network
trained on data of the current defaults runs in the current defaults.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from cryo_gym.controllers.dnn.agent import DNNAgent
from cryo_gym.controllers.dnn.model import DNNModel
from cryo_gym.controllers.hierarchy.controller import HierarchicalController
from cryo_gym.fileio import quote


def shipped_model_path(name: str = "nn-2-25") -> Path:
    """The shipped model file ``name`` (e.g. "nn-2-25") in cryo_gym/data/dnn."""
    return Path(str(resources.files("cryo_gym") / "data" / "dnn" / f"{name}.npz"))


def default_model_path() -> Path:
    """The shipped NN-2-25 model file (the default, as in the paper)."""
    return shipped_model_path("nn-2-25")


def resolve_model(model: str | None) -> Path:
    """``model``: a file path, or the name of a model file in cryo_gym/data/dnn (e.g.
    "nn-2-25"), or None for the default NN-2-25."""
    if model is None:
        return default_model_path()
    if not isinstance(model, (str, Path)) or not str(model):
        raise ValueError(
            f"model must be a model file path or a shipped model's name (e.g. nn-2-25), "
            f"got {quote(model)}"
        )
    path = Path(model)
    if not path.is_file() and path.suffix == "" and shipped_model_path(model).is_file():
        return shipped_model_path(model)
    return path


FALLBACKS = ("none", "fg")
LABELS = ("none", "fg")


class HierarchicalDNN(HierarchicalController):
    """``HierarchicalController`` with a DNN agent for S1 (``model``: path of the file, a
    shipped model's name, or a ``DNNModel``; ``fallback``: "none", or "fg" to answer
    out-of-range calls by S1's fast gradient; ``label``: "none", or "fg" to have S1's fast
    gradient answer every S1 query too, as the label its ``recorder`` records: DAgger's
    data, ``dnn generate --policy``)."""

    def __init__(
        self, period: float = 0.7, model: str | DNNModel | None = None, fallback: str = "none",
        label: str = "none", **kwargs: Any,
    ) -> None:  # fmt: skip
        if "solver" in kwargs and kwargs["solver"] != "fast_gradient":
            raise ValueError("hier-dnn runs S4 with the fast gradient; solver is not an option")
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {FALLBACKS}, got {quote(fallback)}")
        if label not in LABELS:
            raise ValueError(f"label must be one of {LABELS}, got {quote(label)}")
        if isinstance(model, DNNModel):
            model_path, loaded = Path(f"<{model.meta.get('name', 'model')} in memory>"), model
        else:
            model_path = resolve_model(model)
            if not model_path.is_file():
                raise ValueError(
                    f"model: no DNN model file at {model_path}; train one with "
                    "`cryo-gym dnn generate` and `cryo-gym dnn train` (docs/dnn.md)"
                )
            loaded = DNNModel.load(model_path)
        recorded = loaded.meta.get("hierarchy") or {}
        if not isinstance(recorded, dict):
            raise ValueError(f"model: {model_path}: meta 'hierarchy' must be an object of "
                             f"hierarchy options, got {quote(recorded)}")  # fmt: skip
        self.recorded_hierarchy = {k: v for k, v in recorded.items() if k not in kwargs}
        super().__init__(period=period, **{**self.recorded_hierarchy, **kwargs})
        self.fallback = fallback
        self.label = label
        self.model_path = model_path
        self.model = loaded
        self.name = self.feedback.label("hier-dnn")
        self.dnn_agent: DNNAgent | None = None

    def make_agent(self, plant: Any, name: str) -> Any:
        if name != "S1":
            return super().make_agent(plant, name)
        fb = super().make_agent(plant, name) if self.fallback == "fg" else None
        teacher = super().make_agent(plant, name) if self.label == "fg" else None
        self.dnn_agent = DNNAgent(plant.subsystems["S1"], self.model, self.N, self.step,
                                  self.steps, fallback=fb, teacher=teacher)  # fmt: skip
        return self.dnn_agent

    def statistics(self) -> dict[str, Any]:
        stats = super().statistics()
        if self.dnn_agent is not None:
            stats["dnn"] = {**self.dnn_agent.statistics(), "model": str(self.model_path),
                            "fallback": self.fallback}  # fmt: skip
        return stats
