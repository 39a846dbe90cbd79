"""``python -m experiments.bench_world``: the old spelling of ``python -m experiments.bench.world_step``."""

import sys

from experiments.bench.world_step import main

if __name__ == "__main__":
    sys.exit(main())
