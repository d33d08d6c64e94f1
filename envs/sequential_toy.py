"""An analytic sequential task whose optimum needs coordination across steps (time-indexed HiREPS).

A puck on a line is pushed K times. The zones pay only at the end of the episode; the far zone
pays most and cannot be reached with one push, the near zone can. A learner that scores each push
by its own reward (no value of the next state) has nothing to go on before the last step, whose
push alone reaches the near zone only. The transitions are noisy, so an open-loop plan (one
parameter vector for all K steps, episodic REPS) cannot correct the drift that a per-step policy
π_k(ω | s_k) corrects (the sequential robot hockey task of the seed paper, in one dimension).
:meth:`SequentialPush.optimal_value` computes the optimal expected total reward by dynamic
programming, as an independent reference for tests.
"""

from __future__ import annotations

import numpy as np
import torch

from .base import SequentialTask

__all__ = ["SequentialPush"]


class SequentialPush(SequentialTask):
    """x_{k+1} = x_k + u_k + σ ν_k with u_k = u_max tanh(ω_k), ν_k ~ N(0, 1), for k = 1..K.

    Step reward r_k = −c u_k² (c = 0 by default: only the zones pay); final reward
    r_F(x) = Σ_z h_z exp(−(x − m_z)² / 2w²) with the near zone (m = 1, h = 1) and the far zone
    (m = 3, h = 3) for the defaults. The context is the puck position x_k (d_s = 1), the
    parameter the push ω_k (d_ω = 1), x_1 ~ U[−a, a].

    Args:
        horizon: K (≥ 1).
        max_push: u_max; the default 1.5 puts the far zone out of reach of one push.
        noise_std: σ of the transition noise.
        effort: c.
        zones: ((m_z, h_z), ...) zone centres and heights.
        zone_width: w.
        start_spread: a.
    """

    context_dim = 1
    param_dim = 1

    def __init__(
        self,
        horizon: int = 3,
        max_push: float = 1.5,
        noise_std: float = 0.15,
        effort: float = 0.0,
        zones: tuple[tuple[float, float], ...] = ((1.0, 1.0), (3.0, 3.0)),
        zone_width: float = 0.3,
        start_spread: float = 0.2,
    ) -> None:
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        for name, value in (("max_push", max_push), ("zone_width", zone_width)):
            if not float(value) > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        for name, value in (
            ("noise_std", noise_std),
            ("effort", effort),
            ("start_spread", start_spread),
        ):
            if not float(value) >= 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if len(zones) < 1:
            raise ValueError("zones must contain at least one (centre, height) pair")
        self.horizon = int(horizon)
        self.max_push, self.noise_std = float(max_push), float(noise_std)
        self.effort, self.zone_width = float(effort), float(zone_width)
        self.zones = tuple((float(m), float(h)) for m, h in zones)
        self.start_spread = float(start_spread)
        self._state: torch.Tensor | None = None
        self._generator: torch.Generator | None = None
        self._step = 0

    # -- the model -------------------------------------------------------------------------------
    def push(self, params: torch.Tensor) -> torch.Tensor:
        """u = u_max tanh(ω), `n`."""
        return self.max_push * torch.tanh(params.to(torch.float64)[..., 0])

    def zone_reward(self, x: torch.Tensor) -> torch.Tensor:
        """r_F(x), same shape as ``x``."""
        out = torch.zeros_like(x, dtype=torch.float64)
        for m, h in self.zones:
            out = out + h * torch.exp(-((x - m) ** 2) / (2.0 * self.zone_width**2))
        return out

    # -- SequentialTask ----------------------------------------------------------------------------
    def reset(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        if int(n) < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        u = torch.rand(int(n), generator=generator, dtype=torch.float64)
        self._state = self.start_spread * (2.0 * u - 1.0)
        self._generator, self._step = generator, 0
        return self._state[:, None].clone()

    def step(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self._state is None or self._step >= self.horizon:
            raise RuntimeError("call reset() before step(); an episode has `horizon` steps")
        n = self._state.shape[0]
        if not isinstance(params, torch.Tensor) or params.shape != (n, 1):
            raise ValueError(f"params must have shape ({n}, 1)")
        u = self.push(params)
        noise = torch.randn(n, generator=self._generator, dtype=torch.float64)
        self._state = self._state + u + self.noise_std * noise
        self._step += 1
        return -self.effort * u**2, self._state[:, None].clone()

    def final_reward(self) -> torch.Tensor:
        if self._state is None or self._step != self.horizon:
            raise RuntimeError("final_reward() is paid after the last of the `horizon` steps")
        return self.zone_reward(self._state)

    # -- reference -----------------------------------------------------------------------------
    def optimal_value(self, grid: int = 601, actions: int = 301, quadrature: int = 21) -> float:
        """Optimal expected total reward E[Σ_k r_k + r_F] by backward dynamic programming.

        V_{K+1} = r_F; V_k(x) = max_u [−c u² + E_ν V_{k+1}(x + u + σν)] on a state grid (linear
        interpolation) with Gauss–Hermite quadrature over ν; the result averages V_1 over the
        start distribution. Accurate to about 1e-3 with the defaults.
        """
        lo = -self.start_spread - self.horizon * (self.max_push + 4 * self.noise_std) - 1.0
        hi = self.start_spread + self.horizon * (self.max_push + 4 * self.noise_std) + 1.0
        xs = torch.linspace(lo, hi, grid, dtype=torch.float64)
        us = torch.linspace(-self.max_push, self.max_push, actions, dtype=torch.float64)
        nodes, w = np.polynomial.hermite_e.hermegauss(quadrature)
        nodes = torch.from_numpy(nodes)
        w = torch.from_numpy(w / w.sum())
        value = self.zone_reward(xs)
        for _ in range(self.horizon):
            nxt = xs[:, None, None] + us[None, :, None] + self.noise_std * nodes  # `G x U x Q`
            expected = (_interp(xs, value, nxt) * w).sum(-1)
            value = (expected - self.effort * us**2).amax(1)
        if self.start_spread == 0:
            return float(_interp(xs, value, torch.zeros(1, dtype=torch.float64)))
        starts = torch.linspace(-self.start_spread, self.start_spread, 401, dtype=torch.float64)
        return float(_interp(xs, value, starts).mean())


def _interp(xs: torch.Tensor, values: torch.Tensor, at: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of ``values`` on the uniform grid ``xs`` (clamped at the ends)."""
    h = float(xs[1] - xs[0])
    pos = ((at - xs[0]) / h).clamp(0, len(xs) - 1 - 1e-9)
    i = pos.floor().long()
    t = pos - i
    return values[i] * (1 - t) + values[(i + 1).clamp_max(len(xs) - 1)] * t


def __getattr__(name: str):
    if name == "OpenLoopTask":
        import warnings

        from .wrappers import OpenLoopTask

        warnings.warn(
            "torchreps.envs.sequential_toy.OpenLoopTask moved to torchreps.envs.wrappers "
            "(also torchreps.envs.OpenLoopTask); the old path goes away in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return OpenLoopTask
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
