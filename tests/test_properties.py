"""Property-based probes of the public API (hypothesis): random finite inputs of random scales,
offsets and shapes. The only outcomes allowed are a correct answer (checked against an
invariant) or a ``ValueError``/``TypeError`` raised by torchreps itself."""

from __future__ import annotations

import dataclasses
import math
import warnings

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchreps
from torchreps.duals import KL_TOL, responsibility_entropy, solve_creps, solve_hireps, solve_reps
from torchreps.duals.sequential import solve_sequential_hireps
from torchreps.envs import make

PROFILE = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

exponents = st.integers(-250, 250)
sizes = st.integers(1, 60)
seeds = st.integers(0, 2**31 - 1)


def _draw(seed: int, *shape: int) -> torch.Tensor:
    return torch.randn(*shape, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))


def _check_dual(result, epsilon: float, caught) -> None:
    p = result.weights
    assert torch.isfinite(p).all() and (p >= 0).all()
    assert math.isclose(float(p.sum()), 1.0, rel_tol=1e-9)
    if result.converged:
        assert result.kl <= epsilon * (1 + KL_TOL) + 1e-12
    else:  # never silently wrong: a typed warning says so
        assert any(issubclass(w.category, torchreps.ConvergenceWarning) for w in caught)


@PROFILE
@given(n=sizes, scale=exponents, offset=exponents, eps=st.floats(1e-3, 5.0), seed=seeds)
def test_episodic_dual_answers_or_says_why(n, scale, offset, eps, seed):
    returns = _draw(seed, n) * 10.0**scale + 10.0**offset
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = solve_reps(returns, eps)
    _check_dual(result, eps, caught)
    # scale-free: the same problem in units of its spread has the same weights
    spread = float(returns.std()) if n > 1 else 0.0
    if n > 1 and spread > 0 and math.isfinite(spread):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            unit = solve_reps((returns - returns.mean()) / spread, eps)
        torch.testing.assert_close(result.weights, unit.weights, rtol=1e-6, atol=1e-9)


@PROFILE
@given(
    n=sizes,
    f=st.integers(0, 4),
    scale=exponents,
    feature_scale=exponents,
    eps=st.floats(1e-3, 5.0),
    seed=seeds,
)
def test_contextual_dual_answers_or_says_why(n, f, scale, feature_scale, eps, seed):
    returns = _draw(seed, n) * 10.0**scale
    features = torch.cat(
        [torch.ones(n, 1, dtype=torch.float64), _draw(seed + 1, n, f) * 10.0**feature_scale], 1
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = solve_creps(returns, features, eps)
    _check_dual(result, eps, caught)
    if result.converged:  # the feature averages match
        mismatch = (result.weights @ features - features.mean(0)).abs()
        assert (mismatch <= 1e-6 * features.abs().amax(0) + 1e-300).all()


def _responsibilities(seed: int, *shape: int) -> torch.Tensor:
    """Random rows on the simplex, with hard zeros where the logits are low."""
    logits = 3.0 * _draw(seed, *shape)
    zero = (logits < -3.0) & (logits < logits.amax(-1, keepdim=True))
    resp = torch.where(zero, 0.0, torch.softmax(logits, -1))
    return resp / resp.sum(-1, keepdim=True)


def _scale_free(result, unit) -> None:
    """The same problem in other units has the same weights (both answers converged)."""
    if result.converged and unit.converged:
        torch.testing.assert_close(result.weights, unit.weights, rtol=1e-5, atol=1e-9)


@PROFILE
@given(
    n=st.integers(2, 60),
    options=st.integers(1, 4),
    scale=exponents,
    feature_scale=exponents,
    eps=st.floats(1e-2, 2.0),
    kappa_fraction=st.floats(0.3, 1.2),
    seed=seeds,
)
def test_hireps_dual_answers_or_says_why(
    n, options, scale, feature_scale, eps, kappa_fraction, seed
):
    base = _draw(seed, n)
    s = _draw(seed + 1, n, 1)
    resp = _responsibilities(seed + 2, n, options)
    kappa = kappa_fraction * float(responsibility_entropy(resp))
    phi = torch.cat([torch.ones(n, 1, dtype=torch.float64), s * 10.0**feature_scale], 1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = solve_hireps(base * 10.0**scale, phi, resp, eps, kappa)
    _check_dual(result, eps, caught)
    if result.converged:
        log_resp = torch.where(resp > 0, resp.log(), 0.0)
        entropy = float(-(result.weights * log_resp).sum())
        assert entropy <= kappa * (1 + 1e-3) + 1e-9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        unit = solve_hireps(base, torch.cat([phi[:, :1], s], 1), resp, eps, kappa)
    _scale_free(result, unit)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    steps=st.integers(1, 3),
    n=st.integers(3, 30),
    options=st.integers(1, 3),
    scale=exponents,
    eps=st.floats(1e-2, 2.0),
    seed=seeds,
)
def test_sequential_dual_answers_or_says_why(steps, n, options, scale, eps, seed):
    rewards, final = _draw(seed, steps, n), _draw(seed + 1, n)
    s = _draw(seed + 2, steps, n, 1)
    phi = torch.cat([torch.ones(steps, n, 1, dtype=torch.float64), s], -1)
    resp = _responsibilities(seed + 3, steps, n, options)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = solve_sequential_hireps(
            rewards * 10.0**scale, phi, final * 10.0**scale, resp, eps, 0.9
        )
    assert result.weights.shape == (steps, n, options) and result.kl.shape == (steps,)
    for k in range(steps):  # every step's joint over samples and options is a distribution
        step = dataclasses.replace(result, weights=result.weights[k], kl=float(result.kl[k]))
        _check_dual(step, eps, caught)
    if result.converged:  # the bound holds at every step at once
        assert bool((result.kl <= eps * (1 + KL_TOL) + 1e-12).all())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        unit = solve_sequential_hireps(rewards, phi, final, resp, eps, 0.9)
    _scale_free(result, unit)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(0, 25),
    x_scale=st.integers(-15, 15),
    y_scale=st.integers(-15, 15),
    seed=seeds,
)
def test_gp_fit_predict_is_scale_equivariant_or_raises(n, x_scale, y_scale, seed):
    """Predictions are finite, and the same data in other units give the same predictions in
    those units (the standardisation is relative, the priors act on standardised data)."""
    from torchreps.models import GPForwardModel

    X = torch.rand(n, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    Y = torch.cat([X.sum(1, keepdim=True).sin(), X[:, :1] ** 2], 1)
    Y = Y + 0.05 * _draw(seed, n, 2)
    models = [GPForwardModel(max_iter=15), GPForwardModel(max_iter=15)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            models[0].fit(X * 10.0**x_scale, Y * 10.0**y_scale)
        except ValueError:
            assert n < 3  # fewer than min_points rows
            return
        models[1].fit(X, Y)
    assert n >= 3
    mean, var = models[0].predict(X * 10.0**x_scale)
    unit_mean, unit_var = models[1].predict(X)
    assert torch.isfinite(mean).all() and torch.isfinite(var).all() and (var > 0).all()
    torch.testing.assert_close(mean / 10.0**y_scale, unit_mean, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(var / 100.0**y_scale, unit_var, rtol=1e-3, atol=1e-6)


@PROFILE
@given(
    n=st.integers(0, 30),
    width=st.integers(0, 3),
    scale=exponents,
    bad=st.sampled_from(["none", "nan", "inf", "shape"]),
    seed=seeds,
)
def test_learner_tell_and_ask_answer_or_raise_value_error(n, width, scale, bad, seed):
    learner = torchreps.ContextualREPS(2, 3)
    contexts = _draw(seed, n, 2 if width != 3 else 3)
    params = _draw(seed + 1, n, 3) * 10.0**scale
    returns = _draw(seed + 2, n) * 10.0**scale
    if bad == "nan" and n:
        params[0, 0] = math.nan
    elif bad == "inf" and n:
        returns[-1] = -math.inf
    elif bad == "shape":
        returns = returns[:-1] if n else returns[None]
    # |ω| ≳ 1e150: the covariance's squares overflow float64, a ValueError says so
    expect_error = n == 0 or width == 3 or (bad != "none") or scale > 150
    before = learner.state_dict()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            info = learner.tell(contexts, params, returns)
        except ValueError:
            assert expect_error
            assert learner.iteration == 0 and not before["buffer"]["batches"]
            assert len(learner.buffer) == 0
            return
    assert not expect_error
    assert all(math.isfinite(v) for v in info.values())
    omega = learner.ask(contexts)
    assert omega.shape == (n, 3) and torch.isfinite(omega).all()


@PROFILE
@given(n=st.integers(0, 20), scale=st.integers(-6, 6), seed=seeds)
def test_task_evaluate_is_finite_or_raises(n, scale, seed):
    task = make("linear-quadratic", context_dim=2, param_dim=3)
    contexts = task.sample_contexts(max(n, 1), generator=torch.Generator().manual_seed(seed))[:n]
    params = _draw(seed, n, 3) * 10.0**scale
    returns = task.evaluate(contexts, params)
    assert returns.shape == (n,) and torch.isfinite(returns).all()


_HOCKEY = []


def _hockey():
    if not _HOCKEY:
        _HOCKEY.append(make("hockey"))
    return _HOCKEY[0]


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(0, 3),
    scale=st.integers(-3, 30),
    bad=st.sampled_from(["none", "nan", "inf", "zero", "negative"]),
    column=st.integers(0, 14),
    seed=seeds,
)
def test_hockey_returns_are_finite_and_bad_parameters_invalid(n, scale, bad, column, seed):
    """Any parameter vector, non-finite or absurd included, simulates to a finite return; the
    broken ones are marked invalid and penalised below every valid episode."""
    task = _hockey()
    g = torch.Generator().manual_seed(seed)
    contexts = task.sample_contexts(max(n, 1), generator=g)[:n]
    params = task.initial_params().expand(n, -1) + 10.0**scale * _draw(seed, n, 15)
    if n and bad != "none":
        params[0, column] = {"nan": math.nan, "inf": math.inf, "zero": 0.0, "negative": -1.0}[bad]
    info = task.rollout(contexts, params)
    assert info["return"].shape == (n,) and torch.isfinite(info["return"]).all()
    if n and bad in ("nan", "inf"):
        assert not bool(info["valid"][0])
    valid = info["valid"].bool()
    if valid.any() and (~valid).any():
        assert float(info["return"][~valid].max()) < float(info["return"][valid].min())
