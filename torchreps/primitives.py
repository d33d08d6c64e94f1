"""Dynamic Movement Primitives for hitting movements (SPEC §4).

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

Shape and goal. As in SPEC §4 the forcing term is not scaled by ``g − y(0)``: imitated weights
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
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .layout import ParamLayout  # re-exported: tasks build ω layouts next to their DMPs

__all__ = ["DMP", "ParamLayout"]


class DMP(nn.Module):
    """Batched hitting DMP for ``n_dofs`` joints on a fixed time grid (SPEC §4).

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
        about 7 MB for 25 basis functions).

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
        if not duration > 0:
            raise ValueError(f"duration: expected > 0 seconds, got {duration!r}")
        if not 0 < dt <= duration:
            raise ValueError(f"dt: expected 0 < dt <= duration, got {dt!r}")
        horizon = duration if horizon is None else horizon
        if not horizon >= dt:
            raise ValueError(f"horizon: expected >= dt, got {horizon!r}")
        if not alpha_z > 0:
            raise ValueError(f"alpha_z: expected > 0, got {alpha_z!r}")
        beta_z = alpha_z / 4.0 if beta_z is None else beta_z
        if not beta_z > 0:
            raise ValueError(f"beta_z: expected > 0, got {beta_z!r}")
        alpha_x = math.log(100.0) if alpha_x is None else alpha_x
        if not alpha_x > 0:
            raise ValueError(f"alpha_x: expected > 0, got {alpha_x!r}")
        if not width_scale > 0:
            raise ValueError(f"width_scale: expected > 0, got {width_scale!r}")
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
        self.register_buffer("weights", weights)
        self._build_response_tables()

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
        x = torch.exp(-self.alpha_x * s)
        return self.basis(x) @ weights.transpose(-1, -2)

    def _log_psi(self, x: Tensor) -> Tensor:
        """``log ψ_j(x) = −h_j (x − c_j)²``; `*S x n_basis`."""
        return (x[..., None] - self.centers).square_().mul_(-self.widths)

    def _kernels(self, t: Tensor, tau_s: Tensor) -> tuple[Tensor, Tensor]:
        """:func:`_transition` with this DMP's gains."""
        return _transition(t, self.alpha_z, self.beta_z, tau_s, self._omega_bar_sq)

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
        """
        y0 = self._as(start_pos, "start_pos")
        yd0 = self._as(start_vel, "start_vel")
        g = self._as(goal, "goal")
        gd = self._as(goal_vel, "goal_vel")
        tau = torch.as_tensor(tau, dtype=self.dtype, device=self.device)
        if tau.ndim > 0 and tau.shape[-1] == 1:
            tau = tau[..., 0]
        if not bool(torch.all(tau > 0)):
            raise ValueError("tau: expected strictly positive time scales")
        v = self.weights if weights is None else self._check_weights(
            torch.as_tensor(weights, dtype=self.dtype, device=self.device), "weights"
        )
        batch = torch.broadcast_shapes(
            y0.shape[:-1], yd0.shape[:-1], g.shape[:-1], gd.shape[:-1], tau.shape, v.shape[:-2]
        )

        tau_s = (tau * self.duration)[..., None]  # τ in seconds; *B x 1
        K = self.alpha_z * self.beta_z / tau_s**2
        D = self.alpha_z / tau_s
        t = self.times  # T

        # --- exact unforced part, as time-dependent coefficients (*B x T) of the start state
        # and goal. e = y − r, r = g − ġ (T − t) while t <= T (phase 1), r = g after (phase 2).
        # Phase 1: e = c0 e0 + c1 ė0, ė = −K c1 e0 + (c0 − D c1) ė0 with e0 = y0 − g + ġ T,
        # ė0 = ẏ0 − ġ. Phase 2 restarts from (e(T), ė(T) + ġ) with the same system.
        c0, c1 = self._kernels(torch.minimum(t, tau_s), tau_s)
        c0T, c1T = self._kernels(tau_s, tau_s)
        c0b, c1b = self._kernels(torch.clamp(t - tau_s, min=0.0), tau_s)
        moving = t <= tau_s
        # (e, ė) = Σ coefficient x (e0, ė0, ġ) in each phase.
        e_e0 = torch.where(moving, c0, c0b * c0T - c1b * K * c1T)
        e_ed0 = torch.where(moving, c1, c0b * c1T + c1b * (c0T - D * c1T))
        e_gd = torch.where(moving, torch.zeros_like(c1b), c1b)
        ed_e0 = torch.where(moving, -K * c1, -K * c1b * c0T + (c0b - D * c1b) * (-K * c1T))
        ed_ed0 = torch.where(
            moving, c0 - D * c1, -K * c1b * c1T + (c0b - D * c1b) * (c0T - D * c1T)
        )
        ed_gd = torch.where(moving, torch.zeros_like(c1b), c0b - D * c1b)
        r_gd = torch.where(moving, t - tau_s, torch.zeros_like(c1b))  # r = g + r_gd ġ
        rd_gd = moving.to(self.dtype).expand_as(c1b)  # ṙ = rd_gd ġ
        # Substitute e0, ė0: y = r + e = coefficients of (y0, ẏ0, g, ġ).
        pos_c = torch.stack(
            [e_e0, e_ed0, 1.0 - e_e0, r_gd + e_e0 * tau_s - e_ed0 + e_gd], dim=-1
        )
        e_c = torch.stack([e_e0, e_ed0, -e_e0, e_e0 * tau_s - e_ed0 + e_gd], dim=-1)
        ed_c = torch.stack([ed_e0, ed_ed0, -ed_e0, ed_e0 * tau_s - ed_ed0 + ed_gd], dim=-1)
        vel_c = ed_c + torch.stack([torch.zeros_like(rd_gd)] * 3 + [rd_gd], dim=-1)
        parts = [pos_c, vel_c]
        if acceleration:
            parts.append(-K[..., None] * e_c - D[..., None] * ed_c)  # ë = −K e − D ė (+ u)
        coeffs = torch.stack(parts, dim=-3)  # *B x k x T x 4, k = 2 or 3
        state = torch.stack(torch.broadcast_tensors(y0, yd0, g, gd), dim=-2)  # *B x 4 x D
        out = coeffs @ state[..., None, :, :]  # *B x 3 x T x D

        # --- forcing part, from the normalised-time response tables (see _build_response_tables):
        # e_f(t) = E(t/τ), ė_f = E'(t/τ)/τ, ë_f = E''(t/τ)/τ².
        if weights is not None or bool(torch.any(v != 0)):
            k = len(parts)
            full_shape = (*batch, k, self.n_steps, self.n_dofs)
            if out.shape != full_shape:  # fresh matmul output otherwise: safe to add in place
                out = out.expand(full_shape).clone()
            self._add_forced_response(out.movedim(-3, 0), t / tau_s, tau_s[..., 0], v)

        shape = (*batch, self.n_steps, self.n_dofs)
        pos, vel = out[..., 0, :, :].expand(shape), out[..., 1, :, :].expand(shape)
        acc = out[..., 2, :, :].expand(shape) if acceleration else None
        return pos, vel, acc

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

    def _add_forced_response(self, out: Tensor, s: Tensor, tau_s: Tensor, v: Tensor) -> None:
        """Add the forced error ``(e_f, ė_f, ë_f)[:k] = (E, E'/τ, E''/τ²)(s)`` to ``out``.

        Cubic Hermite interpolation of :attr:`response` between the knots ``i`` and ``i + 1``
        around ``s / Δs``, using the next derivative of each quantity as its slope; the factors
        ``τ^{-j}`` are folded into the interpolation weights. Accumulates in place (fresh
        large temporaries are expensive: each page of a new allocation faults).

        Args:
            out: `k x *B x T x D` (a view; k = 2 without, 3 with accelerations), updated.
            s: normalised times ``t / τ``, `*B x T` (broadcastable). tau_s: τ in seconds, `*B`.
            v: weights `D x n_basis` or `*B x D x n_basis`.
        """
        k, *batch, n_t, _ = out.shape
        table = self.response  # 4 x S x n_basis
        n_knots = table.shape[1]
        pos = s.expand(*batch, n_t) / self._ds  # *B x T
        i = torch.clamp(pos.detach().floor(), 0, n_knots - 2).long()
        r = torch.where(pos >= n_knots - 1, torch.ones_like(pos), pos - i)  # past the end: 0
        inv_tau = (1.0 / tau_s).expand(batch)[..., None]  # *B x 1
        scale = torch.stack([torch.ones_like(inv_tau), inv_tau, inv_tau**2][:k])  # k x *B x 1
        # Hermite weights times τ^{-j}: k x *B x T x 1 each.
        h00 = (scale * ((1 + 2 * r) * (1 - r) ** 2))[..., None]
        h10 = (scale * (r * (1 - r) ** 2 * self._ds))[..., None]
        h01 = (scale * (r * r * (3 - 2 * r)))[..., None]
        h11 = (scale * (r * r * (r - 1) * self._ds))[..., None]
        # Row gathers from knot-major tables (S x (k+1) x C) are contiguous copies.
        if v.ndim == 2:  # shared weights: contract first (C = D)
            rows = (table[: k + 1] @ v.transpose(-1, -2)).transpose(0, 1).contiguous()
        else:  # per-sample weights: interpolate the basis responses (C = n_basis)
            rows = table[: k + 1].transpose(0, 1).contiguous()
        flat = i.reshape(-1)

        def gather(index: Tensor) -> Tensor:  # -> (k+1) x *B x T x C (a view)
            return rows.index_select(0, index).reshape(*batch, n_t, k + 1, -1).movedim(-2, 0)

        g0, g1 = gather(flat), gather(flat + 1)
        if v.ndim == 2:
            out.addcmul_(g0[:k], h00).addcmul_(g1[:k], h01)
            out.addcmul_(g0[1:], h10).addcmul_(g1[1:], h11)
        else:
            res = g0[:k] * h00
            res.addcmul_(g1[:k], h01).addcmul_(g0[1:], h10).addcmul_(g1[1:], h11)
            out += res @ v.transpose(-1, -2)[None]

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
        state ``(y(0), ẏ(0))``. The forcing target is SPEC §4 solved for f,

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
        dt = self.dt if dt is None else float(dt)
        if not dt > 0:
            raise ValueError(f"dt: expected > 0, got {dt!r}")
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
    if omega_bar_sq == 0.0:
        c_t, s_t = torch.ones_like(decay), t * torch.ones_like(decay)
    elif omega_bar_sq > 0.0:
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
