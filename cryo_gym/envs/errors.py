"""Errors of the env's call order.

:class:`ResetNeeded` is raised by :meth:`CryoColdBoxEnv.step` before the first
:meth:`reset` and after the episode has ended, and by the batched env for an env whose
episode has ended (``autoreset_mode`` DISABLED). It subclasses gymnasium's own
:class:`gymnasium.error.ResetNeeded` (what ``gym.make``'s order-enforcing wrapper raises
for a step before the first reset), so one ``except`` catches both, and ``RuntimeError``,
which it was before.
"""

from __future__ import annotations

from gymnasium.error import ResetNeeded as _GymResetNeeded


class ResetNeeded(_GymResetNeeded, RuntimeError):  # noqa: N818 (gymnasium's name)
    """A step where a reset is due: before the first reset or after the episode's end."""
