"""``python -m experiments.bench_ros2``: the old spelling of ``python -m experiments.bench.ros2_delay``."""

import sys

from experiments.bench.ros2_delay import main

if __name__ == "__main__":
    sys.exit(main())
