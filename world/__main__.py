"""``python -m world``: the world server (``world.process``; ``--help`` for the options)."""

import sys

from world.process import main

if __name__ == "__main__":
    sys.exit(main())
