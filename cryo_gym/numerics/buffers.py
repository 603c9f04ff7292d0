"""Zero-copy evaluation buffers of CasADi Functions.

A compiled CasADi Function called from Python costs tens of microseconds of argument
conversion; through ``Function.buffer()`` with preallocated numpy arrays bound to its
inputs and outputs a call is one ``trigger()`` (about 0.3 us). ``Buffered`` holds those
arrays; ``bind_arg`` / ``bind_res`` let two Functions share an array (one writes it, the
other reads it), so nothing is copied between calls.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class Buffered:
    """A CasADi Function with preallocated, column-major numpy in/out arrays."""

    def __init__(self, f: Any) -> None:
        self.f = f
        self.buf, self.trigger = f.buffer()
        self.args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(self.args):
            self.bind_arg(i, a)
        for i, r in enumerate(self.res):
            self.bind_res(i, r)

    def __call__(self, *args: Any) -> list[np.ndarray]:
        for a, v in zip(self.args, args):
            a[:] = v
        self.trigger()
        return self.res

    def bind_arg(self, i: int, array: np.ndarray) -> None:
        """Input ``i`` read from ``array`` (contiguous float64, its size) from now on, e.g.
        another function's buffer, so that nothing is copied between the two."""
        self.args[i] = array
        self.buf.set_arg(i, memoryview(array))

    def bind_res(self, i: int, array: np.ndarray) -> None:
        """Output ``i`` written into ``array`` from now on (see ``bind_arg``)."""
        self.res[i] = array
        self.buf.set_res(i, memoryview(array))
