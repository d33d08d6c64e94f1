"""Type-II maximum likelihood for the batch GP: L-BFGS or Adam on −log p(y | X, θ) (private)."""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import dataclass, field

import gpytorch
import torch
from linear_operator.utils.cholesky import psd_safe_cholesky
from linear_operator.utils.errors import NanError, NotPSDError
from torch import Tensor
from tqdm.auto import tqdm

from torchreps.warnings import ConvergenceWarning

from ._numerics import exact_solves


@dataclass
class FitResult:
    """Outcome of one hyperparameter fit.

    Attributes:
        neg_mll: Final negative log marginal likelihood (plus negative log prior), summed over
            outputs and divided by N, as GPyTorch's ``ExactMarginalLogLikelihood`` scales it.
        iterations: Optimiser iterations performed.
        evaluations: Loss evaluations performed.
        converged: Whether the optimiser met its tolerance before ``max_iter``.
        warm_start: Whether the fit started from the previous hyperparameters.
        history: Loss after every evaluation.
    """

    neg_mll: float
    iterations: int
    evaluations: int
    converged: bool
    warm_start: bool
    history: list[float] = field(default_factory=list)


class _GaussianNLL(torch.autograd.Function):
    """½ rᵀK⁻¹r + log|L| per batch element, with the closed-form gradient (R&W Eq. 5.9).

    ∂/∂K = ½ (K⁻¹ − α αᵀ) and ∂/∂r = α = K⁻¹ r. One Cholesky plus one ``cholesky_inverse``
    (≈ N³ flops) replaces autograd through the factorisation (≈ 3 N³), the bulk of a fit.
    """

    @staticmethod
    def forward(ctx, K: Tensor, r: Tensor) -> Tensor:
        L = psd_safe_cholesky(K)  # K = L Lᵀ, shape [D, N, N] (jitter added if needed)
        alpha = torch.cholesky_solve(r.unsqueeze(-1), L).squeeze(-1)  # α = K⁻¹ r; [D, N]
        ctx.save_for_backward(L, alpha)
        return 0.5 * (r * alpha).sum(-1) + L.diagonal(dim1=-2, dim2=-1).log().sum(-1)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, Tensor | None]:
        L, alpha = ctx.saved_tensors
        grad_K = grad_r = None
        if ctx.needs_input_grad[0]:
            W = torch.cholesky_inverse(L) - alpha.unsqueeze(-1) * alpha.unsqueeze(-2)
            grad_K = 0.5 * grad[:, None, None] * W
        if ctx.needs_input_grad[1]:
            grad_r = grad[:, None] * alpha
        return grad_K, grad_r


class _SquaredExponentialNLL(torch.autograd.Function):
    """½ rᵀK⁻¹r + log|L| per batch element for the ARD SE kernel plus noise, with the gradient
    with respect to (ℓ, σ²_f, σ²_n, r) in closed form.

    K = K_f + σ²_n I, (K_f)_ik = σ²_f exp(−½ Σ_j (z_ij − z_kj)²), z = x/ℓ. With
    W = K⁻¹ − ααᵀ (α = K⁻¹r) and M = W ∘ K_f, R&W Eq. 5.9 gives ∂/∂θ = ½ Σ_ik W_ik ∂K_ik/∂θ:

    * ∂/∂σ²_n = ½ tr W;  ∂/∂σ²_f = ½ Σ_ik M_ik / σ²_f;
    * ∂/∂ℓ_j = ½ Σ_ik M_ik (z_ij − z_kj)² / ℓ_j = (Σ_i m_i z²_ij − Σ_i z_ij (M z)_ij) / ℓ_j,
      m = M 1, because M is symmetric;
    * ∂/∂r = α.

    So a gradient costs the factorisation, K⁻¹, and three passes over `D x N x N` (W, M and
    M z), where autograd through the kernel's expression takes about twenty.
    """

    @staticmethod
    def forward(ctx, x: Tensor, lengthscale: Tensor, outputscale: Tensor, noise: Tensor, r):
        # x: D x N x d, lengthscale: D x 1 x d, outputscale: D, noise: D x 1, r: D x N
        z = x / lengthscale
        z = z - z.mean(-2, keepdim=True)  # centred, as GPyTorch does, for accuracy
        half_sq = -0.5 * z.square().sum(-1)  # D x N
        log_scale = outputscale.log()[:, None, None]
        # log K_f = log σ²_f − ½ sq_i − ½ sq_k + z_i·z_k, at most log σ²_f (rounding aside)
        K = torch.baddbmm(half_sq[:, :, None] + log_scale, z, z.mT)
        K.add_(half_sq[:, None, :]).clamp_max_(log_scale).exp_()
        diagonal = K.diagonal(dim1=-2, dim2=-1)
        diagonal.add_(noise)
        L = psd_safe_cholesky(K)
        diagonal.sub_(noise)  # K holds K_f again, for the backward pass
        alpha = torch.cholesky_solve(r.unsqueeze(-1), L).squeeze(-1)
        ctx.save_for_backward(z, lengthscale, outputscale, K, L, alpha)
        return 0.5 * (r * alpha).sum(-1) + L.diagonal(dim1=-2, dim2=-1).log().sum(-1)

    @staticmethod
    def backward(ctx, grad: Tensor):
        z, lengthscale, outputscale, K_f, L, alpha = ctx.saved_tensors
        W = torch.cholesky_inverse(L).baddbmm_(alpha[:, :, None], alpha[:, None, :], alpha=-1.0)
        grad_noise = 0.5 * grad * W.diagonal(dim1=-2, dim2=-1).sum(-1)
        M = W.mul_(K_f)
        m = M.sum(-1)  # D x N
        grad_outputscale = 0.5 * grad * m.sum(-1) / outputscale
        per_dim = (m[:, :, None] * z.square()).sum(-2) - (z * torch.bmm(M, z)).sum(-2)  # D x d
        grad_lengthscale = grad[:, None, None] * per_dim[:, None, :] / lengthscale
        grad_r = grad[:, None] * alpha
        return None, grad_lengthscale, grad_outputscale, grad_noise[:, None], grad_r


def negative_mll(gp: gpytorch.models.ExactGP) -> Tensor:
    """−(log p(y | X, θ) + log p(θ)) / N summed over the output batch (R&W Eq. 2.30).

    The same objective as GPyTorch's ``ExactMarginalLogLikelihood`` on a batch GP with a
    Gaussian likelihood (each output's priors added to its own term, divided by N), with the
    gradient of :class:`_SquaredExponentialNLL` for the batch GP's kernel (of
    :class:`_GaussianNLL` for any other).
    """
    (x,) = gp.train_inputs
    y = gp.train_targets  # shape [D, N]
    r = y - gp.mean_module(x)
    num_data = y.shape[-1]
    if _is_ard_squared_exponential(gp.covar_module) and gp.likelihood.noise.dim() == 2:
        base = gp.covar_module.base_kernel
        nll = _SquaredExponentialNLL.apply(
            x, base.lengthscale, gp.covar_module.outputscale, gp.likelihood.noise, r
        )
    else:
        K = gp.covar_module(x).to_dense()  # a fresh tensor, so the in-place σ²_n I is safe
        K.diagonal(dim1=-2, dim2=-1).add_(gp.likelihood.noise)
        nll = _GaussianNLL.apply(K, r)
    value = nll + 0.5 * num_data * math.log(2 * math.pi)
    for _, module, prior, closure, _ in gp.named_priors():
        log_p = _log_prior(prior, closure(module))
        value = value - log_p.reshape(*log_p.shape[: value.dim()], -1).sum(-1)
    return value.sum() / num_data


def _is_ard_squared_exponential(kernel: gpytorch.kernels.Kernel) -> bool:
    """σ²_f exp(−½ ‖(x − x')/ℓ‖²) with one lengthscale per input: the batch GP's kernel."""
    base = getattr(kernel, "base_kernel", None)
    return (
        type(kernel) is gpytorch.kernels.ScaleKernel
        and type(base) is gpytorch.kernels.RBFKernel
        and base.ard_num_dims is not None
    )


def _log_prior(prior: gpytorch.priors.Prior, value: Tensor) -> Tensor:
    """log p(θ), in closed form for the log-normal priors of the batch GP:
    −log θ − log σ − ½ log 2π − (log θ − μ)² / (2σ²) (torch.distributions' transformed
    distribution takes several times longer for the same numbers)."""
    if type(prior) is not gpytorch.priors.LogNormalPrior:
        return prior.log_prob(value)
    loc, scale = prior.base_dist.loc, prior.base_dist.scale  # (as torch's Normal rounds them)
    log_value = value.log()
    normal = -((log_value - loc) ** 2) / (2 * scale**2) - scale.log() - 0.5 * math.log(2 * math.pi)
    return normal - log_value


def fit_hyperparameters(
    gp: gpytorch.models.ExactGP,
    *,
    optimizer: str,
    max_iter: int,
    lr: float,
    tolerance: float,
    progress: bool,
    loss_tolerance: float = 1e-9,
    warm: bool,
    cholesky_max_tries: int,
) -> FitResult:
    """Minimises −log p(y | X, θ) − log p(θ), divided by N and summed over the output batch.

    The objective is :func:`negative_mll`, equal to GPyTorch's ``ExactMarginalLogLikelihood``
    (R&W 2006, Eq. 2.30, plus the hyperparameter log priors) with a cheaper exact gradient.
    A failed factorisation or non-finite θ restores the best θ seen
    and warns with :class:`torchreps.ConvergenceWarning`, as does stopping at ``max_iter``.
    Numerical (jitter) warnings are reported only for the final θ, not for line-search trials.

    Args:
        gp: The exact GP, conditioned on its training data; left in eval mode.
        optimizer: ``"lbfgs"`` or ``"adam"``.
        max_iter: Iteration budget.
        lr: Adam step size.
        tolerance: L-BFGS gradient tolerance; Adam's relative loss change.
        loss_tolerance: L-BFGS's smallest loss decrease (and log-θ step) per iteration.
        progress: Show a tqdm bar.
        warm: Recorded in the result (the fit started from earlier hyperparameters).
        cholesky_max_tries: Jitter escalations per factorisation.

    Returns:
        The :class:`FitResult`.
    """
    gp.train()
    params = [p for p in gp.parameters() if p.requires_grad]
    history: list[float] = []
    best = {"loss": math.inf, "state": None}
    bar = tqdm(total=max_iter, desc="GP fit", disable=not progress, leave=False)

    def loss_fn() -> Tensor:
        return negative_mll(gp)

    def closure() -> Tensor:
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        value = float(loss.detach())
        history.append(value)
        if math.isfinite(value) and value < best["loss"]:
            best["loss"] = value
            best["state"] = {k: v.detach().clone() for k, v in gp.state_dict().items()}
        bar.set_postfix(loss=f"{value:.4f}")
        return loss

    iterations, converged, failure = 0, False, None
    try:
        # Trial points of the line search may be badly conditioned; only the conditioning
        # at the final θ is reported (below).
        with exact_solves(
            cholesky_max_tries=cholesky_max_tries,
            context="GP hyperparameter fit",
            report=False,
        ):
            if optimizer == "lbfgs":
                opt = torch.optim.LBFGS(
                    params,
                    lr=1.0,
                    max_iter=max_iter,
                    max_eval=int(max_iter * 1.5) + 1,
                    tolerance_grad=tolerance,
                    tolerance_change=loss_tolerance,
                    history_size=20,
                    line_search_fn="strong_wolfe",
                )
                opt.step(closure)
                state = opt.state[params[0]]
                iterations = int(state.get("n_iter", 0))
                bar.update(iterations)
                # stopped by its tolerances, not by the iteration or evaluation budget
                max_eval = opt.param_groups[0]["max_eval"]
                converged = iterations < max_iter and state.get("func_evals", 0) < max_eval
            else:
                opt = torch.optim.Adam(params, lr=lr)
                previous = math.inf
                for iterations in range(1, max_iter + 1):  # noqa: B007
                    opt.step(closure)
                    value = history[-1]
                    bar.update(1)
                    if abs(previous - value) <= tolerance * max(1.0, abs(value)):
                        converged = True
                        break
                    previous = value
    except (NotPSDError, NanError) as err:
        failure = f"{type(err).__name__}: {err}"
    finally:
        bar.close()
    final_ok = all(bool(torch.isfinite(p).all()) for p in params)
    if failure is not None or not final_ok:
        if best["state"] is not None:
            gp.load_state_dict(best["state"])
        converged = False
        warnings.warn(
            f"GP hyperparameter fit failed ({failure or 'non-finite parameters'}); "
            "restored the best hyperparameters seen",
            ConvergenceWarning,
            stacklevel=3,
        )
    elif not converged:
        warnings.warn(
            f"GP hyperparameter fit stopped at max_iter={max_iter} before reaching "
            f"tolerance={tolerance}; increase max_iter if predictions look off",
            ConvergenceWarning,
            stacklevel=3,
        )
    final = math.nan
    with (
        torch.no_grad(),
        contextlib.suppress(NotPSDError, NanError),
        exact_solves(
            cholesky_max_tries=cholesky_max_tries,
            context="GP hyperparameter fit (at the fitted hyperparameters)",
            stacklevel=5,
        ),
    ):
        final = float(loss_fn())
    gp.eval()
    gp.clear_posterior()
    return FitResult(
        neg_mll=float(final),
        iterations=iterations,
        evaluations=len(history),
        converged=converged,
        warm_start=warm,
        history=history,
    )
