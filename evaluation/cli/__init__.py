"""The ``cryo-gym`` command line (``main``): the top floor, importing the env, the
controllers and the benchmarks, imported by none of them."""

from cryo_gym.evaluation.cli.commands import main
from cryo_gym.evaluation.cli.options import OptionError

__all__ = ["OptionError", "main"]
