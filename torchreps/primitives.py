"""Dynamic Movement Primitives for hitting movements (Kober et al. 2010, as in the seed paper).

Per joint, a spring-damper transformation system with a moving goal is driven by a phase ``x``:

    τ ẋ = −α_x x,   x(0) = 1
    τ ż = α_z (β_z (g_m(t) − y) + τ ġ − z) + f(x),   τ ẏ = z
    g_m(t) = g − ġ (T − t)
    f(x) = x Σ_j ψ_j(x) v_j / Σ_j ψ_j(x),   ψ_j(x) = exp(−h_j (x − c_j)²)

(Kober et al., "Movement templates for learning of hitting and batting", ICRA 2010; Ijspeert et
al., Neural Computation 2013.) The goal g is reached with the velocity ġ at the end of the
movement T; ġ = 0 gives the standard point-to-point DMP.

Time scaling. The user-facing ``tau`` is dimensionless: the movement lasts ``T = tau *
duration`` seconds and the time constant of the equations above is that same ``T`` (so
``x(T) = exp(−α_x)``, 0.01 by default). All samples of a batch share one fixed time grid
``t_k = k dt`` covering ``horizon`` seconds (default ``duration``). When a sample's movement
ends before the end of the grid (``tau * duration < horizon``) the system keeps running with the
goal frozen at ``g`` and goal velocity 0, i.e. a critically damped braking phase that starts at
``(g, ġ)`` and settles within ``ġ T / (e α_z / 2)`` of ``g``: a follow-through, as a hitting
movement needs (position, velocity continuous; the acceleration jumps at ``T``; the forcing
term keeps fading with x). A movement longer than the grid is simply cut at the end of the grid.

Shape and goal. As in the seed paper's hitting DMPs the forcing term is not scaled by
``g − y(0)``: imitated weights
reproduce the demonstration for its own start and goal, and moving g (or ġ) by Δ adds the
unforced spring-damper's response to Δ, whose velocity peaks near ``4.6 Δ / T`` right after the
start. Keep explored goals near the demonstration's, or rescale the weights per sample (they
may be batched, `*B x D x n_basis`).

Integration. With ``y = r(t) + e(t)``, ``r`` the piecewise-linear reference (``g_m`` before,
``g`` after ``T``) and ``u = f/τ²``, the error obeys the linear ODE
``ë = −K e − D ė + u`` with ``K = α_z β_z / τ²``, ``D = α_z / τ``. Its homogeneous part is
evaluated in closed form, ``exp(A t) = e^{μt}(C(t) I + S(t)(A − μI))`` with ``μ = −D/2``, so
the unforced movement is exact to round-off at every grid point. The forcing part is the
convolution of ``u`` with the impulse responses of the same system. In normalised time
``s = t/τ`` that response does not depend on τ, so it is tabulated once per DMP for every basis
function on a fine grid (FFT convolution with Euler–Maclaurin end corrections, fourth order)
and looked up with cubic Hermite interpolation (about 1e-10 relative error). No time-stepping
loop; everything is a tensor op over ``(*B, T, D)`` and differentiable w.r.t. start state, g,
ġ, τ and the weights.

Cost. In normalised time the unforced solution is also τ-free: positions and scaled
derivatives ``τ^j y^{(j)}`` are ``Φ(s) Z`` with seven features Φ per time step and a `7 x kD`
matrix Z per sample (its start state and goal), one batched GEMM. The forced part is one
sparse-times-dense product (four weighted table rows per output row; an ``embedding_bag``
when it is differentiated). With shared weights and nothing differentiated (execution, the
common case) the unforced part joins that product as four more entries per output row, so
the result is one pass. It is written once into a `*B x T x k x D` tensor whose views are
returned; this matters on CPU, where large fresh temporaries cost more in page faults than the
arithmetic on them.
"""

from __future__ import annotations

import math
import warnings
import weakref

import torch
from torch import Tensor, nn

from .layout import ParamLayout  # re-exported: tasks build ω layouts next to their DMPs

__all__ = ["DMP", "ParamLayout"]


class DMP(nn.Module):
    """Batched hitting DMP for ``n_dofs`` joints on a fixed time grid (the seed paper's DMPs).

    Args:
        n_dofs: Number of joints D.
        n_basis: Number of Gaussian basis functions per joint (≥ 2).
        duration: Nominal movement duration in seconds (the movement lasts ``tau * duration``).
        dt: Time step of the output grid in seconds.
        horizon: Length of the output grid in seconds (default ``duration``); the grid is
            ``t_k = k dt``, ``k = 0 .. round(horizon / dt)``.
        alpha_z: Spring-damper gain α_z (default 25).
        beta_z: Spring gain β_z (default α_z / 4: critically damped).
        alpha_x: Phase decay α_x (default ln 100, so x(T) = 0.01).
        width_scale: Basis widths are ``h_j = width_scale / (c_{j+1} − c_j)²``.
        weights: Default shape weights `D x n_basis`, used when ``trajectory`` gets none
            (zeros if not given).
        dtype: Floating dtype of all computations (default float64).
        device: Device of the buffers.

    Buffers:
        times: `T` grid times. centers: `n_basis` phase centres c_j (equally spaced in time).
        widths: `n_basis` h_j. weights: `D x n_basis` default shape weights v (set it, e.g.
        ``dmp.weights = dmp.imitate(demo)``, or pass weights per call).
        response: `4 x S x n_basis` tabulated normalised responses (not in the state dict;
        about 7 MB for 25 basis functions). unforced_map: `7 x 3 x 4` constant map from the
        unforced features to (order, state vector), see :meth:`_unforced_features`.

    Accuracy: unforced movements are exact (closed form); the forced part agrees with a
    DOP853 solution of the ODE to about 1e-9 of its size (see the tests).
    """

    times: Tensor
    centers: Tensor
    widths: Tensor
    weights: Tensor

    def __init__(
        self,
        n_dofs: int,
        n_basis: int,
        duration: float,
        dt: float,
        *,
        horizon: float | None = None,
        alpha_z: float = 25.0,
        beta_z: float | None = None,
        alpha_x: float | None = None,
        width_scale: float = 1.0,
        weights: Tensor | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        if not isinstance(n_dofs, int) or n_dofs < 1:
            raise ValueError(f"n_dofs: expected a positive int, got {n_dofs!r}")
        if not isinstance(n_basis, int) or n_basis < 2:
            raise ValueError(f"n_basis: expected an int >= 2, got {n_basis!r}")
        if not 0 < duration < math.inf:
            raise ValueError(f"duration: expected finite and > 0 seconds, got {duration!r}")
        if not 0 < dt <= duration:
            raise ValueError(f"dt: expected 0 < dt <= duration, got {dt!r}")
        horizon = duration if horizon is None else horizon
        if not dt <= horizon < math.inf:
            raise ValueError(f"horizon: expected finite and >= dt, got {horizon!r}")
        if not 0 < alpha_z < math.inf:
            raise ValueError(f"alpha_z: expected finite and > 0, got {alpha_z!r}")
        beta_z = alpha_z / 4.0 if beta_z is None else beta_z
        if not 0 < beta_z < math.inf:
            raise ValueError(f"beta_z: expected finite and > 0, got {beta_z!r}")
        alpha_x = math.log(100.0) if alpha_x is None else alpha_x
        if not 0 < alpha_x < math.inf:
            raise ValueError(f"alpha_x: expected finite and > 0, got {alpha_x!r}")
        if not 0 < width_scale < math.inf:
            raise ValueError(f"width_scale: expected finite and > 0, got {width_scale!r}")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype: expected a floating dtype, got {dtype}")

        self.n_dofs = n_dofs
        self.n_basis = n_basis
        self.duration = float(duration)
        self.dt = float(dt)
        self.horizon = float(horizon)
        self.n_steps = round(self.horizon / self.dt) + 1
        self.alpha_z = float(alpha_z)
        self.beta_z = float(beta_z)
        self.alpha_x = float(alpha_x)
        self.width_scale = float(width_scale)
        # ω̄² τ² = D²/4 − K: its sign fixes the damping regime for every τ.
        self._omega_bar_sq = self.alpha_z**2 / 4.0 - self.alpha_z * self.beta_z

        kw = {"dtype": dtype, "device": device}
        self.register_buffer("times", torch.arange(self.n_steps, **kw) * self.dt)
        # c_j = exp(−α_x j / (n − 1)): centres equally spaced in time over [0, T].
        centers = torch.exp(-self.alpha_x * torch.linspace(0.0, 1.0, n_basis, **kw))
        gaps = (centers[:-1] - centers[1:]).abs()
        gaps = torch.cat([gaps, gaps[-1:]])
        self.register_buffer("centers", centers)
        self.register_buffer("widths", self.width_scale / gaps**2)
        if weights is None:
            weights = torch.zeros(n_dofs, n_basis, **kw)
        else:
            weights = self._check_weights(torch.as_tensor(weights, **kw), "weights")
            if not bool(torch.isfinite(weights).all()):
                raise ValueError("weights: expected finite values")
        self.register_buffer("weights", weights)
        self._build_response_tables()
        self._rows_cache = None  # see _hermite_rows
        self.register_buffer("unforced_map", self._unforced_map().to(**kw), persistent=False)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_rows_cache"] = None  # weak references do not pickle; rebuilt on first use
        return state

    def extra_repr(self) -> str:
        return (
            f"n_dofs={self.n_dofs}, n_basis={self.n_basis}, duration={self.duration}, "
            f"dt={self.dt}, horizon={self.horizon}, alpha_z={self.alpha_z}, "
            f"beta_z={self.beta_z}, alpha_x={self.alpha_x:.4g}"
        )

    # ------------------------------------------------------------------ helpers

    @property
    def dtype(self) -> torch.dtype:
        return self.times.dtype

    @property
    def device(self) -> torch.device:
        return self.times.device

    def _check_weights(self, w: Tensor, name: str) -> Tensor:
        if w.shape[-2:] != (self.n_dofs, self.n_basis):
            raise ValueError(
                f"{name}: expected shape (*B, {self.n_dofs}, {self.n_basis}), got {tuple(w.shape)}"
            )
        return w

    def _as(self, value, name: str) -> Tensor:
        t = torch.as_tensor(value, dtype=self.dtype, device=self.device)
        if t.ndim == 0 or t.shape[-1] not in (1, self.n_dofs):
            raise ValueError(f"{name}: expected shape (*B, {self.n_dofs}), got {tuple(t.shape)}")
        return t

    def phase(self, tau: Tensor | float = 1.0) -> Tensor:
        """Phase ``x(t_k) = exp(−α_x t_k / (tau · duration))``; shape `*B x T`."""
        tau = torch.as_tensor(tau, dtype=self.dtype, device=self.device)
        _check_tau(tau)
        return torch.exp(-self.alpha_x * self.times / (tau[..., None] * self.duration))

    def basis(self, x: Tensor) -> Tensor:
        """Normalised, phase-gated regressors ``x ψ_j(x) / Σ_i ψ_i(x)``; `*S x n_basis`."""
        # log-sum-exp normalisation: stable even where every ψ_j underflows.
        return x[..., None] * torch.softmax(self._log_psi(x), dim=-1)

    def forcing(self, s: Tensor, weights: Tensor) -> Tensor:
        """Forcing term ``f(x) = x Σ_j ψ_j(x) v_j / Σ_j ψ_j(x)`` at ``x = exp(−α_x s)``.

        Args:
            s: normalised times ``t / τ`` (seconds over seconds), `*B x T`.
            weights: shape weights v, `*B x D x n_basis`.

        Returns:
            `*B x T x D`.
        """
        weights = self._check_weights(torch.as_tensor(weights, dtype=self.dtype), "weights")
        x = torch.exp(-self.alpha_x * s)
        return self.basis(x) @ weights.transpose(-1, -2)

    def _log_psi(self, x: Tensor) -> Tensor:
        """``log ψ_j(x) = −h_j (x − c_j)²``; `*S x n_basis`."""
        return (x[..., None] - self.centers).square_().mul_(-self.widths)

    # ------------------------------------------------------------------ rollout

    def trajectory(
        self,
        start_pos: Tensor,
        start_vel: Tensor,
        goal: Tensor,
        goal_vel: Tensor,
        tau: Tensor | float,
        weights: Tensor | None = None,
        *,
        acceleration: bool = True,
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """Positions, velocities and accelerations of the DMP on the grid :attr:`times`.

        Args:
            start_pos: y(0), `*B x D`. start_vel: ẏ(0), `*B x D`.
            goal: final position g, `*B x D`. goal_vel: final velocity ġ, `*B x D`.
            tau: dimensionless time scale, `*B`, `*B x 1` or a float; the movement ends at
                ``T = tau · duration`` seconds (see the module docstring for ``t > T``).
            weights: shape weights v, `*B x D x n_basis` (default: :attr:`weights`).
            acceleration: also compute the accelerations (``False`` saves a third of the work
                when only positions and velocities are needed, e.g. for execution).

        Returns:
            ``(pos, vel, acc)``, each `*B x T x D` with ``T = n_steps`` (``acc`` is ``None``
            when ``acceleration=False``). Leading dimensions of all arguments are broadcast.
            A non-finite start, goal or weight of one sample gives non-finite rows of that
            sample only (a batch of explored parameters may hold a few; the tasks pay them a
            penalty); ``tau`` must be finite and positive.
            The three are views of one `*B x T x k x D` tensor (k = 3, or 2 without
            accelerations): position and velocity of a time step lie next to each other in
            memory, as a controller's targets ``[q_des, qd_des]`` do.
        """
        y0 = self._as(start_pos, "start_pos")
        yd0 = self._as(start_vel, "start_vel")
        g = self._as(goal, "goal")
        gd = self._as(goal_vel, "goal_vel")
        tau = torch.as_tensor(tau, dtype=self.dtype, device=self.device)
        if tau.ndim > 0 and tau.shape[-1] == 1:
            tau = tau[..., 0]
        _check_tau(tau)
        v = (
            self.weights
            if weights is None
            else self._check_weights(
                torch.as_tensor(weights, dtype=self.dtype, device=self.device), "weights"
            )
        )
        shapes = {
            "start_pos": y0.shape[:-1],
            "start_vel": yd0.shape[:-1],
            "goal": g.shape[:-1],
            "goal_vel": gd.shape[:-1],
            "tau": tau.shape,
            "weights": v.shape[:-2],
        }
        try:
            batch = torch.broadcast_shapes(*shapes.values())
        except RuntimeError as err:
            batches = ", ".join(f"{k} {tuple(s)}" for k, s in shapes.items())
            raise ValueError(f"the batch shapes do not broadcast: {batches}") from err
        k = 3 if acceleration else 2
        n_t, n_d = self.n_steps, self.n_dofs

        # Everything is computed in normalised time s = t/τ (τ in seconds), where the system
        # Y'' = −K̄ (Y − r) − D̄ (Y' − r') + f, K̄ = α_z β_z, D̄ = α_z, does not depend on τ;
        # derivative j is scaled by τ^{-j} at the end. Per sample, the state vectors
        # X = [g, Δ = y0 − g, V = τ ẏ0, G = τ ġ] (*B x 4 x D) enter linearly.
        tau_s = tau * self.duration  # *Bτ
        s = self.times / tau_s[..., None]  # *Bτ x T
        # τ's batch takes part: a batch of time scales with one start and goal is a batch.
        y0, yd0, g, gd, ts = torch.broadcast_tensors(y0, yd0, g, gd, tau_s[..., None])
        x_state = torch.stack([g, y0 - g, ts * yd0, ts * gd], dim=-2)
        # Unforced part = Φ(s) @ Z with the τ-free features Φ (*Bτ x T x 7, see
        # _unforced_features) and Z = map ⊗ X: *B x 7 x kD (orders k, joints D).
        z = torch.einsum("fjm,...md->...fjd", self.unforced_map[:, :k], x_state)
        z = z.reshape(*z.shape[:-2], k * n_d)
        differentiated = torch.is_grad_enabled() and any(
            x.requires_grad for x in (y0, yd0, g, gd, tau, v)
        )
        if v.ndim == 2 and not differentiated:
            # Shared weights, nothing differentiated: forced and unforced part in one sparse
            # product (no Φ, no forced temporary, no second pass to add them).
            n = math.prod(batch)
            s_all = s.expand(*batch, n_t).reshape(n, n_t)
            out = self._shared_weights_sum(s_all, k, v, z.reshape(n, 7, k * n_d))
            return self._to_seconds(out.view(*batch, n_t, k, n_d), tau_s, acceleration)

        phi = self._unforced_features(s)
        forced = None  # *B' x T x kD
        if weights is not None or bool(torch.any(v != 0)):
            if v.ndim == 2:  # shared weights: contract the tables first (C = D)
                forced = self._interpolate_response(s, k, v)
            else:  # per-sample weights: interpolate the basis responses (C = n_basis)
                resp = self._interpolate_response(s, k, None)  # *Bτ x T x k nb
                resp = resp.reshape(*s.shape[:-1], n_t * k, self.n_basis)
                forced = resp @ v.transpose(-1, -2)
                forced = forced.reshape(*forced.shape[:-2], n_t, k * n_d)

        full = (*batch, n_t, k * n_d)
        if forced is not None and forced.shape == full:
            # out = forced + Φ Z, accumulated in place into the fresh forced tensor.
            n = math.prod(batch)
            out = forced.view(n, n_t, k * n_d).baddbmm_(
                phi.expand(*batch, n_t, 7).reshape(n, n_t, 7),
                z.expand(*batch, 7, k * n_d).reshape(n, 7, k * n_d),
            )
        else:
            out = phi @ z
            if forced is not None:
                out = out + forced
            if out.shape != full:
                out = out.expand(full).clone()
        return self._to_seconds(out.view(*batch, n_t, k, n_d), tau_s, acceleration)

    @staticmethod
    def _to_seconds(
        out: Tensor, tau_s: Tensor, acceleration: bool
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """``(pos, vel, acc)`` views of ``out`` (`*B x T x k x D`, normalised time), its
        derivative j scaled in place by ``τ^{-j}`` (τ in seconds)."""
        k = out.shape[-2]
        inv_tau = 1.0 / tau_s
        scale = torch.stack([inv_tau, inv_tau * inv_tau][: k - 1], dim=-1)[..., None, :, None]
        out[..., 1:, :].mul_(scale)
        pos, vel = out[..., 0, :], out[..., 1, :]
        acc = out[..., 2, :] if acceleration else None
        return pos, vel, acc

    def _unforced_features(self, s: Tensor) -> Tensor:
        """τ-free features of the exact unforced solution at normalised times; `*S x T x 7`.

        With ``(c0, c1)`` the transition coefficients of :func:`_transition` (τ = 1) at
        ``σ = s`` while moving (``s ≤ 1``) and ``σ = s − 1`` while braking:

        - moving, reference ``r = g + G (s − 1)``: the error ``E = Y − r`` starts at
          ``(Δ + G, V − G)``, so ``E = c0 m0 + c1 m1`` with ``m0 = Δ + G``, ``m1 = V − G``;
        - braking, reference g: the error restarts at ``s = 1`` from
          ``(E(1), E'(1) + G)`` = ``(P m0 + Q m1, −K̄ Q m0 + (P − D̄ Q) m1 + G)``,
          ``P = c0(1)``, ``Q = c1(1)``.

        In both phases ``E' = −K̄ c1 ·(first) + (c0 − D̄ c1) ·(second)`` and
        ``E'' = −K̄ E − D̄ E'`` (no forcing), so ``Y, Y', Y''`` are linear in the features
        ``[c0 μ, c1 μ, c0 (1−μ), c1 (1−μ), min(s − 1, 0), μ, 1]`` (μ = 1 while moving) with
        the constant coefficients :attr:`unforced_map` (`7 x 3 x 4`: feature, order, X).
        """
        c0, c1, ramp, moving = self._unforced_terms(s)
        moving = moving.to(s.dtype)
        c0m, c1m = c0 * moving, c1 * moving
        return torch.stack([c0m, c1m, c0 - c0m, c1 - c1m, ramp, moving, torch.ones_like(s)], dim=-1)

    def _unforced_terms(self, s: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(c0, c1, min(s − 1, 0), s ≤ 1)`` at normalised times ``s``, the transition
        coefficients taken at ``σ = s`` while moving and ``σ = s − 1`` while braking (see
        :meth:`_unforced_features`); the last one bool."""
        s_1 = s - 1.0
        ramp = torch.clamp(s_1, max=0.0)  # s − 1 while moving, 0 after
        moving = s <= 1.0
        sigma = torch.where(moving, s, s_1)  # s while moving, s − 1 after
        c0, c1 = _transition(sigma, self.alpha_z, self.beta_z, 1.0, self._omega_bar_sq)
        return c0, c1, ramp, moving

    def _unforced_map(self) -> Tensor:
        """The constant `7 x 3 x 4` map (features -> order, X) of :meth:`_unforced_coefficients`."""
        kb, db = self.alpha_z * self.beta_z, self.alpha_z
        c0_1, c1_1 = (
            float(c)
            for c in _transition(
                torch.ones((), dtype=torch.float64),
                self.alpha_z,
                self.beta_z,
                1.0,
                self._omega_bar_sq,
            )
        )
        # Direction vectors over (Δ, V, G): moving and braking phase.
        m_move = torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, -1.0]], dtype=torch.float64)
        e1 = c0_1 * m_move[0] + c1_1 * m_move[1]
        ed1 = -kb * c1_1 * m_move[0] + (c0_1 - db * c1_1) * m_move[1]
        m_brake = torch.stack([e1, ed1 + torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)])
        # (first, second) amplitudes per order as (c0, c1) coefficients: E, E', E''.
        amp_c0 = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-kb, -db]], dtype=torch.float64)
        amp_c1 = torch.tensor(
            [[0.0, 1.0], [-kb, -db], [db * kb, db * db - kb]], dtype=torch.float64
        )
        w = torch.zeros(7, 3, 4, dtype=torch.float64)
        for row, (amp, m) in enumerate(
            [(amp_c0, m_move), (amp_c1, m_move), (amp_c0, m_brake), (amp_c1, m_brake)]
        ):
            w[row, :, 1:] = amp @ m
        w[4, 0, 3] = 1.0  # position ramp G (s − 1) while moving
        w[5, 1, 3] = 1.0  # reference velocity G while moving
        w[6, 0, 0] = 1.0  # position: + g
        return w

    def _shared_weights_sum(self, s: Tensor, k: int, v: Tensor, z: Tensor) -> Tensor:
        """``F(s) + Φ(s) Z`` for shared weights v (`D x n_basis`): `N x T x kD` at the
        normalised times ``s`` (`N x T`), ``z`` the samples' `N x 7 x kD` unforced
        coefficients; forward only.

        Both parts are weighted sums of rows, so one sparse `NT x (4 n + 8 N)` matrix times one
        table computes them in a single pass: the Hermite rows of :meth:`_interpolate_response`
        (weights ``1, ρ, ρ², ρ³``) followed by eight rows per sample. Of the seven features
        ``[c0 μ, c1 μ, c0 (1−μ), c1 (1−μ), min(s − 1, 0), μ, 1]`` at most four are nonzero at
        one time: ``c0``, ``c1``, the ramp and 1, on the rows of the moving phase (``c0 μ``,
        ``c1 μ``, ramp, and the sum of the ``μ`` and ``1`` rows) or of the braking phase
        (``c0 (1−μ)``, ``c1 (1−μ)``, ramp, whose weight is then 0, and the ``1`` row). Eight
        entries per output row, against a second pass over the output for ``Φ Z``.
        """
        n, n_t = s.shape
        rows, n_rows, i, rho = self._knots(s, k, v)
        c0, c1, ramp, moving = self._unforced_terms(s)
        rho2 = rho * rho
        one = torch.ones_like(rho)
        weights = torch.stack([one, rho, rho2, rho2 * rho, c0, c1, ramp, one], dim=-1)
        # Row of each sample's block: c0 μ, c1 μ, c0 (1−μ), c1 (1−μ), ramp, μ, 1, μ + 1.
        braking = (~moving).to(torch.int32)
        block = 4 * n_rows + 8 * torch.arange(n, dtype=torch.int32, device=s.device)[:, None]
        c_row = block + 2 * braking
        hermite = [i + m * n_rows for m in range(4)]
        sample = [c_row, c_row + 1, block.expand(n, n_t) + 4, block + 7 - braking]
        bags = torch.stack(hermite + sample, dim=-1)
        coefficients = torch.cat([z, z[:, 5:6] + z[:, 6:7]], dim=1).reshape(8 * n, -1)
        table = torch.cat([rows, coefficients])
        out = _bag_product(bags.view(n * n_t, 8), weights.view(n * n_t, 8), table)
        return out.view(n, n_t, -1)

    def _interpolate_response(self, s: Tensor, k: int, v: Tensor | None) -> Tensor:
        """Forced error and its first k − 1 s-derivatives at ``s``; `*S x T x kC`.

        Cubic Hermite interpolation of :attr:`response` (values and slopes at the knots) in
        monomial form: on ``[s_i, s_{i+1}]``, ``F(s_i + ρ Δs) = a0 + a1 ρ + a2 ρ² + a3 ρ³``
        with ``a0 = F_i``, ``a1 = Δs F'_i``, ``a2 = 3 (F_{i+1} − F_i) − Δs (2 F'_i + F'_{i+1})``,
        ``a3 = 2 (F_i − F_{i+1}) + Δs (F'_i + F'_{i+1})``. The coefficient rows of the knots
        are stacked into one `4 (S − 1) x kC` table (:meth:`_hermite_rows`) and every output is
        one weighted sum of four rows (weights ``ρ^m``): one sparse `N x 4 (S − 1)` matrix
        times the table (:func:`_bag_product`; ``embedding_bag`` where autograd needs it), a
        single pass, no full-size temporaries. With shared weights v
        (`D x n_basis`) the responses are contracted with v first (C = D); without,
        C = n_basis.
        """
        rows, n_rows, i, rho = self._knots(s, k, v)
        rho = rho.reshape(-1, 1)
        step = torch.arange(4, dtype=torch.int32, device=s.device) * n_rows
        bags = i.reshape(-1, 1) + step  # N x 4 rows: a0..a3 of knot i
        rho2 = rho * rho
        powers = torch.cat([torch.ones_like(rho), rho, rho2, rho2 * rho], dim=-1)
        if torch.is_grad_enabled() and (powers.requires_grad or rows.requires_grad):
            out = nn.functional.embedding_bag(bags, rows, per_sample_weights=powers, mode="sum")
        else:
            out = _bag_product(bags, powers, rows)
        return out.view(*s.shape, -1)

    def _knots(self, s: Tensor, k: int, v: Tensor | None) -> tuple[Tensor, int, Tensor, Tensor]:
        """``(rows, n, i, ρ)`` for normalised times ``s``: the Hermite rows of the knots used
        (:meth:`_hermite_rows`, n intervals), each time's interval i (int32) and its position ρ in
        it (differentiable in s)."""
        n_knots = self.response.shape[1]
        pos = s / self._ds  # *S x T
        n_used = min(n_knots, math.ceil(float(pos.detach().max())) + 2)
        rows, n_rows = self._hermite_rows(k, v, n_used)
        i = torch.clamp(pos.detach().floor(), 0, n_used - 2).to(torch.int32)  # int32: faster
        rho = pos - i
        if n_used == n_knots:  # past the end of the tables the response is 0: the last knot
            rho = torch.where(pos >= n_used - 1, torch.ones_like(pos), rho)
        return rows, n_rows, i, rho

    def _hermite_rows(self, k: int, v: Tensor | None, n_used: int) -> tuple[Tensor, int]:
        """Hermite coefficient rows of :meth:`_interpolate_response` for the first ``n_used``
        knots: ``(rows, n)``, rows `4 n x kC` with ``n ≥ n_used − 1`` intervals.

        Row ``m n + i`` holds ``a_m`` of knot interval i for the orders 0..k−1. They depend
        only on the tables, k and the shared weights, so the last ones are kept and reused
        while those are the same tensors, unmodified (checked by identity and in-place
        version counter) and cover the knots asked for; weights that take part in autograd
        are never cached.
        """
        table = self.response  # 4 x S x n_basis
        cacheable = v is None or not (v.requires_grad and torch.is_grad_enabled())
        hit = self._rows_cache
        if cacheable and hit is not None:
            k_c, table_c, table_version, v_c, v_version, rows = hit
            if (
                k_c == k
                and table_c() is table
                and table_version == table._version
                and (v_c is None if v is None else v_c is not None and v_c() is v)
                and (v is None or v_version == v._version)
                and rows.shape[0] // 4 >= n_used - 1
            ):
                return rows, rows.shape[0] // 4
        resp = table[: k + 1, :n_used]  # k+1 x S' x n_basis
        if v is not None:
            resp = resp @ v.transpose(-1, -2)  # k+1 x S x D
        f0, f1 = resp[:k, :-1], resp[:k, 1:]  # values of orders 0..k-1 at knots i, i+1
        d0, d1 = self._ds * resp[1:, :-1], self._ds * resp[1:, 1:]  # Δs x slopes
        diff = f1 - f0
        coeffs = torch.stack(
            [f0, d0, 3.0 * diff - 2.0 * d0 - d1, -2.0 * diff + d0 + d1]
        )  # 4 x k x S'-1 x C
        rows = coeffs.transpose(1, 2).reshape(4 * (n_used - 1), -1)  # (m, knot) x kC
        if cacheable:
            v_ref = None if v is None else weakref.ref(v)
            v_version = None if v is None else v._version
            self._rows_cache = (k, weakref.ref(table), table._version, v_ref, v_version, rows)
        return rows, n_used - 1

    def _build_response_tables(self) -> None:
        """Responses of the normalised system to each basis function, on a fine grid.

        In normalised time ``s = t/τ`` the forced error ``E(s) = e_f(τ s)`` obeys
        ``E'' = −α_z β_z E − α_z E' + f(s)``, independent of τ (this is what makes τ a pure
        temporal scaling). Its response to each regressor ``φ_j(s) = x ψ_j / Σ ψ`` with zero
        initial state is tabulated once at ``s_i = i Δs`` with the fourth-order convolution
        of :func:`_convolve`, together with its first three derivatives (from the ODE); buffer
        ``response``: `4 x S x n_basis`. Trajectories interpolate it with cubic Hermite
        splines (error ``O(Δs⁴)``, about 1e-10 relative with the defaults). Beyond ``s_max``
        the response is below ``e^{−40}`` of its size and is taken as 0.
        """
        az, bz, ax = self.alpha_z, self.beta_z, self.alpha_x
        om = math.sqrt(abs(self._omega_bar_sq))
        slow = az / 2 - om if self._omega_bar_sq > 0 else az / 2  # slowest decay rate
        fast = az / 2 + om
        s_max = 1.0 + 40.0 / min(ax, slow)
        ds = min(1.0 / (40.0 * (self.n_basis - 1)), 0.02 / fast)
        n = math.ceil(s_max / ds) + 2
        if n * self.n_basis > 20_000_000:  # > 640 MB of tables
            raise ValueError(
                f"beta_z, alpha_x, n_basis: response tables would need {n} x {self.n_basis} "
                "knots (slowly decaying or very narrow responses); use beta_z closer to "
                "alpha_z / 4, a larger alpha_x or fewer basis functions"
            )
        kw64 = {"dtype": torch.float64, "device": "cpu"}
        s = torch.arange(n, **kw64) * ds
        centers, widths = self.centers.to(**kw64), self.widths.to(**kw64)

        # Regressors φ_j = x w_j, w = softmax(L), L_j = −h_j (x − c_j)², and their s-derivative
        # dφ_j/ds = −α_x x (w_j + x w_j (L_j' − Σ_k w_k L_k')), L_j' = −2 h_j (x − c_j).
        x = torch.exp(-ax * s)[:, None]  # S x 1
        w = torch.softmax(-widths * (x - centers) ** 2, dim=-1)
        dlog = -2.0 * widths * (x - centers)
        phi = x * w  # S x n_basis
        dphi = -ax * x * (w + x * w * (dlog - (w * dlog).sum(-1, keepdim=True)))
        k0, k1 = _transition(s, az, bz, 1.0, self._omega_bar_sq)
        K, D = az * bz, az
        y, dy = _convolve(torch.stack([k1, k0 - D * k1]), phi, ds, K, D)
        ddy = phi - K * y - D * dy
        dddy = dphi - K * dy - D * ddy
        table = torch.stack([y, dy, ddy, dddy])  # 4 x S x n_basis
        self._ds = ds
        self.register_buffer("response", table.to(self.times), persistent=False)

    # ------------------------------------------------------------------ imitation

    def imitate(
        self,
        positions: Tensor,
        dt: float | None = None,
        velocities: Tensor | None = None,
        accelerations: Tensor | None = None,
        ridge: float = 1e-10,
    ) -> Tensor:
        """Shape weights that reproduce a demonstration (least squares on the forcing target).

        The demonstration ``y(t_k)``, ``t_k = k dt``, k = 0 .. N − 1, defines the movement:
        ``T = (N − 1) dt`` (so ``tau = T / duration``), ``g = y(T)``, ``ġ = ẏ(T)``, start
        state ``(y(0), ẏ(0))``. The forcing target is the transformation system solved for f,

            f_target = τ² ÿ − α_z (β_z (g_m − y) + τ ġ − τ ẏ),

        and ``v = argmin Σ_k ‖f_target(t_k) − Φ(x_k) v‖² + ridge ‖v‖²`` per joint.
        Reproduce with ``trajectory(y(0), ẏ(0), g, ġ, tau=T / duration, weights=v)`` on a DMP
        with ``dt`` equal to the demonstration's.

        Args:
            positions: demonstration `*B x N x D` (N ≥ 3).
            dt: its sample time (default: this DMP's ``dt``).
            velocities, accelerations: `*B x N x D` (default: second-order finite differences).
            ridge: Tikhonov term, relative to the mean diagonal of ΦᵀΦ.

        Returns:
            Weights `*B x D x n_basis`.
        """
        y = torch.as_tensor(positions, dtype=self.dtype, device=self.device)
        if y.ndim < 2 or y.shape[-1] != self.n_dofs or y.shape[-2] < 3:
            raise ValueError(
                f"positions: expected shape (*B, N >= 3, {self.n_dofs}), got {tuple(y.shape)}"
            )
        if not bool(torch.isfinite(y).all()):
            raise ValueError("positions: expected finite values")
        dt = self.dt if dt is None else float(dt)
        if not 0 < dt < math.inf:
            raise ValueError(f"dt: expected finite and > 0, got {dt!r}")
        if ridge < 0:
            raise ValueError(f"ridge: expected >= 0, got {ridge!r}")
        n = y.shape[-2]
        if velocities is None:
            yd = torch.gradient(y, spacing=dt, dim=-2, edge_order=2)[0]
        else:
            yd = torch.as_tensor(velocities, dtype=self.dtype, device=self.device)
        if accelerations is None:
            ydd = torch.gradient(yd, spacing=dt, dim=-2, edge_order=2)[0]
        else:
            ydd = torch.as_tensor(accelerations, dtype=self.dtype, device=self.device)
        for name, a in (("velocities", yd), ("accelerations", ydd)):
            if a.shape != y.shape:
                raise ValueError(f"{name}: expected shape {tuple(y.shape)}, got {tuple(a.shape)}")
            if not bool(torch.isfinite(a).all()):
                raise ValueError(f"{name}: expected finite values")

        tau_s = (n - 1) * dt
        t = torch.arange(n, dtype=self.dtype, device=self.device)[:, None] * dt  # N x 1
        g, gd = y[..., -1:, :], yd[..., -1:, :]
        g_m = g - gd * (tau_s - t)
        az, bz = self.alpha_z, self.beta_z
        f_target = tau_s**2 * ydd - az * (bz * (g_m - y) + tau_s * gd - tau_s * yd)  # *B x N x D

        phi = self.basis(torch.exp(-self.alpha_x * t[:, 0] / tau_s))  # N x n_basis
        gram = phi.T @ phi
        lam = ridge * gram.diagonal().mean()
        gram = gram + lam * torch.eye(self.n_basis, dtype=self.dtype, device=self.device)
        rhs = phi.T @ f_target  # *B x n_basis x D
        w = torch.linalg.solve(gram, rhs)
        return w.transpose(-1, -2)


def _check_tau(tau: Tensor) -> None:
    """Raises ``ValueError`` unless every time scale is finite and > 0 (NaN fails both)."""
    if not bool(torch.all((tau > 0) & (tau < math.inf))):
        raise ValueError("tau: expected finite, strictly positive time scales")


def _bag_product(bags: Tensor, weights: Tensor, rows: Tensor) -> Tensor:
    """``out[i] = Σ_m weights[i, m] rows[bags[i, m]]`` (`N x C`), the sums of ``embedding_bag``
    in ``"sum"`` mode, as one sparse `N x R` matrix (CSR, row i's entries at the ``M`` slots
    ``M i .. M i + M − 1``) times the `R x C` rows: through the sparse BLAS, about half
    ``embedding_bag``'s time on CPU for 64k outputs. Forward only: through it, forward and
    backward took about 40× as long as through ``embedding_bag`` (B = 64, T = 501, D = 7 with
    per-episode weights), so differentiable calls use that.
    """
    n, m = bags.shape
    crow = torch.arange(0, m * n + 1, m, dtype=bags.dtype, device=bags.device)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Sparse CSR tensor support is in beta")
        matrix = torch.sparse_csr_tensor(
            crow,
            bags.reshape(-1),
            weights.reshape(-1),
            size=(n, rows.shape[0]),
            check_invariants=False,  # valid by construction
        )
    # addmm with β = 0 ignores its input (a broadcast zero) and writes one fresh result;
    # ``matrix @ rows`` zero-fills a result first and copies it once more.
    return torch.addmm(rows.new_zeros(()).expand(n, rows.shape[1]), matrix, rows, beta=0.0)


def _transition(t, alpha_z: float, beta_z: float, tau_s, omega_bar_sq: float):
    """Coefficients of ``exp(A t) = c0(t) I + c1(t) A`` for ``A = [[0, 1], [−K, −D]]``.

    ``K = α_z β_z / τ²``, ``D = α_z / τ``, ``μ = −D/2``, ``ω = ω̄ / τ`` with
    ``ω̄² = α_z²/4 − α_z β_z``: ``exp(A t) = e^{μt} (C I + S (A − μ I))`` where (C, S) are
    (1, t), (cosh ωt, sinh ωt / ω) or (cos ωt, sin ωt / ω) for critically, over- and
    under-damped gains. The regime depends on (α_z, β_z) only, so no branch depends on data.

    Args:
        t: times ≥ 0. tau_s: time constant τ in seconds, broadcastable to ``t``.

    Returns:
        ``(c0, c1)`` of the broadcast shape.
    """
    mu = -alpha_z / (2.0 * tau_s)
    decay = torch.exp(mu * t)
    if omega_bar_sq == 0.0:  # (C, S) = (1, t): c1 = e^{μt} t, c0 = e^{μt} − μ c1
        c1 = decay * t
        return decay - mu * c1, c1
    if omega_bar_sq > 0.0:
        omega = math.sqrt(omega_bar_sq) / tau_s
        c_t, s_t = torch.cosh(omega * t), torch.sinh(omega * t) / omega
    else:
        omega = math.sqrt(-omega_bar_sq) / tau_s
        c_t, s_t = torch.cos(omega * t), torch.sin(omega * t) / omega
    return decay * (c_t - mu * s_t), decay * s_t


def _convolve(h: Tensor, u: Tensor, dt: float, K: float, D: float) -> tuple[Tensor, Tensor]:
    """Convolutions ``∫_0^t h(t − s) u(s) ds`` on a uniform grid, fourth order in ``dt``.

    The trapezoidal rule ``dt Σ_{j=0}^{k} w_j h[k − j] u[j]`` (``w_0 = w_k = 1/2``) is
    evaluated by FFT and corrected with the Euler–Maclaurin end terms
    ``−dt²/12 (F'(t) − F'(0))``, ``F(s) = h(t − s) u(s)``, using ``h_p(0) = 0``,
    ``h_p' = h_v``, ``h_v(0) = 1``, ``h_v' = −K h_p − D h_v`` and ``u'`` by finite differences.

    Args:
        h: kernels `2 x T`: position (``h_p``) and velocity (``h_v``) responses of the
            spring-damper ``ë = −K e − D ė + u`` to a unit acceleration impulse.
        u: inputs `T x C`.
        dt: grid step. K, D: the spring-damper's gains.

    Returns:
        Position and velocity responses, each `T x C`.
    """
    n = u.shape[0]
    n_fft = _fast_fft_size(2 * n - 1)  # no circular wrap-around
    u_t = u.T.clone()  # C x T
    u_t[:, 0] *= 0.5  # w_0 = 1/2
    full = torch.fft.irfft(
        torch.fft.rfft(u_t, n=n_fft)[None] * torch.fft.rfft(dt * h, n=n_fft)[:, None], n=n_fft
    )[..., :n].transpose(-1, -2)  # 2 x T x C
    h_p, h_v = h[0, :, None], h[1, :, None]  # T x 1
    du = torch.gradient(u, spacing=dt, dim=0, edge_order=2)[0]
    u0, du0 = u[:1], du[:1]
    c = dt**2 / 12.0
    pos = full[0] + c * (u - h_v * u0 + h_p * du0)  # h_p[0] = 0: no w_k correction
    vel = full[1] - (0.5 * dt) * u  # w_k = 1/2 with h_v[0] = 1
    vel = vel - c * (D * u + du + (-K * h_p - D * h_v) * u0 - h_v * du0)
    return pos, vel


def _fast_fft_size(n: int) -> int:
    """Smallest 5-smooth integer (factors 2, 3, 5 only) that is >= ``n``."""
    best = 1 << max(n - 1, 0).bit_length()
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            m = p35
            while m < n:
                m *= 2
            best = min(best, m)
            p35 *= 3
        p5 *= 5
    return best
