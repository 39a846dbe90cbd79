"""Controller configuration: one immutable, validated record.

Defaults are the paper's section 5 (see ``docs/controller.md`` §5);
values the paper leaves open are decided in docs/controller.md and say so below.
Units: metres, seconds, radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

# The one list of controller modes ("mpc": the baseline of Fig. 8, agents/mpc.py, not a smoother).
from protocol import paper  # noqa: E402  (the paper's section-5 values: the one place)
from protocol.scenario import CONTROLLERS  # noqa: E402  (re-exported)

BACKENDS = ("fast", "filterpy")
SMOOTHERS = ("unscented", "iterated", "iterated-posterior")
DEFAULT_LAW = "agents.reference:flocking"    # agents.reference.DEFAULT_LAW (that module loads numba)


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the field."""


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of the reference law, the stochastic model and the smoother.

    lam             λ of (23)-(24): noise/control-penalty ratio (paper: 100).
    sigma_theta     σ_θ, own heading noise intensity, rad/√s (paper: 0.1).
    sigma_v         σ_v, own speed noise intensity, m/s/√s (paper: 0.1).
    sigma_theta_nb  σ_θ,m for every neighbour (≥ sigma_theta; paper: 0.1).
    sigma_v_nb      σ_v,m for every neighbour (≥ sigma_v; paper: 0.1).
    q_r, q_theta, q_v  diagonal of Q in (14) for distance, heading and speed
                    errors (paper: Q = 100 I).
    dt              Δt, control period and smoother step, s (paper: 0.1).
    horizon_T       T of the infinite-horizon smoother, s (paper: 10).
    beta            β, discount rate of (17), 1/s (paper: 0.5).
    taus            CUF horizons τ_i, s, multiples of dt (paper: 1..10).
    eps_r, eps_theta, eps_v  tolerances of the formation set F (63)
                    (paper: 0.1 m, 10° = 0.1745 rad, 0.1 m/s).
    ut_alpha, ut_beta, ut_kappa  unscented-transform parameters; kappa None
                    means 3 − n (docs/controller.md §5: the EKF/UKF toolbox
                    defaults α = 1, β = 0, κ = 3 − n).
    k_v, k_p, v_min reference-law gains and speed floor (docs/controller.md §2).
    rho_min         distance floor of the reference law inside the smoother's
                    sigma points, m (a documented guard: ∇V grows as 1/ρ³).
    terminal_iters  at most this many Newton steps take each CUF horizon's
                    terminal unscented update onto h(x) = μ (``smoother.terminal_projection``);
                    0 keeps the unscented update alone (the toolbox's urts).
    reference       the reference law, "module:function" with the signature of
                    ``agents.reference`` (default "agents.reference:flocking",
                    the paper's law; shipped too: "agents.reference:consensus").
    use_reference   False drops the reference law (Fig. 9).
    fixed_speed     True holds every speed constant (Fig. 3's two-agent study at
                    v = 1): no reference acceleration, no speed noise, and
                    the speed corrections are 0.
    backend         "fast" (compiled kernel) or "filterpy" (slow reference).
    max_speed, max_omega, max_accel, reverse  the actuation envelope the agent holds its own
                    command to and its neighbours' observed motion in (``agents.envelope``,
                    docs/actuation.md): |v| m/s, |ω| rad/s, |a| m/s², and whether v may go
                    negative. A run's come from the world's (``agents.recipe.run_config``:
                    ``Scenario.limits()``); a [controller] value may tighten them, not widen them.
    smoother        "unscented": the paper's one-pass unscented RTS smoother;
                    "iterated": the Gauss–Newton iterated RTS smoother started
                    from the prior's mean path (``agents.iterated``,
                    docs/iterated.md): re-linearises about its own smoothed path
                    until the correction stops moving; its fixed point is the
                    most likely path; "iterated-posterior": the iterated
                    posterior-linearisation smoother (same module), kept for comparison.
    smoother_iters  "iterated": at most this many smoothing passes (default 50).
    smoother_tol    "iterated": converged when a pass moves the correction (x̂_1 − x)/Δt
                    by less than this in every component (rad/s, m/s²; default 1e-2: on the 30 far
                    states at λ = 1 it keeps the accuracy of 1e-3 against the SMC estimate, docs/iterated.md).
    smoother_cost_tol  "iterated": also converged when an accepted pass lowers the path cost
                    (the negative log path density (53)) by less than this, nats; 0 (default) off.
                    0.1 takes 5.3 passes instead of 8.6 on closed-loop views far from formation at
                    λ = 1, within the far-state accuracy targets (docs/iterated.md, "Where the
                    infinite horizon's tail goes"); CUF does not gain.
    obstacle_weight w_o of the obstacle clearance cost k_obs = w_o Σ_j Σ_o max(0, m_o − d_jo)²
                    (docs/controller.md §11; decided there: 1e4, with the evidence).
    obstacle_margin m_o, the clearance below which the cost starts, m (decided there: 2).
    robot_radius    r_robot, the robot's disc radius in the clearance d_jo = |p_j − c_o| − r_o − r_robot,
                    m; a run's is the world's collision_radius (``agents.recipe.run_config``).
    """

    lam: float = paper.LAM
    sigma_theta: float = paper.SIGMA_THETA
    sigma_v: float = paper.SIGMA_V
    sigma_theta_nb: float = paper.SIGMA_THETA
    sigma_v_nb: float = paper.SIGMA_V
    q_r: float = paper.Q_R
    q_theta: float = paper.Q_THETA
    q_v: float = paper.Q_V
    dt: float = paper.DT
    horizon_T: float = paper.HORIZON_T
    beta: float = paper.BETA
    taus: tuple[float, ...] = paper.TAUS
    eps_r: float = paper.EPS_R
    eps_theta: float = paper.EPS_THETA
    eps_v: float = paper.EPS_V
    ut_alpha: float = 1.0
    ut_beta: float = 0.0
    ut_kappa: float | None = None
    k_v: float = 1.0
    k_p: float = 1.0
    v_min: float = 0.1
    rho_min: float = 1e-3
    terminal_iters: int = 50
    reference: str = DEFAULT_LAW
    use_reference: bool = True
    fixed_speed: bool = False
    backend: str = "fast"
    max_speed: float = 10.0
    max_omega: float = 10.0
    max_accel: float = 10.0
    reverse: bool = True
    smoother: str = "unscented"
    smoother_iters: int = 50
    smoother_tol: float = 1e-2
    smoother_cost_tol: float = 0.0
    obstacle_weight: float = 1e4
    obstacle_margin: float = 2.0
    robot_radius: float = 0.2

    def __post_init__(self) -> None:
        positive = ("lam", "sigma_theta", "sigma_v", "sigma_theta_nb", "sigma_v_nb",
                    "q_r", "q_theta", "q_v", "dt", "horizon_T", "eps_r", "eps_theta",
                    "eps_v", "ut_alpha", "v_min", "rho_min", "max_speed", "max_omega", "max_accel",
                    "obstacle_weight", "obstacle_margin")
        non_negative = ("beta", "ut_beta", "k_v", "k_p", "robot_radius")
        for name in positive + non_negative:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{name}: expected a number, got {type(value).__name__}")
            if not math.isfinite(value):
                raise ConfigError(f"{name}: must be finite, got {value}")
            if name in positive and value <= 0:
                raise ConfigError(f"{name}: must be > 0, got {value}")
            if name in non_negative and value < 0:
                raise ConfigError(f"{name}: must be >= 0, got {value}")
            object.__setattr__(self, name, float(value))
        if self.ut_kappa is not None:
            k = self.ut_kappa
            if isinstance(k, bool) or not isinstance(k, (int, float)) or not math.isfinite(k):
                raise ConfigError(f"ut_kappa: expected a finite number or null, got {k!r}")
            object.__setattr__(self, "ut_kappa", float(k))
        if self.sigma_theta_nb < self.sigma_theta:
            raise ConfigError("sigma_theta_nb: must be >= sigma_theta (a neighbour's unknown "
                              "control is extra noise, docs/controller.md §3)")
        if self.sigma_v_nb < self.sigma_v:
            raise ConfigError("sigma_v_nb: must be >= sigma_v (docs/controller.md §3)")
        self._check_taus()
        self._steps_of("horizon_T", self.horizon_T)
        ti = self.terminal_iters
        if isinstance(ti, bool) or not isinstance(ti, int) or not 0 <= ti <= 1000:
            raise ConfigError(f"terminal_iters: expected an integer in [0, 1000], got {ti!r}")
        for name in ("use_reference", "fixed_speed", "reverse"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name}: expected true or false")
        if not isinstance(self.reference, str):
            raise ConfigError(f"reference: expected \"module:function\", got {type(self.reference).__name__}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend: expected one of {BACKENDS}, got {self.backend!r}")
        self._check_smoother()

    def _check_smoother(self) -> None:
        if self.smoother not in SMOOTHERS:
            raise ConfigError(f"smoother: expected one of {SMOOTHERS}, got {self.smoother!r}")
        if self.smoother != "unscented" and self.backend != "fast":
            raise ConfigError(f"smoother: {self.smoother!r} runs on the fast backend only (backend = \"fast\")")
        it = self.smoother_iters
        if isinstance(it, bool) or not isinstance(it, int) or not 1 <= it <= 1000:
            raise ConfigError(f"smoother_iters: expected an integer in [1, 1000], got {it!r}")
        tol = self.smoother_tol
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not math.isfinite(tol) or tol <= 0:
            raise ConfigError(f"smoother_tol: expected a finite number > 0, got {tol!r}")
        object.__setattr__(self, "smoother_tol", float(tol))
        ctol = self.smoother_cost_tol
        if isinstance(ctol, bool) or not isinstance(ctol, (int, float)) or not math.isfinite(ctol) or ctol < 0:
            raise ConfigError(f"smoother_cost_tol: expected a finite number >= 0, got {ctol!r}")
        object.__setattr__(self, "smoother_cost_tol", float(ctol))

    def _check_taus(self) -> None:
        taus = self.taus
        if isinstance(taus, (str, bytes)) or not hasattr(taus, "__iter__"):
            raise ConfigError("taus: expected a list of horizons in seconds")
        taus = tuple(taus)
        if not taus:
            raise ConfigError("taus: needs at least one horizon")
        for t in taus:
            if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t <= 0:
                raise ConfigError(f"taus: every horizon must be a finite number > 0, got {t!r}")
        taus = tuple(float(t) for t in taus)
        if any(b <= a for a, b in zip(taus, taus[1:])):
            raise ConfigError("taus: horizons must be strictly increasing")
        for t in taus:
            self._steps_of("taus", t)
        object.__setattr__(self, "taus", taus)

    def _steps_of(self, name: str, horizon: float) -> int:
        steps = round(horizon / self.dt)
        if steps < 1 or abs(steps * self.dt - horizon) > 1e-9 * max(1.0, horizon):
            raise ConfigError(f"{name}: {horizon} s is not a positive multiple of dt = {self.dt} s")
        return steps

    # Derived quantities -------------------------------------------------
    @property
    def horizon_steps(self) -> int:
        """N = T/Δt of the infinite-horizon smoother."""
        return round(self.horizon_T / self.dt)

    @property
    def tau_steps(self) -> tuple[int, ...]:
        """N_i = τ_i/Δt of each CUF horizon."""
        return tuple(round(t / self.dt) for t in self.taus)

    def kappa_for(self, n: int) -> float:
        """κ of the unscented transform for a state of dimension n."""
        return 3.0 - n if self.ut_kappa is None else self.ut_kappa

    def replace(self, **changes: Any) -> "ControllerConfig":
        """A copy with some fields changed (validated again)."""
        return from_mapping(changes, base=self)


FIELD_NAMES = tuple(f.name for f in dataclasses.fields(ControllerConfig))


def from_mapping(values: Mapping[str, Any], base: ControllerConfig | None = None) -> ControllerConfig:
    """Build a config from a mapping of field names (e.g. a scenario's table).

    Unknown names raise ``ConfigError`` naming them; values are validated.
    """
    if not isinstance(values, Mapping):
        raise ConfigError(f"params: expected a table of config fields, got {type(values).__name__}")
    unknown = sorted(set(values) - set(FIELD_NAMES))
    if unknown:
        raise ConfigError(f"unknown config field(s) {', '.join(map(str, unknown))}; "
                          f"known: {', '.join(FIELD_NAMES)}")
    try:
        return dataclasses.replace(base or ControllerConfig(), **values)
    except TypeError as exc:  # pragma: no cover - dataclasses rejects nothing else here
        raise ConfigError(str(exc)) from exc


def parse_override(text: str) -> tuple[str, Any]:
    """``NAME=VALUE`` of a command-line override: ``protocol.scenario.parse_param`` (the one parser),
    its error as a ``ConfigError``."""
    from protocol.scenario import ScenarioError, parse_param

    try:
        return parse_param(text)
    except ScenarioError as exc:
        raise ConfigError(str(exc)) from None
