"""Cumulative step-size adaptation of a REPS update's covariance: the evolution path of CMA-ES
(Hansen & Ostermeier, Evol. Comput. 2001; Hansen, "The CMA Evolution Strategy: A Tutorial",
2016, Eq. 43–44) on the whitened steps of the weighted-ML mean.

The weighted ML fit of the seed paper's Eq. 6 loses about d(d + 1)/(4ν) nats of entropy per
update to sampling noise alone (:func:`~torchreps.policies.weighted_fit.
weighted_residual_covariance`). Whether that loss is harmful depends on whether the mean has
arrived: a covariance that shrinks while the mean still travels in one direction stalls the
search short of the optimum, one that shrinks while the mean's steps look like noise is
converging. The evolution path tells the two apart without a task-specific constant.

For weights p_i that do not depend on the exploration noise (samples ω_i = μ_old(s_i) + e_i,
e_i ~ N(0, Σ_old)) the weighted mean of the offsets r_i = ω_i − μ_old(s_i),
Σ_i w̃_i r_i = μ_new(s̄) − μ_old(s̄) at the weighted centre s̄ = Σ_i w̃_i ψ(s_i) of the contexts
(the fitted mean's value there for an unregularised linear regression), is N(0, Σ_old Σ_i w̃_i²),
so

    z = sqrt(ESS) Σ_old^{-1/2} Σ_i w̃_i r_i ~ N(0, I),  ESS = 1 / Σ_i w̃_i²,

exactly, whatever the contexts. The path p ← (1 − c) p + sqrt(c (2 − c)) z stays N(0, I) under
that null for any c ∈ (0, 1], so E‖p‖ = χ_d = E‖N(0, I_d)‖; consecutive steps in one direction
make it longer, steps that cancel make it shorter. The standard deviation follows
log σ ← log σ + (c / d_σ)(‖p‖ / χ_d − 1), i.e. the fitted covariance is multiplied by
exp(2 (c / d_σ)(‖p‖ / χ_d − 1)) (the samples of the next update come from the scaled
covariance, so the fit carries the scale forward and nothing else needs to be remembered but
p). The constants are CMA-ES's defaults with μ_eff = ESS, c = (ESS + 2) / (d + ESS + 5) and
d_σ = 1 + 2 max(0, sqrt((ESS − 1) / (d + 1)) − 1) + c, and the change of log σ per update is
capped at 1 (pycma's cap), so nothing is tuned per task.

Limits: the control can only widen the search while the weights still move the mean. Where the
fit's loss per update exceeds what a path of about twice its expected length asks for (episodic
REPS on a 10-D bowl with 30 samples per update, ESS ≈ 15) it slows the collapse without
stopping it (relative regret after 80 updates, seeds 0–4: 0.03–0.27 against 0.06–0.30 without).
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "STEP_SIZE_CONTROLS",
    "chi_mean",
    "cumulate_path",
    "whitened_mean_step",
]

#: ``"none"``: the seed paper's update; ``"path"``: cumulative step-size adaptation.
STEP_SIZE_CONTROLS = ("none", "path")


def chi_mean(d: int) -> float:
    """E‖N(0, I_d)‖ ≈ sqrt(d) (1 − 1/(4d) + 1/(21d²)) (the approximation CMA-ES uses; within
    0.1 % of sqrt(2) Γ((d + 1)/2) / Γ(d/2) for every d)."""
    return math.sqrt(d) * (1.0 - 1.0 / (4.0 * d) + 1.0 / (21.0 * d * d))


def whitened_mean_step(
    old_mean: torch.Tensor, old_cov: torch.Tensor, params: torch.Tensor, weights: torch.Tensor
) -> tuple[torch.Tensor, float]:
    """z = sqrt(ESS) Σ_old^{-1/2} Σ_i w̃_i (ω_i − μ_old(s_i)) and the ESS 1 / Σ_i w̃_i².

    Args:
        old_mean: μ_old(s_i) of the policy that drew the samples, `n x d_ω`, or their weighted
            average Σ_i w̃_i μ_old(s_i), `d_ω` (for a mean affine in the context features, μ_old
            at the weighted average of the features: no `n x d_ω` pass; see
            :meth:`~torchreps.policies.LinearGaussianPolicy.average_mean`).
        old_cov: Σ_old, `d_ω x d_ω` (symmetric positive definite; the symmetric inverse square
            root is taken, as in CMA-ES's C^{-1/2}).
        params: ω_i, `n x d_ω`.
        weights: `n` non-negative weights with a positive sum (normalised here).

    Returns:
        (z, `d_ω`; ESS). N(0, I) for weights independent of the exploration noise.
    """
    w = weights / weights.sum()
    ess = 1.0 / float(w @ w)
    evals, evecs = torch.linalg.eigh(0.5 * (old_cov + old_cov.mT))
    root = (evecs * evals.clamp_min(1e-300).rsqrt()) @ evecs.mT
    average = w @ old_mean if old_mean.ndim == 2 else old_mean
    z = math.sqrt(ess) * (root @ (w @ params - average))
    return z, ess


def cumulate_path(
    path: torch.Tensor, z: torch.Tensor, ess: float
) -> tuple[torch.Tensor, float, float]:
    """One step of the evolution path and the covariance factor it asks for.

    Args:
        path: p, `d` (zeros before the first update).
        z: the whitened mean step (:func:`whitened_mean_step`), `d`.
        ess: the effective sample size of the update's weights.

    Returns:
        (new p, factor exp(2 (c/d_σ)(‖p‖/χ_d − 1)) on the covariance, ‖p‖/χ_d). The factor is
        exactly 1 where ‖p‖ = χ_d.
    """
    d = z.shape[-1]
    c = (ess + 2.0) / (d + ess + 5.0)
    damping = 1.0 + 2.0 * max(0.0, math.sqrt(max(ess - 1.0, 0.0) / (d + 1.0)) - 1.0) + c
    path = (1.0 - c) * path + math.sqrt(c * (2.0 - c)) * z
    ratio = float(torch.linalg.vector_norm(path)) / chi_mean(d)
    log_sigma_step = min(1.0, (c / damping) * (ratio - 1.0))
    return path, math.exp(2.0 * log_sigma_step), ratio
