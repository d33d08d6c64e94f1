"""Bad input is refused with a message naming the argument, and numerical trouble is reported,
across the public constructors and solvers (each case below was once accepted silently or failed
deep inside torch)."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

import torchreps
from torchreps import NumericalWarning
from torchreps.duals import responsibility_entropy, solve_creps, solve_hireps, solve_reps
from torchreps.envs.multimodal import Bimodal
from torchreps.models import GPDirect, UniformBoxContextDensity
from torchreps.policies import GaussianGating, HierarchicalPolicy, LinearGaussianPolicy
from torchreps.primitives import DMP

NAN, INF = float("nan"), float("inf")
F64 = torch.float64


def _dmp() -> DMP:
    return DMP(2, 5, 1.0, 0.01)


Z2 = torch.zeros(2, dtype=F64)
RESP = torch.full((4, 2), 0.5, dtype=F64)

CASES = {
    # learners: the KL bound and the history
    "REPS epsilon inf": (lambda: torchreps.REPS(3, epsilon=INF), "epsilon"),
    "ContextualREPS epsilon inf": (lambda: torchreps.ContextualREPS(1, 3, epsilon=INF), "epsilon"),
    "HiREPS epsilon inf": (lambda: torchreps.HiREPS(1, 3, epsilon=INF), "epsilon"),
    "history 1.7": (lambda: torchreps.ContextualREPS(1, 3, history=1.7), "history"),
    # initial policies
    "init_mean NaN": (
        lambda: torchreps.ContextualREPS(1, 3, init_mean=torch.full((3,), NAN)),
        "mean",
    ),
    "CrKR init_mean NaN": (lambda: torchreps.CrKR(1, 3, init_mean=torch.full((3,), NAN)), "mean"),
    "HiREPS init_spread NaN": (lambda: torchreps.HiREPS(1, 3, init_spread=NAN), "spread"),
    "policy mean NaN": (lambda: LinearGaussianPolicy(2, 3, mean=torch.full((3,), NAN)), "mean"),
    "policy init_std inf": (lambda: LinearGaussianPolicy(2, 3, init_std=INF), "init_std"),
    "policy cov indefinite": (
        lambda: LinearGaussianPolicy(0, 2, cov=torch.tensor([[1.0, 2.0], [2.0, 1.0]])),
        "cov must be positive semi-definite",
    ),
    "policy cov negative": (lambda: LinearGaussianPolicy(2, 3, cov=-torch.eye(3)), "cov"),
    "policy cov asymmetric": (
        lambda: LinearGaussianPolicy(0, 2, cov=torch.tensor([[1.0, 0.5], [0.0, 1.0]])),
        "cov must be symmetric",
    ),
    "policy features NaN": (
        lambda: LinearGaussianPolicy(2, 3, context_features=lambda s: s / 0.0 * 0.0),
        "context_features",
    ),
    "policy integer dtype": (lambda: LinearGaussianPolicy(2, 3, dtype=torch.int64), "dtype"),
    "gating prior NaN": (lambda: GaussianGating(2, 3, prior=torch.full((3,), NAN)), "prior"),
    "gating means NaN": (lambda: GaussianGating(2, 3, means=torch.full((3, 2), NAN)), "means"),
    "gating covs negative": (
        lambda: GaussianGating(2, 3, covs=-torch.eye(2).expand(3, 2, 2)),
        "covs",
    ),
    "mixture spread NaN": (lambda: HierarchicalPolicy.random(1, 3, 4, spread=NAN), "spread"),
    "mixture mean shape": (
        lambda: HierarchicalPolicy.random(1, 3, 4, mean=torch.zeros(5)),
        "mean",
    ),
    "mixture context_mean shape": (
        lambda: HierarchicalPolicy.random(1, 3, 4, context_mean=torch.zeros(5)),
        "context_mean",
    ),
    "mixture no options": (lambda: HierarchicalPolicy.random(1, 3, 0), "num_options"),
    "prune threshold 2": (lambda: HierarchicalPolicy.random(1, 3, 4).prune(2.0), "threshold"),
    "CMA-ES popsize twice": (
        lambda: torchreps.CMAES(3, popsize=10, options={"popsize": 5}),
        "popsize",
    ),
    "REPS param_dim -3": (lambda: torchreps.REPS(-3), "param_dim"),
    "HiREPS integer dtype": (lambda: torchreps.HiREPS(2, 3, dtype=torch.int64), "dtype"),
    "HiREPS context_mean NaN": (
        lambda: torchreps.HiREPS(2, 3, context_mean=torch.full((2,), NAN)),
        "context_mean",
    ),
    "CMA-ES bounds shape": (
        lambda: torchreps.CMAES(3, bounds=(-torch.ones(5), torch.ones(5))),
        "bounds",
    ),
    "log_prob rows": (
        lambda: LinearGaussianPolicy(2, 3).log_prob(torch.zeros(10, 2), torch.zeros(9, 3)),
        "one row per context",
    ),
    "HiREPS params beyond float range": (
        lambda: torchreps.HiREPS(2, 3, num_options=3).tell(
            torch.rand(20, 2, dtype=F64), torch.full((20, 3), 1e200, dtype=F64), torch.randn(20)
        ),
        "params",
    ),
    # duals
    "solve_creps max_iter -1": (
        lambda: solve_creps(torch.randn(20), torch.randn(20, 2), 0.5, max_iter=-1),
        "max_iter",
    ),
    "option_targets unused": (
        lambda: solve_hireps(
            torch.randn(4), torch.ones(4, 1), RESP, 0.5, None, option_targets=RESP
        ),
        "option_targets",
    ),
    "entropy of NaN": (lambda: responsibility_entropy(torch.full((4, 3), NAN)), "responsibilities"),
    "entropy of a vector": (lambda: responsibility_entropy(torch.rand(10)), "responsibilities"),
    "entropy rows off": (lambda: responsibility_entropy(torch.rand(4, 3) + 1), "responsibilities"),
    "entropy negative weights": (
        lambda: responsibility_entropy(RESP, -torch.ones(4)),
        "weights",
    ),
    # learned models
    "GPDirect fit without data": (lambda: GPDirect().fit(), "no data"),
    "GPDirect NaN returns": (
        lambda: GPDirect().add(torch.zeros(2, 1), torch.zeros(2, 2), torch.tensor([1.0, NAN])),
        "returns",
    ),
    "GPDirect mismatched rows": (
        lambda: GPDirect().add(torch.zeros(2, 1), torch.zeros(3, 2), torch.zeros(2)),
        "shapes",
    ),
    "density margin NaN": (lambda: UniformBoxContextDensity(margin=NAN), "margin"),
    "density min_width inf": (lambda: UniformBoxContextDensity(min_width=INF), "min_width"),
    # movement primitives
    "DMP tau inf": (lambda: _dmp().trajectory(Z2, Z2, Z2 + 1, Z2, tau=INF), "tau"),
    "DMP weights NaN": (lambda: DMP(2, 5, 1.0, 0.01, weights=torch.full((2, 5), NAN)), "weights"),
    "DMP alpha_z inf": (lambda: DMP(2, 5, 1.0, 0.01, alpha_z=INF), "alpha_z"),
    "DMP duration inf": (lambda: DMP(2, 5, INF, 0.01), "duration"),
    "DMP phase at tau 0": (lambda: _dmp().phase(0.0), "tau"),
    "DMP batches": (
        lambda: _dmp().trajectory(torch.zeros(3, 2), Z2, torch.zeros(4, 2), Z2, 1.0),
        r"start_pos \(3,\).*goal \(4,\)",
    ),
    "DMP forcing weights": (lambda: _dmp().forcing(torch.zeros(10), torch.zeros(3, 3)), "weights"),
    "DMP imitate NaN": (lambda: _dmp().imitate(torch.full((10, 2), NAN)), "positions"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_refused_naming_the_argument(case):
    make, name = CASES[case]
    with pytest.raises((ValueError, TypeError), match=name):
        make()


def test_a_float32_learner_solves_its_dual_on_unrounded_returns():
    """Returns of 1e8 + O(1) are quantised in steps of 8 in float32: the update of a float32
    learner must be that of float64 up to the policy's own rounding, not the η → 0 limit."""
    omega = torch.randn(40, 3, generator=torch.Generator().manual_seed(1), dtype=F64)
    returns = 1e8 - (omega**2).sum(1)
    infos = {}
    for dtype in (F64, torch.float32):
        learner = torchreps.REPS(3, dtype=dtype, step_size_control="none")
        infos[dtype] = learner.tell(None, omega.to(dtype), returns)
        assert learner.policy.a.dtype == dtype
    assert infos[torch.float32]["kl"] == pytest.approx(0.5, rel=1e-3)
    assert infos[torch.float32]["eta"] == pytest.approx(infos[F64]["eta"], rel=1e-4)
    # finite returns beyond float32's range are fine too
    learner = torchreps.ContextualREPS(1, 2, dtype=torch.float32)
    contexts = torch.rand(30, 1)
    omega = learner.ask(contexts, generator=torch.Generator().manual_seed(2))
    info = learner.tell(contexts, omega, 1e300 * torch.rand(30, dtype=F64))
    assert info["converged"] == 1.0 and math.isfinite(info["eta"])


def test_a_covariance_fitted_from_too_few_samples_is_reported():
    """Five samples span at most four directions of a 10-D covariance: the other six get the
    eigenvalue floor, which the fit says; 40 samples do not trigger it."""
    learner = torchreps.REPS(10)
    omega = learner.ask(5, generator=torch.Generator().manual_seed(0))
    with pytest.warns(NumericalWarning, match="5 weighted samples, too few for 10 parameters"):
        learner.tell(None, omega, -(omega**2).sum(1))
    learner = torchreps.REPS(10)
    omega = learner.ask(40, generator=torch.Generator().manual_seed(0))
    with warnings.catch_warnings():
        warnings.simplefilter("error", NumericalWarning)
        learner.tell(None, omega, -(omega**2).sum(1))


def test_a_failed_gpreps_update_leaves_the_learner_as_it_was():
    """A GP needs 3 points: the first tell with 2 raises, and the retry with 3 new episodes
    trains on those 3 alone (before, the failed batch stayed in the model)."""
    task = Bimodal(2, 3)
    learner = torchreps.GPREPS(2, 3, GPDirect(), artificial_samples=50, initial_samples=2)
    g = torch.Generator().manual_seed(0)
    policy = {k: v.clone() for k, v in learner.policy.state_dict().items()}
    contexts = task.sample_contexts(2, generator=g)
    omega = learner.ask(contexts)
    with pytest.raises(ValueError, match="min_points"):
        learner.tell(contexts, omega, task.evaluate(contexts, omega))
    assert len(learner.model.state_dict()["data"]) == 0 and len(learner.buffer) == 0
    for key, value in learner.policy.state_dict().items():
        assert torch.equal(value, policy[key]), key
    contexts = task.sample_contexts(3, generator=g)
    omega = learner.ask(contexts)
    learner.tell(contexts, omega, task.evaluate(contexts, omega))
    assert len(learner.buffer) == 3
    assert sum(batch[0].shape[0] for batch in learner.model.state_dict()["data"]) == 3


def test_a_tiny_kl_bound_reports_non_convergence_instead_of_overflowing():
    with pytest.warns(torchreps.ConvergenceWarning):
        result = solve_reps(torch.randn(200, generator=torch.Generator().manual_seed(0)), 1e-300)
    assert not result.converged
    assert bool(torch.isfinite(result.weights).all())


def test_a_non_finite_sample_of_a_dmp_batch_spoils_its_own_rows_only():
    """Explored batches may hold a non-finite goal or weight (the tasks pay it a penalty): the
    DMP keeps every other sample as it is alone, for shared and per-sample weights."""
    dmp = _dmp()
    goal = torch.tensor([[1.0, 0.5], [NAN, 0.5], [0.2, -0.3]], dtype=F64)
    per_sample = torch.randn(3, 2, 5, generator=torch.Generator().manual_seed(3), dtype=F64)
    per_sample[2, 1, 2] = INF
    for weights in (torch.ones(2, 5, dtype=F64), per_sample):
        pos, vel, _ = dmp.trajectory(Z2, Z2, goal, Z2, 1.0, weights)
        for b in range(3):
            w_b = weights if weights.ndim == 2 else weights[b]
            alone = dmp.trajectory(Z2, Z2, goal[b], Z2, 1.0, w_b)
            finite = bool(torch.isfinite(goal[b]).all() & torch.isfinite(w_b).all())
            if finite:
                torch.testing.assert_close(pos[b], alone[0], rtol=0, atol=1e-12)
                torch.testing.assert_close(vel[b], alone[1], rtol=0, atol=1e-12)
            else:
                assert not bool(torch.isfinite(pos[b]).all())
