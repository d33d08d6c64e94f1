"""Linear-Gaussian upper-level policy π(ω | s) = N(ω | a + A s, Σ) (Eq. 6 of the seed paper),
optionally linear in fixed context features ψ(s) instead of s."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import torch
from torch import nn

from ..warnings import NumericalWarning

__all__ = [
    "COVARIANCE_ESTIMATES",
    "LinearGaussianPolicy",
    "bound_entropy_loss",
    "project_onto_trust_region",
    "weighted_residual_covariance",
]


def _floored_cholesky(
    cov: torch.Tensor, min_eigenvalue: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Symmetrise ``cov``, raise its eigenvalues to ``min_eigenvalue`` (and to 1e-13 of the
    largest, below which the Cholesky factor would not exist in float64) and return (Σ, L).

    Working from the eigendecomposition makes the Cholesky factor exist by construction.
    """
    if not torch.isfinite(cov).all():
        raise ValueError(
            "params: the covariance of the parameters overflows float64 (|ω| beyond ~1e150?)"
        )
    cov = 0.5 * (cov + cov.mT)
    evals, evecs = torch.linalg.eigh(cov)
    floor = max(float(min_eigenvalue), 1e-13 * float(evals.abs().max()))
    evals = evals.clamp_min(floor)
    cov = (evecs * evals) @ evecs.mT
    cov = 0.5 * (cov + cov.mT)
    return cov, torch.linalg.cholesky(cov)


COVARIANCE_ESTIMATES = ("reliability", "leverage", "guarded")

_CHUNK = 8192  # rows per chunk of the residual scatter (in cache between its three steps)


def _all_finite(x: torch.Tensor) -> bool:
    """Every entry finite, in one reduction (a finite sum has finite terms; NaN and ±inf
    propagate); the elementwise test only where the sum is not finite (bad input or overflow)."""
    return bool(torch.isfinite(x.sum())) or bool(torch.isfinite(x).all())


def _scatter_about(
    omega: torch.Tensor, w: torch.Tensor, X: torch.Tensor | None, beta: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Σ_i w_i r_i r_iᵀ (`d_ω x d_ω`) and Σ_i w_i r_i (`d_ω`) of r_i = ω_i − βᵀx_i (x_i = 1
    where ``X`` is ``None``, β then `1 x d_ω`), in chunks of rows through two reused buffers:
    one pass over Ω and no `n x d_ω` temporaries (whose first touch, page faults included,
    costs more than the arithmetic at large n). NaN or ±inf in Ω reach the sum."""
    n, d = omega.shape
    if n <= _CHUNK:  # one chunk: the plain expressions, fewer operations
        resid = omega - beta[0] if X is None else torch.addmm(omega, X, beta, alpha=-1)
        weighted = resid * w[:, None]
        return resid.mT @ weighted, weighted.sum(0)
    scatter, total = omega.new_zeros(d, d), omega.new_zeros(d)
    rows = _CHUNK
    resid, weighted = omega.new_empty(rows, d), omega.new_empty(rows, d)
    for start in range(0, n, rows):
        end = min(start + rows, n)
        r, rw = resid[: end - start], weighted[: end - start]
        if X is None:
            torch.sub(omega[start:end], beta[0], out=r)
        else:
            torch.addmm(omega[start:end], X[start:end], beta, alpha=-1, out=r)
        torch.mul(r, w[start:end, None], out=rw)
        scatter.addmm_(r.mT, rw)
        total += rw.sum(0)
    return scatter, total


def _weighted_mean_and_scatter(
    omega: torch.Tensor, w: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """μ = Σ w̃_i ω_i and Σ w̃_i (ω_i − μ)(ω_i − μ)ᵀ for normalised weights, in one pass: both
    moments are taken about c, the weighted mean of at most 4,096 evenly strided samples, and
    shifted, Σ w̃ (ω − μ)(ω − μ)ᵀ = Σ w̃ (ω − c)(ω − c)ᵀ − (μ − c)(μ − c)ᵀ. Since μ − c is of the
    order of the spread over √4096, the shift loses no accuracy whatever the offset of Ω."""
    sub = slice(None, None, max(1, omega.shape[0] // 4096))
    w_sub = w[sub]
    mass = float(w_sub.sum())
    c = (w_sub @ omega[sub]) / mass if mass > 0 else omega[0]
    scatter, offset = _scatter_about(omega, w, None, c[None])  # offset = μ − c
    return c + offset, scatter.sub_(torch.outer(offset, offset))


def weighted_residual_covariance(
    X: torch.Tensor,
    w: torch.Tensor,
    resid: torch.Tensor,
    gram: torch.Tensor,
    prior_cov: torch.Tensor,
    estimate: str = "guarded",
    scatter: torch.Tensor | None = None,
) -> tuple[torch.Tensor, float, float]:
    """Covariance of the weighted linear regression ω_i = βᵀx_i + e_i, e_i ~ N(0, Σ) (Eq. 6).

    With normalised weights w̃ (W = diag w̃), the regression matrix X (`n x (1 + d_s)`), its
    regularised Gram matrix G = XᵀWX + Λ and the residuals r = (I − H)Ω of the fitted mean,
    H = X G⁻¹ XᵀW, the weighted scatter S = Σ_i w̃_i r_i r_iᵀ = Eᵀ M E with M = (I − H)ᵀ W (I − H).
    For weights that do not depend on the noise E (rows iid N(0, Σ)):

    * E[S] = c Σ with c = tr M = 1 − 2 tr(G⁻¹D) + tr(G⁻¹ C G⁻¹ D), C = XᵀWX, D = XᵀW²X; for
      Λ = 0 this is c = 1 − Σ_i w̃_i h_ii (h_ii = w̃_i x_iᵀ G⁻¹ x_i, the weighted leverages), the
      regression's degrees of freedom taken off. Without context (X = 1) c = 1 − Σ w̃²: the
      "reliability-weights" normalisation (the previous default), which ignores the d_s
      coefficients per
      output of A. ``"leverage"`` returns S / c.
    * The estimation error Δ = Σ^{-1/2}(S/c − Σ)Σ^{-1/2} has E tr Δ² = d(d + 1)/ν with
      ν = c² / tr M² (tr M² = Σ w̃² − 2 tr(G⁻¹XᵀW³X) + tr((G⁻¹D)²) at Λ = 0; ν is the
      Satterthwaite degrees of freedom, ≈ the effective sample size minus the 1 + d_s
      coefficients), so with log det(I + Δ) = tr Δ − ½ tr Δ² + O(Δ³), to second order
      E log det(S/c) = log det Σ − d(d + 1)/(2ν): an update whose weights carry no information
      about ω still loses d(d + 1)/(4ν) nats of entropy on average (0.3–0.6 nats for d = 6 and
      the 60-sample batches of ε = 0.5), which over a hundred updates is the entropy collapse
      of contextual REPS with few samples.

    ``"guarded"`` (the default) removes that loss without a tuning parameter. The estimate is the
    posterior mean under a conjugate prior centred at the previous covariance Σ_old that is worth
    ν₀ = d + 1 samples (the fewest that determine a d-dimensional covariance),
    Σ̄ = (ν S/c + ν₀ Σ_old)/(ν + ν₀), whose error is ν/(ν + ν₀) Δ, and it is scaled by
    exp((d + 1) ν / (2 (ν + ν₀)²)), which cancels the second-order log-determinant bias
    −d(d + 1) ν / (2 (ν + ν₀)²). So for weights independent of the noise and Σ = Σ_old,
    E[log det Σ̂] = log det Σ_old to second order: the M-step loses no entropy to sampling
    noise in expectation, and the entropy falls only as far as the weights say. The prior also
    keeps the estimate defined where ν < d (an option of a hierarchical policy with few
    samples). With many effective samples (ν ≫ d²) all three estimates agree.

    Args:
        X: `n x (1 + d_s)` regression matrix [1, s].
        w: `n` normalised weights.
        resid: `n x d_ω` residuals of the new mean.
        gram: G, `(1 + d_s) x (1 + d_s)`.
        prior_cov: Σ_old, `d_ω x d_ω` (used by ``"guarded"`` only).
        estimate: ``"reliability"``, ``"leverage"`` or ``"guarded"``.
        scatter: Σ_i w̃_i r_i r_iᵀ where the caller has it already (``resid`` is then unused
            and may be ``None``).

    Returns:
        (covariance before the eigenvalue floor, normaliser c, degrees of freedom ν).
    """
    if scatter is None:
        scatter = (resid.T * w) @ resid
    if estimate == "reliability":
        w2 = float(w @ w)
        c = 1.0 - w2
        return scatter / c if c > 1e-12 else scatter, c, 1.0 / max(w2, 1e-300)
    g_inv = torch.linalg.pinv(gram, hermitian=True)
    C = (X.T * w) @ X
    D = (X.T * w**2) @ X
    g_inv_d = g_inv @ D
    c = float(1.0 - 2.0 * torch.trace(g_inv_d) + torch.trace(g_inv @ C @ g_inv_d))
    trace_w3 = torch.trace(g_inv @ ((X.T * w**3) @ X))
    trace_m2 = float((w**2).sum() - 2.0 * trace_w3 + torch.trace(g_inv_d @ g_inv_d))
    if c <= 1e-12 or trace_m2 <= 0:
        return scatter, c, 0.0
    nu = c**2 / trace_m2
    cov = scatter / c
    if estimate == "guarded":
        d = scatter.shape[0]
        nu0 = d + 1.0
        cov = (nu * cov + nu0 * prior_cov) / (nu + nu0)
        # E log det(Σ̄) − log det Σ ≈ −½ E tr(Δ²) = −d(d + 1) ν / (2 (ν + ν₀)²)
        cov = cov * math.exp((d + 1) * nu / (2.0 * (nu + nu0) ** 2))
    return cov, c, nu


def _mahalanobis(scale_tril: torch.Tensor, diff: torch.Tensor) -> torch.Tensor:
    """‖L⁻¹ d‖² for every row d of ``diff`` (`* x d_ω` → `*`), by one triangular solve with all
    rows as right-hand sides (a batch of `d_ω x 1` solves costs microseconds per row)."""
    flat = diff.reshape(-1, diff.shape[-1])
    white = torch.linalg.solve_triangular(scale_tril, flat.mT, upper=False)
    return white.square().sum(0).reshape(diff.shape[:-1])


def bound_entropy_loss(
    cov: torch.Tensor, old_cov: torch.Tensor, gamma: float, min_eigenvalue: float = 0.0
) -> torch.Tensor:
    """The covariance closest to ``cov`` whose Gaussian has lost at most γ nats of entropy
    against ``old_cov``: H(N(·, Σ_old)) − H(N(·, Σ)) = ½ (log det Σ_old − log det Σ) ≤ γ.

    If the fit Σ̂ loses ΔH > γ, the result is c Σ̂ with c = exp(2 (ΔH − γ) / d), which loses
    exactly γ. Scaling is the projection: minimising KL(N(μ, Σ) ‖ N(μ, Σ̂)) (or the reverse KL)
    over Σ subject to log det Σ = b has the stationarity condition Σ⁻¹ ∝ Σ̂⁻¹ (resp. Σ ∝ Σ̂),
    so the bound changes the size of the exploration and never its shape or the mean. It is
    the entropy bound of MORE (Abdolmaleki et al., NeurIPS 2015) on the ML step of REPS, with
    the loss per update bounded by γ rather than relative to a target entropy.

    Why: the weighted ML covariance of ν effective samples is biased in its log-determinant,
    E log det Σ̂ ≈ log det Σ − d (d + 1) / (2 ν) (:func:`weighted_residual_covariance`), so
    with few samples an update loses entropy that the weights do not ask for, and over many
    updates the exploration collapses before the mean has converged.

    Args:
        cov: Σ̂, the new estimate, `d x d` (symmetric positive semi-definite).
        old_cov: Σ_old, `d x d`.
        gamma: γ ≥ 0 in nats.
        min_eigenvalue: eigenvalues are clamped to this when the log-determinants are taken.

    Returns:
        Σ̂ or c Σ̂, `d x d`.
    """
    d = cov.shape[-1]
    floor = max(float(min_eigenvalue), 1e-300)
    logdet_new = torch.log(torch.linalg.eigvalsh(0.5 * (cov + cov.mT)).clamp_min(floor)).sum()
    logdet_old = torch.log(torch.linalg.eigvalsh(old_cov).clamp_min(floor)).sum()
    loss = 0.5 * float(logdet_old - logdet_new)
    if loss <= gamma:
        return cov
    return cov * math.exp(2.0 * (loss - gamma) / d)


def project_onto_trust_region(
    beta: torch.Tensor,
    cov: torch.Tensor,
    old_beta: torch.Tensor,
    old_cov: torch.Tensor,
    second_moment: torch.Tensor,
    epsilon: float,
) -> tuple[torch.Tensor, torch.Tensor, float, float]:
    """The policy closest to the fit π_f whose mean KL from π_old is at most ε (the dual's
    trust region, Eq. 2–3 of the seed paper, applied to the fitted Gaussian).

    Both policies are N(ω | βᵀx, Σ) with x = [1, ψ(s)] and β = [a, A]ᵀ (`(1 + F) x d_ω`). With
    K(π) = E_s KL(π(·|s) ‖ π_old(·|s)) over the batch's contexts, the I-projection

        π* = argmin_π E_s KL(π ‖ π_f)  subject to  K(π) ≤ ε

    has the Lagrangian stationarity condition log π*(ω|s) = t log π_f(ω|s) + (1 − t)
    log π_old(ω|s) + const(s) with t = 1/(1 + η) ∈ (0, 1]: a geometric mixture, at every
    context, which is again linear-Gaussian with a context-free covariance: precision
    Λ_t = t Λ_f + (1 − t) Λ_old and coefficients β_t = (t β_f Λ_f + (1 − t) β_old Λ_old) Σ_t.
    K along this path grows monotonically from 0 (t = 0) to K(π_f) (dK/dt = t Var_{π_t}[log
    π_f/π_old] ≥ 0), so t solves K(π_t) = ε where K(π_f) > ε, and π* = π_f otherwise.

    In the coordinates u = Uᵀ L_old⁻¹ ω (L_old the Cholesky factor of Σ_old and L_old⁻¹ Σ_f
    L_old⁻ᵀ = U diag(λ) Uᵀ) the old policy has covariance I and the fit diag(λ); with
    D = (β_f − β_old) L_old⁻ᵀ U and m_j = (Dᵀ M D)_jj (M = E_s x xᵀ, ``second_moment``),

        σ_j(t) = λ_j / (t + (1 − t) λ_j),  K(t) = ½ Σ_j [σ_j − 1 − log σ_j + m_j t² σ_j² / λ_j²],

    so that every evaluation of K costs O(d_ω) after one eigendecomposition.

    Why: the dual bounds KL(p ‖ q) ≤ ε for q(s, ω) = μ(s) π_old(ω|s), which splits into
    KL(p(s) ‖ μ(s)) + E_{p(s)} KL(p(·|s) ‖ π_old(·|s)). The weighted ML fit matches the
    p-weighted moments E_p[ω xᵀ] and E_p[(ω − βᵀx)(ω − βᵀx)ᵀ] (the sufficient statistics of the
    conditional family, π_old among its members), so in the limit of many samples the
    Pythagorean identity E_{p(s)} KL(p ‖ π_old) = E_{p(s)} KL(p ‖ π_f) + E_{p(s)} KL(π_f ‖ π_old)
    gives E_{p(s)} KL(π_f ‖ π_old) = ε − KL(p(s) ‖ μ(s)) − E_{p(s)} KL(p ‖ π_f) ≤ ε: with E_s
    weighted by p the projection is then inactive and the update is the seed paper's. With
    few samples the fit can overshoot, by the estimation error of its (1 + F) d_ω mean and
    d_ω(d_ω + 1)/2 covariance parameters (measured, ε = 0.5: KL ≈ 0.9 per update on the 6-D
    linear-quadratic test with 60 samples, 3–4.5 on hockey with 50 samples and d_ω = 15).

    Args:
        beta, cov: the fit's β_f (`(1 + F) x d_ω`) and Σ_f (`d_ω x d_ω`, positive definite).
        old_beta, old_cov: β_old and Σ_old of the policy before the update.
        second_moment: M = E_s x xᵀ over the batch's contexts, `(1 + F) x (1 + F)`.
        epsilon: ε > 0.

    Returns:
        (β*, Σ*, t, K(π_f)): t = 1 (and π* = π_f) where the fit is inside the trust region.
    """
    chol_old = torch.linalg.cholesky(old_cov)
    half = torch.linalg.solve_triangular(chol_old, cov, upper=False)
    white = torch.linalg.solve_triangular(chol_old, half.mT, upper=False)
    lam, U = torch.linalg.eigh(0.5 * (white + white.mT))
    lam = lam.clamp_min(1e-300)
    # D = (β_f − β_old) L_old⁻ᵀ U, via L_old⁻¹ (β_f − β_old)ᵀ
    diff = torch.linalg.solve_triangular(chol_old, (beta - old_beta).mT, upper=False)
    D = diff.mT @ U  # `(1 + F) x d_ω`
    m = ((second_moment @ D) * D).sum(0)  # (Dᵀ M D)_jj

    def kl(t: float) -> float:
        sigma = lam / (t + (1.0 - t) * lam)
        mean_term = m * (t * sigma / lam) ** 2
        return 0.5 * float((sigma - 1.0 - torch.log(sigma) + mean_term).sum())

    kl_fit = kl(1.0)
    if not kl_fit > epsilon:
        return beta, cov, 1.0, kl_fit
    lo, hi = 0.0, 1.0
    for _ in range(200):  # bisection: K is monotone in t
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if kl(mid) <= epsilon else (lo, mid)
        if hi - lo <= 1e-12 * hi:
            break
    t = lo
    sigma = lam / (t + (1.0 - t) * lam)
    back = chol_old @ U  # u → ω
    new_cov = (back * sigma) @ back.mT
    new_beta = old_beta + (D * (t * sigma / lam)) @ back.mT
    return new_beta, 0.5 * (new_cov + new_cov.mT), t, kl_fit


def as_contexts(contexts: torch.Tensor | int, context_dim: int, ref: torch.Tensor) -> torch.Tensor:
    """Contexts `* x d_s` on ``ref``'s device and dtype; an int n stands for n empty contexts
    (only when ``context_dim`` is 0)."""
    if isinstance(contexts, int):
        if context_dim != 0:
            raise ValueError("an integer batch size is only valid for context_dim = 0")
        return ref.new_zeros(contexts, 0)
    if not isinstance(contexts, torch.Tensor) or contexts.shape[-1:] != (context_dim,):
        shape = tuple(contexts.shape) if isinstance(contexts, torch.Tensor) else contexts
        raise ValueError(f"contexts must have shape (..., {context_dim}), got {shape}")
    return contexts.to(ref)


class LinearGaussianPolicy(nn.Module):
    """π(ω | s) = N(ω | a + A s, Σ); with ``context_dim = 0`` a plain Gaussian search distribution.

    Args:
        context_dim: d_s (≥ 0).
        param_dim: d_ω (≥ 1).
        mean: initial a, `d_ω` (zeros if ``None``).
        cov: initial Σ, `d_ω x d_ω` (``init_std² I`` if ``None``).
        init_std: initial standard deviation when ``cov`` is ``None``.
        ridge: λ of the ridge penalty λ‖A‖² in :meth:`fit` (not applied to a).
        min_eigenvalue: floor on the eigenvalues of Σ after every fit.
        context_features: a fixed map ψ (`* x d_s` → `* x F`, e.g.
            :class:`~torchreps.features.CenteredQuadratic`); the mean is then a + A ψ(s), still
            fitted by weighted least squares (default: ψ(s) = s, Eq. 6).
        covariance_estimate: how :meth:`fit` estimates Σ (see
            :func:`weighted_residual_covariance`): ``"reliability"`` (default: Σ w̃ r rᵀ /
            (1 − Σ w̃²), the normalisation of the seed paper), ``"leverage"`` (Σ w̃ r rᵀ /
            (1 − Σ w̃_i h_ii), unbiased for the regression's degrees of freedom) or
            ``"guarded"`` (leverage-corrected, with the previous Σ as a (d + 1)-sample prior and
            an unbiased log-determinant, so that an update loses no entropy to sampling noise
            in expectation). The guard prevents premature collapse (the 6-D linear-quadratic
            test: 10 of 10 seeds within 1 % of the initial regret, against 7 of 10) but slows
            hockey, see below. Hence opt-in.
        entropy_loss_bound: γ ≥ 0, the most entropy (nats) one :meth:`fit` may remove,
            H(π_old) − H(π_new) ≤ γ (see :func:`bound_entropy_loss`); ``None`` (default): no
            bound. With γ = ε (the learner's KL bound) contextual REPS on the 6-D
            linear-quadratic task reaches ≤ 1 % of the initial regret in 10 of 10 seeds
            (default: 7 of 10) but slows hockey, see below. Opt-in.
        dtype, device: of the buffers.

    Buffers (follow ``.to()`` and ``state_dict()``):
        a: `d_ω`; A: `d_ω x F` (F = d_s without features); cov: `d_ω x d_ω`; scale_tril:
        Cholesky factor of cov.

    Why the seed paper's covariance stays the default (contextual REPS, ε = 0.5, measured per
    update and averaged over updates 6 to the end; 6-D linear-quadratic task with 60 samples,
    seeds 0–9; hockey, d_ω = 15, d_s = 3, 50 samples, seeds 0–2): with ν effective degrees of
    freedom the fit loses about d(d + 1)/(4ν) nats of entropy per update to sampling noise
    alone (:func:`weighted_residual_covariance`), 0.37 nats on the linear-quadratic task
    (ν ≈ 29) and 2.5 nats on hockey (ν ≈ 24; 3.3 with the exact Wishart expectation). The
    fit's entropy falls 0.48 and 1.4 nats per update, and its KL from the old policy is 0.90
    and 3.0 nats (ε = 0.5). With the log-determinant bias removed (the ``"leverage"``
    estimate scaled by exp(b/d), b the exact bias) the linear-quadratic entropy still falls
    0.52 nats per update, while hockey's rises 0.17: there the weights ask for a wider
    search, and the default's convergence in 25 updates comes from the sampling noise, the
    same loss that stalls the linear-quadratic task. Greedy hockey return / median miss after
    25 × 50 episodes, seeds 0 / 1 / 2: default −0.078 / 7.6 cm, −0.021 / 6.5 cm,
    −0.056 / 9.3 cm; ``"guarded"`` −0.081 / 15 cm, −0.309 / 27 cm, −0.118 / 21 cm; γ = ε
    −1.19 / 18 cm, −0.185 / 23 cm, −0.116 / 20 cm; the trust-region projection of
    :class:`~torchreps.learners.ContextualREPS` −0.094 / 18 cm, −0.132 / 19 cm,
    −0.067 / 12 cm (linear-quadratic: 8 of 10); the unbiased log-determinant alone
    −0.45 / 58 cm, −0.57 / 76 cm, −0.21 / 32 cm (linear-quadratic: 10 of 10, one at 0.96 %).
    On hockey seed 1 (one seed measured) the guarded estimate is slower, not stuck: it
    reaches −0.028 / 7.9 cm after 50–60 updates (entropy −86 nats, still exploring), where the
    default stays at −0.02 / 5.9 cm from update 20 on (entropy −141). The learners
    (:class:`~torchreps.learners.ContextualREPS`, :class:`~torchreps.learners.REPS`) keep this
    covariance and, by default, scale it after the fit by the evolution-path step-size control
    of :mod:`torchreps.learners.step_size`, which tells the two cases apart: it widens the
    search while the mean still travels (linear-quadratic: 20 of seeds 0–19 within 1 %) and
    stays near 1 where the mean's steps look like noise (hockey: as fast as the fit alone).
    """

    def __init__(
        self,
        context_dim: int,
        param_dim: int,
        mean: torch.Tensor | None = None,
        cov: torch.Tensor | None = None,
        init_std: float = 1.0,
        ridge: float = 1e-6,
        min_eigenvalue: float = 1e-10,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        context_features: Callable[[torch.Tensor], torch.Tensor] | None = None,
        covariance_estimate: str = "reliability",
        entropy_loss_bound: float | None = None,
    ) -> None:
        super().__init__()
        if entropy_loss_bound is not None:
            gamma = float(entropy_loss_bound)
            if not gamma >= 0 or math.isinf(gamma):
                raise ValueError(
                    f"entropy_loss_bound must be finite and >= 0 (or None), got {gamma}"
                )
            entropy_loss_bound = gamma
        self.entropy_loss_bound = entropy_loss_bound
        if covariance_estimate not in COVARIANCE_ESTIMATES:
            raise ValueError(
                f"covariance_estimate must be one of {COVARIANCE_ESTIMATES}, "
                f"got {covariance_estimate!r}"
            )
        self.covariance_estimate = covariance_estimate
        if int(context_dim) < 0:
            raise ValueError(f"context_dim must be >= 0, got {context_dim}")
        if int(param_dim) < 1:
            raise ValueError(f"param_dim must be >= 1, got {param_dim}")
        if not float(init_std) > 0:
            raise ValueError(f"init_std must be > 0, got {init_std}")
        if float(ridge) < 0 or float(min_eigenvalue) <= 0:
            raise ValueError("ridge must be >= 0 and min_eigenvalue > 0")
        self.context_dim, self.param_dim = int(context_dim), int(param_dim)
        self.ridge, self.min_eigenvalue = float(ridge), float(min_eigenvalue)
        kw = {"dtype": dtype, "device": device}
        if context_features is not None and not callable(context_features):
            raise TypeError("context_features must be a callable ψ(s)")
        self.context_features = context_features
        self.feature_dim = self.context_dim
        if context_features is not None:
            probe = context_features(torch.zeros(1, self.context_dim, **kw))
            self.feature_dim = int(probe.shape[-1])
        a = torch.zeros(param_dim, **kw) if mean is None else torch.as_tensor(mean).to(**kw)
        if a.shape != (param_dim,):
            raise ValueError(f"mean must have shape ({param_dim},), got {tuple(a.shape)}")
        if cov is None:
            cov = float(init_std) ** 2 * torch.eye(param_dim, **kw)
        cov = torch.as_tensor(cov).to(**kw)
        if cov.shape != (param_dim, param_dim):
            raise ValueError(f"cov must have shape ({param_dim}, {param_dim}), got {cov.shape}")
        cov, chol = _floored_cholesky(cov, self.min_eigenvalue)
        self.register_buffer("a", a.clone())
        self.register_buffer("A", torch.zeros(param_dim, self.feature_dim, **kw))
        self.register_buffer("cov", cov)
        self.register_buffer("scale_tril", chol)

    @classmethod
    def with_std(
        cls,
        context_dim: int,
        param_dim: int,
        mean: torch.Tensor | None,
        std: float | torch.Tensor,
        cov: torch.Tensor | None = None,
        **kwargs,
    ) -> LinearGaussianPolicy:
        """N(mean, diag(std²)) with A = 0; ``std`` a scalar or `d_ω`, all > 0 (the initial
        policy of the learners); a full ``cov`` (`d_ω x d_ω`, symmetric positive definite)
        replaces diag(std²) when given; ``kwargs`` as for the constructor."""
        if cov is not None:
            cov = torch.as_tensor(cov, dtype=kwargs.get("dtype", torch.float64))
            d = int(param_dim)
            if cov.shape != (d, d) or not torch.isfinite(cov).all():
                raise ValueError(f"init_cov must be a finite ({d}, {d}) matrix, got {cov.shape}")
            if not torch.allclose(cov, cov.mT, rtol=1e-8, atol=0.0) or (
                torch.linalg.eigvalsh(cov).min() <= 0
            ):
                raise ValueError("init_cov must be symmetric positive definite")
            return cls(context_dim, param_dim, mean=mean, cov=cov, **kwargs)
        std = torch.as_tensor(std, dtype=kwargs.get("dtype", torch.float64))
        std = std.expand(int(param_dim))
        if not (std > 0).all():
            raise ValueError(f"init_std must be > 0, got {std.tolist()}")
        return cls(context_dim, param_dim, mean=mean, cov=torch.diag(std**2), **kwargs)

    # -- evaluation -------------------------------------------------------------------------
    def _contexts(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """ψ(s) (s itself without ``context_features``), `* x F`."""
        s = as_contexts(contexts, self.context_dim, self.a)
        return s if self.context_features is None else self.context_features(s)

    def mean(self, contexts: torch.Tensor | int) -> torch.Tensor:
        """a + A ψ(s) for contexts `* x d_s` (or a batch size for context-free policies);
        `* x d_ω`."""
        s = self._contexts(contexts)
        return self.a + s @ self.A.mT

    def sample(
        self, contexts: torch.Tensor | int, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """ω ~ N(a + A s, Σ), `* x d_ω`."""
        mu = self.mean(contexts)
        z = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device="cpu").to(mu.device)
        return mu + z @ self.scale_tril.mT

    def log_prob(self, contexts: torch.Tensor | int, params: torch.Tensor) -> torch.Tensor:
        """log N(ω | a + A s, Σ), `*`."""
        mu = self.mean(contexts if not isinstance(contexts, int) else params.shape[0])
        params = params.to(mu)
        if params.shape[-1] != self.param_dim:
            raise ValueError(f"params must have shape (..., {self.param_dim}), got {params.shape}")
        diff = params - mu
        log_norm = self.scale_tril.diagonal().log().sum() + 0.5 * self.param_dim * math.log(
            2 * math.pi
        )
        return -0.5 * _mahalanobis(self.scale_tril, diff) - log_norm

    def entropy(self) -> torch.Tensor:
        """Differential entropy ½ log det(2πe Σ) (the same for every context)."""
        half_logdet = self.scale_tril.diagonal().log().sum()
        return half_logdet + 0.5 * self.param_dim * (1.0 + math.log(2 * math.pi))

    def kl(self, other: LinearGaussianPolicy, contexts: torch.Tensor | int) -> torch.Tensor:
        """Mean over contexts of KL(π_self(·|s) ‖ π_other(·|s)) (closed form for Gaussians)."""
        if other.param_dim != self.param_dim or other.context_dim != self.context_dim:
            raise ValueError("other policy must have the same context_dim and param_dim")
        if self.feature_dim == 0 and other.feature_dim == 0:  # the same for every context
            contexts = 1 if isinstance(contexts, int) else contexts[..., :1, :]
        diff = other.mean(contexts) - self.mean(contexts)
        trace = torch.cholesky_solve(self.cov, other.scale_tril).diagonal().sum()
        logdet_other = other.scale_tril.diagonal().log().sum()
        logdet = 2.0 * (logdet_other - self.scale_tril.diagonal().log().sum())
        kl = 0.5 * (trace + _mahalanobis(other.scale_tril, diff) - self.param_dim + logdet)
        return kl.mean()

    def project_onto_trust_region_(
        self,
        old: LinearGaussianPolicy,
        contexts: torch.Tensor | int,
        epsilon: float,
        weights: torch.Tensor | None = None,
    ) -> tuple[float, float]:
        """Move this policy (a fit) in place to the closest one, in E_s KL(· ‖ fit), with
        E_s KL(π(·|s) ‖ π_old(·|s)) ≤ ε (:func:`project_onto_trust_region`; a no-op where the
        fit is inside).

        Args:
            old: the policy before the update (same dimensions and features).
            contexts: `n x d_s` (or n for context-free policies).
            epsilon: ε > 0.
            weights: `n` non-negative weights of the contexts in E_s (the REPS weights p_i,
                under which the dual bounds the conditional KL); uniform if ``None``.

        Returns:
            (t, KL of the fit): t = 1 where the fit is inside the trust region.
        """
        if not float(epsilon) > 0:
            raise ValueError(f"epsilon must be > 0, got {epsilon}")
        if old.param_dim != self.param_dim or old.feature_dim != self.feature_dim:
            raise ValueError("old policy must have the same param_dim and features")
        s = self._contexts(contexts)
        if s.ndim != 2:
            raise ValueError(f"contexts must have shape (n, {self.context_dim})")
        n = s.shape[0]
        X = torch.cat([s.new_ones(n, 1), s], 1)
        if weights is None:
            w = s.new_full((n,), 1.0 / max(n, 1))
        else:
            if not isinstance(weights, torch.Tensor) or weights.shape != (n,):
                raise ValueError(f"weights must have shape ({n},)")
            w = weights.to(s)
            if not (_all_finite(w) and float(w.sum()) > 0 and float(w.min()) >= 0):
                raise ValueError("weights must be finite, non-negative, with a positive sum")
            w = w / w.sum()
        second_moment = (X.mT * w) @ X
        beta = torch.cat([self.a[None], self.A.mT], 0)
        old_beta = torch.cat([old.a[None], old.A.mT], 0)
        beta, cov, t, kl_fit = project_onto_trust_region(
            beta, self.cov, old_beta, old.cov, second_moment, float(epsilon)
        )
        if t < 1.0:
            cov, chol = _floored_cholesky(cov, self.min_eigenvalue)
            self.a.copy_(beta[0])
            self.A.copy_(beta[1:].mT)
            self.cov.copy_(cov)
            self.scale_tril.copy_(chol)
        return t, kl_fit

    def scale_covariance_(self, factor: float) -> LinearGaussianPolicy:
        """Σ ← factor · Σ in place (eigenvalues floored at ``min_eigenvalue``), the mean kept:
        the step-size control of :mod:`torchreps.learners.step_size`."""
        if not (float(factor) > 0 and math.isfinite(float(factor))):
            raise ValueError(f"factor must be finite and > 0, got {factor}")
        cov, chol = _floored_cholesky(self.cov * float(factor), self.min_eigenvalue)
        self.cov.copy_(cov)
        self.scale_tril.copy_(chol)
        return self

    # -- weighted maximum likelihood ----------------------------------------------------------
    def fit(
        self, contexts: torch.Tensor | int, params: torch.Tensor, weights: torch.Tensor
    ) -> LinearGaussianPolicy:
        """Weighted ML update in place.

        [a, A] = argmin Σ_i w_i ‖ω_i − a − A s_i‖² + λ‖A‖² (ridge on A only), then Σ from the
        weighted scatter Σ_i w̃_i r_i r_iᵀ of the residuals r_i = ω_i − a − A s_i of the *new* mean
        (w̃ the normalised weights), normalised for the degrees of freedom the regression used
        and, by default, guarded against losing entropy to sampling noise
        (:func:`weighted_residual_covariance`, ``covariance_estimate``); eigenvalues are floored
        at ``min_eigenvalue``.

        Args:
            contexts: `n x d_s` (or n for context-free policies).
            params: `n x d_ω`.
            weights: `n` non-negative weights (e.g. REPS weights p_i).

        Returns:
            ``self``.
        """
        n = params.shape[0] if isinstance(params, torch.Tensor) and params.ndim == 2 else -1
        if n < 1 or params.shape[1] != self.param_dim:
            raise ValueError(f"params must have shape (n, {self.param_dim}) with n >= 1")
        s = self._contexts(n if isinstance(contexts, int) else contexts)
        if s.shape[0] != n or s.ndim != 2:
            raise ValueError(f"contexts must have shape ({n}, {self.context_dim})")
        if not isinstance(weights, torch.Tensor) or weights.shape != (n,):
            raise ValueError(f"weights must have shape ({n},)")
        w = weights.to(self.a)
        omega = params.to(self.a)
        message = "contexts, params and weights must be finite"
        if not (_all_finite(w) and _all_finite(s)):
            raise ValueError(message)
        total = float(w.sum())
        if not total > 0 or float(w.min()) < 0:
            raise ValueError("weights must be non-negative with a positive sum")
        w = w / total
        if self.feature_dim == 0:  # the weighted mean and scatter in one pass; X = 1, G = 1
            mean, scatter = _weighted_mean_and_scatter(omega, w)
            if not _all_finite(mean) and not _all_finite(omega):  # NaN/inf reach the mean
                raise ValueError(message)
            beta, gram = mean[None], w.new_ones(1, 1)
            X = w.new_ones(n, 1) if self.covariance_estimate != "reliability" else None
        else:
            if not _all_finite(omega):
                raise ValueError(message)
            X = torch.cat([s.new_ones(n, 1), s], 1)  # `n x (1 + d_s)`
            reg = torch.full((1 + self.feature_dim,), self.ridge, dtype=w.dtype, device=w.device)
            reg[0] = 0.0
            weighted = X.T * w
            gram = weighted @ X + torch.diag(reg)
            beta = torch.linalg.pinv(gram, hermitian=True) @ (weighted @ omega)  # `(1+F) x d_ω`
            scatter = _scatter_about(omega, w, X, beta)[0]
        a, A = beta[0], beta[1:].T
        cov, denom, _ = weighted_residual_covariance(
            X, w, None, gram, self.cov, self.covariance_estimate, scatter=scatter
        )
        if denom <= 1e-12:
            warnings.warn(
                "the weights leave no degrees of freedom for the covariance (all weight on as "
                "few samples as the mean has coefficients); using the floor",
                NumericalWarning,
                stacklevel=2,
            )
        if self.entropy_loss_bound is not None:
            cov = bound_entropy_loss(cov, self.cov, self.entropy_loss_bound, self.min_eigenvalue)
        cov, chol = _floored_cholesky(cov, self.min_eigenvalue)
        self.a.copy_(a)
        self.A.copy_(A)
        self.cov.copy_(cov)
        self.scale_tril.copy_(chol)
        return self
