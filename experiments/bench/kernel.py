"""Benchmark of one correction: ``python -m experiments.bench.kernel``.

Prints, for M = 1, 2, 4, 8, 16 neighbours and both smoother modes, the median
(and the minimum) wall time of one ``compute_control`` (fast backend) over
random states × rounds, and the growth exponent of the cost in M (the paper:
~M³). Baselines measured in the same run, because the machine is shared and
noisy (compare ratios, not absolute figures across runs):

* ``--against DIR``: another source tree (e.g. ``git worktree add /tmp/base
  <commit>``) timed on the same states by a child process that imports
  ``agents`` from DIR; the rounds alternate between the two trees, and the
  table gains the baseline's median and the ratio baseline / this tree.
* the reference laws at M = 4 (``--laws``, default on): the default law, the
  shipped ``consensus`` and a user law (``experiments.bench.kernel:user_flocking``, the
  default law's code as a user would plug it in): all compile the same way,
  so their times should agree to noise.
* the filterpy backend at M = 4 (``--no-filterpy`` skips it): same states,
  ratio filterpy / fast.
* the obstacle kernel at M = 4 with K = 4 and 8 sensed obstacles (``--no-obstacles``
  skips it; docs/controller.md §11): the same states with discs 0.5-6 m from robot 0,
  rounds alternating with the obstacle-free views; ratio against them. Then ``smoother =
  "iterated"`` (cold) on the K = 4 views against the unscented obstacle kernel.
* ``--smoother NAME`` (e.g. ``iterated``): that smoother against the default
  at M = 4 and 16 (and any other ``--sizes``), both modes, at ``--lam``
  (default 1, where it iterates most), rounds alternating; ratio NAME / default.
* ``--closed-loop SCENARIO`` (the "iterated" row): the views an iterated episode of
  SCENARIO asks for (``--param``, e.g. ``lam=1``), timed with the default smoother and
  the iterated one cold and warm (``agents.iterated.WarmStart``), alternating view by view.

The states are world states (positions, headings, speeds of M + 1 robots), each seen by
robot 0 through ``analysis.closedloop.local_view`` (the world's sensing, the wire's
Observation, the agent's view), as in a run.

One core: BLAS threads are limited to 1 before numpy loads. This file also
runs as a script (``--serve``, the child of ``--against``, with the other tree's
``agents`` first on its path): it imports only ``agents`` at the top, and the views
reach the child as their fields (one JSON request a line), so both trees time the
very same views.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402

from agents.config import ControllerConfig  # noqa: E402
from agents.controller import compute_control  # noqa: E402
from agents.view import LocalView, Neighbor  # noqa: E402

BENCHED_MODES = ("infinite", "cuf")
LAWS = ("agents.reference:flocking", "agents.reference:consensus", "experiments.bench.kernel:user_flocking")


@numba.njit(cache=True, error_model="numpy")
def user_flocking(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """A user's law: the default law's equations (``agents.reference.flocking``), written out here."""
    qx = v * c
    qy = v * s
    wx = 0.0
    wy = 0.0
    rho2_min = rho_min * rho_min
    for j in range(dx.shape[0]):
        rho2 = dx[j] * dx[j] + dy[j] * dy[j]
        if rho2 < rho2_min:
            rho2 = rho2_min
        g = 2.0 * (rho2 - delta[j] * delta[j]) / (rho2 * rho2)
        wx -= k_v * (qx - v_nb[j] * c_nb[j]) + k_p * g * dx[j]
        wy -= k_v * (qy - v_nb[j] * s_nb[j]) + k_p * g * dy[j]
    return (-s * wx + c * wy) / max(v, v_min), c * wx + s * wy


def scene_views(m: int, count: int, seed: int) -> list[LocalView]:
    """Views of robot 0 over m neighbours in world states drawn as scenario starts are
    (positions in [−10, 10]², pairs ≥ 2 m apart, headings ±π/3, 1-2.5 m/s; δ_0j in [4, 9] m)."""
    from analysis.closedloop import formation_of, local_view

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
        deltas = np.full((m + 1, m + 1), 5.0)       # robot 0 sees only row 0; the rest need only be valid
        np.fill_diagonal(deltas, 0.0)
        deltas[0, 1:] = deltas[1:, 0] = [rng.uniform(4.0, 9.0) for _ in range(m)]
        states = np.column_stack([p, th, v])
        views.append(local_view(states, 0, range(1, m + 1), formation_of(deltas)))
    return views


def with_obstacles(views: list[LocalView], k: int, seed: int) -> list[LocalView]:
    """The views with k discs (radius 0.5-1.5 m) each 0.5-6 m (clearance) from robot 0, nearest first."""
    import dataclasses

    from agents.view import Obstacle

    rng = np.random.default_rng(seed)
    out = []
    for view in views:
        gaps = np.sort(rng.uniform(0.5, 6.0, k))
        discs = []
        for gap in gaps:
            r, a = rng.uniform(0.5, 1.5), rng.uniform(-np.pi, np.pi)
            d = gap + r + ControllerConfig().robot_radius
            discs.append(Obstacle((d * np.cos(a), d * np.sin(a)), r))
        out.append(dataclasses.replace(view, obstacles=tuple(discs)))
    return out


def view_fields(view: LocalView) -> list:
    """A view as JSON-able fields (the request to a ``--serve`` child)."""
    return [view.own_speed,
            [[nb.id, list(nb.rel_pos), nb.rel_heading, nb.speed, nb.delta] for nb in view.neighbors]]


def view_from_fields(fields: list) -> LocalView:
    """The view of ``view_fields`` (in a ``--serve`` child, with the other tree's ``agents``)."""
    own, nbs = fields
    return LocalView(own, tuple(Neighbor(i, tuple(pos), rh, sp, delta) for i, pos, rh, sp, delta in nbs))


def time_round(views: list[LocalView], mode: str, config: ControllerConfig) -> list[float]:
    """ms of one correction for each view (one call each)."""
    samples = []
    for view in views:
        t0 = time.perf_counter()
        compute_control(view, mode, config)
        samples.append((time.perf_counter() - t0) * 1e3)
    return samples


def config_of(law: str | None, backend: str = "fast") -> ControllerConfig:
    return ControllerConfig(backend=backend) if law is None else ControllerConfig(reference=law, backend=backend)


def serve(stdin, stdout) -> int:
    """The child of ``--against``: one JSON request a line, one list of ms a line."""
    for line in stdin:
        req = json.loads(line)
        views = [view_from_fields(f) for f in req["views"]]
        config = config_of(req.get("law"))
        if req.get("warm"):
            compute_control(views[0], req["mode"], config)
        stdout.write(json.dumps(time_round(views, req["mode"], config)) + "\n")
        stdout.flush()
    return 0


class Baseline:
    """A child process timing the same requests with another tree's ``agents``."""

    def __init__(self, tree: Path):
        env = dict(os.environ, PYTHONPATH=str(tree))
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                                     cwd=str(tree))

    def round(self, **req) -> list[float]:
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("the baseline process ended; run it by hand to see why: "
                               f"PYTHONPATH=<tree> python {Path(__file__).resolve()} --serve")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


def measure(m: int, mode: str, states: int, rounds: int, baseline: Baseline | None,
            law: str | None = None) -> tuple[list[float], list[float]]:
    """(samples here, samples of the baseline) in ms, rounds alternating between the two."""
    views = scene_views(m, states, seed=m)
    config = config_of(law)
    compute_control(views[0], mode, config)
    here, there = [], []
    for r in range(rounds):
        here += time_round(views, mode, config)
        if baseline is not None:
            there += baseline.round(views=[view_fields(v) for v in views], mode=mode, warm=(r == 0), law=law)
    return here, there


def compare_smoother(name: str, lam: float, sizes: list[int], states: int, rounds: int,
                     json_out: Path | None = None, modes=BENCHED_MODES) -> int:
    """Median ms of one correction, default smoother and ``name``, same states, rounds alternating;
    the rows also go to ``json_out`` (a JSON list) if given."""
    rows = []
    base = ControllerConfig(lam=lam)
    other = base.replace(smoother=name)
    print(f"smoother {name!r} against the default (unscented), λ = {lam:g}, same states, same run:")
    print(f"{'M':>3} {'mode':>8}  {'default ms':>10} {'min':>8}  {name + ' ms':>12} {'min':>8}  {'ratio':>6}  passes")
    for m in sizes:
        views = scene_views(m, states, seed=m)
        for mode in modes:
            compute_control(views[0], mode, base)
            compute_control(views[0], mode, other)
            here, there, iters = [], [], []
            for _ in range(rounds if m <= 4 else max(1, rounds // 2)):
                here += time_round(views, mode, base)
                for view in views:
                    t0 = time.perf_counter()
                    iters.append(compute_control(view, mode, other).solver_iters)
                    there.append((time.perf_counter() - t0) * 1e3)
            print(f"{m:>3} {mode:>8}  {_fmt(here)}   {_fmt(there)}  {statistics.median(there) / statistics.median(here):5.2f}x"
                  f"  median {statistics.median(iters):g}", flush=True)
            rows.append({"m": m, "mode": mode, "lam": lam, "smoother": name, "states": states,
                         "default_median_ms": statistics.median(here), "default_min_ms": min(here),
                         "median_ms": statistics.median(there), "min_ms": min(there),
                         "ratio_of_medians": statistics.median(there) / statistics.median(here),
                         "median_passes": statistics.median(iters), "samples": len(there), "date": _today()})
            if json_out is not None:           # after every row: a long run keeps what it measured
                json_out.parent.mkdir(parents=True, exist_ok=True)
                json_out.write_text(json.dumps(rows, indent=1))
    return 0


def compare_closed_loop(scenario: str, params: list[str], duration: float, robots: int, rounds: int,
                        json_out: Path | None = None) -> int:
    """Per correction on the views an ``"iterated"`` episode actually asks for: the default, the
    iterated smoother cold (from the prior path) and warm (``iterated.WarmStart``, as the
    ``Decider`` runs it), the three alternating view by view (same run); medians and ratios."""
    from agents import iterated
    from analysis.closedloop import local_view, run_recorded
    from launch import catalog
    plan = catalog.with_params(catalog.plan(scenario, duration=duration), ["smoother=iterated", *params])
    _, rec = run_recorded(plan.scenario, plan.config)
    mode = plan.scenario.controller
    other = plan.config
    base = other.replace(smoother="unscented")
    times = {"default": [], "cold": [], "warm": []}
    passes = {"cold": [], "warm": []}
    counts = {"warm": 0, "prior": 0, "cold": 0}
    first = local_view(rec.states[0], 0, None, rec.deltas[0])
    compute_control(first, mode, base)      # compile outside the timing (a first run compiles here)
    compute_control(first, mode, other)
    for _ in range(rounds):
        for i in range(min(robots, rec.states.shape[1])):
            warm = iterated.WarmStart()
            for k in range(rec.completed_steps):
                view = local_view(rec.states[k], i, None, rec.deltas[k])
                for kind in ("default", "cold", "warm"):
                    t0 = time.perf_counter()
                    if kind == "warm":
                        cmd = compute_control(view, mode, other, None, warm, float(rec.t[k]))
                    else:
                        cmd = compute_control(view, mode, base if kind == "default" else other)
                    times[kind].append((time.perf_counter() - t0) * 1e3)
                    if kind != "default" and cmd.solver_iters >= 0:
                        passes[kind].append(cmd.solver_iters)
            for key in counts:
                counts[key] += warm.counts[key]
    med = {k: statistics.median(v) for k, v in times.items()}
    mean = {k: statistics.fmean(v) for k, v in times.items()}
    row = {"scenario": scenario, "params": params, "mode": mode, "m": int(rec.states.shape[1]) - 1,
           "duration": duration, "tol": other.smoother_tol, "corrections": len(times["default"]),
           **{f"{k}_median_ms": v for k, v in med.items()}, **{f"{k}_mean_ms": v for k, v in mean.items()},
           "ratio_cold": med["cold"] / med["default"], "ratio_warm": med["warm"] / med["default"],
           "ratio_mean_cold": mean["cold"] / mean["default"], "ratio_mean_warm": mean["warm"] / mean["default"],
           "median_passes_cold": statistics.median(passes["cold"]),
           "median_passes_warm": statistics.median(passes["warm"]),
           "mean_passes_warm": statistics.fmean(passes["warm"]), "starts": counts, "date": _today()}
    print(f"{scenario} {' '.join(params)} ({mode}, M = {row['m']}, {row['corrections']} corrections of "
          f"{duration:g} s, tol {other.smoother_tol:g}): default {med['default']:.2f} ms, iterated cold "
          f"{med['cold']:.2f} ms ({row['ratio_cold']:.1f}x, median {row['median_passes_cold']:g} passes), warm "
          f"{med['warm']:.2f} ms ({row['ratio_warm']:.1f}x, median {row['median_passes_warm']:g} passes); "
          f"means {row['ratio_mean_cold']:.1f}x, {row['ratio_mean_warm']:.1f}x; starts {counts}", flush=True)
    if json_out is not None:
        rows = json.loads(json_out.read_text()) if json_out.is_file() else []
        rows = [r for r in rows if (r["scenario"], r["params"]) != (scenario, params)] + [row]
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(rows, indent=1))
    return 0


def _today() -> str:
    """The measurement's UTC date (ISO), kept with the rows it dates."""
    return datetime.datetime.now(datetime.timezone.utc).date().isoformat()


def _fmt(samples: list[float]) -> str:
    return f"{statistics.median(samples):9.3f} {min(samples):8.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench.kernel", description=__doc__.split("\n\n")[0],
                                     epilog="e.g. git worktree add /tmp/base HEAD~3 && "
                                            "python -m experiments.bench.kernel --against /tmp/base")
    parser.add_argument("--sizes", default="1,2,4,8,16", help="neighbour counts M (default 1,2,4,8,16)")
    parser.add_argument("--states", type=int, default=5, help="random states per size (default 5)")
    parser.add_argument("--rounds", type=int, default=5, help="rounds over the states (default 5; M >= 8: half)")
    parser.add_argument("--against", type=Path, metavar="DIR",
                        help="a source tree to time in the same run (its agents/ package)")
    parser.add_argument("--no-laws", action="store_true", help="skip the reference-law comparison at M = 4")
    parser.add_argument("--no-filterpy", action="store_true", help="skip the filterpy baseline at M = 4")
    parser.add_argument("--no-obstacles", action="store_true", help="skip the obstacle kernel at M = 4")
    parser.add_argument("--smoother", metavar="NAME",
                        help="time this smoother (e.g. iterated) against the default at M = 4 and 16 only")
    parser.add_argument("--lam", type=float, default=1.0, help="λ of the --smoother comparison (default 1)")
    parser.add_argument("--modes", default=",".join(BENCHED_MODES), help="--smoother: modes (default infinite,cuf)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="--smoother: also write the rows to FILE")
    parser.add_argument("--closed-loop", metavar="SCENARIO",
                        help="--smoother iterated: time default, iterated cold and warm on the views of an "
                             "iterated episode of SCENARIO (--param, --duration, --robots)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="--closed-loop: a [controller] override, e.g. lam=1; repeatable")
    parser.add_argument("--duration", type=float, default=6.0, help="--closed-loop: episode length, s (default 6)")
    parser.add_argument("--robots", type=int, default=2, help="--closed-loop: robots whose views are timed (default 2)")
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve:
        return serve(sys.stdin, sys.stdout)
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.closed_loop is not None:
        return compare_closed_loop(args.closed_loop, args.param, args.duration, args.robots,
                                   max(1, args.rounds // 5), args.json)
    if args.smoother is not None:
        return compare_smoother(args.smoother, args.lam, [m for m in sizes if m in (4, 16)] or sizes,
                                args.states, args.rounds, args.json, tuple(args.modes.split(",")))
    if args.against is not None and not (args.against / "agents" / "controller.py").is_file():
        parser.error(f"--against: {args.against} has no agents/controller.py; give a source tree's root")
    print("warming up the compiled kernels ...", file=sys.stderr, flush=True)
    compute_control(scene_views(1, 1, 0)[0], "cuf", ControllerConfig())
    baseline = Baseline(args.against.resolve()) if args.against is not None else None
    try:
        head = f"{'M':>3} {'n':>4} {'mode':>8}  {'median ms':>9} {'min ms':>8}"
        if baseline is not None:
            head += f"  {'baseline':>9} {'min ms':>8}  {'ratio':>6}"
        print(head)
        results: dict[str, list[float]] = {m: [] for m in BENCHED_MODES}
        for m in sizes:
            rounds = args.rounds if m <= 4 else max(1, args.rounds // 2)
            for mode in BENCHED_MODES:
                here, there = measure(m, mode, args.states, rounds, baseline)
                results[mode].append(statistics.median(here))
                row = f"{m:>3} {4 * m + 2:>4} {mode:>8}  {_fmt(here)}"
                if there:
                    row += f"  {_fmt(there)}  {statistics.median(there) / statistics.median(here):5.2f}x"
                print(row, flush=True)
        if len(sizes) >= 2:
            logm = np.log(sizes)
            top = [i for i, m in enumerate(sizes) if m >= 4] or list(range(len(sizes)))
            for mode in BENCHED_MODES:
                slope = (np.polyfit(logm[top], np.log(np.array(results[mode])[top]), 1)[0]
                         if len(top) > 1 else float("nan"))
                print(f"growth ({mode}, M >= 4): time ~ M^{slope:.2f}")
    finally:
        if baseline is not None:
            baseline.close()

    if not args.no_laws and 4 in sizes:
        print("reference laws at M = 4 (same states, same run; ratio against the default law):")
        for mode in BENCHED_MODES:
            per_law = {law: [] for law in LAWS}
            for _ in range(args.rounds):          # the laws alternate round by round
                for law in LAWS:
                    per_law[law] += measure(4, mode, args.states, 1, None, law)[0]
            ref = statistics.median(per_law[LAWS[0]])
            for law in LAWS:
                print(f"  {mode:>8} {law:40s} {_fmt(per_law[law])}  {statistics.median(per_law[law]) / ref:5.2f}x")

    if not args.no_obstacles and 4 in sizes:
        print("obstacle kernel at M = 4 (same states, same run; ratio against the views without obstacles):")
        plain = scene_views(4, args.states, seed=4)
        for mode in BENCHED_MODES:
            for k in (4, 8):
                views = with_obstacles(plain, k, seed=k)
                time_round(views[:1], mode, ControllerConfig())          # its first call compiles it
                here, base = [], []
                for _ in range(args.rounds):
                    base += time_round(plain, mode, ControllerConfig())
                    here += time_round(views, mode, ControllerConfig())
                print(f"  {mode:>8} K = {k}: {_fmt(here)}   without {_fmt(base)}  "
                      f"{statistics.median(here) / statistics.median(base):5.2f}x", flush=True)
        iterated = ControllerConfig(smoother="iterated")
        views = with_obstacles(plain, 4, seed=4)
        print("smoother = iterated with obstacles at M = 4, K = 4 (cold; ratio against the unscented obstacle kernel):")
        for mode in BENCHED_MODES:
            time_round(views[:1], mode, iterated)                          # its first call compiles it
            here, base = [], []
            for _ in range(args.rounds):
                base += time_round(views, mode, ControllerConfig())
                here += time_round(views, mode, iterated)
            print(f"  {mode:>8} K = 4: {_fmt(here)}   unscented {_fmt(base)}  "
                  f"{statistics.median(here) / statistics.median(base):5.2f}x", flush=True)

    if not args.no_filterpy and 4 in sizes:
        slow = ControllerConfig(backend="filterpy")
        views = scene_views(4, 2, seed=4)
        print("filterpy baseline at M = 4 (same states, same run):")
        for mode in BENCHED_MODES:
            ms_fast = statistics.median([t for _ in range(3) for t in time_round(views, mode, ControllerConfig())])
            ms_slow = statistics.median(time_round(views, mode, slow))
            print(f"  {mode:>8}: fast {ms_fast:8.2f} ms   filterpy {ms_slow:9.1f} ms   ratio {ms_slow / ms_fast:7.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
