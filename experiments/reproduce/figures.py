"""The figures reproduce draws itself from the runs' records (the per-run figures are
``viewing.plots``'): error bands over seeds, the λ sweep, the MPC-through-the-runtime panel."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _series(rows: list[dict], key: str = "formation_error") -> tuple[np.ndarray, np.ndarray]:
    """(t, (seeds, K)) formation error per seed; a run that stopped in F holds its last value."""
    runs = []
    for r in rows:
        m = json.loads((Path(r["run_dir"]) / "metrics.json").read_text(encoding="utf-8"))
        runs.append(np.asarray(m.get(key) or [np.nan], dtype=float))
    k = max(len(e) for e in runs)
    arr = np.array([np.concatenate([e, np.full(k - len(e), e[-1])]) for e in runs])
    return np.arange(k) * 0.1, arr


COLOURS = {"cuf": "tab:green", "infinite": "tab:blue", "reference": "tab:gray", "mpc": "tab:red"}


def plot_error_bands(res: dict, path: Path, title: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for c in res["meta"]["controllers"]:
        rows = [r for r in res["episodes"] if r["controller"] == c]
        if not rows:
            continue
        t, e = _series(rows)
        q1, q2, q3 = np.nanpercentile(e, [25, 50, 75], axis=0)
        ax.plot(t, q2, color=COLOURS.get(c), label=f"{c} (median of {len(rows)} seeds)")
        ax.fill_between(t, q1, q3, color=COLOURS.get(c), alpha=0.2)
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Σ_{i<j} |r_ij − δ_ij| (m)")
    ax.set_title(title + " (band: quartiles)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_lam_sweep(sweep: dict, path: Path, title: str | None = None) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for lam, rows in (sorted(sweep.items()) if all(isinstance(k, float) for k in sweep) else sweep.items()):
        t, e = _series(rows)
        q1, q2, q3 = np.nanpercentile(e, [25, 50, 75], axis=0)
        label = (lam if isinstance(lam, str) else f"λ = {lam:g}" + (" (paper)" if lam == 100.0 else "")) \
            + f", {len(rows)} seeds"
        line, = ax.plot(t, q2, label=label)
        ax.fill_between(t, q1, q3, color=line.get_color(), alpha=0.2)
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Σ_{i<j} |r_ij − δ_ij| (m)")
    ax.set_title(title or "pentagon-infinite: formation error vs λ (median, quartile band)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_mpc_runtime(res: dict, path: Path, scenario: str) -> None:
    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [2, 1]})
    for c, label in (("mpc", "MPC (IPOPT)"), ("infinite", "Kalman smoother")):
        e = np.asarray(res[c]["formation_error"])
        ax.plot(np.arange(len(e)) * 0.1, e, color=COLOURS[c], label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Σ_{i<j} |r_ij − δ_ij| (m)")
    ax.set_title(f"Fig. 8b through the runtime: {Path(scenario).stem}, seed 1")
    ax.grid(alpha=0.3)
    ax.legend()
    med = [res[c]["compute_ms_median"] or 0.0 for c in ("infinite", "mpc")]
    bx.bar(["smoother", "MPC"], med, color=[COLOURS["infinite"], COLOURS["mpc"]])
    bx.set_yscale("log")
    bx.set_ylabel("agent compute per step, ms (median)")
    bx.set_title("same runs")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

