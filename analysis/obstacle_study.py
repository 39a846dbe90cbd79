"""Does the team get through clutter? Reference law, CUF and infinite horizon among obstacles.

The base is the shipped ``pentagon-obstacles`` scenario (five robots, CUF at
λ = 100, a spread pentagon start heading +x at 2 m/s, the paper's law with
cruise control, no stop at F): its own field, and fields of three densities
drawn per seed on the team's path (``obstacle_field``: ``DENSITIES`` discs of
radius 0.6-1.5 m, at least ``GAP`` m apart, in the corridor x ∈ [6, 46] m,
|y| ≤ 8 m in front of the start, none within 1 m of a robot's start). Seeds 1..N, the same start, world
noise and field for every controller (common random numbers).

Controllers: the reference law alone (no correction: it does not see
obstacles), CUF at the scenario's λ and the infinite horizon at the same λ,
both with the scenario's obstacle cost (docs/controller.md, "Obstacles").

Each episode is ``analysis.sweep.episode``, the runtime's own loop in process
(``analysis.closedloop``), so it is the trajectory ``python -m launch`` gives for
that scenario and seed. Per episode: obstacle contacts (robot-steps with a
robot's disc overlapping an obstacle) and the smallest clearance (the world's
metrics), time to F, final formation error, collisions between robots.
Results go to a JSON Lines file as episodes finish (resumable); then
``study.json``, ``study.md`` (the table) and ``study.png``.

``python -m analysis.obstacle_study [--seeds N] [--out DIR] [--quick]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from agents.recipe import run_config
from analysis.resume import appended
from analysis.sweep import SCENARIOS, episode
from protocol.scenario import ObstacleSpec, Scenario, load_scenario

OUT = Path(__file__).resolve().parents[1] / "results" / "analysis" / "obstacles"
FIGURE = OUT.parents[1] / "figures" / "obstacle_study.png"   # the committed copy (results/figures)
BASE = "pentagon-obstacles"
DENSITIES = {"sparse": 4, "medium": 7, "dense": 10}    # discs in the corridor
CORRIDOR = (6.0, 46.0, -8.0, 8.0)                       # x0, x1, y0, y1 (m), in front of the start
RADII = (0.6, 1.5)
GAP = 3.0                                               # m between discs' surfaces
START_CLEAR = 1.0                                       # m between a disc and a robot's start
CONTROLLERS = ("reference", "cuf", "infinite")
FIELD_SEED = 17                                         # the field stream: (FIELD_SEED, density, seed)


def obstacle_field(count: int, rng: np.random.Generator, starts: np.ndarray,
                   corridor=CORRIDOR, radii=RADII, gap: float = GAP,
                   start_clear: float = START_CLEAR) -> tuple[ObstacleSpec, ...]:
    """``count`` discs drawn uniformly in ``corridor`` (rejection: at least ``gap`` between
    surfaces, ``start_clear`` from every start position), nearest-to-start first.
    Raises ValueError when 10,000 draws do not place them (the corridor is too full)."""
    x0, x1, y0, y1 = corridor
    placed: list[tuple[float, float, float]] = []
    for _ in range(10_000):
        if len(placed) == count:
            break
        r = rng.uniform(*radii)
        c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        if np.min(np.linalg.norm(starts[:, :2] - c, axis=1)) - r < start_clear:
            continue
        if any(np.hypot(c[0] - x, c[1] - y) - r - q < gap for x, y, q in placed):
            continue
        placed.append((float(c[0]), float(c[1]), float(r)))
    if len(placed) < count:
        raise ValueError(f"obstacle_field: placed only {len(placed)} of {count} discs in {corridor}")
    placed.sort(key=lambda o: o[0])
    return tuple(ObstacleSpec(round(x, 3), round(y, 3), round(r, 3)) for x, y, r in placed)


@dataclasses.dataclass(frozen=True)
class Case:
    density: str      # "shipped" or a key of DENSITIES
    mode: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.density}/{self.mode}/s{self.seed}"


def scenario_for(base: Scenario, case: Case, duration: float) -> Scenario:
    """The base scenario with the case's seed, controller and field."""
    sc = base.with_overrides(seed=case.seed, duration=duration, controller=case.mode)
    if case.density == "shipped":
        return sc
    starts = np.asarray(base.robots.initial, dtype=float)
    rng = np.random.default_rng([FIELD_SEED, list(DENSITIES).index(case.density), case.seed])
    return sc.with_overrides(obstacles=obstacle_field(DENSITIES[case.density], rng, starts))


def cases(seeds: int, densities=("shipped", *DENSITIES)) -> list[Case]:
    return [Case(d, mode, s) for s in range(1, seeds + 1) for d in densities for mode in CONTROLLERS]


def summarise(rows: list[dict]) -> list[dict]:
    """Per (density, controller): seeds, seeds with a contact, contacts, min clearance, F reached,
    time to F and final error (medians)."""
    out = []
    for d in dict.fromkeys(r["density"] for r in rows):
        for mode in CONTROLLERS:
            rs = [r for r in rows if r["density"] == d and r["mode"] == mode]
            if not rs:
                continue
            ttf = [r["time_to_formation"] for r in rs if r["time_to_formation"] is not None]
            out.append({
                "density": d, "mode": mode, "seeds": len(rs),
                "seeds_with_contact": sum(r["obstacle_collisions"] > 0 for r in rs),
                "contacts": int(sum(r["obstacle_collisions"] for r in rs)),
                "min_clearance": float(min(r["min_obstacle_clearance"] for r in rs)),
                "min_clearance_median": float(np.median([r["min_obstacle_clearance"] for r in rs])),
                "reached_f": len(ttf),
                "time_to_formation_median": float(np.median(ttf)) if ttf else None,
                "formation_error_final_median": float(np.median([r["formation_error_final"] for r in rs])),
                "robot_collisions": int(sum(r["collisions"] for r in rs)),
                "compute_ms_median": float(np.median([r["compute_ms_median"] for r in rs])),
            })
    return out


def markdown_table(summary: list[dict]) -> str:
    lines = ["| field | controller | seeds with a contact | contacts (robot-steps) | min clearance (median) m "
             "| reached F | time to F (median) s | final error (median) m |",
             "|---|---|---|---|---|---|---|---|"]
    for c in summary:
        n = DENSITIES.get(c["density"])
        field = c["density"] + ("" if n is None else f" ({n} discs)")
        ttf = "–" if c["time_to_formation_median"] is None else f"{c['time_to_formation_median']:.1f}"
        lines.append(f"| {field} | {c['mode']} | {c['seeds_with_contact']}/{c['seeds']} | {c['contacts']} "
                     f"| {c['min_clearance']:.2f} ({c['min_clearance_median']:.2f}) | {c['reached_f']}/{c['seeds']} "
                     f"| {ttf} | {c['formation_error_final_median']:.2f} |")
    return "\n".join(lines)


def plot(summary: list[dict], path: Path) -> None:
    """Per field: share of seeds with a contact, share reaching F, median final error, by controller."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fields = list(dict.fromkeys(c["density"] for c in summary))
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    width = 0.8 / len(CONTROLLERS)
    look = {(c["density"], c["mode"]): c for c in summary}
    for k, mode in enumerate(CONTROLLERS):
        xs = np.arange(len(fields)) + (k - 1) * width
        cs = [look.get((f, mode)) for f in fields]
        axes[0].bar(xs, [c["seeds_with_contact"] / c["seeds"] if c else np.nan for c in cs], width, label=mode)
        axes[1].bar(xs, [c["reached_f"] / c["seeds"] if c else np.nan for c in cs], width, label=mode)
        axes[2].bar(xs, [c["formation_error_final_median"] if c else np.nan for c in cs], width, label=mode)
    for ax, title in zip(axes, ("seeds with an obstacle contact", "seeds reaching F", "final formation error (m)")):
        ax.set_xticks(range(len(fields)), fields)
        ax.set_title(title)
    axes[0].set_ylim(0, 1.05)
    axes[1].set_ylim(0, 1.05)
    axes[0].legend()
    fig.suptitle("pentagon-obstacles: the reference law, CUF and the infinite horizon among obstacles")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(out_dir: Path, seeds: int, duration: float | None = None, progress: bool = False,
        densities=("shipped", *DENSITIES), part: tuple[int, int] = (0, 1)) -> dict:
    """Run (or resume) the study. part (i, n): only every n-th remaining episode from the
    i-th, into ``episodes.part<i>.jsonl`` (n processes side by side; the summary reads all)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    base = load_scenario(SCENARIOS / f"{BASE}.toml")
    duration = base.duration if duration is None else duration
    log = out_dir / "episodes.jsonl"
    done = {}
    for f in [log] + sorted(out_dir.glob("episodes.part*.jsonl")):
        if f.exists():
            for line in f.read_text(encoding="utf-8").splitlines():
                r = json.loads(line)
                if r.get("duration") == duration:
                    done[r["key"]] = r
    todo = [c for c in cases(seeds, densities) if c.key not in done]
    if part != (0, 1):
        todo = todo[part[0]::part[1]]
        log = out_dir / f"episodes.part{part[0]}.jsonl"
    def run(c):
        sc = scenario_for(base, c, duration)
        m = episode(sc, c.mode, run_config(sc), stop_when_formed=False)
        return dataclasses.asdict(c) | {"key": c.key, "duration": duration, "obstacles": len(sc.obstacles)} | m

    for c, row in appended(log, todo, run, progress=progress, desc="obstacle study", initial=len(done)):
        done[c.key] = row
    rows = [r for r in done.values() if r["seed"] <= seeds and r["density"] in densities]
    summary = summarise(rows)
    result = {"config": {"base": BASE, "seeds": seeds, "duration": duration, "densities": DENSITIES,
                         "corridor": CORRIDOR, "radii": RADII, "gap": GAP, "controllers": CONTROLLERS,
                         "lam": base.controller_params.get("lam")},
              "summary": summary}
    (out_dir / "study.json").write_text(json.dumps(result, indent=1), encoding="utf-8")
    (out_dir / "study.md").write_text(markdown_table(summary) + "\n", encoding="utf-8")
    plot(summary, out_dir / "study.png")
    if out_dir.resolve() == OUT.resolve():
        plot(summary, FIGURE)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.obstacle_study", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds per field and controller (default 20)")
    ap.add_argument("--duration", type=float, default=None, help="episode length, s (default: the scenario's)")
    ap.add_argument("--quick", action="store_true", help="2 seeds, 8 s, the shipped field only (a smoke run)")
    ap.add_argument("--out", type=Path, default=OUT, help=f"output directory (default {OUT})")
    ap.add_argument("--part", default="0/1", metavar="I/N",
                    help="run every N-th remaining episode from the I-th (N processes side by side)")
    args = ap.parse_args(argv)
    part = tuple(int(v) for v in args.part.split("/"))
    if args.quick:
        result = run(args.out, 2, 8.0, progress=True, densities=("shipped",))
    else:
        result = run(args.out, args.seeds, args.duration, progress=sys.stderr.isatty(), part=part)
    print(markdown_table(result["summary"]))
    print(f"wrote {args.out}/study.json, study.md and study.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
