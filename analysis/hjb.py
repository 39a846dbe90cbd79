"""Fig. 3 of the paper: the HJB solution against the Kalman-smoother correction.

Two agents at fixed speed v = v_1 = 1, nominal distance δ = 5, state

    x = (Δx, Δy, θ, θ_1),   Δx = x_0 − x_1, Δy = y_0 − y_1  (own minus neighbour)
    dΔx = (cos θ − cos θ_1) dt,          dΔy = (sin θ − sin θ_1) dt          (6)-(7)
    dθ   = (ω_R + ω) dt + σ_θ dW,        dθ_1 = (ω_R,1 + ω_1) dt + σ_θ,1 dW   (8), (10)

with (ω_R, ω_R,1) the reference law of docs/controller.md §2, each agent with
the other as its only neighbour (``agents.reference.pair_reference_law_cs``;
the reference acceleration is dropped at fixed speed). Discounted cost (17):
½ (k + uᵀRu), k = q_r (r − δ)² + q_θ (θ − θ_1)² (no speed term at fixed
speed), R = λ diag(σ_θ⁻², σ_θ,1⁻²) (24), β of the config.

Two solutions on the same cells:

1. a Markov chain approximation of the HJB equation (``analysis.mca``) on the
   paper's grid: Δx, Δy step 1.05 m, θ, θ_1 step 0.078 rad, 25,600 cells,
   controls (ω, ω_1) on a 15 × 15 grid of step 0.85 centred at 0;
2. the controller's infinite-horizon correction (Algorithm 2) with
   ``ControllerConfig(fixed_speed=True)``, the same problem seen by agent 0.

Grid (decided here; the paper gives the steps and the cell count only):
25,600 = 20 × 20 × 8 × 8. Δx, Δy: 20 points centred on 0, ±0.525 … ±9.975 m
(no cell on the collision r = 0). θ, θ_1: 8 points (k − 4)·0.078 rad, k = 0..7,
i.e. [−0.312, 0.234] rad (≈ −17.9° … 13.4°), so that θ = θ_1 = 0 is a grid
point for the Fig. 3 slice. The eight angle points span 0.624 rad, not 2π:
a periodic angle axis would join θ = 0.234 to θ = −0.312, a heading jump the
dynamics do not make. The angle axes are therefore reflecting by default
(``angle_boundary="reflect"``), like the position axes; ``"periodic"`` is
offered, and is only physical when n·step = 2π (e.g. 8 × π/4).
(θ − θ_1) in k is wrapped to (−π, π].

The smoother's state in agent 0's body frame (docs/controller.md §6): rel_pos =
Rot(−θ)(p_1 − p_0) = Rot(−θ)(−Δx, −Δy), rel_heading = θ_1 − θ (wrapped): agent 0's
view of the world states ``pair_states`` through ``analysis.closedloop.local_view``
(the world's sensing, the wire's Observation and the agent's view, as in a run).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from agents.config import ControllerConfig
from agents.controller import compute_control
from agents.reference import pair_reference_law_cs

from . import mca
from .closedloop import formation_of, local_view


@dataclass(frozen=True)
class Fig3Grid:
    """The grid of the comparison (defaults: the paper's, see the module docstring).

    n_pos, pos_step   points and step of Δx and of Δy, m.
    n_ang, ang_step   points and step of θ and of θ_1, rad.
    n_ctrl, ctrl_step points (odd) and step of ω and of ω_1, rad/s, centred at 0.
    angle_boundary    "reflect" or "periodic" (see the module docstring).
    delta             nominal distance δ, m.
    speed             the common fixed speed v = v_1, m/s.
    """

    n_pos: int = 20
    pos_step: float = 1.05
    n_ang: int = 8
    ang_step: float = 0.078
    n_ctrl: int = 15
    ctrl_step: float = 0.85
    angle_boundary: str = "reflect"
    delta: float = 5.0
    speed: float = 1.0

    def __post_init__(self) -> None:
        if self.n_ctrl % 2 != 1:
            raise ValueError("n_ctrl: must be odd so that the control grid is centred on 0")
        if self.angle_boundary not in ("reflect", "periodic"):
            raise ValueError("angle_boundary: 'reflect' or 'periodic'")
        if self.n_pos < 2 or self.n_ang < 2:
            raise ValueError("n_pos, n_ang: at least 2 points")

    @property
    def positions(self) -> np.ndarray:
        """(n_pos,) Δx = Δy grid, centred on 0."""
        return (np.arange(self.n_pos) - (self.n_pos - 1) / 2.0) * self.pos_step

    @property
    def angles(self) -> np.ndarray:
        """(n_ang,) θ = θ_1 grid; index n_ang // 2 is 0."""
        return (np.arange(self.n_ang) - self.n_ang // 2) * self.ang_step

    @property
    def controls(self) -> np.ndarray:
        """(n_ctrl,) ω = ω_1 grid, centred on 0."""
        half = self.n_ctrl // 2
        return np.arange(-half, half + 1) * self.ctrl_step

    @property
    def cells(self) -> int:
        return self.n_pos ** 2 * self.n_ang ** 2


PAPER_GRID = Fig3Grid()
# Same extent as the paper's grid, coarser (CI): 10 × 10 × 4 × 4 = 1,600 cells, 7 × 7 controls.
QUICK_GRID = Fig3Grid(n_pos=10, pos_step=2.1, n_ang=4, ang_step=0.156, n_ctrl=7, ctrl_step=1.7)


def smoother_config() -> ControllerConfig:
    """The controller's config for Fig. 3: the paper's defaults at fixed speed."""
    return ControllerConfig(fixed_speed=True)


def grid_states(grid: Fig3Grid) -> np.ndarray:
    """(N, 4) every cell (Δx, Δy, θ, θ_1), C order over (Δx, Δy, θ, θ_1)."""
    p, a = grid.positions, grid.angles
    mesh = np.meshgrid(p, p, a, a, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def reference_turn_rates(states: np.ndarray, grid: Fig3Grid, config: ControllerConfig) -> np.ndarray:
    """(N, 2) (ω_R, ω_R,1) of both agents at each state (N, 4), each seeing only the other."""
    out = np.empty((states.shape[0], 2))
    v = grid.speed
    args = (grid.delta, config.k_v, config.k_p, config.v_min, config.rho_min)
    for n, (dx, dy, th, th1) in enumerate(states):
        c, s, c1, s1 = math.cos(th), math.sin(th), math.cos(th1), math.sin(th1)
        out[n, 0] = pair_reference_law_cs(c, s, v, dx, dy, c1, s1, v, *args)[0]
        out[n, 1] = pair_reference_law_cs(c1, s1, v, -dx, -dy, c, s, v, *args)[0]
    return out


def hjb_problem(grid: Fig3Grid, config: ControllerConfig) -> mca.Problem:
    """The discounted HJB (17) of the two-agent, fixed-speed problem on the grid."""
    states = grid_states(grid)
    dx, dy, th, th1 = states.T
    v = grid.speed
    omega_ref = reference_turn_rates(states, grid, config)
    drift = np.stack([v * (np.cos(th) - np.cos(th1)),            # (6)
                      v * (np.sin(th) - np.sin(th1)),            # (7)
                      omega_ref[:, 0], omega_ref[:, 1]], axis=1)  # (8), (10) without u
    rel = np.remainder(th - th1 + math.pi, 2 * math.pi) - math.pi
    cost = config.q_r * (np.hypot(dx, dy) - grid.delta) ** 2 + config.q_theta * rel ** 2   # (14)
    periodic = grid.angle_boundary == "periodic"
    pos_axis = mca.Axis(grid.positions)
    ang_axis = mca.Axis(grid.angles, periodic=periodic)
    r = (config.lam / config.sigma_theta ** 2, config.lam / config.sigma_theta_nb ** 2)   # (24)
    return mca.Problem(axes=(pos_axis, pos_axis, ang_axis, ang_axis), drift=drift,
                       diffusion=np.array([0.0, 0.0, config.sigma_theta ** 2, config.sigma_theta_nb ** 2]),
                       cost=cost, control_axes=(2, 3), controls=(grid.controls, grid.controls),
                       r=r, beta=config.beta)


def pair_states(state: np.ndarray, grid: Fig3Grid) -> np.ndarray:
    """The world states (2, 4) of a cell (Δx, Δy, θ, θ_1): agent 0 at (Δx, Δy), agent 1 at the origin."""
    dx, dy, th, th1 = (float(z) for z in state)
    return np.array([[dx, dy, th, grid.speed], [0.0, 0.0, th1, grid.speed]])


def pair_formation(grid: Fig3Grid):
    """The two agents' Formation message (δ_01 = grid.delta)."""
    return formation_of(np.array([[0.0, grid.delta], [grid.delta, 0.0]]))


def smoother_map(states: np.ndarray, grid: Fig3Grid, config: ControllerConfig,
                 progress: bool = False) -> tuple[np.ndarray, float]:
    """((N, 2) smoother corrections (ω, ω_1), wall s) at each state, infinite horizon.

    The wall time excludes a one-cell warm-up (numba compilation/cache load).
    """
    formation = pair_formation(grid)

    def view(cell: np.ndarray):   # agent 0's view, as a run's observation gives it
        return local_view(pair_states(cell, grid), 0, [1], formation)
    compute_control(view(states[0]), "infinite", config)
    out = np.empty((states.shape[0], 2))
    rows = range(states.shape[0])
    if progress:
        from tqdm import tqdm
        rows = tqdm(rows, desc="smoother map", unit="cell", mininterval=0.5)
    start = time.perf_counter()
    for n in rows:
        cmd = compute_control(view(states[n]), "infinite", config)
        out[n, 0] = cmd.omega_corr
        out[n, 1] = cmd.neighbors[0].omega_corr
    return out, time.perf_counter() - start


def round_to_controls(u: np.ndarray, grid: Fig3Grid) -> np.ndarray:
    """u rounded to the MCA's control grid (nearest step, clipped to its range)."""
    half = grid.n_ctrl // 2
    return np.clip(np.round(u / grid.ctrl_step), -half, half) * grid.ctrl_step


def _corr(a: np.ndarray, b: np.ndarray) -> float | None:
    if a.size < 2 or np.std(a) == 0 or np.std(b) == 0:
        return None                                     # undefined (a constant map)
    return float(np.corrcoef(a, b)[0, 1])


def agreement(mca_u: np.ndarray, smooth_u: np.ndarray, rounded_u: np.ndarray, r: np.ndarray,
              delta: float, mca_grad: np.ndarray) -> dict:
    """Agreement numbers of the MCA control with the smoother's, per component and region.

    mca_u, smooth_u, rounded_u (N, 2); r (N,) distances; mca_grad (N, 2) the
    MCA value function's continuous control −R⁻¹∂V (``mca.gradient_control``). Regions: all cells,
    r ≤ δ, r > δ (the paper: "little correction for r ≤ 5").
    sign_agreement      fraction of cells where sign(MCA) = sign(smoother rounded),
                        zero counting as its own sign.
    sign_agreement_nonzero  among cells where both the MCA control and the
                        rounded smoother are nonzero (|raw| > half a control
                        step), the fraction with the same sign (None if none).
    exact_match         fraction of cells where MCA = smoother rounded.
    corr_raw, corr_rounded  Pearson correlation of MCA with the raw and the
                        rounded smoother (None if either is constant).
    mean_abs_*          mean |u| of each.
    sign_agreement_gradient, corr_gradient_raw  the same between the MCA's
                        continuous control and the raw smoother (no control
                        grid on either side).
    """
    out: dict = {}
    regions = {"all": np.ones_like(r, dtype=bool), "r_le_delta": r <= delta, "r_gt_delta": r > delta}
    for j, name in enumerate(("omega", "omega_1")):
        comp = {}
        for reg, mask in regions.items():
            a, s, q, g = mca_u[mask, j], smooth_u[mask, j], rounded_u[mask, j], mca_grad[mask, j]
            both = (np.abs(a) > 1e-12) & (np.abs(q) > 1e-12)
            comp[reg] = {
                "cells": int(mask.sum()),
                "sign_agreement": float(np.mean(np.sign(a) == np.sign(q))) if a.size else None,
                "sign_agreement_nonzero": float(np.mean(np.sign(a[both]) == np.sign(s[both])))
                if both.any() else None,
                "nonzero_cells_both": int(both.sum()),
                "exact_match": float(np.mean(np.isclose(a, q))) if a.size else None,
                "corr_raw": _corr(a, s),
                "corr_rounded": _corr(a, q),
                "sign_agreement_gradient": float(np.mean(np.sign(g) == np.sign(s))) if a.size else None,
                "corr_gradient_raw": _corr(g, s),
                "mean_abs_mca": float(np.mean(np.abs(a))) if a.size else None,
                "mean_abs_gradient": float(np.mean(np.abs(g))) if a.size else None,
                "mean_abs_smoother": float(np.mean(np.abs(s))) if a.size else None,
                "mean_abs_rounded": float(np.mean(np.abs(q))) if a.size else None,
                "nonzero_mca": float(np.mean(np.abs(a) > 1e-12)) if a.size else None,
                "nonzero_rounded": float(np.mean(np.abs(q) > 1e-12)) if a.size else None,
            }
        out[name] = comp
    return out


def plot_fig3(path: Path, grid: Fig3Grid, mca_slice: np.ndarray, rounded_slice: np.ndarray,
              smooth_slice: np.ndarray) -> None:
    """2 × 3 heatmaps like Fig. 3: rows ω, ω_1; columns MCA, smoother rounded, smoother.

    *_slice (n_pos, n_pos, 2) at θ = θ_1 = 0, indexed [Δx, Δy, component].
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = grid.positions
    h = grid.pos_step / 2
    extent = (p[0] - h, p[-1] + h, p[0] - h, p[-1] + h)
    titles = ("Markov chain approximation", "Kalman smoother, rounded", "Kalman smoother")
    fig, axes = plt.subplots(2, 3, figsize=(13, 8), constrained_layout=True)
    t = np.linspace(0, 2 * np.pi, 200)
    for row, label in enumerate(("ω", "ω₁")):
        maps = (mca_slice[..., row], rounded_slice[..., row], smooth_slice[..., row])
        lim = max(float(np.max(np.abs(m))) for m in maps) or 1.0
        for col, m in enumerate(maps):
            ax = axes[row, col]
            im = ax.imshow(m.T, origin="lower", extent=extent, cmap="RdBu_r", vmin=-lim, vmax=lim,
                           interpolation="nearest")
            ax.plot(grid.delta * np.cos(t), grid.delta * np.sin(t), "k--", lw=0.8)
            ax.set_title(f"{label}: {titles[col]}", fontsize=10)
            ax.set_xlabel("Δx = x − x₁ (m)")
            ax.set_ylabel("Δy = y − y₁ (m)")
        fig.colorbar(im, ax=axes[row, :].tolist(), shrink=0.9, label=f"{label} (rad/s)")
    fig.suptitle(f"Fig. 3: corrections at θ = θ₁ = 0, v = v₁ = {grid.speed:g}, δ = {grid.delta:g} m "
                 f"(dashed: r = δ)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_continuous(path: Path, grid: Fig3Grid, grad_slice: np.ndarray, smooth_slice: np.ndarray) -> None:
    """2 × 2 heatmaps at θ = θ_1 = 0 without any control grid: the MCA value
    function's −R⁻¹∂V (20) against the raw smoother (rows ω, ω_1), one colour
    scale per row. *_slice (n_pos, n_pos, 2) indexed [Δx, Δy, component].
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = grid.positions
    h = grid.pos_step / 2
    extent = (p[0] - h, p[-1] + h, p[0] - h, p[-1] + h)
    titles = ("MCA value function, −R⁻¹∂V", "Kalman smoother")
    fig, axes = plt.subplots(2, 2, figsize=(9.5, 8), constrained_layout=True)
    t = np.linspace(0, 2 * np.pi, 200)
    for row, label in enumerate(("ω", "ω₁")):
        maps = (grad_slice[..., row], smooth_slice[..., row])
        # Scale on r > δ/2 so that the few cells next to the collision do not wash out the map.
        far = np.hypot(*np.meshgrid(p, p, indexing="ij")) > grid.delta / 2
        lim = max(float(np.max(np.abs(m[far]))) for m in maps) or 1.0
        for col, m in enumerate(maps):
            ax = axes[row, col]
            im = ax.imshow(m.T, origin="lower", extent=extent, cmap="RdBu_r", vmin=-lim, vmax=lim,
                           interpolation="nearest")
            ax.plot(grid.delta * np.cos(t), grid.delta * np.sin(t), "k--", lw=0.8)
            ax.set_title(f"{label}: {titles[col]}", fontsize=10)
            ax.set_xlabel("Δx = x − x₁ (m)")
            ax.set_ylabel("Δy = y − y₁ (m)")
        fig.colorbar(im, ax=axes[row, :].tolist(), shrink=0.9, label=f"{label} (rad/s; clipped at r ≤ δ/2)")
    fig.suptitle("Fig. 3 without control discretisation, θ = θ₁ = 0")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_fig3(out_dir: str | os.PathLike, quick: bool = False, grid: Fig3Grid | None = None,
             tol: float = 1e-3, method: str = "policy", lam: float | None = None,
             progress: bool = True) -> dict:
    """Solve the MCA, evaluate the smoother on the same cells, plot and compare.

    quick   the coarser ``QUICK_GRID`` (CI); otherwise ``PAPER_GRID`` (unless
            ``grid`` is given).
    tol, method  the MCA value-error bound and solver (``analysis.mca.solve``).
    lam     None: the paper's λ = 100 (the default config). A number overrides
            λ in both the HJB (R = λ/σ²) and the smoother — a sensitivity
            run, labelled as such in the JSON, not the paper's setting.
    Writes ``fig3.png`` (the paper's 2 × 3 layout), ``fig3_continuous.png``
    (no control grid), ``fig3.json`` and ``fig3_maps.npz`` into out_dir and
    returns the JSON's dict (numbers, compute times, agreement).
    """
    grid = grid or (QUICK_GRID if quick else PAPER_GRID)
    config = smoother_config() if lam is None else smoother_config().replace(lam=float(lam))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    states = grid_states(grid)
    problem = hjb_problem(grid, config)
    sol = mca.solve(problem, tol=tol, method=method, progress=progress)
    grad = mca.gradient_control(problem, sol.value)
    smooth, smooth_wall = smoother_map(states, grid, config, progress=progress)
    rounded = round_to_controls(smooth, grid)
    r = np.hypot(states[:, 0], states[:, 1])
    shape = (grid.n_pos, grid.n_pos, grid.n_ang, grid.n_ang, 2)
    z = grid.n_ang // 2                                    # index of θ = 0
    mca_g, sm_g, rd_g = (a.reshape(shape) for a in (sol.policy, smooth, rounded))
    slice_mask = np.zeros(shape[:4], dtype=bool)
    slice_mask[:, :, z, z] = True
    slice_mask = slice_mask.ravel()
    png = out / "fig3.png"
    plot_fig3(png, grid, mca_g[:, :, z, z], rd_g[:, :, z, z], sm_g[:, :, z, z])
    plot_continuous(out / "fig3_continuous.png", grid, grad.reshape(shape)[:, :, z, z], sm_g[:, :, z, z])
    result = {
        "grid": asdict(grid) | {"cells": grid.cells, "controls": grid.n_ctrl ** 2,
                                "positions": [float(grid.positions[0]), float(grid.positions[-1])],
                                "angles": [float(grid.angles[0]), float(grid.angles[-1])]},
        "setting": "paper (λ = 100)" if lam is None else f"sensitivity: λ = {config.lam:g} (paper: 100)",
        "config": {"lam": config.lam, "sigma_theta": config.sigma_theta,
                   "sigma_theta_nb": config.sigma_theta_nb, "q_r": config.q_r,
                   "q_theta": config.q_theta, "beta": config.beta, "dt": config.dt,
                   "horizon_T": config.horizon_T},
        "mca": {"wall_s": sol.wall_s, "method": method, "iterations": sol.iterations, "residual": sol.residual,
                "error_bound": sol.error_bound, "tol": tol, "converged": sol.converged,
                "dt_min": float(sol.dt.min()), "dt_max": float(sol.dt.max())},
        "smoother": {"wall_s": smooth_wall, "ms_per_cell": 1e3 * smooth_wall / states.shape[0]},
        "agreement_all_cells": agreement(sol.policy, smooth, rounded, r, grid.delta, grad),
        "agreement_slice": agreement(sol.policy[slice_mask], smooth[slice_mask], rounded[slice_mask],
                                     r[slice_mask], grid.delta, grad[slice_mask]),
        "figure": str(png),
        "figure_continuous": str(out / "fig3_continuous.png"),
    }
    (out / "fig3.json").write_text(json.dumps(result, indent=2) + "\n")
    np.savez_compressed(out / "fig3_maps.npz", states=states, mca=sol.policy, smoother=smooth,
                        rounded=rounded, value=sol.value, mca_gradient=grad)
    return result


def _summary(res: dict) -> str:
    lines = [f"setting: {res['setting']}",
             f"MCA: {res['mca']['wall_s']:.1f} s, {res['mca']['iterations']} {res['mca']['method']}-iteration steps, "
             f"value error bound {res['mca']['error_bound']:.2e} (converged: {res['mca']['converged']})",
             f"smoother: {res['smoother']['wall_s']:.1f} s ({res['smoother']['ms_per_cell']:.2f} ms/cell)"]
    for scope in ("agreement_all_cells", "agreement_slice"):
        for comp, regions in res[scope].items():
            for reg, a in regions.items():
                def f(x):
                    return "n/a" if x is None else f"{x:.2f}"
                lines.append(f"{scope:20s} {comp:7s} {reg:10s} cells {a['cells']:6d}  sign {f(a['sign_agreement'])}"
                             f"  sign(nonzero, n={a['nonzero_cells_both']}) {f(a['sign_agreement_nonzero'])}"
                             f"  exact {f(a['exact_match'])}  corr {f(a['corr_raw'])}/{f(a['corr_rounded'])}"
                             f"  mean|u| mca {f(a['mean_abs_mca'])} sm {f(a['mean_abs_smoother'])}"
                             f"  | grad: sign {f(a['sign_agreement_gradient'])} corr {f(a['corr_gradient_raw'])}"
                             f" mean|u| {f(a['mean_abs_gradient'])}")
    lines.append(f"figure: {res['figure']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m analysis.hjb",
        description="Fig. 3: Markov chain approximation of the discounted HJB (17) for two agents at "
                    "fixed speed against the Kalman-smoother correction on the same 25,600 cells.")
    parser.add_argument("--quick", action="store_true", help="coarse grid (1,600 cells, 7x7 controls) for CI")
    parser.add_argument("--out", default="results/fig3", help="output folder (default: results/fig3)")
    parser.add_argument("--angle-boundary", choices=("reflect", "periodic"), default="reflect",
                        help="boundary of the θ, θ_1 axes (default reflect; see the module docstring)")
    parser.add_argument("--tol", type=float, default=1e-3, help="MCA value-error bound (default 1e-3)")
    parser.add_argument("--method", choices=("policy", "value"), default="policy",
                        help="MCA solver: policy iteration (default) or plain value iteration (slow here)")
    parser.add_argument("--lam", type=float, default=None,
                        help="override λ in both methods (a labelled sensitivity run; paper: 100)")
    args = parser.parse_args(argv)
    base = QUICK_GRID if args.quick else PAPER_GRID
    grid = Fig3Grid(**(asdict(base) | {"angle_boundary": args.angle_boundary}))
    start = time.perf_counter()
    res = run_fig3(args.out, quick=args.quick, grid=grid, tol=args.tol, method=args.method, lam=args.lam)
    print(_summary(res))
    print(f"wall time: {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
