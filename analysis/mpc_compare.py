"""MPC against the Kalman smoother (the paper's Fig. 8): compute time and formation error.

1. **Compute time per step**, measured in the same run on the same pentagon
   states (M = 4, agent 0's view): the infinite-horizon smoother
   (``agents.controller.correction``) and the MPC baseline (``agents.mpc``,
   cold start, IPOPT), medians; also the paper-literal Euler prediction
   (one Euler step per 0.5 s, ``MPCConfig(substeps=1)``) on a few of the states:
   how often IPOPT converges with it.
2. **Formation error over time** (Fig. 8b): five robots from the
   ``pentagon-infinite`` scenario's start (seed 1, v = 1 m/s), under the
   reference law alone, the smoother (mode "infinite") and MPC (each robot its own
   ``MPCController``, warm-started), with the same world noise (common random
   numbers). This closed loop runs **in process** (``world.dynamics.step`` and
   ``world.sensing.observe``, as ``tests/simulate.py``), not through the
   runtime: here each robot's MPC keeps its warm start (``MPCController``),
   which the stateless ``compute_control(view, "mpc", config)`` of an agent
   process does not (it solves cold from zero corrections), and a 30 s episode
   of five MPC agents costs minutes of wall time either way. The physics and
   the controller are the same code the runtime runs; the runtime's own
   ``--controller mpc`` path is the launcher's to run and test.

``run_mpc_compare(out_dir, quick)`` writes ``mpc_compare.json`` and
``mpc_compare.png``; ``python -m analysis.mpc_compare [--quick] [--out DIR]``.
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
from analysis.pi_montecarlo import pentagon_states, view_of
from world import dynamics, formation, metrics

SCENARIO = Path(__file__).resolve().parents[1] / "launch" / "scenarios" / "pentagon-infinite.toml"


def timing(states_list, config: ControllerConfig, mpc_config: mpc.MPCConfig, repeats: int = 3) -> dict:
    """Per-state wall times (ms) of the smoother and of a cold MPC solve, same states."""
    rows = []
    for tier, states, deltas in states_list:
        problem = build_problem(view_of(states, 0, deltas), config)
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


def start_of_scenario(seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(states (5, 4), robot deltas (5, 5)) of pentagon-infinite's start, slots assigned."""
    from protocol.scenario import load_scenario
    sc = load_scenario(SCENARIO).with_overrides(seed=seed)
    states = dynamics.initial_states(sc)
    deltas, _ = formation.formation_matrix(sc.formation, states)
    return states, deltas


def closed_loop(start: np.ndarray, deltas: np.ndarray, mode: str, config: ControllerConfig,
                duration: float, seed: int, mpc_config: mpc.MPCConfig, substeps: int = 10) -> dict:
    """One in-process episode: formation error per step and controller wall time per step.

    mode "infinite" calls ``compute_control``; "mpc" keeps one warm-started
    ``MPCController`` per robot (the reference part of its command is the same
    ``compute_control(..., "reference")``).
    """
    rng = dynamics.noise_rng(seed)
    states = np.array(start, dtype=float)
    n = states.shape[0]
    ctls = [mpc.MPCController(config, mpc_config) for _ in range(n)] if mode == "mpc" else None
    t, err, step_ms, statuses, iters = [], [], [], [], []
    for k in range(round(duration / config.dt)):
        t.append(k * config.dt)
        err.append(float(metrics.formation_error(states[None], deltas[None])[0]))
        omega, accel = np.empty(n), np.empty(n)
        t0 = time.perf_counter()
        for i in range(n):
            view = view_of(states, i, deltas)
            if ctls is None:
                cmd = compute_control(view, mode, config)
                omega[i], accel[i] = cmd.omega, cmd.accel
            else:
                ref = compute_control(view, "reference", config)
                u = ctls[i].correction(build_problem(view, config))
                statuses.append(ctls[i].last.status)
                iters.append(ctls[i].last.iters)
                omega[i], accel[i] = ref.omega_ref + u[0], ref.accel_ref + u[1]
        step_ms.append((time.perf_counter() - t0) * 1e3)
        states = dynamics.step(states, omega, accel, config.dt, substeps, config.sigma_theta,
                               config.sigma_v, rng)
    t.append(round(duration / config.dt) * config.dt)
    err.append(float(metrics.formation_error(states[None], deltas[None])[0]))
    out = {"t": t, "formation_error": err, "step_ms": step_ms,
           "median_step_ms_all_robots": float(np.median(step_ms)), "final_states": states.tolist()}
    if statuses:
        out["mpc_solves"] = len(statuses)
        out["mpc_converged"] = int(sum(s == "Solve_Succeeded" for s in statuses))
        out["mpc_status_counts"] = {s: statuses.count(s) for s in sorted(set(statuses))}
        out["mpc_iters_median"] = float(np.median(iters))
        out["mpc_iters_max"] = int(max(iters))
    return out


def run_mpc_compare(out_dir, quick: bool, seed: int = 0, lam: float | None = None,
                    duration: float | None = None) -> dict:
    """Timing on pentagon states and the Fig. 8b closed loop; writes JSON and PNG.

    lam: λ of both controllers (default the paper's 100; issue 12 runs λ = 1, where
    the corrections are large). duration: the closed loop's length (default 30 s;
    quick 0.3 s)."""
    config = ControllerConfig() if lam is None else ControllerConfig(lam=float(lam))
    # quick: the MX graph (builds in ~2 s, solves ~2x slower) so that CI does not
    # spend ~15 s on the SX expansion; the full run measures the faster default.
    mpc_config = mpc.MPCConfig(expand=False) if quick else mpc.DEFAULT_MPC
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    states_list = pentagon_states(1 if quick else 4, rng)

    t0 = time.perf_counter()
    mpc.nlp_for(build_problem(view_of(states_list[0][1], 0, states_list[0][2]), config), config, mpc_config)
    build_s = time.perf_counter() - t0
    compute_control(view_of(states_list[0][1], 0, states_list[0][2]), "infinite", config)  # compile
    result = {"lam": config.lam, "mpc_config": {"dt": mpc_config.dt, "horizon": mpc_config.horizon,
                             "substeps": mpc_config.substeps, "expand": mpc_config.expand,
                             "decision_variables": 2 * 5 * mpc_config.steps},
              "mpc_build_s": build_s,
              "timing": timing(states_list, config, mpc_config)}
    if not quick:
        literal = mpc.MPCConfig(substeps=1, max_iter=200)
        result["literal_euler"] = timing(states_list[-4:] + states_list[4:6], config, literal, repeats=1)
        result["literal_euler"]["max_iter"] = literal.max_iter

    start, deltas = start_of_scenario(1)
    duration = 0.3 if quick else (duration or 30.0)
    loops = {}
    for mode in ("reference", "infinite", "mpc"):   # reference alone: what both improve on
        loops[mode] = closed_loop(start, deltas, mode, config, duration, seed=1, mpc_config=mpc_config)
    result["closed_loop"] = {"scenario": "pentagon-infinite", "seed": 1, "duration": duration,
                             "in_process": True, **loops}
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
                                ("infinite", "tab:blue", "Kalman smoother")):
        ax.plot(loops[mode]["t"], loops[mode]["formation_error"], color=colour, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Σ_{i<j} |r_ij − δ_ij| (m)")
    ax.set_title(f"formation error, pentagon, seed {loops['seed']}, λ = {result.get('lam', 100.0):g} "
                 "(in-process closed loop)")
    ax.legend()
    ax.grid(alpha=0.3)
    tm = result["timing"]
    bx.bar(["smoother", "MPC"], [tm["median_smoother_ms"], tm["median_mpc_ms"]],
           color=["tab:blue", "tab:red"])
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
    args = p.parse_args(argv)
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
