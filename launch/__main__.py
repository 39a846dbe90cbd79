"""``python -m launch``: the launcher (``launch.cli``; ``python -m launch --help`` for the options).

    python -m launch SCENARIO [options]     run (SCENARIO: a path or a shipped name)
    python -m launch plot|view|export|animate|router ...
"""

import sys

from launch.cli import main

if __name__ == "__main__":
    sys.exit(main())
