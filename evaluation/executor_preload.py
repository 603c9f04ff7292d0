"""Imported once by the local executor's fork server before it forks the workers: the
packages, the compiled plant and an env's starting steady state are loaded here, so every
worker starts warm."""

import gymnasium as gym

import cryo_gym  # noqa: F401
import cryo_gym.controllers  # noqa: F401
import cryo_gym.evaluation.runner  # noqa: F401

gym.make("CryoColdBox-v0").unwrapped.reset(seed=0)  # the plant, its steps and outputs
