"""``python -m evaluation.cli``: the ``cryo-gym`` command."""

import sys

from evaluation.cli.commands import main

sys.exit(main())
