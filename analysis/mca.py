"""Markov chain approximation of a discounted HJB equation (Kushner & Dupuis).

The problem, on a box of R^d discretised by a regular grid:

    dx = (b(x) + B u) dt + Γ dW,     Σ = ΓΓᵀ = diag(a_1..a_d)
    J(x) = min_u E ∫_0^∞ e^{−βs} ½ (k(x) + uᵀ R u) ds,      R = diag(r_1..r_c)

B is a selection: control component j drives state axis ``control_axes[j]``
alone (the paper's (12): ω drives θ, ω_1 drives θ_1). Each control component
takes values on its own finite grid, so the control set is their product.

Chain (Kushner & Dupuis, *Numerical Methods for Stochastic Control Problems in
Continuous Time*, 2nd ed., ch. 5, the upwind "explicit" approximation with a
diagonal Σ). With h_i the step of axis i and b_i the drift of axis i:

    p(x → x ± h_i e_i | u) = Δt(x) (a_i / (2 h_i²) + b_i^±(x, u) / h_i)
    p(x → x | u)           = 1 − Σ of the above              (self-loop)
    Δt(x) = 1 / Σ_i (a_i / h_i² + max_u |b_i(x, u)| / h_i)

b^+ = max(b, 0), b^− = max(−b, 0). The interpolation interval Δt(x) takes the
maximum over the control grid so that it does not depend on u (the self-loop
absorbs the slack); the chain is then locally consistent with the diffusion
(mean step Δt·b, variance Δt·a + O(h Δt)). Because Δt does not depend on u and
each control moves one axis with a separable cost, the minimisation over the
product control grid splits exactly into one minimisation per component: the
same minimum as searching all Π n_j controls, at the cost of Σ n_j.

Dynamic programming equation, solved by value iteration (Jacobi sweeps) or by
policy iteration (see :func:`solve`):

    V(x) = min_u [ Δt(x) ½ (k(x) + uᵀRu) + e^{−β Δt(x)} Σ_y p(x → y | u) V(y) ]

Boundaries: an axis is either periodic (its last point neighbours its first)
or reflecting — a step that would leave the box stays in place, i.e. the
chain's normal motion at the face is stopped (K&D ch. 5.7). Neither is exact on
a truncated box; results next to a reflecting face carry the truncation.

Stopping rule: ρ_n = max_x |V_{n+1}(x) − V_n(x)| / Δt(x), the residual of the
dynamic programming equation per unit of (chain) time. A residual of at most
ρ per unit time, accumulated with discount along the chain, bounds the error of
the value by ρ e^{β Δt_max} / β (the discounted sum of Δt along any path is at
most that). ``tol`` is that bound: iterate until ρ e^{βΔt_max}/β ≤ tol.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Axis:
    """One state axis of the grid.

    values    (n,) equally spaced grid points, increasing.
    periodic  True: the last point neighbours the first (an angle on a full
              circle); False: reflecting faces at both ends.
    """

    values: np.ndarray
    periodic: bool = False

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.values, dtype=np.float64)
        if v.ndim != 1 or v.size < 2:
            raise ValueError("Axis.values: need at least two grid points")
        d = np.diff(v)
        if np.any(d <= 0) or not np.allclose(d, d[0], rtol=1e-9, atol=0.0):
            raise ValueError("Axis.values: grid points must be increasing and equally spaced")
        v.setflags(write=False)
        object.__setattr__(self, "values", v)

    @property
    def step(self) -> float:
        return float(self.values[1] - self.values[0])

    @property
    def n(self) -> int:
        return int(self.values.size)


@dataclass(frozen=True)
class Problem:
    """A discounted HJB problem on a grid (see the module docstring).

    axes          the d state axes; the state index is C order over them.
    drift         (N, d) uncontrolled drift b(x) at every grid point, N = Π n_i.
    diffusion     (d,) diagonal of Σ.
    cost          (N,) state cost k(x); the running cost is ½ (k + uᵀRu).
    control_axes  (c,) the state axis each control component drives.
    controls      c grids, one (n_j,) array per control component.
    r             (c,) diagonal of R.
    beta          discount rate β > 0, 1/s.
    """

    axes: tuple[Axis, ...]
    drift: np.ndarray
    diffusion: np.ndarray
    cost: np.ndarray
    control_axes: tuple[int, ...]
    controls: tuple[np.ndarray, ...]
    r: tuple[float, ...]
    beta: float

    def __post_init__(self) -> None:
        d = len(self.axes)
        n = int(np.prod([ax.n for ax in self.axes]))
        if self.drift.shape != (n, d):
            raise ValueError(f"drift: expected shape {(n, d)}, got {self.drift.shape}")
        if np.shape(self.diffusion) != (d,) or np.any(np.asarray(self.diffusion) < 0):
            raise ValueError("diffusion: expected d non-negative numbers")
        if self.cost.shape != (n,):
            raise ValueError(f"cost: expected shape {(n,)}, got {self.cost.shape}")
        if not (len(self.control_axes) == len(self.controls) == len(self.r)):
            raise ValueError("control_axes, controls and r must have one entry per control component")
        if len(set(self.control_axes)) != len(self.control_axes) or any(
                not 0 <= i < d for i in self.control_axes):
            raise ValueError("control_axes: distinct state axes expected")
        if not self.beta > 0:
            raise ValueError("beta: the discount rate must be > 0")
        for name in ("drift", "cost"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name}: must be finite everywhere")

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(ax.n for ax in self.axes)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def points(self) -> np.ndarray:
        """(N, d) coordinates of every grid point, C order."""
        mesh = np.meshgrid(*[ax.values for ax in self.axes], indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)


@dataclass(frozen=True)
class Solution:
    """Result of :func:`solve`.

    value       (N,) the value function V ≈ J at the grid points.
    policy      (N, c) the minimising control of every component per point.
    dt          (N,) the chain's interpolation interval Δt(x), s.
    iterations  value-iteration sweeps or policy-iteration steps done.
    residual    final ρ (cost per second), see the module docstring.
    error_bound ρ e^{βΔt_max}/β, the bound on |V − V_h*| (the chain's own fixed point).
    converged   error_bound ≤ tol was reached.
    wall_s      wall time of the solve, s.
    """

    value: np.ndarray
    policy: np.ndarray
    dt: np.ndarray
    iterations: int
    residual: float
    error_bound: float
    converged: bool
    wall_s: float


def _neighbour_index(axis: Axis, direction: int) -> np.ndarray:
    idx = np.arange(axis.n) + direction
    if axis.periodic:
        return idx % axis.n
    return np.clip(idx, 0, axis.n - 1)     # reflecting: the step off the face stays


class _Chain:
    """The transition probabilities of the chain, precomputed (a few (N, n_j) arrays)."""

    def __init__(self, problem: Problem):
        p = problem
        steps = np.array([ax.step for ax in p.axes])
        a = np.asarray(p.diffusion, dtype=np.float64)
        rate = np.tile(a / steps ** 2, (p.size, 1))            # (N, d) a_i/h_i²
        for i in range(len(p.axes)):
            if i in p.control_axes:
                u = np.asarray(p.controls[p.control_axes.index(i)], dtype=np.float64)
                bmax = np.max(np.abs(p.drift[:, i, None] + u[None, :]), axis=1)
            else:
                bmax = np.abs(p.drift[:, i])
            rate[:, i] += bmax / steps[i]
        total = np.maximum(rate.sum(axis=1), 1e-12)
        self.dt = 1.0 / total
        self.gamma = np.exp(-p.beta * self.dt)
        self.base = 0.5 * self.dt * p.cost
        self.shape = p.shape
        self.plus = [_neighbour_index(ax, +1) for ax in p.axes]
        self.minus = [_neighbour_index(ax, -1) for ax in p.axes]
        flat = np.arange(p.size).reshape(p.shape)
        self.flat_plus = [np.take(flat, self.plus[i], axis=i).ravel() for i in range(len(p.axes))]
        self.flat_minus = [np.take(flat, self.minus[i], axis=i).ravel() for i in range(len(p.axes))]
        # Uncontrolled axes: γ p(±) per point. Controlled: γ p(±) and Δt ½ r u² per (point, control).
        self.free = []
        self.ctrl = []
        for i, ax in enumerate(p.axes):
            half = a[i] / (2.0 * ax.step ** 2)
            if i in p.control_axes:
                j = p.control_axes.index(i)
                u = np.asarray(p.controls[j], dtype=np.float64)
                b = p.drift[:, i, None] + u[None, :]
                gp = (self.gamma * self.dt)[:, None] * (half + np.maximum(b, 0.0) / ax.step)
                gm = (self.gamma * self.dt)[:, None] * (half + np.maximum(-b, 0.0) / ax.step)
                cu = 0.5 * self.dt[:, None] * p.r[j] * u[None, :] ** 2
                self.ctrl.append((i, u, gp, gm, cu))
            else:
                b = p.drift[:, i]
                gp = self.gamma * self.dt * (half + np.maximum(b, 0.0) / ax.step)
                gm = self.gamma * self.dt * (half + np.maximum(-b, 0.0) / ax.step)
                self.free.append((i, gp, gm))

    def linear_system(self, picks: list[np.ndarray]):
        """(A, b) of the policy's dynamic programming equation A V = b (sparse A, CSC).

        picks: per control component, (N,) index into its control grid.
        V = b_π + γ V + Σ_i γp_i+ (V(x+) − V(x)) + γp_i− (V(x−) − V(x)), rearranged.
        """
        from scipy import sparse
        n = self.dt.size
        idx = np.arange(n)
        rows, cols, vals = [idx], [idx], [1.0 - self.gamma]
        rhs = self.base.copy()
        terms = [(i, gp, gm) for i, gp, gm in self.free]
        for (i, _u, gp, gm, cu), k in zip(self.ctrl, picks):
            terms.append((i, gp[idx, k], gm[idx, k]))
            rhs += cu[idx, k]
        for i, gp, gm in terms:
            for nb, g in ((self.flat_plus[i], gp), (self.flat_minus[i], gm)):
                rows += [idx, idx]
                cols += [idx, nb]
                vals += [g, -g]
        a = sparse.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                              shape=(n, n))
        return a, rhs

    def differences(self, v: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
        g = v.reshape(self.shape)
        dp = np.take(g, self.plus[i], axis=i).ravel() - v
        dm = np.take(g, self.minus[i], axis=i).ravel() - v
        return dp, dm

    def bellman(self, v: np.ndarray, want_policy: bool = False):
        """One Jacobi sweep: (T v, argmin index per control component or None)."""
        out = self.base + self.gamma * v
        for i, gp, gm in self.free:
            dp, dm = self.differences(v, i)
            out += gp * dp + gm * dm
        picks = []
        for i, _u, gp, gm, cu in self.ctrl:
            dp, dm = self.differences(v, i)
            q = cu + gp * dp[:, None] + gm * dm[:, None]
            if want_policy:
                k = np.argmin(q, axis=1)
                picks.append(k)
                out += q[np.arange(q.shape[0]), k]
            else:
                out += q.min(axis=1)
        return out, picks


def solve(problem: Problem, tol: float = 1e-3, method: str = "policy", max_iter: int | None = None,
          v0: np.ndarray | None = None, progress: bool = False, check_every: int = 25) -> Solution:
    """Solve the chain's dynamic programming equation until the value error bound is ≤ tol.

    method    "value": value iteration (Jacobi sweeps of the equation above);
              "policy": value iteration's policy-improvement sweep alternated
              with an exact evaluation of the improved policy (Howard's policy
              iteration; one sparse LU solve of the chain's linear system per
              step). Both stop on the same bound and have the same fixed point.
              Plain value iteration contracts only by e^{−βΔt(x)} per sweep,
              and by less where a reflecting face turns a strong drift into a
              self-loop; on the Fig. 3 grid (Δt down to 3.5e-4 s near r = 0)
              that takes 10⁵ sweeps, so "policy" is the default.
    tol       bound on |V − V_h*| in cost units (see the module docstring).
    max_iter  at most this many sweeps or policy steps (default 200,000 / 100);
              then ``converged`` is False.
    v0        (N,) starting value (default ½ k / β: no control, state held).
    progress  show a tqdm bar (percent of the way, in log residual, to tol).
    check_every  value iteration: sweeps between residual checks.
    """
    if method not in ("value", "policy"):
        raise ValueError("method: 'value' or 'policy'")
    if max_iter is None:
        max_iter = 200_000 if method == "value" else 100
    start = time.perf_counter()
    chain = _Chain(problem)
    v = (0.5 * problem.cost / problem.beta if v0 is None else np.array(v0, dtype=np.float64))
    factor = math.exp(problem.beta * float(chain.dt.max())) / problem.beta
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=100, desc=f"MCA ({method} iteration)", unit="%", leave=True, mininterval=1.0)
    rho0 = None
    shown = 0
    bound = math.inf
    rho = math.inf
    it = 0
    try:
        while it < max_iter:
            check = method == "policy" or it % check_every == 0
            new, picks = chain.bellman(v, want_policy=method == "policy")
            if check:
                rho = float(np.max(np.abs(new - v) / chain.dt))
                bound = rho * factor
                if bar is not None:
                    if rho0 is None:
                        rho0 = max(bound, tol * 1.0001)
                    frac = math.log(rho0 / max(bound, tol)) / math.log(rho0 / tol)
                    pct = int(min(100, max(0, round(100 * frac))))
                    if pct > shown:
                        bar.update(pct - shown)
                        shown = pct
                    bar.set_postfix(steps=it, bound=f"{bound:.2e}", refresh=False)
                if bound <= tol:
                    break
            it += 1
            if method == "policy":
                from scipy.sparse.linalg import spsolve
                a, b = chain.linear_system(picks)
                v = spsolve(a, b)
            else:
                v = new
    finally:
        if bar is not None:
            bar.close()
    v_final, picks = chain.bellman(v, want_policy=True)
    policy = np.stack([u[k] for (_i, u, *_rest), k in zip(chain.ctrl, picks)], axis=1)
    # Report the controls in the problem's component order.
    order = [[c[0] for c in chain.ctrl].index(ax) for ax in problem.control_axes]
    policy = policy[:, order]
    return Solution(value=v_final, policy=policy, dt=chain.dt, iterations=it, residual=rho,
                    error_bound=bound, converged=bound <= tol, wall_s=time.perf_counter() - start)


def gradient_control(problem: Problem, value: np.ndarray) -> np.ndarray:
    """(N, c) the unconstrained minimiser u_j = −(1/r_j) ∂V/∂x_{axis j} of (20).

    ∂V by central differences (one-sided at a reflecting face). A continuous
    read-out of the same value function, for comparisons below the control
    grid's resolution; the chain's own policy is ``Solution.policy``.
    """
    g = value.reshape(problem.shape)
    out = np.empty((problem.size, len(problem.control_axes)))
    for j, i in enumerate(problem.control_axes):
        ax = problem.axes[i]
        if ax.periodic:
            d = (np.roll(g, -1, axis=i) - np.roll(g, 1, axis=i)) / (2 * ax.step)
        else:
            d = np.gradient(g, ax.step, axis=i, edge_order=1)
        out[:, j] = -d.ravel() / problem.r[j]
    return out
