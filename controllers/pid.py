"""Discrete PID with output clamp and conditional-integration anti-windup.

u_k = K_P e_k + K_I I_k + K_D (e_k - e_{k-1})/Ts, clamped to +-out_limit, with the
integral by forward Euler, I_{k+1} = I_k + e_k Ts (so u_k uses the errors up to
k-1 in its integral term). The integral is not advanced when the output is
saturated and the error would drive it further into saturation; it keeps
integrating errors that pull the output back, so it recovers at once.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from skidbench.controllers.config import Gains


def clip(x: float, limit: float) -> float:
    """x within +-limit (limit >= 0); NaN passes through, as min(max(x, -limit), limit)."""
    if x > limit:
        return limit
    if x < -limit:
        return -limit
    return x


class PIDResult(NamedTuple):
    """Clamped output and whether the clamp was active."""

    output: float
    saturated: bool


class PID:
    """One discrete PID channel (see module docstring for the discretisation)."""

    def __init__(self, gains: Gains, Ts: float, out_limit: float = math.inf) -> None:
        """Gains, control period Ts (s) and symmetric output limit (> 0, may be inf)."""
        if not Ts > 0:
            raise ValueError(f"Ts must be positive, got {Ts!r}")
        if not out_limit > 0:
            raise ValueError(f"out_limit must be positive, got {out_limit!r}")
        self.gains = gains
        self.Ts = Ts
        self.out_limit = out_limit
        self.reset()

    @property
    def gains(self) -> Gains:
        """The PID gains (K_P, K_I, K_D)."""
        return self._gains

    @gains.setter
    def gains(self, gains: Gains) -> None:
        self._gains = gains
        self._k = (gains.K_P, gains.K_I, gains.K_D)  # read once per step, not per attribute

    def reset(self) -> None:
        """Zero the integral and forget the previous error."""
        self.integral = 0.0  # integral of e dt (error units * s)
        self._e_prev: float | None = None
        self.last_unclamped = 0.0

    def propose(self, error: float) -> tuple[float, float, int]:
        """(unclamped, clamped, clamp sign) output for this error without changing the state.

        The sign is +1 / -1 when the unclamped output exceeds +out_limit / -out_limit,
        else 0 (NaN passes through unclamped, as ``clip``).
        """
        K_P, K_I, K_D = self._k
        de = 0.0 if self._e_prev is None else (error - self._e_prev) / self.Ts
        raw = K_P * error + K_I * self.integral + K_D * de
        limit = self.out_limit
        if raw > limit:
            return raw, limit, 1
        if raw < -limit:
            return raw, -limit, -1
        return raw, raw, 0

    def commit(self, error: float, *saturation: int) -> None:
        """Advance the state for this error; saturation: signs (+1/-1/0) of active limits.

        A sign may come from this PID's own clamp or from a limit further down the
        chain (e.g. the drive voltage, monotone increasing in this output);
        integration is skipped when it would push the output towards any of them.
        """
        pushes = self._k[1] * error
        for s in saturation:
            if (s > 0 and pushes > 0) or (s < 0 and pushes < 0):
                break  # blocked: the integral would wind up against this limit
        else:
            self.integral += error * self.Ts
        self._e_prev = error

    def step_signed(self, error: float) -> tuple[float, int]:
        """``step`` as (clamped output, clamp sign): propose and commit in one call.

        The per-cycle path of controllers A and B (no result object).
        """
        raw, out, sign = self.propose(error)
        self.last_unclamped = raw
        self.commit(error, sign)
        return out, sign

    def step(self, error: float) -> PIDResult:
        """Compute the clamped output for this error and advance the state."""
        out, sat = self.step_signed(error)
        return PIDResult(out, sat != 0)
