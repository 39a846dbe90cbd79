"""Reference laws (docs/controller.md §2): the shipped ones and the plug-in contract.

A reference law gives one agent's (ω_R, a_R) of (8)-(9) from what it sees of
its neighbours. The agent's model also applies it to every neighbour, with the
agent as that neighbour's only neighbour ((10)-(11), Fig. 1), so a law is all
the model needs to know of the team's behaviour. A scenario chooses one with
``[controller] reference = "module:function"`` (``ControllerConfig.reference``);
the default is :data:`DEFAULT_LAW`.

The signature every law has (float64 scalars; 1-D float64 arrays of length M)::

    law(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min) -> (omega, accel)

    c, s            cos θ_i, sin θ_i of the agent's heading; v its speed (m/s).
    dx, dy          (M,) p_i − p_j per neighbour j, m.
    c_nb, s_nb      (M,) cos θ_j, sin θ_j; v_nb (M,) the neighbours' speeds.
    delta           (M,) nominal distances δ_ij, m.
    k_v, k_p, v_min, rho_min   the config's gains, speed floor and distance floor.
    Returns (ω_R rad/s, a_R m/s²).

It must be compiled with ``@numba.njit`` (``cache=True`` recommended), be pure
(no state, no I/O, no allocation: the smoother calls it (2n + 1)(M + 1) times
per step and compiles it without numba's reference-counting runtime, whose
atomic counts on every array argument were the largest single cost) and stay finite for any state (a sigma point can fall onto a
neighbour: floor ρ as below). Headings come as cos/sin because the smoother
computes the trigonometry once per sigma pair. ``agents.smoother`` compiles
the law into its kernels (inlined; the on-disk cache is keyed by the law's
source file, ``agents.jitcache.law_suffix``).

**A points form** (optional, the fast path): the same law at P points at once,
registered with :func:`points_form` in the law's own module::

    @points_form(law)
    @numba.njit(cache=True, error_model="numpy")
    def law_points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min, omega, accel)

    c, s, v                 (P,) the agent's cos θ, sin θ and speed at each point.
    dx, dy, c_nb, s_nb, v_nb (M, P): row j is neighbour j at every point.
    delta                   (M,); omega, accel (P,) written: point q's (ω_R, a_R).

Point q's outputs must be the scalar law's at that point, bit for bit (the
same operations in the same order: loop over the neighbours outside and over
the points inside). :func:`resolve` checks this on trial points. The smoother
then evaluates the drift at all 2n + 1 sigma points as structure-of-arrays
loops the compiler vectorises across points (docs/benchmarks.md §2.10): an
M = 4 correction 6-8 % faster, with the same results. A law without one takes
the per-point path, at the speed it always had; the shipped laws have one.
"""

from __future__ import annotations

import importlib
import inspect

import numba

from .config import DEFAULT_LAW  # noqa: F401  (the default's one definition; config stays light)
from .jitcache import install as _install_kernel_cache

_install_kernel_cache()
LAW_PARAMETERS = ("c", "s", "v", "dx", "dy", "c_nb", "s_nb", "v_nb", "delta", "k_v", "k_p", "v_min", "rho_min")


class LawError(ValueError):
    """A reference-law name that cannot be used; the message says why."""


_POINTS_FORMS: dict = {}   # a law's py_func -> its registered points form (a dispatcher)


def points_form(law):
    """Decorator registering the compiled function below as ``law``'s points form (module docstring)."""
    def register(points):
        _POINTS_FORMS[law.py_func] = points
        return points
    return register


def points_form_of(law):
    """The points form registered for the compiled law ``law``, or None."""
    return _POINTS_FORMS.get(getattr(law, "py_func", None))


@numba.njit(cache=True, error_model="numpy", inline="always")
def spacing_gain(rho2, delta2, rho2_min):
    """g = 2 (ρ² − δ²) / ρ⁴, ∇V_ij = g (p_i − p_j), with ρ² floored at rho_min² (the shipped laws' potential)."""
    if rho2 < rho2_min:
        rho2 = rho2_min
    return 2.0 * (rho2 - delta2) / (rho2 * rho2)


@numba.njit(cache=True, error_model="numpy")
def flocking(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """Tanner–Jadbabaie–Pappas flocking on the unicycle: the paper's law, the default.

    In double-integrator form (the paper's section 2, (8)-(9) with the
    potential V(ρ) = δ²/ρ² + 2 log ρ), projected on the unicycle:

        q_i   = v_i e(θ_i)
        ∇V_ij = 2 (ρ² − δ_ij²) / ρ⁴ · (p_i − p_j),   ρ = |p_i − p_j|
        w_i   = −k_v Σ_j (q_i − q_j) − k_p Σ_j ∇V_ij
        a_R   = e(θ_i) · w_i,   ω_R = e⊥(θ_i) · w_i / max(v_i, v_min)

    Guard: ρ² is floored at rho_min² so that sigma points of the smoother that
    fall onto a neighbour give a large but finite push (a real observation
    that close is rejected earlier, at the view).
    """
    qx = v * c
    qy = v * s
    wx = 0.0
    wy = 0.0
    rho2_min = rho_min * rho_min
    for j in range(dx.shape[0]):
        g = spacing_gain(dx[j] * dx[j] + dy[j] * dy[j], delta[j] * delta[j], rho2_min)
        wx -= k_v * (qx - v_nb[j] * c_nb[j]) + k_p * g * dx[j]
        wy -= k_v * (qy - v_nb[j] * s_nb[j]) + k_p * g * dy[j]
    accel = c * wx + s * wy
    omega = (-s * wx + c * wy) / max(v, v_min)
    return omega, accel


@points_form(flocking)
@numba.njit(cache=True, error_model="numpy")
def flocking_points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min, omega, accel):
    """:func:`flocking` at P points (its points form): the same sums in the same order, point by point."""
    rho2_min = rho_min * rho_min
    for q in range(c.shape[0]):
        omega[q] = 0.0          # wx, wy accumulate here; turned into (ω, a) below
        accel[q] = 0.0
    for j in range(dx.shape[0]):
        dj2 = delta[j] * delta[j]
        for q in range(c.shape[0]):
            g = spacing_gain(dx[j, q] * dx[j, q] + dy[j, q] * dy[j, q], dj2, rho2_min)
            omega[q] -= k_v * (v[q] * c[q] - v_nb[j, q] * c_nb[j, q]) + k_p * g * dx[j, q]
            accel[q] -= k_v * (v[q] * s[q] - v_nb[j, q] * s_nb[j, q]) + k_p * g * dy[j, q]
    for q in range(c.shape[0]):
        wx = omega[q]
        wy = accel[q]
        accel[q] = c[q] * wx + s[q] * wy
        omega[q] = (-s[q] * wx + c[q] * wy) / max(v[q], v_min)


@numba.njit(cache=True, error_model="numpy")
def consensus(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """Heading-and-speed consensus with the spacing potential acting on speed.

    The unicycle's own channels kept apart: the heading follows a Kuramoto
    (Vicsek-type) consensus, the speed a speed consensus plus the component of
    the same potential force along the heading:

        ω_R = k_v Σ_j sin(θ_j − θ_i)
        a_R = k_v Σ_j (v_j − v_i) − k_p Σ_j e(θ_i) · ∇V_ij

    with ∇V_ij and the ρ floor of :func:`flocking`. In formation (equal
    headings and speeds, ρ_ij = δ_ij) both vanish. Spacing is kept only
    along the direction of travel, so lateral errors are left to the smoother
    (or never corrected by the reference alone): the law the smoother is
    asked to improve. v_min is not used (ω does not divide by v).
    """
    omega = 0.0
    accel = 0.0
    rho2_min = rho_min * rho_min
    for j in range(dx.shape[0]):
        g = spacing_gain(dx[j] * dx[j] + dy[j] * dy[j], delta[j] * delta[j], rho2_min)
        omega += k_v * (c * s_nb[j] - s * c_nb[j])          # sin(θ_j − θ_i)
        accel += k_v * (v_nb[j] - v) - k_p * g * (c * dx[j] + s * dy[j])
    return omega, accel


@points_form(consensus)
@numba.njit(cache=True, error_model="numpy")
def consensus_points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min, omega, accel):
    """:func:`consensus` at P points (its points form)."""
    rho2_min = rho_min * rho_min
    for q in range(c.shape[0]):
        omega[q] = 0.0
        accel[q] = 0.0
    for j in range(dx.shape[0]):
        dj2 = delta[j] * delta[j]
        for q in range(c.shape[0]):
            g = spacing_gain(dx[j, q] * dx[j, q] + dy[j, q] * dy[j, q], dj2, rho2_min)
            omega[q] += k_v * (c[q] * s_nb[j, q] - s[q] * c_nb[j, q])
            accel[q] += k_v * (v_nb[j, q] - v[q]) - k_p * g * (c[q] * dx[j, q] + s[q] * dy[j, q])


CRUISE_SPEED = 1.0   # m/s, v_c of flocking_cruise
CRUISE_GAIN = 0.5    # 1/s, k_c of flocking_cruise


@numba.njit(cache=True, error_model="numpy")
def flocking_cruise(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """The paper's law (:func:`flocking`) with cruise control: a_R gains k_c (v_c − v_i).

    A formation with the paper's law has no goal, so among obstacles it has no
    reason to move on: under the cost (14) + (O2) stopping in front of a field is
    what the smoother (and the path integral) prefer (docs/controller.md §11).
    The cruise term, local and frame-free (own speed only; the heading stays the
    team's), keeps the team moving at v_c = ``CRUISE_SPEED`` with gain
    k_c = ``CRUISE_GAIN``; it does not see obstacles, so avoiding them is still
    the correction's alone. In formation at speed v_c it vanishes with the rest.
    """
    omega, accel = flocking(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min)
    return omega, accel + CRUISE_GAIN * (CRUISE_SPEED - v)


@points_form(flocking_cruise)
@numba.njit(cache=True, error_model="numpy")
def flocking_cruise_points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min, omega, accel):
    """:func:`flocking_cruise` at P points (its points form)."""
    flocking_points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min, omega, accel)
    for q in range(c.shape[0]):
        accel[q] = accel[q] + CRUISE_GAIN * (CRUISE_SPEED - v[q])


@numba.njit(cache=True, error_model="numpy")
def pair_reference_law_cs(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """:func:`flocking` for an agent whose only neighbour is one other (Fig. 1), scalars.

    dx, dy are p_self − p_other. The model calls the law itself with length-1
    arrays; this scalar form serves ``analysis.hjb``'s vectorised grids.
    """
    g = spacing_gain(dx * dx + dy * dy, delta * delta, rho_min * rho_min)
    wx = -(k_v * (v * c - v_nb * c_nb) + k_p * g * dx)
    wy = -(k_v * (v * s - v_nb * s_nb) + k_p * g * dy)
    accel = c * wx + s * wy
    omega = (-s * wx + c * wy) / max(v, v_min)
    return omega, accel


def resolve(spec: str):
    """The compiled law named ``"module:function"``; raises LawError saying what is wrong.

    Checks that the module imports, the function exists, is ``numba.njit``
    compiled, has the 13 parameters of the signature above, and (one trial
    call on a two-neighbour scene) compiles and returns two finite floats.
    """
    if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
        raise LawError(f"expected \"module:function\", got {spec!r}")
    module_name, name = spec.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise LawError(f"cannot import module {module_name!r} ({exc}); is it on PYTHONPATH?") from None
    law = getattr(module, name, None)
    if law is None:
        raise LawError(f"module {module_name!r} has no function {name!r}")
    py_func = getattr(law, "py_func", None)
    if not isinstance(law, numba.core.registry.CPUDispatcher) or py_func is None:
        raise LawError(f"{spec} must be compiled with @numba.njit (the smoother inlines it)")
    params = tuple(inspect.signature(py_func).parameters)
    if len(params) != len(LAW_PARAMETERS):
        raise LawError(f"{spec} takes ({', '.join(params)}); a reference law takes "
                       f"({', '.join(LAW_PARAMETERS)})")
    scalar = _trial(spec, law)
    points = points_form_of(law)
    if points is not None:
        _trial_points(spec, law, scalar, points)
    return law


def _trial(spec: str, law):
    """The trial call; returns the law compiled as the smoother compiles it."""
    import math

    import numpy as np

    dx, dy = np.array([3.0, -2.0]), np.array([1.0, 4.0])
    c_nb, s_nb = np.cos(np.array([0.3, -0.2])), np.sin(np.array([0.3, -0.2]))
    v_nb, delta = np.array([1.2, 0.8]), np.array([5.0, 5.0])
    # Compiled as the smoother compiles it: without the runtime that counts array
    # references (a law must not allocate).
    kernel_form = numba.njit(_nrt=False, error_model="numpy")(law.py_func)
    try:
        out = kernel_form(1.0, 0.0, 1.0, dx, dy, c_nb, s_nb, v_nb, delta, 1.0, 1.0, 0.1, 1e-3)
    except Exception as exc:  # numba's typing errors, or the law's own
        raise LawError(f"{spec} fails on a trial call: {type(exc).__name__}: {str(exc).splitlines()[0]}") from None
    if (not isinstance(out, tuple) or len(out) != 2
            or not all(isinstance(x, float) and math.isfinite(x) for x in out)):
        raise LawError(f"{spec} must return (omega, accel), two finite floats; got {out!r}")
    return kernel_form


def _trial_points(spec: str, law, scalar, points) -> None:
    """A registered points form must sit in the law's module (the kernel cache is keyed by that file)
    and give the scalar law's bits at every trial point (neighbours close, far, and slow ones)."""
    import numpy as np

    if getattr(points, "py_func", None) is None or points.py_func.__module__ != law.py_func.__module__:
        raise LawError(f"{spec}: its points form must be a @numba.njit function of the law's own module "
                       f"({law.py_func.__module__})")
    rng = np.random.default_rng(0)
    m, count = 3, 7
    th, th_nb = rng.uniform(-np.pi, np.pi, count), rng.uniform(-np.pi, np.pi, (m, count))
    c, s, v = np.cos(th), np.sin(th), rng.uniform(0.0, 2.0, count)
    dx, dy = rng.uniform(-6.0, 6.0, (m, count)), rng.uniform(-6.0, 6.0, (m, count))
    dx[0, 0] = dy[0, 0] = 0.0                       # a point on a neighbour: the ρ floor
    v[1] = 0.01                                     # below v_min
    c_nb, s_nb, v_nb = np.cos(th_nb), np.sin(th_nb), rng.uniform(0.0, 2.0, (m, count))
    delta = np.array([5.0, 4.0, 6.5])
    gains = (1.0, 1.0, 0.1, 1e-3)
    omega, accel = np.empty(count), np.empty(count)
    try:
        numba.njit(_nrt=False, error_model="numpy")(points.py_func)(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta,
                                                                    *gains, omega, accel)
    except Exception as exc:  # numba's typing errors, or the form's own
        raise LawError(f"{spec}: its points form fails on a trial call: {type(exc).__name__}: "
                       f"{str(exc).splitlines()[0]}") from None
    for q in range(count):
        want = scalar(c[q], s[q], v[q], dx[:, q].copy(), dy[:, q].copy(), c_nb[:, q].copy(), s_nb[:, q].copy(),
                      v_nb[:, q].copy(), delta, *gains)
        if not np.isfinite(want).all():
            raise LawError(f"{spec} returns {want!r} at trial point {q} of its points form's check; a law must "
                           f"stay finite for any state (floor ρ and v as agents.reference.flocking does)")
        if (omega[q], accel[q]) != want:
            raise LawError(f"{spec}: its points form gives ({omega[q]!r}, {accel[q]!r}) at trial point {q}, "
                           f"the law {want!r}; it must give the law's values, bit for bit")
