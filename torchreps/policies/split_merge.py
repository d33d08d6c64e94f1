"""Split and merge moves for the options of a hierarchical policy (split-and-merge EM, Ueda et
al. 2000, on the weighted samples of the HiREPS M-step, Eq. 11 of the seed paper).

The M-step of HiREPS fits the mixture Σ_o π(o | s) π(ω | s, o) (Eq. 7) to the weighted sample
set p(s_i, ω_i, o) by weighted ML, one EM step. EM on a mixture stalls where one component
spans two clusters of the data and where two components share one; split-and-merge EM leaves
those fixed points by splitting the first and merging the second. Here the "data" of option o
are the samples with their HiREPS weights p_io: one option whose exploration spans two basins
of the return (two optima) gets high weights in both and its weighted ML mean falls between
them; two options on one optimum each learn from half the samples they could have.

Both moves are decided by the same test, on the weighted samples projected onto one direction
u (the test is one-dimensional so that the handful of effective samples of one option, ~13 on
a 4-D task with 15 options, can decide it): with normalised weights w̃_i, effective sample size
n_e = 1 / Σ_i w̃_i² and projections z_i = uᵀ r_i,

    G = n_e [Σ_i w̃_i log Σ_k α_k N(z_i | m_k, v_k) − Σ_i w̃_i log N(z_i | m, v)],

the weighted log-likelihood gained by two 1-D Gaussians (α, m_k, v_k) over one (m, v, both
weighted ML), against the BIC penalty ½ k log n_e with k = 3 (one more mean, one more variance,
one mixing weight).

- Split of option o: u the principal axis of the weighted residuals r_i = ω_i − a_o − A_o s_i
  of its fit, the two Gaussians from weighted EM on z. Split if G > ½ k log n_e: the option is
  replaced by two with means a_o + (m_k − m) u, covariance scaled along u to v_k/v, the
  parent's A_o and context Gaussian, and priors α_k π(o).
- Merge of options i and j: the pooled weights p_i + p_j, u the direction between their
  means, the two Gaussians those of each option's own weights (no EM: the options already are
  the two-component fit). Merge if G ≤ ½ k log n_e: one option, refitted by weighted ML on the
  pooled weights (Ueda's partial EM step), with prior π(i) + π(j) and the prior-weighted
  moments of the two context Gaussians. Candidate pairs are taken in the order of Ueda's merge
  criterion, the cosine of their weight vectors. With the marginal over options held
  (``share_per_solution``, HiREPS with ε_o = 0) the merged option keeps one share,
  max(π(i), π(j)), and the freed share is spread over all options by renormalisation.

The number of options never exceeds ``max_options``: merges come first, and a split only
fills a slot that is free.
"""

from __future__ import annotations

import copy
import math
import warnings

import torch
from torch import nn

from ..warnings import NumericalWarning
from .gating import GaussianGating
from .weighted_fit import _floored_cholesky

__all__ = ["split_and_merge", "two_gaussian_gain"]

_PENALTY_PARAMS = 3  # the second 1-D Gaussian: mean, variance, mixing weight
_MIN_COMPONENT_SAMPLES = 2.0  # effective samples below which a component is degenerate


def _normal_loglik(z: torch.Tensor, m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return -0.5 * (torch.log(2 * math.pi * v) + (z - m) ** 2 / v)


def _one_gaussian(z: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    m = (w * z).sum()
    return m, (w * (z - m) ** 2).sum()


def _mixture_loglik(z, w, alpha, m, v) -> torch.Tensor:
    """Σ_i w_i log Σ_k α_k N(z_i | m_k, v_k); m, v `n x 2` or `2`."""
    log = torch.log(alpha) + _normal_loglik(z[:, None], m, v)
    return (w * torch.logsumexp(log, 1)).sum()


def two_gaussian_gain(
    z: torch.Tensor, w: torch.Tensor, iterations: int = 50
) -> tuple[float, float, tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None]:
    """The split test of the module docstring: weighted EM of two 1-D Gaussians on z.

    Args:
        z: projections, `n`.
        w: non-negative weights, `n` (normalised inside).
        iterations: EM iterations (started at m ± √v).

    Returns:
        (G, ½ k log n_e, (α `2`, m_k `2`, v_k `2`)); the components are ``None`` (and G = −inf)
        where one of them holds fewer than 2 effective samples (a degenerate fit).
    """
    w = w / w.sum()
    n_eff = float(1.0 / (w**2).sum())
    penalty = 0.5 * _PENALTY_PARAMS * math.log(max(n_eff, 1.0))
    m, v = _one_gaussian(z, w)
    if not float(v) > 0:
        return -math.inf, penalty, None
    floor = 1e-6 * v
    alpha = z.new_tensor([0.5, 0.5])
    mk = torch.stack([m - v.sqrt(), m + v.sqrt()])
    vk = torch.stack([v, v])
    for _ in range(int(iterations)):
        log = torch.log(alpha) + _normal_loglik(z[:, None], mk, vk)
        resp = torch.softmax(log, 1)  # `n x 2`
        wr = w[:, None] * resp
        mass = wr.sum(0).clamp_min(1e-300)
        alpha = (mass / mass.sum()).clamp_min(1e-12)
        mk = (wr * z[:, None]).sum(0) / mass
        vk = ((wr * (z[:, None] - mk) ** 2).sum(0) / mass).clamp_min(floor)
    ess = wr.sum(0) ** 2 / (wr**2).sum(0).clamp_min(1e-300)
    if float(ess.min()) < _MIN_COMPONENT_SAMPLES:
        return -math.inf, penalty, None
    gain = n_eff * float(_mixture_loglik(z, w, alpha, mk, vk) - (w * _normal_loglik(z, m, v)).sum())
    return gain, penalty, (alpha, mk, vk)


def _merge_gain(policy, s, omega, p, i: int, j: int) -> tuple[float, float]:
    """G and the penalty of the merge test of options i and j (module docstring)."""
    pol_i, pol_j = policy.options[i], policy.options[j]
    mu_i, mu_j = pol_i.mean(s), pol_j.mean(s)  # `n x d_ω`
    pi = policy.gating.prior
    a_i, a_j = pi[i] / (pi[i] + pi[j]), pi[j] / (pi[i] + pi[j])
    w = p[:, i] + p[:, j]
    w = w / w.sum()
    u = (w[:, None] * (mu_i - mu_j)).sum(0)
    if not float(u.norm()) > 0:
        return -math.inf, 0.0
    u = u / u.norm()
    z = (omega - a_i * mu_i - a_j * mu_j) @ u
    n_eff = float(1.0 / (w**2).sum())
    penalty = 0.5 * _PENALTY_PARAMS * math.log(max(n_eff, 1.0))
    comps = [_one_gaussian(z, p[:, k] / p[:, k].sum()) for k in (i, j)]
    mk = torch.stack([c[0] for c in comps])
    vk = torch.stack([c[1] for c in comps]).clamp_min(1e-300)
    alpha = torch.stack([p[:, i].sum(), p[:, j].sum()])
    alpha = alpha / alpha.sum()
    m, v = _one_gaussian(z, w)
    two = _mixture_loglik(z, w, alpha, mk, vk)
    gain = n_eff * float(two - (w * _normal_loglik(z, m, v.clamp_min(1e-300))).sum())
    return gain, penalty


def _set_options(policy, options, log_prior, means, covs) -> None:
    g = policy.gating
    policy.gating = GaussianGating(
        g.context_dim,
        len(options),
        torch.exp(log_prior - log_prior.max()),
        means,
        covs,
        min_eigenvalue=g.min_eigenvalue,
        dtype=g.means.dtype,
        device=g.means.device,
    )
    policy.options = nn.ModuleList(options)


def _merge(policy, s, omega, p, i: int, j: int, share_per_solution: bool) -> torch.Tensor:
    """Options i, j → one (module docstring); returns the new weights, `n x (O − 1)`."""
    g = policy.gating
    pi = g.prior
    b = torch.stack([pi[i], pi[j]]) / (pi[i] + pi[j])
    heavier = i if pi[i] >= pi[j] else j
    merged = copy.deepcopy(policy.options[heavier])
    w = p[:, i] + p[:, j]
    if float((w / w.sum()).pow(2).sum()) < 1.0 - 1e-9:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericalWarning)
            merged.fit(s, omega, w)
    mean = b[0] * g.means[i] + b[1] * g.means[j]
    cov = sum(
        b[k] * (g.covs[o] + torch.outer(g.means[o] - mean, g.means[o] - mean))
        for k, o in enumerate((i, j))
    )
    keep = [o for o in range(policy.num_options) if o not in (i, j)]
    options = [policy.options[o] for o in keep] + [merged]
    merged_prior = torch.maximum(pi[i], pi[j]) if share_per_solution else pi[i] + pi[j]
    log_prior = torch.cat([g.log_prior[keep], torch.log(merged_prior)[None]])
    means = torch.cat([g.means[keep], mean[None]])
    covs = torch.cat([g.covs[keep], cov[None]])
    _set_options(policy, options, log_prior, means, covs)
    return torch.cat([p[:, keep], w[:, None]], 1)


def _split(policy, o: int, u: torch.Tensor, comps, v: torch.Tensor) -> None:
    """Option o → two (module docstring)."""
    alpha, mk, vk = comps
    g = policy.gating
    parent = policy.options[o]
    m = (alpha * mk).sum()
    children = []
    for k in range(2):
        child = copy.deepcopy(parent)
        scale = torch.eye(parent.param_dim, dtype=u.dtype, device=u.device)
        scale = scale + (torch.sqrt(vk[k] / v) - 1.0) * torch.outer(u, u)
        cov = scale @ parent.cov @ scale
        cov = 0.5 * (cov + cov.mT)
        chol, info = torch.linalg.cholesky_ex(cov)
        if int(info) != 0:  # v_k ≪ v left Σ numerically indefinite: floor its eigenvalues
            cov, chol = _floored_cholesky(cov, parent.min_eigenvalue)
        child.a.copy_(parent.a + (mk[k] - m) * u)
        child.cov.copy_(cov)
        child.scale_tril.copy_(chol)
        children.append(child)
    keep = [k for k in range(policy.num_options) if k != o]
    options = [policy.options[k] for k in keep] + children
    log_prior = torch.cat([g.log_prior[keep], g.log_prior[o] + torch.log(alpha)])
    means = torch.cat([g.means[keep], g.means[o].expand(2, -1)])
    covs = torch.cat([g.covs[keep], g.covs[o].expand(2, -1, -1)])
    _set_options(policy, options, log_prior, means, covs)


def split_and_merge(
    policy,
    contexts: torch.Tensor,
    params: torch.Tensor,
    weights: torch.Tensor,
    max_options: int,
    min_overlap: float = 0.0,
    share_per_solution: bool = False,
) -> tuple[int, int]:
    """Merge, then split, the options of ``policy`` in place (module docstring).

    Args:
        policy: a :class:`~torchreps.policies.HierarchicalPolicy` (just refitted on ``weights``).
        contexts: `n x d_s` (or n for context-free policies).
        params: `n x d_ω`.
        weights: the M-step's p(s_i, ω_i, o), `n x O`.
        max_options: the most options the policy may have after the moves.

    Returns:
        (number of merges, number of splits).
    """
    s = policy._contexts(contexts)
    omega = params.to(s)
    p = weights.to(s).clamp_min(0.0)
    merges = splits = 0
    # merges: candidate pairs by the cosine of their weight vectors (Ueda et al.'s J_merge)
    fresh = 0  # merged options sit at the end; they are not merged again in this update
    while policy.num_options - fresh > 1:
        mass = p.sum(0)
        unit = p / p.norm(dim=0).clamp_min(1e-300)
        cosine = unit.T @ unit
        i_all, j_all = torch.triu_indices(policy.num_options - fresh, policy.num_options - fresh, 1)
        c = cosine[i_all, j_all]
        ok = (mass[i_all] > 0) & (mass[j_all] > 0) & (c >= min_overlap)
        merged = False
        for k in torch.argsort(c, descending=True):
            i, j = int(i_all[k]), int(j_all[k])
            if not bool(ok[k]):
                continue
            gain, penalty = _merge_gain(policy, s, omega, p, i, j)
            if gain <= penalty:
                p = _merge(policy, s, omega, p, i, j, share_per_solution)
                merges += 1
                fresh += 1
                merged = True
                break
        if not merged:
            break
    # splits: the largest penalised gains first, while slots are free
    candidates = []
    for o, pol in enumerate(policy.options):
        w = p[:, o]
        if not float(w.sum()) > 0:
            continue
        w = w / w.sum()
        r = omega - pol.mean(s)
        scatter = (w[:, None] * r).mT @ r
        _, evecs = torch.linalg.eigh(0.5 * (scatter + scatter.mT))
        u = evecs[:, -1]
        z = r @ u
        gain, penalty, comps = two_gaussian_gain(z, w)
        if comps is not None and gain > penalty:
            candidates.append((gain - penalty, o, u, comps, _one_gaussian(z, w)[1]))
    candidates.sort(key=lambda c: -c[0])
    done = []
    for _, o, u, comps, v in candidates:
        if policy.num_options >= int(max_options):
            break
        index = o - sum(1 for d in done if d < o)  # earlier splits moved the options after them
        _split(policy, index, u, comps, v)
        done.append(o)
        splits += 1
    return merges, splits
