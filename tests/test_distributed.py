"""Episodes on Ray actors (torchreps.distributed) equal the in-process ones; faults recover."""

from __future__ import annotations

import threading
import time

import pytest
import torch

ray = pytest.importorskip("ray", reason="Ray missing: pip install 'torchreps[distributed]'")

import torchreps  # noqa: E402
from torchreps import envs  # noqa: E402
from torchreps.distributed import RayEvaluator, WorkerWarning, _gather, _shards  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    # 4 logical CPUs (Ray does not pin them) so the hockey and tetherball workers fit together
    ray.init(num_cpus=4, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def hockey():
    with RayEvaluator("hockey", num_workers=2) as remote:
        yield remote


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, equal_nan=True, msg=key)


def _in_shards(task, s, omega, workers=2) -> dict:
    """The batch rolled out in-process shard by shard, as the workers receive it: batched BLAS
    kernels may round by batch size (the DMP's batched products do on some CPUs, at 1e-16), so
    only equal shards give bit-equal episodes."""
    ranges = _shards(s.shape[0], workers)
    parts = [task.rollout(s[a:b], omega[a:b]) for a, b in ranges]
    sizes = [b - a for a, b in ranges]

    def per_episode(key):
        return all(p[key].ndim and p[key].shape[0] == n for p, n in zip(parts, sizes, strict=True))

    return _gather(parts, {k for k in parts[0] if per_episode(k)})


def _assert_close_to_whole_batch(got: dict, whole: dict) -> None:
    for key in got:
        torch.testing.assert_close(got[key], whole[key], rtol=0, atol=1e-12, equal_nan=True)


def _batch(task, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = task.sample_contexts(n, generator=g)
    omega = task.initial_params() + task.exploration_std() * torch.randn(
        n, task.param_dim, dtype=torch.float64, generator=g
    )
    return s, omega


def test_rollouts_on_workers_equal_the_in_process_ones(hockey):
    s, omega = _batch(hockey.local, 7)
    got, local = hockey.rollout(s, omega), envs.make("hockey")
    _assert_same(got, _in_shards(local, s, omega))
    _assert_close_to_whole_batch(got, local.rollout(s, omega))
    assert hockey.context_dim == hockey.local.context_dim  # metadata from the local copy
    with RayEvaluator("tetherball", num_workers=2) as remote:
        s, omega = _batch(remote.local, 3)
        got, local = remote.rollout(s, omega), envs.make("tetherball")
        _assert_same(got, _in_shards(local, s, omega))
        _assert_close_to_whole_batch(got, local.rollout(s, omega))


def test_workers_that_cannot_start_are_reported(hockey):
    """The test cluster has 4 CPUs, 2 held by the module's evaluator: 9 workers cannot start.
    Whether the 2 free ones start within the 3 s depends on the machine's speed (usually not;
    both did once), so that count is not pinned."""
    with pytest.raises(RuntimeError, match=r"only [0-2] of 9 Ray workers started"):
        RayEvaluator("linear-quadratic", num_workers=9, startup_timeout=3)


def test_a_killed_worker_has_its_shard_rerun(hockey):
    s, omega = _batch(hockey.local, 6, seed=1)
    expected = _in_shards(hockey.local, s, omega)
    ray.kill(hockey.actors[1])  # dead before the batch
    with pytest.warns(WorkerWarning, match="re-run on a fresh worker"):
        _assert_same(hockey.rollout(s, omega), expected)
    s, omega = _batch(hockey.local, 256, seed=2)  # and one killed while the batch runs
    expected = _in_shards(hockey.local, s, omega)
    victim = hockey.actors[0]
    killer = threading.Thread(target=lambda: (time.sleep(0.3), ray.kill(victim)))
    killer.start()
    with pytest.warns(WorkerWarning):
        got = hockey.rollout(s, omega)
    killer.join()
    _assert_same(got, expected)


def test_an_error_inside_a_worker_is_raised_as_itself(hockey):
    s, omega = _batch(hockey.local, 4)
    with pytest.raises(ValueError, match=r"^params must have shape \(n, 15\)"):
        hockey.rollout(s, omega[:, :14])


def test_a_learner_trains_the_same_on_workers():
    task = envs.make("linear-quadratic")
    local = torchreps.ContextualREPS(2, 3)
    local.optimize(task, 3, 20, generator=torch.Generator().manual_seed(0))
    remote_learner = torchreps.ContextualREPS(2, 3)
    with RayEvaluator("linear-quadratic", num_workers=2) as remote:
        remote_learner.optimize(remote, 3, 20, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(remote_learner.policy.a, local.policy.a, rtol=0, atol=0)


def _square_or_fail(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


def test_sweep_runs_jobs_as_ray_tasks_in_order_and_reraises_their_errors():
    from torchreps.sweep import sweep

    assert sweep(_square_or_fail, [(k,) for k in range(6)], use_ray=True) == [
        k * k for k in range(6)
    ]
    assert sweep(_square_or_fail, [(3,)]) == [9]  # in-process, the same
    with pytest.raises(ValueError, match="negative: -2"):
        sweep(_square_or_fail, [(1,), (-2,)], use_ray=True)
