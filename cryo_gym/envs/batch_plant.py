"""The plant's compiled functions evaluated for n plants in one call, through buffers.

``BatchPlant`` holds, for n cold boxes, the four calls of a control step: the ROS2
sub-step with a fresh W^-1 (``fresh``: (x0, p, h) -> (W_qr, xf, y0, LTB131_f)) and with a
given one (``step``: (x0, p, W_qr, h) -> (xf, y0, LTB131_f)), both also giving the
regulated outputs y at their start state and the bath level at their end state
(``ColdBoxPlant.symbolic_batch_steps``); the regulated outputs alone (``y``); and the
end-of-step outputs (``out``: all of ``ColdBoxPlant.output_function``'s, or only what the
"minimal" step reads, ``step_output_function(STEP_TAGS)``). One plant (n = 1) calls the
compiled functions themselves; more are mapped: ``simd_map``'s lane-parallel C of the same
SX functions ("simd", bitwise the serial map's numbers), CasADi's serial or thread map.
Every input and output is a preallocated column-major numpy array, seen as (n, size) rows.
"""

from __future__ import annotations

from typing import Any

from cryo_gym.numerics.buffers import Buffered
from cryo_gym.numerics.simd_map import simd_map
from cryo_gym.plant import ColdBoxPlant
from cryo_gym.properties.helium import saturation_function
from cryo_gym.signals import MEASURED_TAGS

PARALLEL_MODES = ("serial", "thread", "simd")
STEP_TAGS = (*MEASURED_TAGS, *(() if "LTB131" in MEASURED_TAGS else ("LTB131",)))
"""The tags a "minimal" control step reads at its end: the measured ones (the
observation), LTB131 (termination) among them."""

_MAPS: dict[tuple, tuple[Any, ...]] = {}


def mapped_functions(
    plant: ColdBoxPlant, n: int, parallel: str, threads: int, all_outputs: bool
) -> tuple[Any, ...]:
    """(fresh, step, y, out) of ``plant`` for n plants (see the module docstring; the
    serial map if the "simd" code cannot be built, with a warning). ``all_outputs``: out is
    ``output_function``, else ``step_output_function(STEP_TAGS)``. Cached."""
    key = (id(plant), n, parallel, threads, all_outputs)
    if key not in _MAPS:
        steps_fast = plant.fast_batch_steps()
        out_fast = plant.fast_outputs if all_outputs else plant.fast_step_outputs(STEP_TAGS)
        fs = (*steps_fast, plant.fast_y, out_fast)
        if n == 1:
            _MAPS[key] = fs
        elif parallel == "simd":
            out_sx = plant.output_function if all_outputs else plant.step_output_function(STEP_TAGS)
            sx = (*plant.symbolic_batch_steps(), plant.y_function, out_sx)
            on = plant.jit  # None: codegen.jit_enabled()
            _MAPS[key] = tuple(simd_map(s, n, fallback=f, enabled=on) for s, f in zip(sx, fs))
        elif parallel == "thread":
            _MAPS[key] = tuple(f.map(n, "thread", threads) for f in fs)
        else:
            _MAPS[key] = tuple(f.map(n, "serial") for f in fs)
    return _MAPS[key]


class BatchPlant:
    """Buffers of the plant's compiled functions for n plants (module docstring).

    ``fresh``, ``step``, ``y``, ``out``: the mapped calls; ``fresh1``, ``step1``, ``y1``:
    the single-plant ``ros2_fresh``, ``ros2_step_w`` and ``fast_y``, for a few plants of
    the batch; ``sat``: the bath's saturation properties (``SATURATION_KEYS``) of n
    pressures. ``out_names``: the names of ``out``'s outputs.
    """

    def __init__(
        self, plant: ColdBoxPlant, n: int, parallel: str, threads: int, all_outputs: bool
    ) -> None:
        fresh, step_w, y, out = mapped_functions(plant, n, parallel, threads, all_outputs)
        self.n = n
        self.fresh, self.step, self.y, self.out = (Buffered(f) for f in (fresh, step_w, y, out))
        self.out_names = tuple(out.name_out())
        self.fresh1, self.step1 = Buffered(plant.ros2_fresh()), Buffered(plant.ros2_step_w())
        self.y1 = Buffered(plant.fast_y)
        sat = saturation_function()
        if n == 1:
            self.sat = Buffered(sat)
        elif parallel == "simd" and sat.is_a("SXFunction"):
            self.sat = Buffered(simd_map(sat, n, enabled=plant.jit))
        else:
            self.sat = Buffered(sat.map(n, "serial"))

    def calls(self) -> list[tuple[str, Buffered]]:
        """(name, buffer) of every compiled call (for timing them, ``bench-env``)."""
        names = ("fresh", "step", "y", "out", "fresh1", "step1", "y1", "sat")
        return [(k, getattr(self, k)) for k in names]


__all__ = ["PARALLEL_MODES", "STEP_TAGS", "BatchPlant", "mapped_functions"]
