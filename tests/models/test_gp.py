"""Tests of GPForwardModel against hand-computed GP posteriors and a known noisy system."""

from __future__ import annotations

import math
import warnings

import gpytorch
import numpy as np
import pytest
import torch
from torch.testing import assert_close

from torchreps.models import FitResult, GPForwardModel
from torchreps.warnings import ConvergenceWarning, NumericalWarning


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """These solves are small; on shared cores extra intra-op threads only contend."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# ----------------------------------------------------------------------------- references


def closed_form_posterior(model: GPForwardModel, X, Y, Xs, *, differences: bool = False):
    """Exact GP posterior (R&W 2006, Eq. 2.25–2.26) in float64 NumPy from the fitted θ.

    Standardisation is recomputed here from the raw data (column mean, N − 1 std), so this
    checks the model's bookkeeping as well as its linear algebra.
    """
    hp = {k: v.double().cpu().numpy() for k, v in model.hyperparameters().items()}
    X, Y, Xs = (np.asarray(a, dtype=np.float64) for a in (X, Y, Xs))
    T = Y - X[:, : Y.shape[1]] if differences else Y
    mx, sx = X.mean(0), X.std(0, ddof=1)
    my, sy = T.mean(0), T.std(0, ddof=1)
    Z, Zs, U = (X - mx) / sx, (Xs - mx) / sx, (T - my) / sy
    means, latent, noisy = [], [], []
    for a in range(Y.shape[1]):
        ell, sf2, sn2, c = hp["lengthscale"][a], hp["outputscale"][a], hp["noise"][a], hp["mean"][a]

        def k(A, B, ell=ell, sf2=sf2):
            d2 = (((A[:, None, :] - B[None, :, :]) / ell) ** 2).sum(-1)
            return sf2 * np.exp(-0.5 * d2)

        K = k(Z, Z) + sn2 * np.eye(len(Z))
        Ks = k(Zs, Z)
        alpha = np.linalg.solve(K, U[:, a] - c)
        mu = c + Ks @ alpha
        var = sf2 - np.einsum("ij,ji->i", Ks, np.linalg.solve(K, Ks.T))
        means.append(mu * sy[a] + my[a])
        latent.append(var * sy[a] ** 2)
        noisy.append((var + sn2) * sy[a] ** 2)
    mean = np.stack(means, -1)
    if differences:
        mean = mean + Xs[:, : Y.shape[1]]
    return mean, np.stack(latent, -1), np.stack(noisy, -1)


def puck_step(state: torch.Tensor, generator: torch.Generator, noise: float = 0.005):
    """Damped sliding puck: x_{t+1} = f(x_t) + ε, state = [p_x, p_y, v_x, v_y].

    Viscous damping c and Coulomb friction μg that never reverses the velocity, with Euler
    position updates over dt; Gaussian noise of std ``noise`` (positions) and 2·noise (velocities).
    """
    dt, c, mu_g = 0.1, 0.5, 0.3
    p, v = state[..., :2], state[..., 2:]
    speed = v.norm(dim=-1, keepdim=True)
    brake = torch.clamp(mu_g * dt / speed.clamp_min(1e-12), max=1.0)
    v_next = v * math.exp(-c * dt) * (1.0 - brake)
    p_next = p + dt * v
    nxt = torch.cat([p_next, v_next], -1)
    scale = torch.tensor([noise, noise, 2 * noise, 2 * noise], dtype=state.dtype)
    return nxt + scale * torch.randn(nxt.shape, generator=generator, dtype=state.dtype)


def random_states(n: int, generator: torch.Generator) -> torch.Tensor:
    p = torch.rand(n, 2, generator=generator, dtype=torch.float64) * 2.0 - 1.0
    v = torch.rand(n, 2, generator=generator, dtype=torch.float64) * 3.0 - 1.5
    return torch.cat([p, v], -1)


@pytest.fixture(scope="module")
def smooth_data():
    g = torch.Generator().manual_seed(1)
    X = torch.rand(40, 3, generator=g, dtype=torch.float64) * 4 - 2
    Y = torch.stack([torch.sin(X[:, 0]) + 0.5 * X[:, 1], X[:, 1] * X[:, 2] + X[:, 0]], -1)
    Y = Y + 0.05 * torch.randn(Y.shape, generator=g, dtype=torch.float64)
    Xs = torch.rand(15, 3, generator=g, dtype=torch.float64) * 4 - 2
    return X, Y, Xs


@pytest.fixture(scope="module")
def fitted(smooth_data):
    X, Y, _ = smooth_data
    model = GPForwardModel()
    result = model.fit(X, Y)
    return model, result


# ----------------------------------------------------------------------------- posterior


def test_predictions_equal_closed_form_posterior(smooth_data, fitted):
    X, Y, Xs = smooth_data
    model, result = fitted
    assert isinstance(result, FitResult) and result.converged
    mean_ref, latent_ref, noisy_ref = closed_form_posterior(model, X, Y, Xs)
    mean, var = model.predict(Xs)
    _, var_latent = model.predict(Xs, observation_noise=False)
    assert_close(mean, torch.from_numpy(mean_ref), rtol=0, atol=1e-6)
    assert_close(var, torch.from_numpy(noisy_ref), rtol=0, atol=1e-6)
    assert_close(var_latent, torch.from_numpy(latent_ref), rtol=0, atol=1e-6)


def test_predictions_equal_gpytorch_exact_prediction(smooth_data, fitted):
    """The cached diagonal posterior agrees with GPyTorch's own eval-mode prediction."""
    _, _, Xs = smooth_data
    model, _ = fitted
    gp = GPForwardModel.from_checkpoint(model.to_checkpoint()).gp
    gp.eval()
    z = model.input_standardizer.transform(Xs).expand(2, *Xs.shape)
    with torch.no_grad(), gpytorch.settings.max_cholesky_size(10_000):
        noisy = gp.likelihood(gp(z))
    scale = model.output_standardizer.scale
    mean, var = model.predict(Xs)
    assert_close(mean, model.output_standardizer.untransform(noisy.mean.mT), rtol=0, atol=1e-8)
    assert_close(var, noisy.variance.mT * scale.square(), rtol=0, atol=1e-8)


def test_difference_model_equals_closed_form_posterior(smooth_data):
    X, Y, Xs = smooth_data
    model = GPForwardModel(predict_differences=True)
    model.fit(X, Y)
    mean_ref, _, noisy_ref = closed_form_posterior(model, X, Y, Xs, differences=True)
    mean, var = model.predict(Xs)
    assert_close(mean, torch.from_numpy(mean_ref), rtol=0, atol=1e-6)
    assert_close(var, torch.from_numpy(noisy_ref), rtol=0, atol=1e-6)


def test_cached_posterior_follows_new_data_and_moves(smooth_data):
    X, Y, Xs = smooth_data
    model = GPForwardModel(max_iter=30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(X[:30], Y[:30])
    model.predict(Xs)  # builds the cached factorisation
    model.fit(X, Y, optimize=False)
    mean_ref, _, noisy_ref = closed_form_posterior(model, X, Y, Xs)
    mean, var = model.predict(Xs)
    assert_close(mean, torch.from_numpy(mean_ref), rtol=0, atol=1e-6)
    assert_close(var, torch.from_numpy(noisy_ref), rtol=0, atol=1e-6)
    mean32, _ = model.to(torch.float32).predict(Xs)
    assert mean32.dtype == torch.float32


def test_outputs_are_one_batch_gp(fitted):
    model, _ = fitted
    hp = model.hyperparameters()
    assert hp["lengthscale"].shape == (2, 3)  # ARD: one lengthscale per output and input
    assert hp["noise"].shape == hp["outputscale"].shape == hp["mean"].shape == (2,)
    assert model.gp.train_targets.shape == (2, 40)
    assert bool((hp["noise"] >= model.noise_lower_bound).all())


# ----------------------------------------------------------------------------- calibration


def test_calibration_on_damped_sliding_puck():
    g = torch.Generator().manual_seed(7)
    X_train, X_test = random_states(250, g), random_states(300, g)
    Y_train, Y_test = puck_step(X_train, g), puck_step(X_test, g)
    model = GPForwardModel(predict_differences=True)
    model.fit(X_train, Y_train)
    mean, var = model.predict(X_test)
    inside = ((Y_test - mean).abs() <= 2 * var.sqrt()).double().mean(0)
    assert bool((inside >= 0.9).all()), f"2σ coverage per output {inside.tolist()}"
    rmse = (Y_test - mean).square().mean(0).sqrt()
    spread = Y_test.std(0)
    assert bool((rmse < 0.1 * spread).all()), f"rmse {rmse.tolist()} vs spread {spread.tolist()}"
    # not trivially wide either: the band tracks the true noise (std 0.005 / 0.01)
    noise_std = torch.tensor([0.005, 0.005, 0.01, 0.01], dtype=torch.float64)
    assert bool((var.sqrt().median(0).values < 3 * noise_std).all())


# ----------------------------------------------------------------------------- sampling


def test_sample_moments_match_prediction(fitted, smooth_data):
    model, _ = fitted
    Xs = smooth_data[2][:4]
    mean, var = model.predict(Xs)
    draws = model.sample(Xs, generator=torch.Generator().manual_seed(0), sample_shape=(20000,))
    assert draws.shape == (20000, 4, 2)
    se = (var / 20000).sqrt()
    assert bool(((draws.mean(0) - mean).abs() < 5 * se).all())
    assert_close(draws.var(0), var, rtol=0.05, atol=0)


def test_sample_is_reproducible_with_generator(fitted, smooth_data):
    model, _ = fitted
    Xs = smooth_data[2]
    a = model.sample(Xs, generator=torch.Generator().manual_seed(3))
    b = model.sample(Xs, generator=torch.Generator().manual_seed(3))
    assert_close(a, b, rtol=0, atol=0)


def test_batched_and_scalar_shapes():
    g = torch.Generator().manual_seed(2)
    X = torch.rand(25, 2, generator=g, dtype=torch.float64)
    y = X.sum(-1) + 0.01 * torch.randn(25, generator=g, dtype=torch.float64)
    model = GPForwardModel(max_iter=50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(X, y)
    mean, var = model.predict(torch.rand(3, 5, 2, generator=g, dtype=torch.float64))
    assert mean.shape == var.shape == (3, 5)
    assert model.sample(torch.rand(7, 2, dtype=torch.float64), sample_shape=(2,)).shape == (2, 7)
    empty_mean, _ = model.predict(torch.zeros(0, 2, dtype=torch.float64))
    assert empty_mean.shape == (0,)


def test_chunked_prediction_matches_unchunked(fitted, smooth_data):
    model, _ = fitted
    Xs = smooth_data[2]
    reference = model.predict(Xs)
    model.predict_batch_size = 4
    try:
        chunked = model.predict(Xs)
    finally:
        model.predict_batch_size = 1024
    assert_close(chunked, reference, rtol=1e-10, atol=1e-10)


# ----------------------------------------------------------------------------- refits


def test_refit_on_growing_data_warm_starts(smooth_data):
    X, Y, _ = smooth_data
    model = GPForwardModel()
    first = model.fit(X[:30], Y[:30])
    theta = model.hyperparameters()
    model.fit(X, Y, optimize=False)  # new data, same θ
    for key, value in model.hyperparameters().items():
        assert_close(value, theta[key], rtol=0, atol=0)
    warm = model.fit(X, Y)
    cold = GPForwardModel().fit(X, Y)
    assert warm.warm_start and not cold.warm_start and not first.warm_start
    # the warm fit starts near its optimum; the cold one from the default θ
    assert warm.history[0] - warm.neg_mll < 0.2 * (cold.history[0] - cold.neg_mll)
    assert warm.neg_mll == pytest.approx(cold.neg_mll, abs=1e-3)
    assert model.train_X.shape == (40, 3)


def test_loss_tolerance_stops_early_at_the_same_optimum():
    """The default loss tolerance (1e-6 per point) ends the fit in fewer evaluations than a
    near-zero one, at a likelihood within 1e-5 per point and with the same predictions to
    well inside their predictive standard deviation."""
    g = torch.Generator().manual_seed(0)
    X = random_states(300, g)
    Y = puck_step(X, g)
    Xs = random_states(50, g)
    loose, tight = GPForwardModel(), GPForwardModel(loss_tolerance=1e-12)
    fast, slow = loose.fit(X, Y), tight.fit(X, Y)
    assert fast.converged and slow.converged
    assert fast.evaluations < slow.evaluations
    assert fast.neg_mll == pytest.approx(slow.neg_mll, abs=1e-5)
    (m1, v1), (m2, _) = loose.predict(Xs), tight.predict(Xs)
    assert float(((m1 - m2).abs() / v1.sqrt()).max()) < 0.01
    assert loose.config()["loss_tolerance"] == 1e-6


def test_fresh_restart_keeps_the_more_likely_of_the_warm_and_fresh_refit(tmp_path):
    """Fitted first on 20 noise-free points of a linear map (the noise reaches its lower bound),
    then refitted on 60 noisy ones: a warm refit stays near the bound (negative log likelihood
    0.13–0.36 per point on these draws, against −0.48 to −0.70 from the defaults).
    ``fresh_restart`` ends at the lower of the warm and the fresh likelihood, with the winner's
    predictions, and the setting survives a save and load."""
    for seed in range(4):
        g = torch.Generator().manual_seed(seed)
        w = torch.tensor([[1.0], [2.0], [-1.0]], dtype=torch.float64)
        x1 = torch.rand(20, 3, generator=g, dtype=torch.float64)
        x2 = torch.rand(60, 3, generator=g, dtype=torch.float64)
        y2 = x2 @ w + 0.05 * torch.randn(60, 1, generator=g, dtype=torch.float64)
        fits = {}
        for name, restart in (("warm", False), ("both", True)):
            model = GPForwardModel(fresh_restart=restart)
            model.fit(x1, x1 @ w)
            assert float(model.hyperparameters()["noise"]) < 1.01e-5
            fits[name] = (model, model.fit(x2, y2))
        fresh = GPForwardModel()
        fits["fresh"] = (fresh, fresh.fit(x2, y2))
        model, result = fits["both"]
        best = min(("warm", "fresh"), key=lambda k: fits[k][1].neg_mll)
        assert fits["warm"][1].neg_mll > fits["fresh"][1].neg_mll + 0.5  # the warm one is stuck
        assert result.neg_mll == fits[best][1].neg_mll
        assert result.warm_start == (best == "warm") and model.last_fit is result
        probe = torch.rand(10, 3, generator=g, dtype=torch.float64)
        for got, want in zip(model.predict(probe), fits[best][0].predict(probe), strict=True):
            assert_close(got, want, rtol=0, atol=0)
    model.save(tmp_path / "gp.pt")
    assert GPForwardModel.load(tmp_path / "gp.pt").fresh_restart


def test_adam_and_progress_options(smooth_data):
    X, Y, Xs = smooth_data
    model = GPForwardModel(optimizer="adam", max_iter=150, lr=0.1, progress=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        result = model.fit(X, Y)
    assert len(result.history) == result.evaluations > 0
    assert result.history[-1] < result.history[0]
    mean, var = model.predict(Xs)
    assert bool(torch.isfinite(mean).all() and (var > 0).all())


def test_max_iter_reached_warns(smooth_data):
    X, Y, _ = smooth_data
    with pytest.warns(ConvergenceWarning, match="max_iter"):
        result = GPForwardModel(max_iter=2).fit(X, Y)
    assert not result.converged


def test_hyperparameters_from_subset_condition_on_all_data(smooth_data):
    X, Y, Xs = smooth_data
    # to the gradient tolerance, so that the stationarity check below is sharp
    model = GPForwardModel(max_fit_points=25, subset_seed=3, loss_tolerance=0.0)
    model.fit(X, Y)
    assert model.gp.train_targets.shape == (2, 40)  # the posterior uses all 40 points
    mean_ref, _, noisy_ref = closed_form_posterior(model, X, Y, Xs)
    mean, var = model.predict(Xs)
    assert_close(mean, torch.from_numpy(mean_ref), rtol=0, atol=1e-6)
    assert_close(var, torch.from_numpy(noisy_ref), rtol=0, atol=1e-6)
    # θ is a stationary point of the objective on the subset, not on all data
    subset = torch.randperm(40, generator=torch.Generator().manual_seed(3))[:25]
    gp = GPForwardModel.from_checkpoint(model.to_checkpoint()).gp
    gp.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)
    x_all, y_all = gp.train_inputs[0], gp.train_targets

    def grad_norm(idx):
        gp.zero_grad()
        with gpytorch.settings.max_cholesky_size(10_000):
            x, y = x_all[:, idx], y_all[:, idx]
            gp.set_train_data(x, y, strict=False)
            (-mll(gp(x), y).sum()).backward()
        return max(float(p.grad.abs().max()) for p in gp.parameters() if p.grad is not None)

    assert grad_norm(subset) < 1e-4
    assert grad_norm(torch.arange(40)) > 1e-3


# ----------------------------------------------------------------------------- persistence


def test_save_load_round_trip_is_identical(tmp_path, fitted, smooth_data):
    model, _ = fitted
    Xs = smooth_data[2]
    path = tmp_path / "gp.pt"
    model.save(path)
    loaded = GPForwardModel.load(path)
    for a, b in zip(model.predict(Xs), loaded.predict(Xs), strict=True):
        assert_close(b, a, rtol=0, atol=0)
    gen = torch.Generator
    assert_close(
        loaded.sample(Xs, generator=gen().manual_seed(5)),
        model.sample(Xs, generator=gen().manual_seed(5)),
        rtol=0,
        atol=0,
    )
    assert loaded.config() == model.config()


def test_save_load_difference_model(tmp_path, smooth_data):
    X, Y, Xs = smooth_data
    model = GPForwardModel(predict_differences=True, state_columns=[2, 0], max_iter=40)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(X, Y)
    model.save(tmp_path / "diff.pt")
    loaded = GPForwardModel.load(tmp_path / "diff.pt")
    assert_close(loaded.predict(Xs), model.predict(Xs), rtol=0, atol=0)


def test_load_rejects_foreign_file(tmp_path):
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a torchreps file"):
        GPForwardModel.load(tmp_path / "other.pt")
    from torchreps import io as tio

    tio.save(tmp_path / "policy.pt", {"weights": torch.zeros(2)}, "torchreps.policy/1")
    with pytest.raises(ValueError, match="GPForwardModel"):  # one of ours, of another kind
        GPForwardModel.load(tmp_path / "policy.pt")


# ----------------------------------------------------------------------------- devices, dtypes


def test_dtype_move_keeps_predictions(fitted, smooth_data):
    model, _ = fitted
    Xs = smooth_data[2]
    mean64, var64 = model.predict(Xs)
    moved = GPForwardModel.from_checkpoint(model.to_checkpoint()).to(torch.float32)
    assert moved.dtype == torch.float32 and moved.train_X.dtype == torch.float32
    assert moved.input_standardizer.loc.dtype == torch.float32
    mean32, var32 = moved.predict(Xs)  # float64 input is cast to the model's dtype
    assert mean32.dtype == torch.float32
    # float32 Cholesky of a kernel with condition number ~1e4: agreement to ~1e-2 of the scale
    assert_close(mean32.double(), mean64, rtol=0, atol=2e-2 * float(mean64.std()))
    assert_close(var32.double(), var64, rtol=0.1, atol=1e-4)


def test_float32_model_fits():
    g = torch.Generator().manual_seed(4)
    X = torch.rand(30, 2, generator=g)
    Y = torch.sin(4 * X) + 0.02 * torch.randn(30, 2, generator=g)
    model = GPForwardModel(dtype=torch.float32, max_iter=60)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(X, Y)
    mean, _ = model.predict(X)
    assert mean.dtype == torch.float32
    assert float((mean - Y).abs().max()) < 0.1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_move(fitted, smooth_data):
    model, _ = fitted
    Xs = smooth_data[2]
    ref = model.predict(Xs)
    cuda = GPForwardModel.from_checkpoint(model.to_checkpoint()).to("cuda")
    mean, var = cuda.predict(Xs.cuda())
    assert mean.is_cuda
    assert_close((mean.cpu(), var.cpu()), ref, rtol=1e-6, atol=1e-8)
    draws = cuda.sample(Xs.cuda(), generator=torch.Generator("cuda").manual_seed(0))
    assert draws.is_cuda


# ----------------------------------------------------------------------------- numerics, errors


def test_ill_conditioned_kernel_gets_jitter_with_typed_warning():
    g = torch.Generator().manual_seed(0)
    X = torch.rand(8, 2, generator=g).repeat(6, 1)  # every input six times, noise-free targets
    Y = torch.sin(3 * X[:, :1]) + X[:, 1:]
    model = GPForwardModel(noise_lower_bound=1e-12, use_priors=False, dtype=torch.float32)
    with warnings.catch_warnings():
        # on such data the hyperparameter fit may also stop at max_iter (a typed warning too)
        warnings.filterwarnings("ignore", category=ConvergenceWarning)
        with pytest.warns(NumericalWarning, match="ill-conditioned"):
            model.fit(X, Y)
    with pytest.warns(NumericalWarning):
        mean, var = model.predict(torch.rand(5, 2, generator=g))
    assert bool(torch.isfinite(mean).all() and torch.isfinite(var).all())


@pytest.mark.parametrize(
    ("X", "Y", "match"),
    [
        (torch.tensor([[0.0], [float("nan")], [1.0]]), torch.zeros(3, 1), "X contains"),
        (
            torch.zeros(3, 1) + torch.arange(3.0)[:, None],
            torch.tensor([0.0, float("inf"), 1.0]),
            "Y",
        ),
        (torch.zeros(2, 1), torch.zeros(2, 1), "min_points"),
        (torch.zeros(4, 1), torch.zeros(3, 1), "same rows"),
        (torch.zeros(4, 1, 1), torch.zeros(4, 1), "X must be 2-D"),
        (torch.zeros(4, 1), torch.zeros(4, 1, 1), "Y must be"),
    ],
)
def test_bad_training_data_raises(X, Y, match):
    with pytest.raises(ValueError, match=match):
        GPForwardModel().fit(X, Y)


def test_bad_prediction_input_and_unfitted(fitted):
    model, _ = fitted
    with pytest.raises(ValueError, match=r"X must have shape \(\.\.\., 3\)"):
        model.predict(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="X contains"):
        model.predict(torch.full((1, 3), float("nan")))
    with pytest.raises(RuntimeError, match="not fitted"):
        GPForwardModel().predict(torch.zeros(1, 3))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"optimizer": "sgd"}, "optimizer"),
        ({"noise_lower_bound": 0.0}, "noise_lower_bound"),
        ({"min_points": 1}, "min_points"),
        ({"max_iter": -1}, "max_iter"),
        ({"loss_tolerance": -1e-6}, "loss_tolerance"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GPForwardModel(**kwargs)


def test_bad_state_columns():
    model = GPForwardModel(predict_differences=True, state_columns=[5])
    with pytest.raises(ValueError, match="state_columns"):
        model.fit(torch.rand(5, 2), torch.rand(5, 1))


def test_fit_does_not_mutate_caller_arrays():
    g = np.random.default_rng(0)
    X, Y = g.normal(size=(12, 2)), g.normal(size=(12, 2))
    X0, Y0 = X.copy(), Y.copy()
    model = GPForwardModel(max_iter=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(X, Y)
    model.train_X.add_(1.0)
    np.testing.assert_array_equal(X, X0)
    np.testing.assert_array_equal(Y, Y0)


SCALES = [(1.0, 1e-12), (1e-12, 1e-12), (1.0, 1e-15), (1e15, 1e15), (1e-15, 1.0), (1.0, 1e15)]


@pytest.mark.parametrize(("x_scale", "y_scale"), SCALES)
def test_predictions_scale_with_the_data(x_scale, y_scale):
    """Standardisation is relative: the same data at any scale gives the same (scaled) fit."""
    g = torch.Generator().manual_seed(0)
    X = torch.rand(60, 2, dtype=torch.float64, generator=g)
    Y = torch.sin(3 * X).sum(1, keepdim=True)
    Xt = torch.rand(10, 2, dtype=torch.float64, generator=g)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = GPForwardModel()
        ref.fit(X, Y)
        model = GPForwardModel()
        model.fit(X * x_scale, Y * y_scale)
    mean, var = model.predict(Xt * x_scale)
    ref_mean, ref_var = ref.predict(Xt)
    torch.testing.assert_close(mean / y_scale, ref_mean, rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(var / y_scale**2, ref_var, rtol=1e-5, atol=1e-10)
