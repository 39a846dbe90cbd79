"""Benchmark of one correction: ``python -m agents.bench``.

Prints, for M = 1, 2, 4, 8, 16 neighbours and both smoother modes, the median
wall time of one ``compute_control`` (fast backend), the growth exponent of the
cost in M (the paper: ~M³), and for M = 4 the ratio against the filterpy
backend on the same states, measured in the same run (the machine is shared and
noisy: compare ratios, not absolute figures across runs). One core: BLAS
threads are limited to 1 before numpy loads.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from .config import ControllerConfig  # noqa: E402
from .controller import compute_control  # noqa: E402
from .view import LocalView, Neighbor  # noqa: E402

BENCHED_MODES = ("infinite", "cuf")


def scene_views(m: int, count: int, seed: int) -> list[LocalView]:
    """Views of one robot over m neighbours drawn as scenario starts are
    (positions in [−10, 10]², pairs ≥ 2 m apart, headings ±π/3, 1-2.5 m/s)."""
    rng = np.random.default_rng(seed)
    box = max(10.0, 2.0 * np.sqrt(m + 1))
    views = []
    while len(views) < count:
        p = rng.uniform(-box, box, size=(m + 1, 2))
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        if d[np.triu_indices(m + 1, 1)].min() < 2.0:
            continue
        th = rng.uniform(-np.pi / 3, np.pi / 3, m + 1)
        v = rng.uniform(1.0, 2.5, m + 1)
        c, s = np.cos(th[0]), np.sin(th[0])
        nbs = []
        for j in range(1, m + 1):
            dx, dy = p[j] - p[0]
            nbs.append(Neighbor(j, (c * dx + s * dy, -s * dx + c * dy), th[j] - th[0], v[j],
                                float(rng.uniform(4.0, 9.0))))
        views.append(LocalView(float(v[0]), tuple(nbs)))
    return views


def time_corrections(views: list[LocalView], mode: str, config: ControllerConfig, repeats: int) -> float:
    """Median ms of one correction over views × repeats (after one warm call)."""
    compute_control(views[0], mode, config)
    samples = []
    for _ in range(repeats):
        for view in views:
            t0 = time.perf_counter()
            compute_control(view, mode, config)
            samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agents.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="1,2,4,8,16", help="neighbour counts M (default 1,2,4,8,16)")
    parser.add_argument("--states", type=int, default=5, help="random states per size (default 5)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats per state (default 5)")
    parser.add_argument("--no-filterpy", action="store_true", help="skip the filterpy baseline at M = 4")
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    fast = ControllerConfig()
    print("warming up the compiled kernels ...", file=sys.stderr, flush=True)
    compute_control(scene_views(1, 1, 0)[0], "cuf", fast)

    print(f"{'M':>3} {'n':>4} " + " ".join(f"{m + ' ms':>12}" for m in BENCHED_MODES))
    results: dict[str, list[float]] = {m: [] for m in BENCHED_MODES}
    for m in sizes:
        views = scene_views(m, args.states, seed=m)
        reps = args.repeats if m <= 8 else max(1, args.repeats // 2)
        row = [time_corrections(views, mode, fast, reps) for mode in BENCHED_MODES]
        for mode, ms in zip(BENCHED_MODES, row):
            results[mode].append(ms)
        print(f"{m:>3} {4 * m + 2:>4} " + " ".join(f"{ms:>12.2f}" for ms in row), flush=True)

    if len(sizes) >= 2:
        logm = np.log(sizes)
        for mode in BENCHED_MODES:
            top = [i for i, m in enumerate(sizes) if m >= 4] or list(range(len(sizes)))
            slope = np.polyfit(logm[top], np.log(np.array(results[mode])[top]), 1)[0] if len(top) > 1 else float("nan")
            print(f"growth ({mode}, M >= 4): time ~ M^{slope:.2f}")

    if not args.no_filterpy and 4 in sizes:
        slow = fast.replace(backend="filterpy")
        views = scene_views(4, 2, seed=4)
        print("filterpy baseline at M = 4 (same states, same run):")
        for mode in BENCHED_MODES:
            ms_fast = time_corrections(views, mode, fast, 3)
            ms_slow = time_corrections(views, mode, slow, 1)
            print(f"  {mode:>8}: fast {ms_fast:8.2f} ms   filterpy {ms_slow:9.1f} ms   ratio {ms_slow / ms_fast:7.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
