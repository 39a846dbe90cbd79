"""``python -m experiments.reproduce [flags]`` (the same as ``python -m experiments.reproduce``)."""

import sys

from .cli import main

sys.exit(main(sys.argv[1:]))
