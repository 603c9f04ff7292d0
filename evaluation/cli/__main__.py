"""``python -m cryo_gym.evaluation.cli``: the ``cryo-gym`` command."""

import sys

from cryo_gym.evaluation.cli.commands import main

sys.exit(main())
