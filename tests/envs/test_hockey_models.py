"""GPREPS forward models of robot hockey: each learned model against the physics it learns."""

from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

from torchreps.envs import _hockey_common as hc
from torchreps.envs import make
from torchreps.envs.hockey_models import (
    HockeyForwardModels,
    _first_approach,
    _from_frame,
    _to_frame,
)


@pytest.fixture(scope="module")
def task():
    return make("hockey")


def _episodes(task, n_random=24, n_line=12, seed=0):
    """Exploration around the demonstration at random targets, plus shots at targets on the
    demonstration's line (so that contacts happen)."""
    g = torch.Generator().manual_seed(seed)
    w0, std = task.initial_params(), task.exploration_std()
    s = task.sample_contexts(n_random + n_line, generator=g)
    offsets = torch.linspace(-0.06, 0.06, n_line, dtype=torch.float64)
    s[n_random:, 0], s[n_random:, 1] = 2.0, 0.75 + offsets
    scale = torch.cat([torch.full((n_random, 1), 0.5), torch.full((n_line, 1), 0.05)])
    w = w0 + scale * std * torch.randn(n_random + n_line, 15, generator=g, dtype=torch.float64)
    return s, w, task.rollout(s, w)


@pytest.fixture(scope="module")
def fitted(task):
    model = HockeyForwardModels(task)
    s, w, info = _episodes(task)
    model.add(s, w, info["return"], info)
    model.fit()
    return model


def test_first_approach_matches_a_dense_search():
    g = torch.Generator().manual_seed(0)
    start = torch.rand(500, 2, generator=g, dtype=torch.float64) * 2 - 1
    end = torch.rand(500, 2, generator=g, dtype=torch.float64) * 2 - 1
    point = torch.zeros(500, 2, dtype=torch.float64)
    frac = _first_approach(start, end, point, 0.3)
    f = torch.linspace(0, 1, 20001, dtype=torch.float64)
    path = start[:, None] + f[None, :, None] * (end - start)[:, None]
    dist = (path - point[:, None]).norm(dim=-1)
    within = dist <= 0.3
    dense = torch.where(within.any(1), f[within.to(torch.int8).argmax(1)], float("inf"))
    assert torch.equal(frac.isinf(), dense.isinf())
    finite = dense.isfinite()
    assert_close(frac[finite], dense[finite], rtol=0, atol=1e-4)


def test_frames_round_trip():
    g = torch.Generator().manual_seed(1)
    v = torch.randn(100, 2, generator=g, dtype=torch.float64)
    e = torch.randn(100, 2, generator=g, dtype=torch.float64)
    e = e / e.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(_from_frame(_to_frame(v, e), e), v)
    along = torch.tensor([[1.0, 0.0]], dtype=torch.float64).expand(100, 2)
    torch.testing.assert_close(_to_frame(e, e), along)


def test_stick_features_are_the_mallets_planned_state(task):
    """Mallet centre position and velocity at (g, ġ) equal MuJoCo's (mj_kinematics, mj_jacSite)."""
    import mujoco
    import numpy as np

    model = HockeyForwardModels(task)
    g = torch.Generator().manual_seed(5)
    w = task.initial_params() + task.exploration_std() * torch.randn(6, 15, generator=g,
                                                                     dtype=torch.float64)
    features = model.stick_features(w)
    m = task.model
    data = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "mallet_center")
    arm = task.shooter.executor
    for i in range(6):
        data.qpos[arm.arm_qpos_adr] = w[i, :7].numpy()
        mujoco.mj_kinematics(m, data)
        mujoco.mj_comPos(m, data)
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, data, jacp, None, site)
        vel = jacp[:, arm.arm_qvel_adr] @ w[i, 7:14].numpy()
        expected = np.r_[data.site_xpos[site][:2], vel[:2], w[i, 14]]
        torch.testing.assert_close(
            features[i], torch.from_numpy(expected), rtol=0, atol=1e-7
        )  # 7e-9 seen


def test_sliding_model_reproduces_coulomb_friction(task, fitted):
    """Free slides of the learned model stop, on average over sampled trajectories, where
    v² / (2 μ g) puts them (36 real episodes of training data)."""
    v = torch.tensor([[1.0, 0.3], [-0.4, 0.7], [0.0, 1.2]], dtype=torch.float64)
    start = torch.cat([torch.zeros(3, 2, dtype=torch.float64), v], -1).repeat(20, 1)
    g = torch.Generator().manual_seed(2)
    states = start.clone()
    for _ in range(fitted.n_steps):
        moving = states[:, 2:].norm(dim=-1) > fitted.rest_speed
        if not moving.any():
            break
        states[moving] = states[moving] + fitted._slide(states[moving], g)
    rest = hc.rest_position(states[:, :2], states[:, 2:], task.shooter.ctrl_puck.friction)
    expected = hc.rest_position(start[:, :2], start[:, 2:], task.shooter.ctrl_puck.friction)
    mean_rest = rest.view(20, 3, 2).mean(0)  # over the sampled trajectories
    err = (mean_rest - expected[:3]).norm(dim=-1) / expected[:3].norm(dim=-1)
    assert (err < 0.03).all(), err  # measured 1.2–1.9 %


def test_contact_model_learns_the_restitution_law(task, fitted):
    """Target velocity after a frictionless impact of equal masses: (1 + e)/2 (v·n) n."""
    assert sum(x.shape[0] for x, _ in fitted.data["contact"]) >= 8
    sine = torch.linspace(-0.3, 0.3, 5, dtype=torch.float64)[:, None]  # incidence up to 17°
    mean, _ = fitted.gps["contact"].predict(sine)  # velocities per unit incoming speed
    e, cosine = 0.8, (1 - sine[:, 0] ** 2).sqrt()
    assert_close(mean[:, 2], (1 + e) / 2 * cosine, rtol=0.1, atol=0.0)
    assert (mean[:, 3].abs() < 0.1).all()  # no tangential impulse


def test_expected_returns_track_the_simulator(task, fitted):
    s, w, info = _episodes(task, n_random=40, n_line=20, seed=7)
    predicted = fitted.expected_returns(s, w, torch.Generator().manual_seed(3))
    real = info["return"]
    ok = info["valid"]
    corr = torch.corrcoef(torch.stack([real[ok], predicted[ok]]))[0, 1]
    assert corr > 0.9, corr
    assert float((real[ok] - predicted[ok]).abs().median()) < 0.15


def test_penalty_outside_the_limits_is_the_tasks(task, fitted):
    s = task.sample_contexts(3, generator=torch.Generator().manual_seed(4))
    w = task.initial_params().repeat(3, 1)
    w[:, 7:14] *= torch.tensor([5.0, 8.0, 12.0], dtype=torch.float64)[:, None]  # too fast
    info = task.rollout(s, w)
    assert not info["valid"].any()
    assert_close(fitted.expected_returns(s, w, torch.Generator()), info["return"])


def test_bad_input(task):
    model = HockeyForwardModels(task)
    with pytest.raises(ValueError, match="info"):
        model.add(torch.zeros(1, 3), torch.zeros(1, 15), torch.zeros(1), None)
    with pytest.raises(RuntimeError, match="training data"):
        model.expected_returns(torch.zeros(1, 3), torch.zeros(1, 15), torch.Generator())
    with pytest.raises(TypeError, match="task"):
        HockeyForwardModels(make("linear-quadratic"))


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="SPEC §8 not reproduced yet: GPREPS does not improve on the demonstration within 50 "
    "real episodes (few puck contacts in the first episodes, exploration shrinks; README)",
)
def test_gpreps_improves_the_demonstration_from_few_real_episodes(task):
    """20 + 29 real episodes should cut the policy mean's loss on fixed test contexts by 40%
    (model-free REPS needs about 1,000 episodes for that). Strict: passing is news."""
    import torchreps

    learner = torchreps.GPREPS(3, 15, HockeyForwardModels(task), init_mean=task.initial_params(),
                               init_std=task.exploration_std(), seed=0)  # fmt: skip
    test = task.sample_contexts(100, generator=torch.Generator().manual_seed(99))

    def score():
        return float(task.evaluate(test, learner.policy.mean(test)).mean())

    initial = score()
    history = learner.optimize(task, 30, 1, generator=torch.Generator().manual_seed(0))
    assert history[-1]["samples"] == 20 + 29
    assert score() > 0.6 * initial  # returns are negative: the loss shrank by 40% or more
