"""``python -m experiments.reproduce [flags]`` (``formation reproduce``; ``experiments.reproduce.cli``)."""

import sys

from .cli import main

sys.exit(main(sys.argv[1:]))
