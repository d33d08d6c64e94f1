"""The benchmark scripts run end to end at tiny sizes (figures are not asserted: no timings in
tests), and their same-run baselines compute what they claim to."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _keep_torch_threads():
    """The scripts set torch's thread count for the process; later tests expect the default."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def test_bench_dmp_euler_baseline_converges_to_the_dmp(load_script):
    """The Euler loop integrates the same ODE as DMP.trajectory: first order in the step."""
    bench = load_script("bench/bench_dmp.py")
    coarse = bench.main(bench.Args(batch=3, steps=101, repeats=1, threads=1))
    fine = bench.main(bench.Args(batch=3, steps=1001, repeats=1, threads=1))
    for key in ("ours_forward_ms", "ours_backward_ms", "euler_over_ours_backward"):
        assert coarse[key] > 0
    assert fine["euler_max_error_relative"] < 0.02
    assert fine["euler_max_error_relative"] < 0.2 * coarse["euler_max_error_relative"]


def test_bench_models_runs_the_gpytorch_recipe_against_the_fit(capsys, load_script):
    bench = load_script("bench/bench_models.py")
    bench.main(
        bench.Args(
            fit_sizes=(30,),
            baseline_points=40,
            baseline_iter=5,
            test_points=50,
            pairs=4,
            samples_per_pair=2,
            horizon=3,
            sampler_train_points=30,
            naive_trajectories=2,
        )
    )
    out = capsys.readouterr().out
    assert "GPyTorch recipe (Adam)" in out and '"against_gpytorch"' in out
    record = out.strip().splitlines()[-1]
    assert '"speedup"' in record and '"rmse"' in record
    pytest.importorskip("json").loads(record)


def test_bench_execution_splits_the_project_path_around_its_rollout(load_script):
    """The three paths simulate the same physics (the script asserts it), and the in-call split
    of (a) accounts for time outside the rollout: positive overhead, a ratio above 1."""
    bench = load_script("bench/bench_execution.py")
    figures = bench.main(
        bench.Args(episodes=3, steps=40, repeats=2, dmp_batch=2, dmp_steps=20, fk_configs=10)
    )
    for scene in ("arm", "hockey_like"):
        assert figures[f"{scene}_ok"] == 3
        assert figures[f"{scene}_a_overhead_s"] > 0
        assert figures[f"{scene}_a_over_its_rollout"] > 1


def _reps_reference(load_script):
    """A 15-D batch of bench_learners and the mean of the project's own REPS weights on it."""
    import numpy as np

    from torchreps.duals import solve_reps

    bench = load_script("bench/bench_learners.py")
    _, w, r = bench.quadratic_batch(400, 0, 15, 3)
    p = solve_reps(r, 0.5).weights
    return bench, r.numpy(), w.numpy(), (p @ w).numpy(), np


def test_bench_learners_textbook_reps_solves_the_same_dual(load_script):
    """The textbook baseline (scipy L-BFGS-B + numpy) reaches the learners' KL bound: its
    weighted mean and covariance are those of solve_reps's weights."""
    bench, r, w, mean, np = _reps_reference(load_script)
    got_mean, got_cov = bench.textbook_reps(r, w, 0.5)
    np.testing.assert_allclose(got_mean, mean, atol=1e-6)
    assert got_cov.shape == (15, 15) and np.all(np.linalg.eigvalsh(got_cov) > 0)


def test_bench_learners_mushroom_peer_solves_the_same_dual(load_script):
    """Where MushroomRL is importable (see bench_learners' docstring for how), its REPS update is
    the same update: its mean agrees with solve_reps's to its own (scipy-default) tolerance."""
    bench, r, w, mean, np = _reps_reference(load_script)
    update, reason = bench.mushroom_reps_or_reason()
    if update is None:
        pytest.skip(reason)
    got_mean, chol = update(r, w, 0.5)
    np.testing.assert_allclose(got_mean, mean, atol=1e-4)
    assert chol.shape == (15, 15)


def test_reps_diagnostics_probe_every_fit(load_script, tmp_path):
    """bench_reps_collapse and bench_reps_path share one probed run: each update's row holds
    their probe's figures, taken between the policy before the fit and after it."""
    collapse = load_script("bench/bench_reps_collapse.py")
    out = collapse.main(collapse.Args(seeds=[0], iterations=3))
    first = out["seeds"][0]["first 5"]
    assert first["entropy_change"] < 0 and 1 <= first["ess"] <= 60
    assert 0 < out["seeds"][0]["final"]["relative_regret"] < 1
    path = load_script("bench/bench_reps_path.py")
    path.main(path.Args(seeds=[0], iterations=2, out=str(tmp_path / "path.json")))
    rows = pytest.importorskip("json").loads((tmp_path / "path.json").read_text())
    update = rows["seeds"][0]["updates"][0]
    assert len(update["z"]) == 6 and len(update["Z"]) == 3 * 6 and update["gap"] > 0
