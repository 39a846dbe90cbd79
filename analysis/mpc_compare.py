"""MPC against the Kalman smoother (the paper's Fig. 8): compute time and formation error.

1. **Compute time per step**, measured in the same run on the same pentagon
   states (M = 4, agent 0's view): the infinite-horizon smoother
   (``agents.controller.correction``) and the MPC baseline (``agents.mpc``,
   cold start, IPOPT), medians; also the paper-literal Euler prediction
   (one Euler step per 0.5 s, ``MPCConfig(substeps=1)``) on a few of the states:
   how often IPOPT converges with it.
2. **Formation error over time** (Fig. 8b): five robots from the
   ``pentagon-infinite`` scenario's start (seed 1, v = 1 m/s), under the
   reference law alone, the smoother (mode "infinite") and MPC (mode "mpc"),
   with the same world noise (common random numbers). The closed loop is the
   runtime's own, in process (``analysis.closedloop.run_recorded``: the world's
   ``Stepper`` with its plant, noise and actuator clipping, each robot's
   ``agents.controller.Decider``, which keeps that robot's warm-started
   ``MPCController`` as an agent process does); so a 30 s episode of five MPC
   agents costs minutes of wall time but no processes. Step time: the sum over
   the robots of the controllers' own ``compute_ms`` in the record.

``run_mpc_compare(out_dir, quick)`` writes ``mpc_compare.json`` and
``mpc_compare.png``; ``python -m analysis.mpc_compare [--quick] [--out DIR]``.

3. **The iterated smoother as a third controller** (``add_iterated``, ``--add-iterated``):
   into a saved result, the smoother ``"iterated"`` (``docs/iterated.md``) on the same
   timing states (timed alternately with the default, same run) and the same closed loop
   (same scenario, seed and world noise), with its status counts. Added to a saved
   result rather than rerunning it, because the MPC loop costs tens of minutes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from agents import mpc
from agents.config import ControllerConfig
from agents.controller import compute_control, correction
from agents.model import build_problem
from agents.recipe import run_config
from analysis.closedloop import local_view, run_recorded
from analysis.pi_montecarlo import pentagon_states
from protocol.scenario import Scenario, load_scenario
from world.record import Record
from world import dynamics, formation

SCENARIO = Path(__file__).resolve().parents[1] / "launch" / "scenarios" / "pentagon-infinite.toml"


def timing(states_list, config: ControllerConfig, mpc_config: mpc.MPCConfig, repeats: int = 3) -> dict:
    """Per-state wall times (ms) of the smoother and of a cold MPC solve, same states."""
    rows = []
    for tier, states, deltas in states_list:
        problem = build_problem(local_view(states, 0, None, deltas), config)
        t_s = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            u_s = correction(problem, "infinite", config).u
            t_s.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        sol = mpc.solve(problem, config, mpc_config)
        t_m = (time.perf_counter() - t0) * 1e3
        rows.append({"tier": tier, "smoother_ms": float(np.median(t_s)), "mpc_ms": t_m,
                     "mpc_status": sol.status, "mpc_iters": sol.iters,
                     "u_smoother": u_s[:2].tolist(), "u_mpc": sol.u[:2, 0].tolist()})
    return {"states": rows,
            "median_smoother_ms": float(np.median([r["smoother_ms"] for r in rows])),
            "median_mpc_ms": float(np.median([r["mpc_ms"] for r in rows])),
            "mpc_converged": int(sum(r["mpc_status"] == "Solve_Succeeded" for r in rows)),
            "count": len(rows)}


def scenario_of(seed: int = 1, lam: float | None = None) -> Scenario:
    """``pentagon-infinite`` with ``seed`` (and λ in its [controller] table when given)."""
    sc = load_scenario(SCENARIO).with_overrides(seed=seed)
    if lam is not None:
        sc = sc.with_overrides(controller_params={**sc.controller_params, "lam": float(lam)})
    return sc


def start_of_scenario(seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(states (5, 4), robot deltas (5, 5)) of pentagon-infinite's start, slots assigned."""
    sc = scenario_of(seed)
    states = dynamics.initial_states(sc)
    deltas, _ = formation.formation_matrix(sc.formation, states)
    return states, deltas


def closed_loop(scenario: Scenario, mode: str, config: ControllerConfig, duration: float,
                mpc_config: mpc.MPCConfig) -> dict:
    """``closed_loop_recorded`` without the record."""
    return closed_loop_recorded(scenario, mode, config, duration, mpc_config)[0]


def closed_loop_recorded(scenario: Scenario, mode: str, config: ControllerConfig, duration: float,
                         mpc_config: mpc.MPCConfig) -> tuple[dict, Record]:
    """One episode of ``scenario`` with controller ``mode`` on the runtime's loop
    (``analysis.closedloop``): formation error per row and controller wall time per step.
    Mode "mpc": each robot's ``Decider`` keeps its warm-started ``MPCController`` of ``mpc_config``."""
    sc = scenario.with_overrides(controller=mode, duration=duration, stop_when_formed=False)
    m, rec = run_recorded(sc, config, mpc=mpc_config)
    rows = ~np.isnan(rec.commands[:, 0, 0])              # the rows with commands (not the final state)
    step_ms = np.nansum(rec.compute_ms[rows], axis=1).tolist()
    out = {"t": rec.t.tolist(), "formation_error": m["formation_error"], "step_ms": step_ms,
           "median_step_ms_all_robots": float(np.median(step_ms)), "final_states": rec.states[-1].tolist(),
           "controller_failures": m["controller_failures"]}
    if mode == "mpc":
        statuses = [st for k in np.flatnonzero(rows) for st in rec.solver_status[k] if st]
        iters = rec.solver_iters[rows][rec.solver_iters[rows] >= 0]
        out["mpc_solves"] = len(statuses)
        out["mpc_converged"] = int(sum(st == "Solve_Succeeded" for st in statuses))
        out["mpc_status_counts"] = {st: statuses.count(st) for st in sorted(set(statuses))}
        out["mpc_iters_median"] = float(np.median(iters)) if iters.size else None
        out["mpc_iters_max"] = int(iters.max()) if iters.size else None
    return out, rec


def run_mpc_compare(out_dir, quick: bool, seed: int = 0, lam: float | None = None,
                    duration: float | None = None) -> dict:
    """Timing on pentagon states and the Fig. 8b closed loop; writes JSON and PNG.

    lam: λ of both controllers (default the paper's 100; the studies also run λ = 1, where
    the corrections are large). duration: the closed loop's length (default 30 s;
    quick 0.3 s)."""
    scenario = scenario_of(1, lam)
    config = run_config(scenario)     # the paper's defaults (λ = 100) unless lam
    # quick: the MX graph (builds in ~2 s, solves ~2x slower) so that CI does not
    # spend ~15 s on the SX expansion; the full run measures the faster default.
    mpc_config = mpc.MPCConfig(expand=False) if quick else mpc.DEFAULT_MPC
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    states_list = pentagon_states(1 if quick else 4, rng)

    t0 = time.perf_counter()
    view0 = local_view(states_list[0][1], 0, None, states_list[0][2])
    mpc.nlp_for(build_problem(view0, config), config, mpc_config)
    build_s = time.perf_counter() - t0
    compute_control(view0, "infinite", config)  # compile
    result = {"lam": config.lam, "seed": seed, "mpc_config": {"dt": mpc_config.dt, "horizon": mpc_config.horizon,
                             "substeps": mpc_config.substeps, "expand": mpc_config.expand,
                             "decision_variables": 2 * 5 * mpc_config.steps},
              "mpc_build_s": build_s,
              "timing": timing(states_list, config, mpc_config)}
    if not quick:
        literal = mpc.MPCConfig(substeps=1, max_iter=200)
        result["literal_euler"] = timing(states_list[-4:] + states_list[4:6], config, literal, repeats=1)
        result["literal_euler"]["max_iter"] = literal.max_iter

    duration = 0.3 if quick else (duration or 30.0)
    loops = {}
    for mode in ("reference", "infinite", "mpc"):   # reference alone: what both improve on
        loops[mode] = closed_loop(scenario, mode, config, duration, mpc_config)
    result["closed_loop"] = {"scenario": "pentagon-infinite", "seed": 1, "duration": duration,
                             "in_process": True, **loops}
    (out / "mpc_compare.json").write_text(json.dumps(result, indent=1))
    plot(result, out / "mpc_compare.png")
    return result


def add_iterated(out_dir, repeats: int = 3) -> dict:
    """Add the iterated smoother to the saved ``mpc_compare.json`` in ``out_dir`` (its λ, timing
    states and closed loop) and re-plot; returns the result.

    ``result["iterated"]`` per timing state: the iterated and the default smoother's median
    wall time over ``repeats`` alternating calls, the iterated command, status and passes;
    ``result["closed_loop"]["iterated"]``: mode "infinite" with ``smoother = "iterated"``, each
    robot's ``Decider`` warm-starting it, plus its status counts and passes."""
    out = Path(out_dir)
    result = json.loads((out / "mpc_compare.json").read_text())
    lam, seed = result.get("lam", 100.0), result.get("seed", 0)
    scenario = scenario_of(1, lam)
    config = run_config(scenario)
    iter_config = config.replace(smoother="iterated")
    tm = result["timing"]
    states_list = pentagon_states(1 if tm["count"] <= 3 else 4, np.random.default_rng(seed))
    if len(states_list) != tm["count"]:
        raise ValueError(f"{out}: {tm['count']} timing states saved, {len(states_list)} drawn from seed {seed}")
    rows = []
    for (tier, states, deltas), saved in zip(states_list, tm["states"]):
        problem = build_problem(local_view(states, 0, None, deltas), config)
        u_default = correction(problem, "infinite", config).u
        if not np.allclose(u_default[:2], saved["u_smoother"], atol=1e-9):   # the saved run's states?
            raise ValueError(f"{out}: the timing states drawn from seed {seed} are not the saved ones")
        t_d, t_i = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            correction(problem, "infinite", config)
            t_d.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            c = correction(problem, "infinite", iter_config)
            t_i.append((time.perf_counter() - t0) * 1e3)
        rows.append({"tier": tier, "default_ms": float(np.median(t_d)), "iterated_ms": float(np.median(t_i)),
                     "u_iterated": c.u[:2].tolist(), "status": c.status, "passes": c.iters,
                     "u_mpc": saved["u_mpc"], "u_smoother": saved["u_smoother"]})
    result["iterated"] = {"states": rows, "repeats": repeats,
                          "median_default_ms": float(np.median([r["default_ms"] for r in rows])),
                          "median_iterated_ms": float(np.median([r["iterated_ms"] for r in rows])),
                          "converged": int(sum(r["status"] == "converged" for r in rows)), "count": len(rows)}
    cl = result["closed_loop"]
    loop, rec = closed_loop_recorded(scenario, "infinite", iter_config, cl["duration"], mpc.DEFAULT_MPC)
    statuses = [st for row in rec.solver_status for st in row if st]
    iters = rec.solver_iters[rec.solver_iters >= 0]
    loop["status_counts"] = {st: statuses.count(st) for st in sorted(set(statuses))}
    loop["passes_median"] = float(np.median(iters)) if iters.size else None
    loop["passes_max"] = int(iters.max()) if iters.size else None
    cl["iterated"] = loop
    (out / "mpc_compare.json").write_text(json.dumps(result, indent=1))
    plot(result, out / "mpc_compare.png")
    return result


def plot(result: dict, path: Path) -> None:
    """Fig. 8b: total formation error over time, MPC (red) and smoother (blue); and compute times."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loops = result["closed_loop"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [2, 1]})
    for mode, colour, label in (("reference", "0.5", "reference law alone"), ("mpc", "tab:red", "MPC (IPOPT)"),
                                ("infinite", "tab:blue", "Kalman smoother"),
                                ("iterated", "tab:green", "iterated smoother")):
        if mode in loops:
            ax.plot(loops[mode]["t"], loops[mode]["formation_error"], color=colour, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Σ_{i<j} |r_ij − δ_ij| (m)")
    ax.set_title(f"formation error, pentagon, seed {loops['seed']}, λ = {result.get('lam', 100.0):g} "
                 "(in-process closed loop)")
    ax.legend()
    ax.grid(alpha=0.3)
    tm = result["timing"]
    names, values, colours = ["smoother", "MPC"], [tm["median_smoother_ms"], tm["median_mpc_ms"]], \
        ["tab:blue", "tab:red"]
    if "iterated" in result:
        names.append("iterated")
        values.append(result["iterated"]["median_iterated_ms"])
        colours.append("tab:green")
    bx.bar(names, values, color=colours)
    bx.set_yscale("log")
    bx.set_ylabel("compute per agent per step (ms, median)")
    bx.set_title(f"same {tm['count']} states, M = 4")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.mpc_compare",
                                description="MPC baseline (Fig. 8) against the smoother: compute time per "
                                            "step on the same states and the formation error over time.")
    p.add_argument("--quick", action="store_true", help="3 timing states, a 0.3 s closed loop, MX graph (CI)")
    p.add_argument("--out", default="results/mpc_compare", help="output folder (default results/mpc_compare)")
    p.add_argument("--seed", type=int, default=0, help="seed of the timing states (default 0)")
    p.add_argument("--lam", type=float, default=None, help="λ of both controllers (default the paper's 100)")
    p.add_argument("--duration", type=float, default=None, help="closed-loop length, s (default 30)")
    p.add_argument("--add-iterated", action="store_true",
                   help="add the iterated smoother to the saved result in --out (same states and loop)")
    args = p.parse_args(argv)
    if args.add_iterated:
        res = add_iterated(args.out)
        it, loop = res["iterated"], res["closed_loop"]["iterated"]
        print(json.dumps({"median_default_ms": it["median_default_ms"], "median_iterated_ms": it["median_iterated_ms"],
                          "converged": f"{it['converged']}/{it['count']}",
                          "final_error": loop["formation_error"][-1], "status_counts": loop["status_counts"]},
                         indent=1))
        return 0
    res = run_mpc_compare(args.out, args.quick, seed=args.seed, lam=args.lam, duration=args.duration)
    cl = res["closed_loop"]
    print(json.dumps({"mpc_build_s": res["mpc_build_s"],
                      "timing": {k: v for k, v in res["timing"].items() if k != "states"},
                      "literal_euler": {k: v for k, v in res.get("literal_euler", {}).items() if k != "states"},
                      "final_error": {m: cl[m]["formation_error"][-1] for m in ("reference", "infinite", "mpc")},
                      "step_ms": {m: cl[m]["median_step_ms_all_robots"] for m in ("reference", "infinite", "mpc")}},
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
