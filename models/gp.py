"""Multi-output exact GP forward model (as in GPREPS, Kupcsik et al., AAAI 2013): one batch GP,
one independent output per dimension."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import torch
from torch import Tensor

from torchreps import io as tio

from ._batch_gp import BatchExactGP
from ._checks import as_tensor, check_finite, check_matrix
from ._mll import FitResult, fit_hyperparameters
from ._numerics import exact_solves
from ._standardize import Standardizer
from .base import ForwardModel

__all__ = ["FitResult", "GPForwardModel"]

_FORMAT = "torchreps.models.GPForwardModel/1"


class GPForwardModel(ForwardModel):
    """Independent exact GPs y_a = f_a(x) + ε_a for every output a, fitted as one batch GP.

    Inputs and targets are standardised per column inside the model; hyperparameters
    θ_a = (c_a, σ_f,a, ℓ_a, σ_n,a) maximise the log marginal likelihood (Rasmussen & Williams
    2006, Eq. 2.30) plus log priors. Predictions are the exact GP posterior (R&W Eq. 2.25–2.26)

        μ_a(x*) = c_a + k_a(x*)ᵀ (K_a + σ²_n,a I)⁻¹ (y_a − c_a)
        σ²_a(x*) = k_a(x*, x*) − k_a(x*)ᵀ (K_a + σ²_n,a I)⁻¹ k_a(x*) [+ σ²_n,a]

    mapped back to the original units. With ``predict_differences=True`` the GP models
    Δ = y − x[state_columns] (e.g. x_{t+1} − x_t), and predictions add x[state_columns] back.

    Args:
        predict_differences: Model y − x[state_columns] instead of y.
        state_columns: Input columns that y differences are taken against (default: the first
            d_out columns). Only used with ``predict_differences``.
        optimizer: ``"lbfgs"`` (strong-Wolfe L-BFGS) or ``"adam"``.
        max_iter: Optimiser iterations per fit.
        lr: Adam learning rate (ignored by L-BFGS).
        tolerance: L-BFGS gradient tolerance; for Adam the relative change of the loss.
        loss_tolerance: L-BFGS also stops when an iteration lowers the loss (the negative log
            marginal likelihood per point, summed over outputs) by less than this, or moves no
            log-hyperparameter by more. The default 1e-6 per point is 7e-4 nats of the whole
            likelihood at N = 700, far below the hyperparameters' own statistical resolution;
            measured on a 6 → 4 system at N = 700 (three draws), it stops after 29–40
            evaluations instead of 91–110 at 1e-9, with the held-out RMSE and NLPD equal to four
            digits.
        noise_lower_bound: Lower bound on σ²_n in standardised units (keeps fits from
            interpolating noise-free data with a singular kernel matrix).
        use_priors: Put log-normal priors on lengthscales and signal variances.
        warm_start: Start refits from the last hyperparameters when the dimensions match.
        fresh_restart: On a warm-started refit, also fit from the default hyperparameters and
            keep whichever fit has the lower negative log marginal likelihood (a fit whose
            final likelihood is not finite loses). A warm start alone can stay in the basin of
            the data it was last fitted on: a noise that reached ``noise_lower_bound`` on a few
            points keeps the GP interpolating later, noisier data (its refits stop after 0–1
            iterations). Costs a second fit per refit.
        min_points: Fewest training points accepted.
        max_fit_points: If set and N exceeds it, θ is fitted on a random subset of this many
            points (O(n³) per evaluation instead of O(N³)); the posterior then conditions
            exactly on all N points with that θ.
        subset_seed: Seed of the subset draw (refits on the same data pick the same subset).
        progress: Show a progress bar with the loss during fits.
        predict_batch_size: Test points per posterior evaluation (bounds memory; `D x n x N`).
        cholesky_max_tries: Jitter escalations before a factorisation gives up.
        device: Device of the model.
        dtype: Floating dtype of the model (float64 recommended).
    """

    def __init__(
        self,
        *,
        predict_differences: bool = False,
        state_columns: Sequence[int] | None = None,
        optimizer: Literal["lbfgs", "adam"] = "lbfgs",
        max_iter: int = 200,
        lr: float = 0.05,
        tolerance: float = 1e-5,
        loss_tolerance: float = 1e-6,
        noise_lower_bound: float = 1e-5,
        use_priors: bool = True,
        warm_start: bool = True,
        fresh_restart: bool = False,
        min_points: int = 3,
        max_fit_points: int | None = None,
        subset_seed: int = 0,
        progress: bool = False,
        predict_batch_size: int = 1024,
        cholesky_max_tries: int = 6,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        if optimizer not in ("lbfgs", "adam"):
            raise ValueError(f"optimizer must be 'lbfgs' or 'adam', got {optimizer!r}")
        if max_iter < 0:
            raise ValueError(f"max_iter must be >= 0, got {max_iter}")
        if not loss_tolerance >= 0:
            raise ValueError(f"loss_tolerance must be >= 0, got {loss_tolerance}")
        if not noise_lower_bound > 0:
            raise ValueError(f"noise_lower_bound must be > 0, got {noise_lower_bound}")
        if min_points < 2:
            raise ValueError(f"min_points must be >= 2 (standardisation needs 2), got {min_points}")
        if max_fit_points is not None and max_fit_points < min_points:
            raise ValueError(f"max_fit_points must be >= min_points, got {max_fit_points}")
        if predict_batch_size < 1:
            raise ValueError(f"predict_batch_size must be >= 1, got {predict_batch_size}")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, got {dtype}")
        self.predict_differences = bool(predict_differences)
        self.state_columns = None if state_columns is None else [int(c) for c in state_columns]
        self.optimizer = optimizer
        self.max_iter = int(max_iter)
        self.lr = float(lr)
        self.tolerance = float(tolerance)
        self.loss_tolerance = float(loss_tolerance)
        self.noise_lower_bound = float(noise_lower_bound)
        self.use_priors = bool(use_priors)
        self.warm_start = bool(warm_start)
        self.fresh_restart = bool(fresh_restart)
        self.min_points = int(min_points)
        self.max_fit_points = None if max_fit_points is None else int(max_fit_points)
        self.subset_seed = int(subset_seed)
        self.progress = bool(progress)
        self.predict_batch_size = int(predict_batch_size)
        self.cholesky_max_tries = int(cholesky_max_tries)
        # Carries the model's device and dtype before any data is seen.
        self.register_buffer("_anchor", torch.zeros((), device=device, dtype=dtype))
        # Training data in original units; X: shape [N, d_in], Y: shape [N, d_out] or [N].
        self.register_buffer("train_X", None)
        self.register_buffer("train_Y", None)
        self.gp: BatchExactGP | None = None
        self.input_standardizer: Standardizer | None = None
        self.output_standardizer: Standardizer | None = None
        self.last_fit: FitResult | None = None

    # ------------------------------------------------------------------ properties
    @property
    def device(self) -> torch.device:
        return self._anchor.device

    @property
    def dtype(self) -> torch.dtype:
        return self._anchor.dtype

    @property
    def is_fitted(self) -> bool:
        return self.gp is not None

    @property
    def input_dim(self) -> int:
        self._require_fitted()
        return self.train_X.shape[-1]

    @property
    def output_dim(self) -> int:
        self._require_fitted()
        return 1 if self.train_Y.dim() == 1 else self.train_Y.shape[-1]

    def hyperparameters(self) -> dict[str, Tensor]:
        """Fitted hyperparameters in standardised units (detached copies).

        Returns:
            ``mean`` c (`D`), ``outputscale`` σ²_f (`D`), ``lengthscale`` ℓ (`D x d_in`) and
            ``noise`` σ²_n (`D`).
        """
        self._require_fitted()
        gp = self.gp
        return {
            "mean": gp.mean_module.constant.detach().clone().reshape(-1),
            "outputscale": gp.covar_module.outputscale.detach().clone().reshape(-1),
            "lengthscale": gp.covar_module.base_kernel.lengthscale.detach().clone().squeeze(-2),
            "noise": gp.likelihood.noise.detach().clone().reshape(-1),
        }

    # ------------------------------------------------------------------ fitting
    def fit(
        self, X: Tensor, Y: Tensor, *, optimize: bool = True, progress: bool | None = None
    ) -> FitResult | None:
        """Conditions the GP on (X, Y) and maximises the marginal likelihood.

        A refit with the same dimensions starts from the current hyperparameters (warm start);
        ``optimize=False`` only swaps in the data (and re-standardises), keeping θ.

        Args:
            X: Inputs, `N x d_in`.
            Y: Targets, `N x d_out`, or `N` for a single output (predictions are then `...`).
            optimize: Run the hyperparameter optimiser.
            progress: Override the constructor's ``progress``.

        Returns:
            The :class:`FitResult` (also stored as ``last_fit``), or ``None`` if not optimised.

        Raises:
            ValueError: On non-finite values, mismatched shapes or fewer than ``min_points`` rows.
        """
        X = check_matrix(as_tensor(X, "X", dtype=self.dtype, device=self.device), "X")
        Y = as_tensor(Y, "Y", dtype=self.dtype, device=self.device)
        if Y.dim() not in (1, 2):
            raise ValueError(f"Y must be 1-D (N) or 2-D (N x d_out), got shape {tuple(Y.shape)}")
        Y2 = check_matrix(Y, "Y")
        if Y2.shape[0] != X.shape[0]:
            raise ValueError(f"X and Y must have the same rows, got {X.shape[0]} and {Y2.shape[0]}")
        if X.shape[0] < self.min_points:
            raise ValueError(f"X has {X.shape[0]} point(s); at least min_points={self.min_points}")
        check_finite(X, "X")
        check_finite(Y, "Y")
        num_inputs, num_outputs = X.shape[1], Y2.shape[1]
        targets = (
            Y2 - X[:, self._columns(num_inputs, num_outputs)] if self.predict_differences else Y2
        )

        reuse = (
            self.warm_start
            and self.gp is not None
            and self.input_dim == num_inputs
            and self.output_dim == num_outputs
        )
        if not reuse:
            self.input_standardizer = Standardizer(num_inputs).to(self._anchor)
            self.output_standardizer = Standardizer(num_outputs).to(self._anchor)
        self.input_standardizer.fit(X)
        self.output_standardizer.fit(targets)
        self.train_X, self.train_Y = X.clone(), Y.clone()
        # Standardised data, replicated over the output batch: x shape [D, N, d_in], y [D, N].
        train_x = self.input_standardizer.transform(X).expand(num_outputs, *X.shape)
        train_y = self.output_standardizer.transform(targets).mT.contiguous()
        if reuse:
            self.gp.set_train_data(train_x, train_y, strict=False)
        else:
            self.gp = BatchExactGP(
                train_x,
                train_y,
                noise_lower_bound=self.noise_lower_bound,
                use_priors=self.use_priors,
            ).to(self._anchor)
        self.gp.clear_posterior()
        result = None
        if optimize and self.max_iter > 0:
            n = X.shape[0]
            subset = None
            if self.max_fit_points is not None and n > self.max_fit_points:
                draw = torch.Generator().manual_seed(self.subset_seed)
                subset = torch.randperm(n, generator=draw)[: self.max_fit_points].to(self.device)
                self.gp.set_train_data(train_x[:, subset], train_y[:, subset], strict=False)
            result = fit_hyperparameters(
                self.gp,
                optimizer=self.optimizer,
                max_iter=self.max_iter,
                lr=self.lr,
                tolerance=self.tolerance,
                loss_tolerance=self.loss_tolerance,
                progress=self.progress if progress is None else progress,
                warm=reuse,
                cholesky_max_tries=self.cholesky_max_tries,
            )
            if subset is not None:
                self.gp.set_train_data(train_x, train_y, strict=False)
            self.last_fit = result
            if reuse and self.fresh_restart:
                result = self._keep_fresh_if_better(X, Y, result, progress)
        self.eval()
        return result

    def _keep_fresh_if_better(
        self, X: Tensor, Y: Tensor, warm: FitResult, progress: bool | None
    ) -> FitResult:
        """Fits a copy from the default hyperparameters and adopts it if it is more likely."""
        options = self.config() | {"fresh_restart": False, "warm_start": False}
        options.pop("dtype")
        fresh = type(self)(**options, dtype=self.dtype, device=self.device)
        result = fresh.fit(X, Y, progress=progress)

        def loss(fit: FitResult) -> float:
            return fit.neg_mll if math.isfinite(fit.neg_mll) else math.inf

        if not loss(result) < loss(warm):
            return warm
        self.input_standardizer = fresh.input_standardizer
        self.output_standardizer = fresh.output_standardizer
        self.gp = fresh.gp
        self.last_fit = result
        return result

    def _columns(self, num_inputs: int, num_outputs: int) -> list[int]:
        columns = list(range(num_outputs)) if self.state_columns is None else self.state_columns
        if len(columns) != num_outputs or any(not 0 <= c < num_inputs for c in columns):
            raise ValueError(
                f"state_columns must list {num_outputs} input column(s) in [0, {num_inputs}) to "
                f"take differences against, got {columns}"
            )
        return columns

    # ------------------------------------------------------------------ prediction
    @torch.no_grad()
    def predict(self, X: Tensor, *, observation_noise: bool = True) -> tuple[Tensor, Tensor]:
        """Exact GP posterior mean and variance in the original units.

        Args:
            X: Test inputs, `... x d_in`.
            observation_noise: Include σ²_n (predictive of noisy targets y, as used when
                sampling transitions) or not (latent f).

        Returns:
            ``(mean, variance)``, each `... x d_out` (or `...` for a 1-D ``Y`` at fit time).
        """
        self._require_fitted()
        X = as_tensor(X, "X", dtype=self.dtype, device=self.device)
        if X.dim() < 1 or X.shape[-1] != self.input_dim:
            raise ValueError(f"X must have shape (..., {self.input_dim}), got {tuple(X.shape)}")
        check_finite(X, "X")
        batch_shape = X.shape[:-1]
        flat = X.reshape(-1, self.input_dim)
        z = self.input_standardizer.transform(flat)
        num_outputs = self.output_dim
        means, variances = [], []
        self.gp.eval()
        with exact_solves(
            cholesky_max_tries=self.cholesky_max_tries,
            context="GP prediction",
        ):
            for chunk in z.split(self.predict_batch_size):
                mean_z, var_z = self.gp.posterior(
                    chunk.expand(num_outputs, *chunk.shape), observation_noise
                )
                means.append(mean_z.mT)
                variances.append(var_z.mT)
        if means:
            mean_z, var_z = torch.cat(means), torch.cat(variances)
        else:
            mean_z = var_z = flat.new_zeros(0, num_outputs)
        mean = self.output_standardizer.untransform(mean_z)
        variance = self.output_standardizer.untransform_variance(var_z.clamp_min(0.0))
        if self.predict_differences:
            mean = mean + flat[:, self._columns(self.input_dim, num_outputs)]
        out_shape = batch_shape if self.train_Y.dim() == 1 else (*batch_shape, num_outputs)
        return mean.reshape(out_shape), variance.reshape(out_shape)

    def sample(
        self,
        X: Tensor,
        generator: torch.Generator | None = None,
        sample_shape: torch.Size | tuple[int, ...] = (),
        *,
        observation_noise: bool = True,
    ) -> Tensor:
        """Draws y ~ N(μ(x), diag σ²(x)) independently per point and output.

        Args:
            X: Inputs, `... x d_in`.
            generator: Optional generator on the model's device.
            sample_shape: Leading shape of independent draws.
            observation_noise: Include σ²_n in the drawn variance.

        Returns:
            Samples, `sample_shape x ... x d_out`.
        """
        mean, variance = self.predict(X, observation_noise=observation_noise)
        shape = torch.Size(sample_shape) + mean.shape
        eps = torch.randn(shape, generator=generator, dtype=mean.dtype, device=mean.device)
        return mean + variance.sqrt() * eps

    # ------------------------------------------------------------------ persistence
    def config(self) -> dict:
        """Constructor arguments (plain Python values) that rebuild this model."""
        return {
            "predict_differences": self.predict_differences,
            "state_columns": self.state_columns,
            "optimizer": self.optimizer,
            "max_iter": self.max_iter,
            "lr": self.lr,
            "tolerance": self.tolerance,
            "loss_tolerance": self.loss_tolerance,
            "noise_lower_bound": self.noise_lower_bound,
            "use_priors": self.use_priors,
            "warm_start": self.warm_start,
            "fresh_restart": self.fresh_restart,
            "min_points": self.min_points,
            "max_fit_points": self.max_fit_points,
            "subset_seed": self.subset_seed,
            "progress": self.progress,
            "predict_batch_size": self.predict_batch_size,
            "cholesky_max_tries": self.cholesky_max_tries,
            "dtype": str(self.dtype).removeprefix("torch."),
        }

    def save(self, path: str | Path) -> None:
        """Writes the configuration and ``state_dict`` (data, standardisation, θ) to ``path``
        (atomically, with a format tag and a SHA-256 digest: :mod:`torchreps.io`)."""
        tio.save(path, self.to_checkpoint(), _FORMAT)

    @classmethod
    def load(
        cls, path: str | Path, map_location: torch.device | str | None = None
    ) -> GPForwardModel:
        """Rebuilds a model written by :meth:`save` (read with ``weights_only=True``); a damaged,
        truncated or foreign file raises :class:`torchreps.io.FileFormatError` naming it."""
        blob = tio.load(path, _FORMAT, map_location=map_location, weights_only=True)
        return cls.from_checkpoint(blob, map_location=map_location, source=str(path))

    def to_checkpoint(self) -> dict:
        """The saved form: ``{"format", "config", "state_dict"}`` (tensors and plain values)."""
        return {"format": _FORMAT, "config": self.config(), "state_dict": self.state_dict()}

    @classmethod
    def from_checkpoint(
        cls, blob: dict, map_location: torch.device | str | None = None, source: str = "checkpoint"
    ) -> GPForwardModel:
        """Inverse of :meth:`to_checkpoint`: rebuilds the GP on the stored data, then loads θ."""
        if not isinstance(blob, dict) or blob.get("format") != _FORMAT:
            raise ValueError(f"{source!r} does not hold a saved GPForwardModel")
        config = dict(blob["config"])
        dtype = getattr(torch, config.pop("dtype"))
        state = blob["state_dict"]
        device = map_location if map_location is not None else state["_anchor"].device
        model = cls(**config, dtype=dtype, device=device)
        if "train_X" in state:
            model.fit(state["train_X"], state["train_Y"], optimize=False)
        model.load_state_dict(state)
        if model.gp is not None:
            model.gp.clear_posterior()
        return model

    def _apply(self, fn, *args, **kwargs):
        # Cached posterior solves live outside the module tree; drop them on device/dtype moves.
        if self.gp is not None:
            self.gp.clear_posterior()
        return super()._apply(fn, *args, **kwargs)

    def _require_fitted(self) -> None:
        if self.gp is None:
            raise RuntimeError("GPForwardModel is not fitted yet; call fit(X, Y) first")

    def extra_repr(self) -> str:
        if self.gp is None:
            return "unfitted"
        return f"N={self.train_X.shape[0]}, d_in={self.input_dim}, d_out={self.output_dim}"
