"""Optional dependencies: what a command needs beyond the core install, and which extra
brings it (``pip install 'cryo-gym[EXTRA]'``).

The core install has the env, the plant, the PI and NMPC controllers, the hierarchy, the
DNN controller's numpy inference, the command line and the benchmarks of all of them.
``[rl]`` adds torch and Stable-Baselines3 (``rl train``, ``--controller rl:DIR``, the SB3
vector-env adapter); ``[dnn]`` adds torch and ONNX (``dnn train``, ``dnn export``);
``[ray]`` adds Ray (``--backend ray``); ``[tensorboard]`` TensorBoard logs; ``[all]``
everything.
"""

from __future__ import annotations

import importlib
from types import ModuleType

EXTRAS = {
    "torch": "dnn",
    "stable_baselines3": "rl",
    "ray": "ray",
    "onnx": "dnn",
    "onnxruntime": "dnn",
    "tensorboard": "tensorboard",
}


class MissingExtraError(ImportError):
    """A command needs an optional dependency that is not installed; the message names the
    extra that installs it."""


def require(module: str, what: str, extra: str | None = None) -> ModuleType:
    """Import ``module`` for ``what`` (e.g. "rl train"), or raise MissingExtraError saying
    which extra installs it."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        name = extra or EXTRAS.get(module.split(".")[0], "all")
        raise MissingExtraError(
            f"{what} needs {module.split('.')[0]}, which is not installed: "
            f"pip install 'cryo-gym[{name}]'"
        ) from err


__all__ = ["EXTRAS", "MissingExtraError", "require"]
