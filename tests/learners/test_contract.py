"""One battery for every registered learner: the ask/tell contract of ``Learner``.

Every learner is built through :func:`torchreps.learners.make` on a small analytic task and must
(a) answer ``ask`` with the right shape, (b) report the common diagnostics from ``tell``,
(c) reject a bad batch with a ``ValueError`` naming the argument *and leave its state exactly as
it was* (a later valid batch is then accepted), and (d) resume exactly from its ``state_dict``.
"""

from __future__ import annotations

import copy
import math

import pytest
import torch

from torchreps import learners
from torchreps.envs import make

pytestmark = pytest.mark.filterwarnings("ignore:GP hyperparameter fit stopped")

CONTEXTUAL = ["creps", "reps", "hireps", "crkr", "cmaes", "gpdirect"]
SMALL = {
    "hireps": {"num_options": 3},
    "gpdirect": {"initial_samples": 12, "artificial_samples": 50, "gp_options": {"max_iter": 20}},
}


def _equal(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return (
            isinstance(b, torch.Tensor)
            and a.shape == b.shape
            and bool(
                torch.equal(a, b)
                or (
                    a.is_floating_point()
                    and torch.isnan(a).any()
                    and torch.equal(a.nan_to_num(), b.nan_to_num())
                )
            )
        )
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


def _setup(name):
    task = make("linear-quadratic", context_dim=1, param_dim=3, seed=0)
    learner = learners.make(name, task, **SMALL.get(name, {}))
    return task, learner


def _batch(task, learner, g):
    s = task.sample_contexts(learner.batch_size(16), generator=g)
    omega = learner.ask(s, generator=g)
    return s, omega, task.evaluate(s, omega)


@pytest.mark.parametrize("name", CONTEXTUAL)
def test_ask_tell_shapes_and_common_info(name):
    task, learner = _setup(name)
    g = torch.Generator().manual_seed(0)
    s, omega, r = _batch(task, learner, g)
    assert omega.shape == (s.shape[0], task.param_dim)
    info = learner.tell(s, omega, r)
    assert learner.iteration == 1
    assert info["mean_return"] == pytest.approx(float(r.mean()))
    assert info["samples"] >= s.shape[0] and all(math.isfinite(v) for v in info.values())


def _bad_batches(s, omega, r):
    nan_omega = omega.clone()
    nan_omega[0, 0] = float("nan")
    nan_s = s.clone()
    nan_s[-1, 0] = float("inf")
    nan_r = r.clone()
    nan_r[1] = float("nan")
    return {
        "params": (s, nan_omega, r),
        "returns": (s, omega, nan_r),
        "contexts": (nan_s, omega, r),
        "shape": (s, omega[:, :-1], r),
        "length": (s, omega, r[:-1]),
    }


@pytest.mark.parametrize("name", CONTEXTUAL)
def test_ask_checks_the_contexts(name):
    task, learner = _setup(name)
    s = task.sample_contexts(16, generator=torch.Generator().manual_seed(0))
    if name in ("reps", "cmaes"):  # context-blind: a batch size or any contexts
        assert learner.ask(16).shape == learner.ask(s).shape == (16, 3)
        with pytest.raises(ValueError, match="contexts"):
            learner.ask(0)
        return
    for bad in (s[:, :0], s[:0], torch.full_like(s, float("nan")), s[0]):
        with pytest.raises(ValueError, match="contexts"):
            learner.ask(bad)
    assert learner.ask(s.tolist()).shape == (16, 3)  # lists work like tensors


@pytest.mark.parametrize("name", CONTEXTUAL)
def test_a_bad_batch_leaves_the_learner_as_it_was(name):
    task, learner = _setup(name)
    g = torch.Generator().manual_seed(1)
    learner.tell(*_batch(task, learner, g))
    s, omega, r = _batch(task, learner, g)
    before = copy.deepcopy(learner.state_dict())
    for what, bad in _bad_batches(s, omega, r).items():
        if name in ("reps", "cmaes") and what == "contexts":
            continue  # context-blind learners ignore the contexts
        with pytest.raises(ValueError, match=r"params|returns|contexts"):
            learner.tell(*bad)
        assert _equal(learner.state_dict(), before), f"{name}: state changed by a bad {what}"
    learner.tell(s, omega, r)  # the valid batch is still accepted
    assert learner.iteration == 2


@pytest.mark.parametrize("name", CONTEXTUAL)
def test_state_dict_resumes_exactly(name):
    task, learner = _setup(name)
    g = torch.Generator().manual_seed(2)
    learner.tell(*_batch(task, learner, g))
    _, twin = _setup(name)
    twin.load_state_dict(copy.deepcopy(learner.state_dict()))
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    b1, b2 = _batch(task, learner, g1), _batch(task, twin, g2)
    torch.testing.assert_close(b1[1], b2[1], rtol=0, atol=0)
    i1, i2 = learner.tell(*b1), twin.tell(*b2)
    assert i1.keys() == i2.keys()
    torch.testing.assert_close(
        learner.ask(b1[0], torch.Generator().manual_seed(4)),
        twin.ask(b2[0], torch.Generator().manual_seed(4)),
    )


def test_sequential_learner_shares_the_contract():
    task = make("sequential-toy")
    learner = learners.make("sequential-hireps", task, num_options=2)
    g = torch.Generator().manual_seed(0)
    info = learner.step(task, 30, g)
    assert learner.iteration == 1 and info["samples"] == 30
    ep = learner.run_episodes(task, 30, g)
    before = copy.deepcopy(learner.state_dict())
    bad = ep["rewards"].clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="rewards"):
        learner.tell(ep["contexts"], ep["params"], bad, ep["next_contexts"], ep["final_rewards"])
    assert _equal(learner.state_dict(), before)


def test_registry_rejects_unknown_names_and_wrong_task_kinds():
    task = make("linear-quadratic", context_dim=1, param_dim=3)
    with pytest.raises(ValueError, match="valid names: cmaes, creps"):
        learners.make("ppo", task)
    with pytest.raises(ValueError, match="sequential task"):
        learners.make("sequential-hireps", task)
    with pytest.raises(ValueError, match="OpenLoopTask"):
        learners.make("creps", make("sequential-toy"))
    with pytest.raises(ValueError, match="gpdirect"):
        learners.make("gpreps", task)  # the analytic task has no learned model of its own
    assert set(learners.registered()) == {*CONTEXTUAL, "gpreps", "sequential-hireps"}
