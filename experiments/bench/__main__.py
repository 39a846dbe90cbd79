"""``python -m experiments.bench [flags]`` (see ``experiments.bench``)."""

import sys

from .cli import main

sys.exit(main())
