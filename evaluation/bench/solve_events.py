"""What else happened during a timed call: the counters that tell a slow solve from a disturbed one.

A single-pass wall time on a shared machine (here a VM with 2 cores and other jobs) holds the
call's own work and whatever took its core meanwhile. ``EventProbe.read()`` before and after
the call (outside its timed interval) gives, as ``SolveEvents``:

- ``run_delay_s``: time the thread was runnable but waiting for a core
  (``/proc/thread-self/schedstat``, field 2; the kernel's scheduler statistics);
- ``involuntary_switches`` / ``voluntary_switches``: context switches of the thread
  (``getrusage(RUSAGE_THREAD)``: preempted by another task / blocked on its own);
- ``minor_faults`` / ``major_faults``: page faults of the thread (the call's own cost:
  first touches, lazy symbol binding; not counted as a disturbance);
- ``steal_ticks``, ``irq_ticks``: hypervisor steal and hard+soft interrupt time of the CPU
  the thread ran on (``/proc/stat``, ticks of 1/USER_HZ s; both CPUs' sum if it moved):
  the hypervisor's other guests and the kernel take the core without the guest scheduler
  seeing a switch, so neither shows in the run delay or the switches.

``clock_gaps(duration_s)`` measures what none of these counters see: the thread spins on
the clock and records every gap between two consecutive readings. On an idle core a gap is
the ~0.1 us of the loop itself; a longer one is time the thread lost without being switched
out (the hypervisor running something else on the physical core, an interrupt or SMI, a
stall of the machine): the floor under any single-pass maximum on that machine.

A call is **disturbed** (``SolveEvents.disturbed``) when another task or the hypervisor had
the core during it: run delay > 0, an involuntary switch, or a steal / interrupt tick.
``timeit``'s convention is the reason for the split: the machine's speed is what an
undisturbed call takes; larger values measure other processes. Linux; elsewhere the counters
that do not exist read zero (no ``/proc``: no run delay or ticks; macOS: the process's
switches and faults, not the thread's; Windows: none), so fewer calls count as disturbed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from types import SimpleNamespace
from typing import Any

try:
    import resource
except ImportError:  # not on this platform (Windows): no switch or fault counts
    resource = None  # type: ignore[assignment]

_STAT_STEAL, _STAT_IRQ, _STAT_SOFTIRQ = 7, 5, 6  # 0-based fields after "cpuN" in /proc/stat


@dataclass
class SolveEvents:
    """Counter deltas over one call (see the module docstring); units in the names."""

    run_delay_s: float = 0.0
    involuntary_switches: int = 0
    voluntary_switches: int = 0
    minor_faults: int = 0
    major_faults: int = 0
    steal_ticks: int = 0
    irq_ticks: int = 0

    @property
    def disturbed(self) -> bool:
        """Another task or the hypervisor had the thread's core during the call."""
        return (
            self.run_delay_s > 0
            or self.involuntary_switches > 0
            or self.steal_ticks > 0
            or self.irq_ticks > 0
        )

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "disturbed": self.disturbed}


_ZERO_USAGE = SimpleNamespace(ru_nivcsw=0, ru_nvcsw=0, ru_minflt=0, ru_majflt=0)


def _read(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read()
    except OSError:
        return None


class EventProbe:
    """Reads the counters of the calling thread; ``delta(a, b)`` makes ``SolveEvents``."""

    def read(self) -> tuple:
        """(run delay ns, rusage, CPU index, {cpu: (steal, irq)}) now."""
        sched = _read("/proc/thread-self/schedstat")
        delay = int(sched.split()[1]) if sched else 0
        ru = _ZERO_USAGE
        if resource is not None:
            ru = resource.getrusage(getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF))
        stat = _read("/proc/thread-self/stat")
        # field 39 (processor) counted after the command name's closing parenthesis
        cpu = int(stat[stat.rindex(")") + 2 :].split()[36]) if stat else -1
        cpus: dict[int, tuple[int, int]] = {}
        for line in (_read("/proc/stat") or "").splitlines():
            if line.startswith("cpu") and line[3:4].isdigit():
                f = line.split()
                v = [int(x) for x in f[1:]]
                cpus[int(f[0][3:])] = (v[_STAT_STEAL], v[_STAT_IRQ] + v[_STAT_SOFTIRQ])
        return delay, ru, cpu, cpus

    @staticmethod
    def delta(a: tuple, b: tuple) -> SolveEvents:
        """The events between two ``read()``s of the same thread."""
        (d0, r0, c0, s0), (d1, r1, c1, s1) = a, b
        which = [c0] if c0 == c1 and c0 in s0 and c0 in s1 else [c for c in s0 if c in s1]
        return SolveEvents(
            run_delay_s=1e-9 * (d1 - d0),
            involuntary_switches=r1.ru_nivcsw - r0.ru_nivcsw,
            voluntary_switches=r1.ru_nvcsw - r0.ru_nvcsw,
            minor_faults=r1.ru_minflt - r0.ru_minflt,
            major_faults=r1.ru_majflt - r0.ru_majflt,
            steal_ticks=sum(s1[c][0] - s0[c][0] for c in which),
            irq_ticks=sum(s1[c][1] - s0[c][1] for c in which),
        )


GAP_THRESHOLDS_S = (0.5e-3, 1e-3, 2e-3)
"""The gap lengths ``clock_gaps`` counts (s): 0.5, 1 and 2 ms."""


def clock_gaps(
    duration_s: float, clock: Callable[[], int] = time.perf_counter_ns
) -> dict[str, Any]:
    """Spin for ``duration_s`` (s, >= 0) reading ``clock`` (ns) and report the gaps between
    consecutive readings: ``duration_s``, ``max_gap_s`` and ``n_gaps_over_0p5ms``,
    ``n_gaps_over_1ms``, ``n_gaps_over_2ms`` (see the module docstring). Call it with the
    garbage collector paused (as the timed solves are)."""
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
    limits = [int(t * 1e9) for t in GAP_THRESHOLDS_S]
    counts = [0] * len(limits)
    t0 = prev = clock()
    end = t0 + int(duration_s * 1e9)
    max_gap = 0
    while prev < end:
        t = clock()
        gap = t - prev
        prev = t
        if gap > limits[0]:
            for k, lim in enumerate(limits):
                counts[k] += gap > lim
        if gap > max_gap:
            max_gap = gap
    keys = ("n_gaps_over_0p5ms", "n_gaps_over_1ms", "n_gaps_over_2ms")
    return {"duration_s": 1e-9 * (prev - t0), "max_gap_s": 1e-9 * max_gap,
            **dict(zip(keys, counts, strict=True))}  # fmt: skip
