"""``python -m agents --id I``: one robot's agent process (``agents.process``; ``--help`` for the options)."""

import sys

from agents.process import main

if __name__ == "__main__":
    sys.exit(main())
