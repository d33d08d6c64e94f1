"""The weighted maximum-likelihood step of a linear-Gaussian policy (Eq. 6 of the seed paper):
the covariance estimates of the weighted regression's residuals, and the guards applied to the
fitted covariance (an entropy-loss bound, the I-projection onto the dual's trust region)."""

from __future__ import annotations

import math

import torch

__all__ = [
    "COVARIANCE_ESTIMATES",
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
            f"params: the covariance of the parameters is not finite in {cov.dtype} (|ω| beyond "
            "the square root of its largest value?)"
        )
    cov = 0.5 * (cov + cov.mT)
    evals, evecs = torch.linalg.eigh(cov)
    floor = max(float(min_eigenvalue), 1e-13 * float(evals.abs().max()))
    evals = evals.clamp_min(floor)
    cov = (evecs * evals) @ evecs.mT
    cov = 0.5 * (cov + cov.mT)
    return cov, torch.linalg.cholesky(cov)


def check_covariance(cov: torch.Tensor, name: str) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``cov`` (`* x d x d`) is finite, symmetric and
    positive semi-definite up to rounding (relative 1e-8 asymmetry, eigenvalues ≥ −1e-10 of the
    largest); eigenvalues below a policy's floor are raised to it afterwards."""
    if cov.numel() == 0:
        return
    if not bool(torch.isfinite(cov).all()):
        raise ValueError(f"{name} must be finite")
    if float((cov - cov.mT).abs().amax()) > 1e-8 * float(cov.abs().amax()):
        raise ValueError(f"{name} must be symmetric")
    evals = torch.linalg.eigvalsh(0.5 * (cov + cov.mT))
    if float(evals.amin()) < -1e-10 * max(float(evals.abs().amax()), 1e-300):
        raise ValueError(
            f"{name} must be positive semi-definite (smallest eigenvalue {float(evals.amin()):.3g})"
        )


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
