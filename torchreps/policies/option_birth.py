"""Birth of options where the HiREPS target is poorly explained by the mixture (greedy mixture
learning, Li & Barron 1999, Verbeek et al. 2003, on the weights p(s_i, ω_i, o) of Eq. 11 of the
seed paper).

The M-step fits the mixture π(ω | s) = Σ_o π(o | s) π(ω | s, o) (Eq. 7) to the weighted sample
set p_i = Σ_o p(s_i, ω_i, o) by weighted ML. Merges (:mod:`~torchreps.policies.split_merge`)
and pruning free slots; an option whose samples sat in a second basin of the return and that
was merged into, or pulled towards, a neighbour leaves its best samples with weight under the
target p but little density under the new mixture π'. Greedy mixture learning fills a free slot
with the component that raises the weighted log-likelihood of the target most,

    G(α, φ) = n_e [Σ_i p̃_i log((1 − α) π'(ω_i | s_i) + α φ(ω_i | s_i)) − Σ_i p̃_i log π'(ω_i | s_i)],

p̃ the normalised p_i and n_e = 1 / Σ_i p̃_i² its effective sample size. The candidates are
the samples where the target exceeds the mixture most, j with the largest log p̃_j − log π'_j
(Verbeek et al.'s data-point candidates); each starts as a copy of the option of the sampling
policy that most probably drew ω_j (its A, Σ and context Gaussian) with mean ω_j − A s_j, and
its mean and weight α are fitted by partial EM with π' held (r_i = αφ_i / ((1 − α)π'_i + αφ_i),
α = Σ p̃_i r_i, a = Σ p̃_i r_i (ω_i − A s_i) / α). The covariance is that of the option that
drew the samples, not one estimated from the few it explains: the born option explores as
widely as the search that found the region. It is accepted if G exceeds the BIC penalty
½ k log n_e with k = d_ω + 1 (a mean and a weight).

The born option gets one share of the prior (the mean prior of the options, then renormalised)
where the marginal over options is held (HiREPS with ε_o = 0), otherwise α.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from .gating import GaussianGating

__all__ = ["birth_options"]

_CANDIDATES = 8  # samples tried per birth
_EM_STEPS = 20


def _insert(policy, option, log_prior_new, mean, cov) -> None:
    g = policy.gating
    log_prior = torch.cat([g.log_prior, log_prior_new[None]])
    policy.gating = GaussianGating(
        g.context_dim,
        g.num_options + 1,
        torch.exp(log_prior - log_prior.max()),
        torch.cat([g.means, mean[None]]),
        torch.cat([g.covs, cov[None]]),
        min_eigenvalue=g.min_eigenvalue,
        dtype=g.means.dtype,
        device=g.means.device,
    )
    policy.options = nn.ModuleList([*policy.options, option])


def _partial_em(log_mix, s, omega, w, option):
    """Mean a and weight α of one new component φ = N(a + A s, Σ) (A, Σ those of ``option``,
    which is moved in place) by EM on the weighted log-likelihood of (1 − α) π' + α φ with π'
    held, started at the option's mean and α = 1 / (2 √n); returns (G / n_e, a, α)."""
    a = option.a.clone()
    alpha = torch.as_tensor(0.5 / max(len(w), 1) ** 0.5, dtype=w.dtype)
    base = omega - option._contexts(s) @ option.A.mT  # ω_i − A s_i, `n x d_ω`
    for _ in range(_EM_STEPS):
        option.a.copy_(a)
        log_phi = option.log_prob(s, omega)
        log_both = torch.logaddexp(torch.log1p(-alpha) + log_mix, torch.log(alpha) + log_phi)
        wr = w * torch.exp(torch.log(alpha) + log_phi - log_both)  # p̃_i r_i
        mass = float(wr.sum())
        if not mass > 0:
            return -math.inf, a, alpha
        alpha = torch.as_tensor(min(max(mass, 1e-12), 1 - 1e-9), dtype=w.dtype)
        a = (wr @ base) / mass
    option.a.copy_(a)
    log_phi = option.log_prob(s, omega)
    log_both = torch.logaddexp(torch.log1p(-alpha) + log_mix, torch.log(alpha) + log_phi)
    return float((w * (log_both - log_mix)).sum()), a, alpha


def birth_options(
    policy,
    sampler,
    contexts: torch.Tensor,
    params: torch.Tensor,
    weights: torch.Tensor,
    max_options: int,
    share_per_solution: bool = False,
) -> int:
    """Fill free slots of ``policy`` (in place) with born options (module docstring).

    Args:
        policy: a :class:`~torchreps.policies.HierarchicalPolicy` after the M-step (and moves).
        sampler: the policy that drew the samples (before the update), for the parents.
        contexts: `n x d_s`.
        params: `n x d_ω`.
        weights: the target p(s_i, ω_i, o), `n x O'` (any option columns; summed over o).
        max_options: the most options the policy may have.

    Returns:
        The number of options born.
    """
    s = policy._contexts(contexts)
    omega = params.to(s)
    p = weights.to(s).clamp_min(0.0).sum(1)
    w = p / p.sum()
    n_eff = float(1.0 / (w**2).sum())
    penalty = 0.5 * (policy.param_dim + 1) * math.log(max(n_eff, 1.0))
    owner = sampler.log_responsibilities(s, omega).argmax(1)
    born = 0
    while policy.num_options < int(max_options):
        log_mix = policy.log_prob(s, omega)
        excess = torch.where(w > 0, torch.log(w.clamp_min(1e-300)) - log_mix, -math.inf)
        best = None
        for j in torch.argsort(excess, descending=True)[:_CANDIDATES].tolist():
            if not math.isfinite(float(excess[j])):
                break
            candidate = copy.deepcopy(sampler.options[int(owner[j])])
            candidate.a.copy_(omega[j] - candidate.A @ candidate._contexts(s[j : j + 1])[0])
            gain, a, alpha = _partial_em(log_mix, s, omega, w, candidate)
            if best is None or gain > best[0]:
                best = (gain, a, alpha, candidate, int(owner[j]))
        if best is None or not n_eff * best[0] > penalty:
            break
        _, a, alpha, option, o = best
        option.a.copy_(a)
        g = policy.gating
        if share_per_solution:
            log_new = torch.logsumexp(g.log_prior, 0) - math.log(g.num_options)
        else:
            g.log_prior.add_(torch.log1p(-alpha))
            log_new = torch.log(alpha)
        sg = sampler.gating
        _insert(policy, option, log_new, sg.means[o], sg.covs[o])
        born += 1
    return born
