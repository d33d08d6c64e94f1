"""Reward model of the seed paper's "GP direct" baseline: one GP from (s, ω) to R."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from torchreps import io as tio

from ._checks import as_tensor, check_matrix
from .base import ReturnModel
from .gp import FitResult, GPForwardModel

__all__ = ["GPDirect", "GPRewardModel"]

_FORMAT = "torchreps.models.GPRewardModel/1"


class GPRewardModel(nn.Module):
    """R(s, ω) ~ GP on the joined input x = [s, ω], a single-output :class:`GPForwardModel`.

    Predictions follow R&W Eq. 2.25–2.26 on the standardised inputs and returns (see
    :class:`GPForwardModel`); refits on growing data warm-start from the last hyperparameters.

    Args:
        gp: The configured single-output GP to use (default: ``GPForwardModel()``).
    """

    def __init__(self, gp: GPForwardModel | None = None) -> None:
        super().__init__()
        if gp is None:
            gp = GPForwardModel()
        if not isinstance(gp, GPForwardModel):
            raise TypeError(f"gp must be a GPForwardModel, got {type(gp)!r}")
        if gp.predict_differences:
            raise ValueError("gp must not use predict_differences for a reward model")
        self.gp = gp
        self.context_dim: int | None = None

    def _join(
        self, contexts: Tensor | None, params: Tensor, *, fitting: bool
    ) -> tuple[Tensor, int]:
        """Returns x = [s, ω] (`... x (d_s + d_ω)`) and d_s."""
        params = as_tensor(params, "params", dtype=self.gp.dtype, device=self.gp.device)
        if params.dim() < 1:
            raise ValueError(f"params must have shape (..., d_omega), got {tuple(params.shape)}")
        if fitting:
            params = check_matrix(params, "params")
        if contexts is None:
            contexts = params.new_zeros(*params.shape[:-1], 0)
        contexts = as_tensor(contexts, "contexts", dtype=self.gp.dtype, device=self.gp.device)
        if fitting and contexts.dim() == 1:
            contexts = contexts.unsqueeze(-1)
        if contexts.shape[:-1] != params.shape[:-1]:
            raise ValueError(
                f"contexts and params must share leading shape, got {tuple(contexts.shape)} "
                f"and {tuple(params.shape)}"
            )
        if not fitting and contexts.shape[-1] != self.context_dim:
            raise ValueError(
                f"contexts must have {self.context_dim} column(s), got {tuple(contexts.shape)}"
            )
        return torch.cat([contexts, params], dim=-1), contexts.shape[-1]

    def fit(
        self, contexts: Tensor | None, params: Tensor, returns: Tensor, *, optimize: bool = True
    ) -> FitResult | None:
        """Fits R(s, ω) to observed returns.

        Args:
            contexts: s, `N x d_s` (``None`` for a non-contextual task).
            params: ω, `N x d_ω`.
            returns: R, `N`.
            optimize: Re-optimise the hyperparameters (else only condition on the data).

        Returns:
            The GP's :class:`FitResult` (``None`` without optimisation).
        """
        returns = as_tensor(returns, "returns", dtype=self.gp.dtype, device=self.gp.device)
        if returns.dim() != 1:
            raise ValueError(f"returns must be 1-D (N), got shape {tuple(returns.shape)}")
        X, context_dim = self._join(contexts, params, fitting=True)
        if returns.shape[0] != X.shape[0]:
            raise ValueError(
                f"returns must have one entry per row of params ({X.shape[0]}), "
                f"got {returns.shape[0]}"
            )
        result = self.gp.fit(X, returns, optimize=optimize)
        self.context_dim = context_dim
        return result

    def predict(
        self, contexts: Tensor | None, params: Tensor, *, observation_noise: bool = True
    ) -> tuple[Tensor, Tensor]:
        """Mean and variance of R at (s, ω), each `...` for inputs `... x d_s`, `... x d_ω`."""
        self._require_fitted()
        return self.gp.predict(
            self._join(contexts, params, fitting=False)[0], observation_noise=observation_noise
        )

    def sample(
        self,
        contexts: Tensor | None,
        params: Tensor,
        generator: torch.Generator | None = None,
        sample_shape: torch.Size | tuple[int, ...] = (),
    ) -> Tensor:
        """Draws R ~ N(μ, σ²) independently per point, `sample_shape x ...`."""
        self._require_fitted()
        return self.gp.sample(
            self._join(contexts, params, fitting=False)[0],
            generator=generator,
            sample_shape=sample_shape,
        )

    def save(self, path: str | Path) -> None:
        """Writes the context dimension and the GP checkpoint to ``path``."""
        self._require_fitted()
        blob = {"format": _FORMAT, "context_dim": self.context_dim, "gp": self.gp.to_checkpoint()}
        tio.save(path, blob, _FORMAT)

    @classmethod
    def load(
        cls, path: str | Path, map_location: torch.device | str | None = None
    ) -> GPRewardModel:
        """Rebuilds a model written by :meth:`save`."""
        blob = tio.load(path, _FORMAT, map_location=map_location, weights_only=True)
        if not isinstance(blob, dict) or blob.get("format") != _FORMAT:
            raise ValueError(f"path {str(path)!r} does not hold a saved GPRewardModel")
        model = cls(GPForwardModel.from_checkpoint(blob["gp"], map_location=map_location))
        model.context_dim = int(blob["context_dim"])
        return model

    def _require_fitted(self) -> None:
        if self.context_dim is None or not self.gp.is_fitted:
            raise RuntimeError(
                "GPRewardModel is not fitted yet; call fit(contexts, params, returns)"
            )


class GPDirect(ReturnModel):
    """The "GP direct" baseline: one GP from x = [s, ω] to R (a :class:`GPRewardModel`).

    R̂ is the GP's posterior mean, which is the mean of infinitely many draws of R.

    Args:
        gp_options: keyword arguments of :class:`~torchreps.models.GPForwardModel` (e.g.
            ``max_iter``, ``max_fit_points``, ``device``).
    """

    def __init__(self, gp_options: dict[str, Any] | None = None) -> None:
        self.gp_options = dict(gp_options or {})
        self.model = GPRewardModel(GPForwardModel(**self.gp_options))
        self._data: list[tuple[torch.Tensor, ...]] = []

    def add(self, contexts, params, returns, info=None) -> None:
        batch = tuple(
            as_tensor(t, name, dtype=torch.float64, device="cpu").detach()
            for t, name in ((contexts, "contexts"), (params, "params"), (returns, "returns"))
        )
        s, omega, r = batch
        n = omega.shape[0] if omega.ndim == 2 else -1
        if n < 1 or s.ndim != 2 or s.shape[0] != n or r.shape != (n,):
            raise ValueError(
                "contexts, params and returns must have shapes (n, d_s), (n, d_ω) and (n,) with "
                f"n >= 1, got {tuple(s.shape)}, {tuple(omega.shape)} and {tuple(r.shape)}"
            )
        if self._data and (s.shape[1], omega.shape[1]) != tuple(
            d.shape[1] for d in self._data[0][:2]
        ):
            raise ValueError(
                f"contexts and params have {s.shape[1]} and {omega.shape[1]} columns, the data "
                f"added before {self._data[0][0].shape[1]} and {self._data[0][1].shape[1]}"
            )
        for name, t in zip(("contexts", "params", "returns"), batch, strict=True):
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"{name} contains NaN/inf")
        self._data.append(batch)

    def fit(self) -> None:
        if not self._data:
            raise ValueError("no data: add episodes before fitting")
        s, omega, r = (torch.cat(parts) for parts in zip(*self._data, strict=True))
        self.model.fit(s, omega, r)

    def expected_returns(self, contexts, params, generator) -> torch.Tensor:
        mean, _ = self.model.predict(contexts, params, observation_noise=False)
        return mean

    def state_dict(self) -> dict[str, Any]:
        fitted = self.model.context_dim is not None
        return {
            "data": [list(d) for d in self._data],
            "gp": self.model.gp.to_checkpoint() if fitted else None,
            "context_dim": self.model.context_dim,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._data = [tuple(d) for d in state["data"]]
        if state["gp"] is None:
            self.model = GPRewardModel(GPForwardModel(**self.gp_options))
        else:
            self.model = GPRewardModel(GPForwardModel.from_checkpoint(state["gp"]))
            self.model.context_dim = state["context_dim"]
