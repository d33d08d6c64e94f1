"""Tests of torchreps.primitives: the hitting DMP of the seed paper and ParamLayout."""

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import torch
from torch.testing import assert_close

from torchreps.primitives import DMP, ParamLayout

DT = 0.002


def _random_state(gen, batch, dofs=7, scale=1.0):
    def r(*shape):
        return scale * torch.randn(*shape, generator=gen, dtype=torch.float64)

    return r(*batch, dofs), r(*batch, dofs), r(*batch, dofs), r(*batch, dofs)


def _expm_reference(dmp, y0, yd0, g, gd, tau_s):
    """Unforced hitting DMP by scipy's matrix exponential of the augmented linear system.

    State s = [y, ẏ, t, 1]; for t <= T: ÿ = K (g − ġ (T − t) − y) + D (ġ − ẏ); after T the
    reference is g with zero velocity. Independent of the closed form used by DMP.
    """
    K = dmp.alpha_z * dmp.beta_z / tau_s**2
    D = dmp.alpha_z / tau_s
    m1 = np.array(
        [[0, 1, 0, 0], [-K, -D, K * gd, K * (g - gd * tau_s) + D * gd], [0, 0, 0, 1], [0, 0, 0, 0]]
    )
    m2 = np.array([[0, 1, 0, 0], [-K, -D, 0, K * g], [0, 0, 0, 1], [0, 0, 0, 0]])
    s0 = np.array([y0, yd0, 0.0, 1.0])
    s_T = scipy.linalg.expm(m1 * tau_s) @ s0
    out = []
    for t in dmp.times.numpy():
        if t <= tau_s:
            out.append(scipy.linalg.expm(m1 * t) @ s0)
        else:
            out.append(scipy.linalg.expm(m2 * (t - tau_s)) @ s_T)
    return np.array(out)[:, :2]


def test_unforced_matches_analytic_critically_damped():
    """ġ = 0, f = 0: y = g + (e0 + (ė0 + λ e0) t) e^{−λt}, λ = α_z / (2 τ)."""
    gen = torch.Generator().manual_seed(0)
    dmp = DMP(7, 20, duration=1.0, dt=DT, horizon=1.0)
    y0, yd0, g, _ = _random_state(gen, (5,))
    tau = 0.5 + torch.rand(5, generator=gen, dtype=torch.float64)  # T up to 1.5 s > horizon
    pos, vel, acc = dmp.trajectory(y0, yd0, g, torch.zeros_like(g), tau)
    lam = (dmp.alpha_z / (2 * tau))[:, None, None]
    t = dmp.times[:, None]
    e0, ed0 = (y0 - g)[:, None], yd0[:, None]
    ref = g[:, None] + (e0 + (ed0 + lam * e0) * t) * torch.exp(-lam * t)
    ref_vel = (ed0 - lam * (ed0 + lam * e0) * t) * torch.exp(-lam * t)
    assert pos.shape == vel.shape == acc.shape == (5, dmp.n_steps, 7)
    assert_close(pos, ref, atol=1e-6, rtol=0)
    assert_close(vel, ref_vel, atol=1e-6, rtol=0)
    # The acceleration satisfies the ODE: ÿ = λ² (g − y) − 2 λ ẏ.
    assert_close(acc, lam**2 * (g[:, None] - pos) - 2 * lam * vel, atol=1e-6, rtol=1e-9)


@pytest.mark.parametrize("beta_ratio", [0.25, 0.15, 0.4])  # critically, over-, under-damped
def test_unforced_hitting_matches_matrix_exponential(beta_ratio):
    gen = torch.Generator().manual_seed(1)
    dmp = DMP(3, 10, duration=0.6, dt=0.01, horizon=1.0, beta_z=25.0 * beta_ratio)
    y0, yd0, g, gd = _random_state(gen, (2,), dofs=3)
    tau = torch.tensor([0.83, 1.37], dtype=torch.float64)  # T inside and beyond the grid
    pos, vel, _ = dmp.trajectory(y0, yd0, g, gd, tau)
    for b in range(2):
        for j in range(3):
            ref = _expm_reference(
                dmp, *(float(a[b, j]) for a in (y0, yd0, g, gd)), float(tau[b]) * dmp.duration
            )
            assert_close(pos[b, :, j], torch.from_numpy(ref[:, 0]), atol=1e-6, rtol=0)
            assert_close(vel[b, :, j], torch.from_numpy(ref[:, 1]), atol=1e-6, rtol=0)


def test_reaches_goal_with_goal_velocity():
    """At t = T = τ·duration the movement is at g with velocity ġ, for random g, ġ, τ."""
    gen = torch.Generator().manual_seed(2)
    dmp = DMP(7, 20, duration=1.0, dt=DT, horizon=1.6)
    n = 16
    y0, yd0, g, gd = _random_state(gen, (n,))
    k_end = torch.randint(250, 751, (n,), generator=gen)  # T on the grid: 0.5 .. 1.5 s
    tau = k_end.double() * DT / dmp.duration
    pos, vel, _ = dmp.trajectory(y0, 0.2 * yd0, g, gd, tau)
    rows = torch.arange(n)
    # Residual of the critically damped error after T: ≤ 13.5 e^{−12.5} |e0| ≈ 5e-5 |e0|.
    assert_close(pos[rows, k_end], g, atol=1e-3, rtol=0)
    assert_close(vel[rows, k_end], gd, atol=1e-2, rtol=0)
    # Afterwards the braking phase brings the joint to rest near g: overshoot ≤ ġ T / (e λ).
    lam = dmp.alpha_z / (2 * tau * dmp.duration)
    bound = gd.abs() / (math.e * lam[:, None]) + 1e-3
    for b in range(n):
        after = pos[b, k_end[b] :] - g[b]
        assert bool(torch.all(after.abs() <= bound[b])), b


def test_forced_matches_ode_solver():
    """With a forcing term: agreement with the hitting DMP's ODE (phase as a state), by DOP853."""
    gen = torch.Generator().manual_seed(10)
    dmp = DMP(2, 15, duration=0.5, dt=0.005, horizon=1.0)
    y0, yd0, g, gd = (a[0] for a in _random_state(gen, (1,), dofs=2))
    weights = 30 * torch.randn(2, 15, generator=gen, dtype=torch.float64)
    tau = 0.9
    pos, vel, _ = dmp.trajectory(y0, yd0, g, gd, tau, weights=weights)
    ts = tau * dmp.duration  # time constant and end of the movement (s)
    az, bz, ax = dmp.alpha_z, dmp.beta_z, dmp.alpha_x
    c, h, v = dmp.centers.numpy(), dmp.widths.numpy(), weights.numpy()
    gn, gdn = g.numpy(), gd.numpy()

    def rhs(t, state, moving):
        y, z, x = state[:2], state[2:4], state[4]
        psi = np.exp(-h * (x - c) ** 2)
        f = x * (v @ psi) / psi.sum()
        g_m, g_v = (gn - gdn * (ts - t), gdn) if moving else (gn, 0.0 * gdn)
        zd = (az * (bz * (g_m - y) + ts * g_v - z) + f) / ts
        return np.concatenate([z / ts, zd, [-ax * x / ts]])

    t_grid = dmp.times.numpy()
    first = t_grid <= ts
    s0 = np.concatenate([y0.numpy(), ts * yd0.numpy(), [1.0]])
    opts = {"method": "DOP853", "rtol": 1e-12, "atol": 1e-12}
    sol1 = scipy.integrate.solve_ivp(
        rhs, (0, ts), s0, t_eval=t_grid[first], args=(True,), dense_output=True, **opts
    )
    sol2 = scipy.integrate.solve_ivp(
        rhs, (ts, t_grid[-1]), sol1.sol(ts), args=(False,), t_eval=t_grid[~first], **opts
    )
    ref = np.concatenate([sol1.y, sol2.y], axis=1).T
    assert_close(pos, torch.from_numpy(ref[:, :2]), atol=1e-7, rtol=0)
    assert_close(vel, torch.from_numpy(ref[:, 2:4] / ts), atol=1e-6, rtol=0)


def _hitting_demo(n_steps, dt, dofs=7, seed=3):
    """A smooth hitting-like demonstration: rest -> (g, ġ) with a bump, `N x D`."""
    gen = torch.Generator().manual_seed(seed)
    total = (n_steps - 1) * dt
    s = (torch.arange(n_steps, dtype=torch.float64) * dt / total)[:, None]
    q0 = torch.rand(dofs, generator=gen, dtype=torch.float64) - 0.5
    q1 = q0 + 1.5 * (torch.rand(dofs, generator=gen, dtype=torch.float64) - 0.5)
    gd = torch.rand(dofs, generator=gen, dtype=torch.float64) - 0.5  # end velocity (rad/s)
    bump = 0.3 * (torch.rand(dofs, generator=gen, dtype=torch.float64) - 0.5)
    # Cubic from rest with y(1) = q1, y'(1) = ġ T, plus a bump vanishing with its slope at 1.
    a = 3 * (q1 - q0) - gd * total
    b = gd * total - 2 * (q1 - q0)
    return q0 + a * s**2 + b * s**3 + bump * torch.sin(math.pi * s) ** 2 * (1 - s)


@pytest.mark.parametrize("n_basis", [20, 30])
def test_imitation_reproduces_demonstration(n_basis):
    n_demo, duration = 401, 1.0  # 0.8 s demonstration
    demo = _hitting_demo(n_demo, DT)
    dmp = DMP(7, n_basis, duration=duration, dt=DT)
    weights = dmp.imitate(demo)
    assert weights.shape == (7, n_basis)
    vel = torch.gradient(demo, spacing=DT, dim=0, edge_order=2)[0]
    tau = (n_demo - 1) * DT / duration
    pos, _, _ = dmp.trajectory(demo[0], vel[0], demo[-1], vel[-1], tau, weights=weights)
    rms = (pos[:n_demo] - demo).pow(2).mean().sqrt()
    assert rms <= 1e-3


def test_imitation_batched_and_stored_weights():
    demos = torch.stack([_hitting_demo(301, DT, seed=s) for s in range(3)])
    dmp = DMP(7, 20, duration=0.6, dt=DT)
    w = dmp.imitate(demos)
    assert w.shape == (3, 7, 20)
    assert_close(w[1], dmp.imitate(demos[1]))
    dmp2 = DMP(7, 20, duration=0.6, dt=DT, weights=w[1])
    args = (demos[1, 0], torch.zeros(7), demos[1, -1], torch.zeros(7), 1.0)
    assert_close(dmp2.trajectory(*args)[0], dmp.trajectory(*args, weights=w[1])[0])


def test_temporal_scaling():
    """y(t; τ, ẏ0/τ, ġ/τ) = y(t/τ; 1, ẏ0, ġ): τ only stretches time."""
    gen = torch.Generator().manual_seed(4)
    y0, yd0, g, gd = _random_state(gen, (3,))
    weights = 20 * torch.randn(3, 7, 20, generator=gen, dtype=torch.float64)
    dmp = DMP(7, 20, duration=0.5, dt=DT, horizon=1.2)
    p1, v1, a1 = dmp.trajectory(y0, yd0, g, gd, 1.0, weights=weights)
    p2, v2, a2 = dmp.trajectory(y0, yd0 / 2, g, gd / 2, 2.0, weights=weights)
    n = (dmp.n_steps - 1) // 2 + 1
    assert_close(p2[:, ::2], p1[:, :n], atol=1e-5, rtol=0)
    assert_close(v2[:, ::2], v1[:, :n] / 2, atol=1e-4, rtol=0)
    assert_close(a2[:, ::2], a1[:, :n] / 4, atol=1e-2, rtol=1e-4)


def test_forced_rollout_is_consistent():
    """Velocity and acceleration are derivatives of position (away from the kink at T)."""
    gen = torch.Generator().manual_seed(5)
    y0, yd0, g, gd = _random_state(gen, (2,))
    weights = 50 * torch.randn(2, 7, 25, generator=gen, dtype=torch.float64)
    dmp = DMP(7, 25, duration=1.0, dt=DT, horizon=1.0)
    pos, vel, acc = dmp.trajectory(y0, 0 * yd0, g, gd, 1.2, weights=weights)
    fd_vel = (pos[:, 2:] - pos[:, :-2]) / (2 * DT)
    fd_acc = (vel[:, 2:] - vel[:, :-2]) / (2 * DT)
    scale_v = vel.abs().max()
    scale_a = acc.abs().max()
    assert (fd_vel - vel[:, 1:-1]).abs().max() <= 1e-3 * scale_v
    assert (fd_acc - acc[:, 1:-1]).abs().max() <= 1e-3 * scale_a


def test_acceleration_flag_and_batched_weights():
    gen = torch.Generator().manual_seed(11)
    y0, yd0, g, gd = _random_state(gen, (3,), dofs=4)
    weights = 10 * torch.randn(4, 8, generator=gen, dtype=torch.float64)
    dmp = DMP(4, 8, duration=0.4, dt=0.01, horizon=0.6, weights=weights)
    pos, vel, acc = dmp.trajectory(y0, yd0, g, gd, 1.1)
    pos2, vel2, acc2 = dmp.trajectory(y0, yd0, g, gd, 1.1, acceleration=False)
    assert acc2 is None
    assert_close(pos2, pos)
    assert_close(vel2, vel)
    # Per-sample weights (here all equal) take the other code path and agree.
    p3, v3, a3 = dmp.trajectory(y0, yd0, g, gd, 1.1, weights=weights.expand(3, 4, 8))
    assert_close(p3, pos)
    assert_close(v3, vel)
    assert_close(a3, acc)


def test_batch_broadcasting_matches_single():
    gen = torch.Generator().manual_seed(6)
    y0, yd0, g, gd = _random_state(gen, (2, 3), dofs=4)
    tau = 0.7 + 0.5 * torch.rand(2, 3, 1, generator=gen, dtype=torch.float64)
    weights = 10 * torch.randn(4, 8, generator=gen, dtype=torch.float64)
    dmp = DMP(4, 8, duration=0.4, dt=0.01, horizon=0.6)
    pos, vel, acc = dmp.trajectory(y0, yd0, g[0, 0], gd, tau, weights=weights)
    assert pos.shape == (2, 3, dmp.n_steps, 4)
    for i in range(2):
        for j in range(3):
            p, v, a = dmp.trajectory(y0[i, j], yd0[i, j], g[0, 0], gd[i, j], tau[i, j], weights)
            assert_close(pos[i, j], p)
            assert_close(vel[i, j], v)
            assert_close(acc[i, j], a)


def test_batch_of_time_scales_with_one_start_and_goal():
    gen = torch.Generator().manual_seed(16)
    y0, yd0, g, gd = _random_state(gen, (), dofs=3)
    tau = torch.tensor([0.8, 1.0, 1.3], dtype=torch.float64)
    weights = 10 * torch.randn(3, 3, 6, generator=gen, dtype=torch.float64)
    dmp = DMP(3, 6, duration=0.4, dt=0.01, horizon=0.6)
    pos, vel, acc = dmp.trajectory(y0, yd0, g, gd, tau, weights)
    assert pos.shape == (3, dmp.n_steps, 3)
    for i in range(3):
        p, v, a = dmp.trajectory(y0, yd0, g, gd, tau[i], weights[i])
        assert_close(pos[i], p)
        assert_close(vel[i], v)
        assert_close(acc[i], a)


def test_differentiated_and_forward_only_paths_agree():
    # Without autograd, shared weights take one sparse product for the forced and the unforced
    # part and per-sample weights a sparse product plus a GEMM; with autograd an embedding_bag
    # plus a GEMM. Per-sample and one shared time scale, moving and braking phases, zero weights.
    gen = torch.Generator().manual_seed(17)
    y0, yd0, g, gd = _random_state(gen, (5,), dofs=3)
    dmp = DMP(3, 9, duration=0.5, dt=0.005, horizon=0.8)
    for tau in (0.7 + 0.6 * torch.rand(5, generator=gen, dtype=torch.float64), 0.9):
        for weights in (
            10 * torch.randn(3, 9, generator=gen, dtype=torch.float64),
            10 * torch.randn(5, 3, 9, generator=gen, dtype=torch.float64),
            torch.zeros(3, 9, dtype=torch.float64),
        ):
            for acceleration in (True, False):
                plain = dmp.trajectory(y0, yd0, g, gd, tau, weights, acceleration=acceleration)
                tracked = dmp.trajectory(
                    y0, yd0, g, gd, tau, weights.clone().requires_grad_(), acceleration=acceleration
                )
                for a, b in zip(plain[:2], tracked[:2], strict=True):
                    assert b.requires_grad
                    assert_close(a, b.detach(), rtol=0.0, atol=1e-12)
                assert (plain[2] is None) == (not acceleration)
                if acceleration:
                    assert_close(plain[2], tracked[2].detach(), rtol=0.0, atol=1e-10)


def test_gradcheck_all_parameters():
    gen = torch.Generator().manual_seed(7)
    dmp = DMP(2, 4, duration=0.2, dt=0.01, horizon=0.3)
    y0, yd0, g, gd = (t.requires_grad_() for t in _random_state(gen, (2,), dofs=2))
    tau = torch.tensor([0.87, 1.13], dtype=torch.float64, requires_grad=True)
    weights = torch.randn(2, 2, 4, generator=gen, dtype=torch.float64, requires_grad=True)

    def f(*args):
        return dmp.trajectory(*args)

    assert torch.autograd.gradcheck(f, (y0, yd0, g, gd, tau, weights), fast_mode=True)
    # Shared weights `D x n_basis` take the other path (tables contracted with v first).
    shared = torch.randn(2, 4, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (y0, yd0, g, gd, tau, shared), fast_mode=True)


def test_forcing_matches_formula_and_stays_finite():
    """f(x) = x Σ ψ v / Σ ψ (numpy reference), and no 0/0 far past T, even in float32."""
    gen = torch.Generator().manual_seed(9)
    dmp = DMP(3, 60, duration=0.5, dt=0.01, horizon=30.0)
    weights = torch.randn(3, 60, generator=gen, dtype=torch.float64)
    s = dmp.times[:200] / 0.5
    x = np.exp(-dmp.alpha_x * s.numpy())[:, None]
    psi = np.exp(-dmp.widths.numpy() * (x - dmp.centers.numpy()) ** 2)
    ref = x * (psi @ weights.numpy().T) / psi.sum(-1, keepdims=True)
    assert_close(dmp.forcing(s, weights), torch.from_numpy(ref), atol=1e-10, rtol=1e-9)
    dmp32 = DMP(3, 60, duration=0.5, dt=0.01, horizon=30.0, dtype=torch.float32)
    z = torch.zeros(3)
    pos, vel, acc = dmp32.trajectory(z, z, z + 1, z, 1.0, weights=weights.float())
    assert bool(torch.isfinite(pos).all() & torch.isfinite(vel).all() & torch.isfinite(acc).all())
    assert bool(torch.isfinite(dmp.forcing(dmp.times / 0.5, weights)).all())


def test_float32_and_device():
    device = "cuda" if torch.cuda.is_available() else "cpu"
    dmp64 = DMP(3, 10, duration=0.5, dt=0.01)
    dmp32 = DMP(3, 10, duration=0.5, dt=0.01, dtype=torch.float32, device=device)
    args = (torch.zeros(3), torch.zeros(3), torch.ones(3), 0.5 * torch.ones(3), 0.9)
    w = torch.randn(3, 10, generator=torch.Generator().manual_seed(8))
    pos32 = dmp32.trajectory(*args, weights=w)[0]
    assert pos32.dtype == torch.float32 and pos32.device.type == device
    assert_close(pos32.cpu().double(), dmp64.trajectory(*args, weights=w)[0], atol=1e-4, rtol=0)
    assert dmp32.state_dict()["weights"].shape == (3, 10)


def test_invalid_inputs_raise():
    dmp = DMP(3, 5, duration=0.5, dt=0.01)
    z = torch.zeros(3)
    with pytest.raises(ValueError, match="tau"):
        dmp.trajectory(z, z, z, z, -1.0)
    with pytest.raises(ValueError, match="goal"):
        dmp.trajectory(z, z, torch.zeros(4), z, 1.0)
    with pytest.raises(ValueError, match="weights"):
        dmp.trajectory(z, z, z, z, 1.0, weights=torch.zeros(3, 4))
    with pytest.raises(ValueError, match="n_basis"):
        DMP(3, 1, duration=0.5, dt=0.01)
    with pytest.raises(ValueError, match="dt"):
        DMP(3, 5, duration=0.5, dt=0.0)
    with pytest.raises(ValueError, match="positions"):
        dmp.imitate(torch.zeros(10, 2))


def test_param_layout_hockey_and_tetherball():
    hockey = ParamLayout([("goal", 7), ("goal_vel", 7), ("tau", 1)])
    assert hockey.dim == len(hockey) == 15
    assert hockey["tau"] == slice(14, 15)
    omega = torch.arange(2 * 15, dtype=torch.float64).reshape(2, 15)
    parts = hockey.split(omega)
    assert parts["goal"].shape == (2, 7) and parts["tau"].shape == (2, 1)
    assert_close(parts["goal_vel"], omega[:, 7:14])
    assert_close(hockey.join(parts), omega)
    tether = ParamLayout({"goal_1": 7, "goal_vel_1": 7, "wait": 1, "goal_2": 7, "goal_vel_2": 7})
    assert tether.dim == 29 and tether.names[2] == "wait"
    with pytest.raises(ValueError, match="omega"):
        hockey.split(torch.zeros(14))
    with pytest.raises(ValueError, match="duplicate"):
        ParamLayout([("a", 1), ("a", 2)])
    with pytest.raises(ValueError, match="size"):
        ParamLayout([("a", 0)])
    with pytest.raises(KeyError, match="nope"):
        hockey["nope"]


def _uncached(dmp):
    """The same trajectories from a fresh DMP with the same weights (nothing cached)."""
    fresh = DMP(dmp.n_dofs, dmp.n_basis, dmp.duration, dmp.dt, horizon=dmp.horizon)
    fresh.weights = dmp.weights.clone()
    return fresh


def test_cached_coefficients_follow_the_weights():
    # The Hermite rows of the shared weights are reused between calls; any change of the
    # weights (in place, reassigned) or a longer reach into the tables must show.
    gen = torch.Generator().manual_seed(5)
    dmp = DMP(3, 12, duration=0.5, dt=0.01, horizon=0.8)
    dmp.weights = 200 * torch.randn(3, 12, generator=gen, dtype=torch.float64)
    y0, yd0, g, gd = _random_state(gen, (4,), dofs=3)
    tau = torch.tensor([1.0, 1.2, 0.8, 1.1], dtype=torch.float64)

    def both(t):
        return dmp.trajectory(y0, yd0, g, gd, t)[0], _uncached(dmp).trajectory(y0, yd0, g, gd, t)[0]

    first, ref = both(tau)
    assert_close(first, ref, rtol=0, atol=0)
    assert_close(dmp.trajectory(y0, yd0, g, gd, tau)[0], first, rtol=0, atol=0)  # from the cache
    dmp.weights.mul_(-0.5)  # in place
    after_inplace, ref = both(tau)
    assert_close(after_inplace, ref, rtol=0, atol=0)
    assert not torch.allclose(after_inplace, first)
    dmp.weights = 50 * torch.randn(3, 12, generator=gen, dtype=torch.float64)  # reassigned
    after_new, ref = both(tau)
    assert_close(after_new, ref, rtol=0, atol=0)
    slow = tau / 4  # a longer reach into the tables than the cached rows cover
    assert_close(*both(slow), rtol=0, atol=0)


def test_cached_coefficients_keep_autograd_and_pickling():
    import copy
    import pickle

    gen = torch.Generator().manual_seed(6)
    dmp = DMP(2, 10, duration=0.5, dt=0.01)
    y0, yd0, g, gd = _random_state(gen, (3,), dofs=2)
    w = (30 * torch.randn(2, 10, generator=gen, dtype=torch.float64)).requires_grad_()
    dmp.trajectory(y0, yd0, g, gd, 1.0, w.detach())  # fills the cache with equal values
    (pos, _, _) = dmp.trajectory(y0, yd0, g, gd, 1.0, w)
    (grad,) = torch.autograd.grad(pos.square().sum(), w)
    (pos_ref, _, _) = _uncached(dmp).trajectory(y0, yd0, g, gd, 1.0, w)
    (grad_ref,) = torch.autograd.grad(pos_ref.square().sum(), w)
    assert_close(grad, grad_ref, rtol=0, atol=0)
    assert grad.abs().sum() > 0
    for clone in (copy.deepcopy(dmp), pickle.loads(pickle.dumps(dmp))):
        assert_close(
            clone.trajectory(y0, yd0, g, gd, 1.0)[0], dmp.trajectory(y0, yd0, g, gd, 1.0)[0]
        )
