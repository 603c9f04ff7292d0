"""DNNAgent: S1's lower layer answered by a trained network instead of its NMPC.

The coordinator asks the same ``AgentQuery`` as of an ``NMPCAgent``; the agent builds the
argument z = (r, x, v_in, d) (``FeatureSpec``), evaluates the network in numpy (projected on
the NMPC's input box), and takes y, v_out and the costs from the subsystem's one
``HorizonPrediction`` of that input profile, exactly as the NMPC agent does, so the
coordinator, the fixed point and the optimiser are unchanged. Calls whose z lies outside
the training data's range (per input) are counted in ``out_of_range`` (and per input in
``out_of_range_inputs``); by default the answer is still the network's (it extrapolates,
as in the paper), and its status says ``"extrapolated"``. With a ``fallback`` agent (e.g.
S1's fast-gradient NMPC agent), such a call is answered by the fallback instead, counted in
``fallbacks``, its status the fallback's. With a ``teacher`` agent (DAgger: S1's
fast-gradient NMPC agent), every call is still answered as above, and the teacher answers
the same query too: its answer is the ``label`` the coordinator's recorder records (the
state the network's closed loop visits, labelled by the NMPC), counted in ``labels``; the
teacher's time is not in the answer's ``time_s``.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from cryo_gym.controllers.dnn.features import FeatureSpec
from cryo_gym.controllers.dnn.model import DNNModel, name_mismatch
from cryo_gym.controllers.hierarchy.agents import AgentAnswer, AgentQuery, stage_cost
from cryo_gym.controllers.nmpc.prediction import HorizonPrediction
from cryo_gym.signals import NMPC_INPUT_RANGES
from cryo_gym.subsystems.base import Subsystem


def input_bounds(sub: Subsystem, N: int) -> tuple[np.ndarray, np.ndarray]:
    """The NMPC's input box (plant units), tiled over the N moves: (N n_u,) each."""
    lo = np.array([NMPC_INPUT_RANGES[n][0] for n in sub.input_names])
    hi = np.array([NMPC_INPUT_RANGES[n][1] for n in sub.input_names])
    return np.tile(lo, N), np.tile(hi, N)


class DNNAgent:
    """A controlled subsystem's agent with a network in place of its NMPC (see module doc).

    model: a ``DNNModel`` whose input and output names match ``sub`` over N moves (checked);
    step: the prediction move [s], or steps: the move lengths [s] (the same as the NMPC the
    network imitates; checked against the model's record); fallback: an agent of the same
    subsystem (``answer(query)``) that answers the calls out of the training data's range
    (None: the network answers every call); teacher: an agent of the same subsystem whose
    answer to every query becomes the answer's ``label`` (DAgger; None: no label)."""

    controlled = True

    def __init__(
        self,
        sub: Subsystem,
        model: DNNModel,
        N: int = 6,
        step: float = 10.0,
        steps: tuple[float, ...] | None = None,
        fallback: Any | None = None,
        teacher: Any | None = None,
    ) -> None:
        if steps:
            N = len(steps)
        self.name, self.sub, self.N = sub.name, sub, int(N)
        self.spec = FeatureSpec.for_subsystem(sub, N)
        inputs = name_mismatch("input_names", model.meta.get("input_names"),
                               self.spec.input_feature_names)  # fmt: skip
        if inputs is not None:
            raise ValueError(
                f"the DNN model's inputs do not match {sub.name} over N = {N} moves on this "
                f"plant: {inputs}; retrain it with `cryo-gym dnn generate` and "
                "`cryo-gym dnn train`"
            )
        outputs = name_mismatch("output_names", model.meta.get("output_names"),
                                self.spec.output_feature_names)  # fmt: skip
        if outputs is not None:
            raise ValueError(f"the DNN model's outputs do not match {sub.name}'s inputs: {outputs}")
        moves = [float(x) for x in steps] if steps else [float(step)] * self.N
        stored = model.meta.get("steps") or (
            [float(model.meta["step"])] * self.N if model.meta.get("step") else None
        )
        if stored is not None and [float(x) for x in stored] != moves:
            raise ValueError(f"step / steps: the DNN model imitates moves of {stored} s, not "
                             f"{moves} s")  # fmt: skip
        self.model = model
        self.prediction = HorizonPrediction(sub, self.N, moves[0], steps=tuple(moves))
        if fallback is not None and getattr(fallback, "name", sub.name) != sub.name:
            raise ValueError(f"fallback: an agent of {fallback.name}, not of {sub.name}")
        self.fallback = fallback
        if teacher is not None and getattr(teacher, "name", sub.name) != sub.name:
            raise ValueError(f"teacher: an agent of {teacher.name}, not of {sub.name}")
        self.teacher = teacher
        self.labels = 0
        self.calls = 0
        self.out_of_range = 0
        self.fallbacks = 0
        self._oor_counts = np.zeros(self.spec.n_in, dtype=np.int64)
        self.inference_s: list[float] = []
        self.fallback_s: list[float] = []

    def answer(self, query: AgentQuery) -> AgentAnswer:
        ans = self._answer(query)
        if self.teacher is None:
            return ans
        self.labels += 1
        return dataclasses.replace(ans, label=self.teacher.answer(query))

    def _answer(self, query: AgentQuery) -> AgentAnswer:
        t0 = time.perf_counter()
        z = self.spec.build(query.r, query.x, query.v_in, query.d)
        self.calls += 1
        outside = (z < self.model.z_lo) | (z > self.model.z_hi)
        extrapolated = bool(outside.any())
        if extrapolated:
            self.out_of_range += 1
            self._oor_counts += outside
            if self.fallback is not None:
                self.fallbacks += 1
                ans = self.fallback.answer(query)
                self.fallback_s.append(time.perf_counter() - t0)
                return ans
        ti = time.perf_counter()
        u = self.spec.profile(self.model(z))
        self.inference_s.append(time.perf_counter() - ti)
        pred = self.prediction.predict(query.x, u, query.v_in, query.d)
        ok = bool(np.all(np.isfinite(pred.v_out)) and np.all(np.isfinite(pred.y)))
        return AgentAnswer(
            u=u, y=pred.y, v_out=pred.v_out,
            J_s=stage_cost(self.name, pred.y, query.r_desired),
            J_loc=stage_cost(self.name, pred.y, query.r),
            status=("extrapolated" if extrapolated else "ok") if ok else "nan", success=ok,
            iterations=1, time_s=time.perf_counter() - t0, margin=float(np.min(pred.margin)),
            x_end=pred.x[-1],
        )  # fmt: skip

    def statistics(self) -> dict[str, Any]:
        """Calls, out-of-range calls (and per input, the inputs most often out of range
        first), fallback calls and their time, and the inference time (median, max) [s]."""
        t, f = self.inference_s, self.fallback_s
        order = np.argsort(-self._oor_counts, kind="stable")
        names = self.spec.input_feature_names
        return {
            "calls": self.calls,
            "out_of_range": self.out_of_range,
            "out_of_range_inputs": {names[i]: int(self._oor_counts[i]) for i in order
                                    if self._oor_counts[i] > 0},
            "fallbacks": self.fallbacks,
            "labels": self.labels,
            "fallback_s_median": float(np.median(f)) if f else float("nan"),
            "fallback_s_max": float(np.max(f)) if f else float("nan"),
            "inference_s_median": float(np.median(t)) if t else float("nan"),
            "inference_s_max": float(np.max(t)) if t else float("nan"),
        }  # fmt: skip
