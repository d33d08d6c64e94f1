"""GPREPS forward models of robot hockey: each learned model against the physics it learns."""

from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

from torchreps.envs import _hockey_common as hc
from torchreps.envs import make
from torchreps.envs.hockey import CTRL_START
from torchreps.envs.hockey_models import (
    HockeyForwardModels,
    _first_approach,
    _from_frame,
    _to_frame,
)


@pytest.fixture(scope="module")
def task():
    return make("hockey")


def _shots(task, n, seed, cov=None):
    """n shots of the task's initial policy N(ω₀, exploration_cov()) at random contexts."""
    g = torch.Generator().manual_seed(seed)
    cov = task.exploration_cov() if cov is None else cov
    s = task.sample_contexts(n, generator=g)
    noise = torch.randn(n, 15, generator=g, dtype=torch.float64)
    return s, task.initial_params() + noise @ torch.linalg.cholesky(cov).mT


def _contact_shots(task, n, seed):
    """The same shots with the target placed on the control puck's path (found by a first
    rollout with the target out of the way): 40–90% of the way to where the puck would stop
    (at most 2.4 m) and up to 6 cm off its line, so that contacts of every incidence and speed
    of the initial policy occur."""
    s, w = _shots(task, n, seed)
    g = torch.Generator().manual_seed(seed + 100)
    away = s.clone()
    away[:, :2] = torch.tensor([2.5, -0.9], dtype=torch.float64)
    probe = task.rollout(away, w)
    start = torch.tensor(CTRL_START, dtype=torch.float64)
    reach = (probe["ctrl_rest"] - start).norm(dim=-1)
    want = (reach * (0.4 + 0.5 * torch.rand(n, generator=g, dtype=torch.float64))).clamp(max=2.4)
    travelled = (probe["ctrl_path"] - start).norm(dim=-1)
    k = (travelled < want[:, None]).sum(1).clamp(max=travelled.shape[1] - 1)
    rows = torch.arange(n)
    vel = probe["ctrl_vel"][rows, k]
    across = torch.stack([-vel[:, 1], vel[:, 0]], -1) / vel.norm(dim=-1, keepdim=True)
    offset = 0.06 * (2 * torch.rand(n, 1, generator=g, dtype=torch.float64) - 1)
    s[:, :2] = probe["ctrl_path"][rows, k] + offset * across
    return s, w, task.rollout(s, w)


def _rows(info, rows):
    return {
        k: v[rows] if v.ndim and v.shape[0] == info["return"].shape[0] else v
        for k, v in info.items()
    }


def _fit(task, s, w, info, stick_inputs="stroke"):
    model = HockeyForwardModels(task, stick_inputs=stick_inputs)
    model.add(s, w, info["return"], info)
    model.fit()
    return model


@pytest.fixture(scope="module")
def contact_data(task):
    """40 training and 60 held-out contact shots."""
    s, w, info = _contact_shots(task, 100, seed=0)
    train, test = torch.arange(40), torch.arange(40, 100)
    return (s[train], w[train], _rows(info, train)), (s[test], w[test], _rows(info, test))


@pytest.fixture(scope="module")
def fitted(task, contact_data):
    return _fit(task, *contact_data[0])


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

    model = HockeyForwardModels(task, stick_inputs="plan")
    g = torch.Generator().manual_seed(5)
    w = task.initial_params() + task.exploration_std() * torch.randn(
        6, 15, generator=g, dtype=torch.float64
    )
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
    v² / (2 μ g) puts them, and go straight (40 real episodes of training data)."""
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
    assert (err < 0.01).all(), err
    heading = start[:, 2:] / start[:, 2:].norm(dim=-1, keepdim=True)
    sideways = _to_frame(rest - start[:, :2], heading)
    assert float(sideways[:, 1].abs().max()) < 1e-6  # no sideways steps


def test_contact_model_learns_the_restitution_law(task, fitted):
    """Target velocity after a frictionless impact of equal masses: (1 + e)/2 (v·n) n."""
    assert sum(x.shape[0] for x, _ in fitted.data["contact"]) >= 30
    sine = torch.linspace(-0.3, 0.3, 5, dtype=torch.float64)[:, None]  # incidence up to 17°
    mean = fitted.contact_outcome(sine)  # per unit incoming speed
    e, cosine = 0.8, (1 - sine[:, 0] ** 2).sqrt()
    assert_close(mean[:, 2], (1 + e) / 2 * cosine, rtol=0.1, atol=0.0)
    assert (mean[:, 3].abs() < 0.1).all()  # no tangential impulse


def test_contact_model_predicts_from_the_first_contact(task):
    """Without contacts in the data, the contact model is its prior mean, the restitution law,
    and the returns of shots that hit the target depend on d*."""
    model = HockeyForwardModels(task)
    assert "contact" not in model.gps
    sine = torch.tensor([[0.0], [0.5]], dtype=torch.float64)
    out = model.contact_outcome(sine)
    assert_close(out, model.contact_prior(sine))
    e, cosine = task.shooter.restitution, (1 - sine[:, 0] ** 2).sqrt()
    assert_close(out[:, 0], (1 - e) / 2 * cosine)  # control puck along n
    assert_close(out[:, 1], sine[:, 0])  # control puck across n: unchanged
    assert_close(out[:, 2], (1 + e) / 2 * cosine)  # target along n
    assert_close(out[:, 3], torch.zeros(2, dtype=torch.float64))


def test_stick_model_learns_the_launch_at_the_tasks_exploration(task):
    """Trained on 40 / 80 shots of the initial policy, the stick model predicts 60 held-out
    launches to ≤ 15 / 10 mrad of heading and ≤ 3 / 2 % of speed (median; measured with the
    plan alone on seeds 1–3 3.2–4.6 / 1.9–2.7 mrad and 0.95–1.08 / 0.54–0.97 %: the speed
    error is near the simulator's 0.6 % launch scatter at 2 ms). With the diagonal
    exploration_std() and the plan alone 40 shots give 80–140 mrad, as most of the exploration
    goes into directions that change the shot in ways the plan does not see; the executed
    stroke sees them (8.4 mrad on seed 1)."""

    def errors(cov, sizes, inputs="stroke"):  # trained on the first n of each size, tested on
        total = max(sizes) + 60  # the next 60
        s, w = _shots(task, total, seed=1, cov=cov)
        info = task.rollout(s, w)
        rest = torch.arange(total - 60, total)
        held_out = _fit(task, s[rest], w[rest], _rows(info, rest), inputs)
        x, real = held_out.data["stick"][0]
        launched = real[:, 2:].norm(dim=-1) > 0.05
        result = []
        for n in sizes:
            model = _fit(task, s[:n], w[:n], _rows(info, torch.arange(n)), inputs)
            predicted = model.predict_launch(x)
            turn = torch.atan2(predicted[:, 3], predicted[:, 2])
            turn = turn - torch.atan2(real[:, 3], real[:, 2])
            heading = (turn + torch.pi) % (2 * torch.pi) - torch.pi
            speed = predicted[:, 2:].norm(dim=-1) / real[:, 2:].norm(dim=-1) - 1
            result.append((heading[launched].abs().median(), speed[launched].abs().median()))
        return result, launched

    (at_40, at_80), launched = errors(task.exploration_cov(), (40, 80))
    assert launched.all()  # every swing of the shaped exploration hits the puck
    assert at_40[0] < 0.015 and at_40[1] < 0.03, at_40
    assert at_80[0] < 0.010 and at_80[1] < 0.02, at_80
    ((heading, _),), _ = errors(torch.diag(task.exploration_std() ** 2), (40,), "plan")
    assert heading > 0.04, heading
    ((heading, _),), _ = errors(torch.diag(task.exploration_std() ** 2), (40,), "stroke")
    assert heading < 0.015, heading


def test_the_stroke_is_the_shots_own_mallet_path_until_the_hit(task):
    """The arm simulated without the pucks moves the mallet exactly as in the shot itself up to
    the first contact (same physics, the pucks elsewhere), so its contact features are what the
    shot's arm did, known before the shot."""
    s, w = _shots(task, 8, seed=4)
    p = task.layout.split(w)
    sh = task.shooter
    stroke, _ = sh.stroke(p["goal"], p["goal_vel"], p["tau"][:, 0], horizon=1.0)
    shot = sh.execute(s[:, :2], p["goal"], p["goal_vel"], p["tau"][:, 0])
    path = sh.executor.sensor(shot, "mallet_pos")[:, : stroke.shape[1]]
    ctrl = shot.qvel[..., sh._c : sh._c + 2].norm(dim=-1)
    hit = int((ctrl > 1e-6).to(torch.int8).argmax(1).min())  # the first puck to move, any shot
    assert hit > 100 and shot.ok.all()
    torch.testing.assert_close(stroke[:, : hit - 1], path[:, : hit - 1], rtol=0, atol=0)
    assert (stroke[:, hit + 20 :] - path[:, hit + 20 :]).abs().max() > 1e-4  # the hit shows
    features = task.mallet_contact(w)
    assert features.shape == (8, 6) and features.isfinite().all()
    assert (features[:, 1] > 0.3).all()  # every stroke meets the puck moving towards it


def test_the_strokes_impact_features_follow_its_path(task):
    """v_n⁺ and Δ_t⁺ are the stroke's velocity along the line of centres n and how far it has
    moved across n, ``impact`` s after the touch: v_n and 0 at the touch itself, about v_t · dt
    one physics step later; the touch features do not depend on ``impact``."""
    _, w = _shots(task, 8, seed=4)
    at_touch = task.mallet_contact(w, impact=0.0)
    assert_close(at_touch[:, 3], at_touch[:, 1], rtol=0, atol=1e-12)
    assert_close(at_touch[:, 4], torch.zeros(8, dtype=torch.float64), rtol=0, atol=1e-12)
    dt = task.shooter.dt
    step = task.mallet_contact(w, impact=dt)
    assert_close(step[:, :3], at_touch[:, :3], rtol=0, atol=0)
    assert_close(step[:, 4] / dt, step[:, 2], rtol=0.05, atol=0.005)
    default = task.mallet_contact(w)  # 20 ms, the mallet–puck contact's duration
    assert_close(default[:, :3], at_touch[:, :3], rtol=0, atol=0)
    assert (default[:, 3] < default[:, 1]).all()  # the DMP brakes through the impact
    assert torch.equal(default[:, 5], at_touch[:, 5])
    assert ((default[:, 5] >= 0) & (default[:, 5] <= 1)).all()  # the touch's phase in its step
    with pytest.raises(ValueError, match="impact"):
        task.mallet_contact(w, impact=-0.01)


def test_launch_frame_is_the_line_of_centres(task):
    """The stick GP's outputs: the post-hit state along the stroke's line of centres n(α) and
    across it, relative to the puck's start; a puck launched along n has nothing across, and the
    map round-trips (any leading batch shape). With the plan as inputs there is no α."""
    model = HockeyForwardModels(task)
    g = torch.Generator().manual_seed(6)
    features = torch.randn(50, 11, generator=g, dtype=torch.float64)
    state = torch.randn(3, 50, 4, generator=g, dtype=torch.float64)
    framed = model.launch_frame(features, state)
    assert_close(model.launch_frame(features, framed, inverse=True), state)
    alpha = features[:, 5]
    n = torch.stack([alpha.cos(), alpha.sin()], -1)
    start = torch.tensor(CTRL_START, dtype=torch.float64)
    along_n = torch.cat([start + 0.03 * n, 1.2 * n], -1)
    expected = torch.tensor([0.03, 0.0, 1.2, 0.0], dtype=torch.float64).expand(50, 4)
    assert_close(model.launch_frame(features, along_n), expected)
    plan = HockeyForwardModels(task, stick_inputs="plan")
    assert torch.equal(plan.launch_frame(features[:, :5], state), state)


def test_stroke_inputs_learn_the_launch_better_than_the_plan(task):
    """Trained on 40 shots of the initial policy, tested on 60 others (seed 1): with the stroke's
    contact state the stick model's median heading error is 1.15 mrad against 4.28 from the
    plan alone (90th percentile 5.9 against 16.8), its speed error 0.59 % against 1.22 %
    (seed 2: 0.61 against 2.30 mrad, 0.74 against 1.11 %)."""
    s, w = _shots(task, 100, seed=1)
    info = task.rollout(s, w)
    train, rest = torch.arange(40), torch.arange(40, 100)
    errors = {}
    for inputs in ("plan", "stroke"):
        model = HockeyForwardModels(task, stick_inputs=inputs)
        model.add(s[train], w[train], info["return"][train], _rows(info, train))
        model.fit()
        held_out = HockeyForwardModels(task, stick_inputs=inputs)
        held_out.add(s[rest], w[rest], info["return"][rest], _rows(info, rest))
        x, real = held_out.data["stick"][0]
        predicted = model.predict_launch(x)
        turn = torch.atan2(predicted[:, 3], predicted[:, 2]) - torch.atan2(real[:, 3], real[:, 2])
        heading = ((turn + torch.pi) % (2 * torch.pi) - torch.pi).abs()
        speed = (predicted[:, 2:].norm(dim=-1) / real[:, 2:].norm(dim=-1) - 1).abs()
        errors[inputs] = (float(heading.median()), float(speed.median()))
    (plan_heading, plan_speed), (heading, speed) = errors["plan"], errors["stroke"]
    assert heading < 0.002 and heading < 0.4 * plan_heading, errors
    assert speed < 0.01 and speed <= plan_speed, errors


def test_stick_inputs_are_checked(task):
    with pytest.raises(ValueError, match="stick_inputs"):
        HockeyForwardModels(task, stick_inputs="executed")


def test_refits_keep_the_better_of_warm_and_fresh_hyperparameters(task):
    """Fitted as GPREPS fits them (the first 20 shots of the initial policy, then refitted on
    40), each GP is at least as likely as one fitted afresh on the 40, and the stick model
    predicts 60 held-out launches to a median ≤ 1.3 % of speed. Warm-started refits alone
    kept the stick GP's launch-speed noise at its lower bound (10⁻⁵, standardised; negative log
    likelihood per point 0.47 against 0.17 afresh) and missed the speed by 1.71 % (1.01 % now;
    seed 3)."""
    s, w = _shots(task, 100, seed=3)
    info = task.rollout(s, w)
    model = _fit(task, s[:20], w[:20], _rows(info, torch.arange(20)))
    model.add(s[20:40], w[20:40], info["return"][20:40], _rows(info, torch.arange(20, 40)))
    model.fit()
    fresh = _fit(task, s[:40], w[:40], _rows(info, torch.arange(40)))
    for name in ("stick", "contact", "slide"):
        kept, new = model.gps[name].last_fit.neg_mll, fresh.gps[name].last_fit.neg_mll
        assert kept <= new + 1e-9, (name, kept, new)
    held_out = HockeyForwardModels(task)  # the real launches, no fit needed
    held_out.add(s[40:], w[40:], info["return"][40:], _rows(info, torch.arange(40, 100)))
    x, real = held_out.data["stick"][0]
    predicted = model.predict_launch(x)
    speed = predicted[:, 2:].norm(dim=-1) / real[:, 2:].norm(dim=-1) - 1
    assert speed.abs().median() < 0.013, speed.abs().median()


def test_travel_from_real_states_matches_the_simulator(task, fitted, contact_data):
    """With the real control puck state substituted, the sliding and contact models predict
    d_T of held-out contact shots: from shortly (50 ms) before the contact to within a median
    2 cm and a mean bias of 1 cm; from just after the mallet's hit within 3 cm, bias 1.5 cm
    (measured 0.6–0.8 cm and −0.5 to −0.9 cm)."""
    s, _, info = contact_data[1]
    hit = info["contact_time"].isfinite() & info["valid"]
    c = hit.nonzero().flatten()
    assert len(c) >= 50
    ctrl = torch.cat([info["ctrl_path"][c], info["ctrl_vel"][c]], -1)
    gap = (info["ctrl_path"][c] - info["target_path"][c]).norm(dim=-1) - fitted.radius
    touch = (gap < 1e-3).to(torch.int8).argmax(1)
    pre = touch - round(0.05 / task.shooter.dt)
    launch = (ctrl[..., 2:].norm(dim=-1) > 1e-2).to(torch.int8).argmax(1) + fitted.release_steps
    b, real = s[c, :2], info["travel"][c]
    L, g = 20, torch.Generator().manual_seed(5)
    rows = torch.arange(len(c))
    for frame, median, bias in ((pre, 0.02, 0.01), (launch, 0.03, 0.015)):
        start = ctrl[rows, frame].repeat_interleave(L, 0)
        _, rest = fitted.simulate(start, b.repeat_interleave(L, 0), g)
        travel = (rest - b.repeat_interleave(L, 0)).norm(dim=-1).view(-1, L).mean(1)
        err = travel - real
        assert err.abs().median() < median and err.mean().abs() < bias, (frame, err)


def test_expected_returns_track_the_simulator(task):
    """Trained on 40 shots of the initial policy at random contexts, the models' expected
    returns of 100 held-out shots of that policy correlate ≥ 0.9 with the real ones and miss
    them by a median ≤ 0.03 (measured 0.95–1.0 and 0.011–0.017 over three seeds; the mean
    error is dominated by a few strong shots far from the data, +0.07 in one seed)."""
    s, w = _shots(task, 140, seed=3)
    info = task.rollout(s, w)
    model = _fit(task, s[:40], w[:40], _rows(info, torch.arange(40)))
    predicted = model.expected_returns(s[40:], w[40:], torch.Generator().manual_seed(3))
    real = info["return"][40:]
    corr = torch.corrcoef(torch.stack([real, predicted]))[0, 1]
    assert corr > 0.9, corr
    assert float((real - predicted).abs().median()) < 0.03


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


def _gpreps(task, seed):
    import torchreps
    from torchreps.features import CenteredQuadratic

    low, high = (
        torch.tensor(b, dtype=torch.float64) for b in (task.context_low, task.context_high)
    )
    return torchreps.GPREPS(
        3,
        15,
        HockeyForwardModels(task),
        init_mean=task.initial_params(),
        init_cov=task.exploration_cov(),
        density="uniform",
        seed=seed,
        covariance_estimate="guarded",  # as scripts/hockey_comparison.py
        policy_features=CenteredQuadratic(0.5 * (low + high), 0.5 * (high - low)),
    )


def _test_score(task, learner):
    """Mean return, median |d_T − d*| and contact fraction of the policy mean on 100 fixed
    test contexts."""
    test = task.sample_contexts(100, generator=torch.Generator().manual_seed(999))
    info = task.rollout(test, learner.policy.mean(test))
    miss = (info["travel"] - test[:, 2]).abs()
    contact = info["contact_time"].isfinite().double().mean()
    return float(info["return"].mean()), float(miss.nanmedian()), float(contact)


@pytest.mark.slow
def test_model_returns_track_the_real_ones_at_40_real_episodes(task):
    """After 20 + 20 real episodes of GPREPS (seed 0), the models' expected returns of 100
    samples of the current policy correlate ≥ 0.8 with the real returns, with a mean bias of at
    most 0.03 (measured 0.97 and −0.0005; 0.68 and −0.004 with the stick GP's outputs in the
    table's frame and the stroke seen only at the touch)."""
    learner = _gpreps(task, seed=0)
    learner.optimize(task, 21, 1, generator=torch.Generator().manual_seed(0))
    assert len(learner.buffer) == 40
    g = torch.Generator().manual_seed(1000)
    s = task.sample_contexts(100, generator=g)
    w = learner.policy.sample(s, generator=g)
    real = task.rollout(s, w)["return"]
    predicted = learner.model.expected_returns(s, w, torch.Generator().manual_seed(7))
    corr = float(torch.corrcoef(torch.stack([real, predicted]))[0, 1])
    bias = float((predicted - real).mean())
    assert corr >= 0.8 and abs(bias) <= 0.03, (corr, bias)


@pytest.mark.slow
def test_gpreps_learns_target_shooting_from_few_real_episodes(task):
    """20 + 39 real episodes: the policy mean's loss on 100 test contexts falls to a quarter of
    the demonstration's (−0.29) and its median miss of d* from 41 cm to under 7 cm."""
    learner = _gpreps(task, seed=1)
    history = learner.optimize(task, 40, 1, generator=torch.Generator().manual_seed(1))
    assert history[-1]["samples"] == 20 + 39
    mean_return, median_miss, _ = _test_score(task, learner)
    assert mean_return > 0.25 * -0.29 and median_miss < 0.07, (mean_return, median_miss)


@pytest.mark.slow
def test_gpreps_places_the_target_within_5_cm_in_100_real_episodes(task):
    """The seed paper's headline on seed 0 (the seed this test has always run): after 20 + 80
    real episodes, median |d_T − d*| ≤ 5 cm, mean return ≥ −0.03 and contact on ≥ 90 % of the
    test contexts (measured −0.011, 2.5 cm, 100 %; −0.019, 3.6 cm, 98 % before the models'
    refits kept the more likely of a warm and a fresh fit). All of seeds 0–11 meet it (README;
    an earlier draw had seed 6 at −0.032: the ten test contexts near b_y = 1 with d* > 0.55
    averaged −0.23 there, the other 90 −0.010)."""
    learner = _gpreps(task, seed=0)
    learner.optimize(task, 81, 1, generator=torch.Generator().manual_seed(0))
    assert len(learner.buffer) == 100
    mean_return, median_miss, contact = _test_score(task, learner)
    assert median_miss <= 0.05 and mean_return >= -0.03 and contact >= 0.9, (
        mean_return,
        median_miss,
        contact,
    )
