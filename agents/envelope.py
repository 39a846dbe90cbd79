"""The physical envelope an agent holds its neighbours' observed motion and its own command in.

One ``Envelope`` per agent (held by its ``agents.controller.Decider``, with the history
between observations that the pure controller does not keep). Limits: the config's
``max_speed``, ``max_omega``, ``max_accel`` and ``reverse`` (the world's, through
``agents.recipe.run_config``); the speed range is [−max_speed, max_speed] when
reversing is allowed, else [0, max_speed].

Neighbours (``admit``), the envelope rule (docs/actuation.md):

* a speed outside the speed range is **clamped** into it for the model;
* a speed change since the previous observation of that neighbour larger than a
  bounded command can make, max_accel·Δ + ``NOISE_SIGMAS``·σ_v,m·√Δ (Δ the time
  between the observations, σ_v,m the config's ``sigma_v_nb``), is **clamped** to that
  reachable interval around the previous (admitted) speed;
* a distance change larger than two robots at the speed limit can make,
  2·max_speed·Δ + ``POSITION_MARGIN``, is flagged but the position is **kept**: a
  position is a measurement of where the robot is, and dropping a robot that is there
  would blind the reference law's collision avoidance to it;
* non-finite values never get here: the wire refuses them at decode (``non_finite``).

Every flagged neighbour's id is reported (``clamped``: on the agent's Command,
``clamped_neighbors``, and in the record). A view with nothing to clamp is returned
as it is (the same object), so runs inside the envelope are unchanged bit for bit.

Own command (``bound``): the totals are clipped to |ω| ≤ max_omega and
|a| ≤ max_accel, and a so that the own speed stays in range after one step
(v + a·Δt within the speed range); the reference part is kept and the correction
absorbs the difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .config import ControllerConfig
from .view import ControlResult, LocalView, Neighbor

NOISE_SIGMAS = 6.0       # a speed change within this many noise standard deviations is noise
POSITION_MARGIN = 1.0    # m: tolerance of the distance-jump test (observation noise, rounding)


@dataclass
class _Seen:
    t: float
    speed: float
    distance: float


class Envelope:
    """The envelope of one agent (see the module docstring)."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.lo = -config.max_speed if config.reverse else 0.0
        self.hi = config.max_speed
        self._seen: dict[int, _Seen] = {}

    def admit(self, view: LocalView, t: float | None = None) -> tuple[LocalView, tuple[int, ...]]:
        """The view the model may use, and the ids of the neighbours clamped or flagged.

        ``t``: the observation's time (s); None (an analysis without history) applies the
        speed range only.
        """
        c = self.config
        flagged: list[int] = []
        changed = False
        out: list[Neighbor] = []
        for nb in view.neighbors:
            speed = min(max(nb.speed, self.lo), self.hi)
            bad = speed != nb.speed
            distance = math.hypot(*nb.rel_pos)
            prev = self._seen.get(nb.id) if t is not None else None
            if prev is not None and t > prev.t:
                gap = t - prev.t
                reach = c.max_accel * gap + NOISE_SIGMAS * c.sigma_v_nb * math.sqrt(gap)
                held = min(max(speed, prev.speed - reach), prev.speed + reach)
                bad |= held != speed
                speed = held
                bad |= abs(distance - prev.distance) > 2 * c.max_speed * gap + POSITION_MARGIN
            if t is not None:
                self._seen[nb.id] = _Seen(t, speed, distance)
            if bad:
                flagged.append(nb.id)
            if speed != nb.speed:
                changed = True
                nb = Neighbor.from_observed(nb.id, nb.rel_pos, nb.rel_heading, speed, nb.delta)
            out.append(nb)
        own = min(max(view.own_speed, self.lo), self.hi)
        if changed or own != view.own_speed:
            view = LocalView(own, tuple(out), view.obstacles)
        return view, tuple(flagged)

    def bound(self, result: ControlResult, own_speed: float) -> tuple[ControlResult, bool]:
        """The result with its totals inside the limits, and whether they were clipped."""
        c = self.config
        w = min(max(result.omega, -c.max_omega), c.max_omega)
        a_lo = max(-c.max_accel, (self.lo - own_speed) / c.dt)
        a_hi = min(c.max_accel, (self.hi - own_speed) / c.dt)
        a = min(max(result.accel, a_lo), a_hi) if a_lo <= a_hi else 0.0
        if w == result.omega and a == result.accel:
            return result, False
        return replace(result, omega_corr=_part(result.omega_ref, w, c.max_omega),
                       accel_corr=_part(result.accel_ref, a, c.max_accel)), True


def _part(ref: float, total: float, limit: float) -> float:
    """The correction c = total − ref, nudged by the last bits where rounding would put
    ref + c (the total a Command carries) past ±limit."""
    corr = total - ref
    for _ in range(8):
        s = ref + corr
        if abs(s) <= limit:
            break
        corr = math.nextafter(corr, -math.copysign(math.inf, s))
    return corr


def finite(result: ControlResult) -> bool:
    """Every number of the result is finite."""
    return all(math.isfinite(x) for x in (result.omega_ref, result.accel_ref, result.omega_corr,
                                          result.accel_corr, result.omega, result.accel)) and all(
        math.isfinite(n.omega_corr) and math.isfinite(n.accel_corr) for n in result.neighbors)
