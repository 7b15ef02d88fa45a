"""The decoder's objective as pure functions of codes and trajectories (the paper's Eqs. 1–4).

For the N candidates τ_i of a scene, with z_i = enc(τ_i) through the frozen VAE encoder:

* soft assignment: w_ip = softmax_p(−‖z_i − V_pos,p‖² / T) over the scene's positives;
  V_pos(i) = Σ_p w_ip V_pos,p (a scene without positives uses V_GT);
* attraction A_i = (1 − α) V_pos(i) + α V_GT;  repulsion R_i = mean_{j≠i} z_j;
* target V_i = A_i − R_i (``paper``: Eq. 3 as written) or z_i + (A_i − R_i) (``drifting``: Drifting
  Models' regression onto the drifted sample, A − R being the attraction minus the repulsion
  displacement); L_drift = mean_i ‖z_i − sg(V_i)‖²;
* ``field`` (:func:`drift_field`): the target z_i + V_i of a drift field with a fixed point;
* L_WTA = α · min_i ‖τ_i − τ_GT‖₁ (mean over waypoints of |dx| + |dy| + 10 m/rad · |dheading|).

Read literally, Eq. 3 regresses z onto A − R, a displacement, as if it were a position: summed over
the candidates its fixed point puts their mean at half the mean attractor and shrinks their spread
every step; ``drifting`` with the plain mean R has no fixed point at all. ``field`` follows
Drifting Models: one kernel over the α-mixed targets T_p = (1 − α) V_pos,p + α V_GT and the other
candidates (self excluded), normalised jointly, so V_i = Σ_p w_ip (T_p − z_i) − Σ_{j≠i} w_ij (z_j − z_i).
The attraction and the repulsion then cancel exactly when the candidates sit on distinct targets
(the two sets are the same points), and a candidate near a target another candidate already holds
is pushed on to a free one — the spread over positives the α = 0 end of the paper asks for.
"""

from __future__ import annotations

import torch

from clear_models.vae.loss import HEADING_SCALE_M, unwrap_heading


def soft_assignment(z: torch.Tensor, positives: torch.Tensor, mask: torch.Tensor, temperature: float) -> torch.Tensor:
    """z (B, N, Z), positives (B, P, Z), mask (B, P) → weights (B, N, P), rows summing to 1 (0 where P = 0)."""
    distance = torch.cdist(z, positives).square()  # (B, N, P)
    logits = (-distance / temperature).masked_fill(~mask[:, None, :], float("-inf"))
    weights = torch.softmax(logits, dim=-1)
    return torch.nan_to_num(weights, nan=0.0)  # scenes without positives: all −inf → NaN → 0


def attraction(weights: torch.Tensor, positives: torch.Tensor, expert: torch.Tensor, alpha: torch.Tensor,
               has_positives: torch.Tensor) -> torch.Tensor:
    """(B, N, P), (B, P, Z), (B, Z), (B,), (B,) bool → A (B, N, Z) = (1 − α) V_pos(i) + α V_GT."""
    v_pos = weights @ positives  # (B, N, Z)
    v_pos = torch.where(has_positives[:, None, None], v_pos, expert[:, None, :])
    a = alpha[:, None, None]
    return (1 - a) * v_pos + a * expert[:, None, :]


def repulsion(z: torch.Tensor) -> torch.Tensor:
    """(B, N, Z) → R (B, N, Z), the mean of the other candidates' codes."""
    n = z.shape[1]
    return (z.sum(dim=1, keepdim=True) - z) / (n - 1)


def drift_target(z: torch.Tensor, attract: torch.Tensor, repel: torch.Tensor, target: str) -> torch.Tensor:
    """The regression target V_i, without gradient."""
    drift = attract - repel
    return (drift if target == "paper" else z + drift).detach()


def drift_field(z: torch.Tensor, positives: torch.Tensor, mask: torch.Tensor, expert: torch.Tensor,
                alpha: torch.Tensor, temperature: float) -> torch.Tensor:
    """z (B, N, Z), positives (B, P, Z), mask (B, P), expert (B, Z), α (B,) → V (B, N, Z), without gradient.

    The kernel is exp(−‖·‖ / τ) with τ = ``temperature`` × the scene's mean positive-to-expert code distance
    (the codes' own scale, so one setting serves any VAE; the batch's mean for a scene without positives, whose one
    target is V_GT). The other candidates' kernel is scaled by P / N, so both sets carry the same mass.
    """
    z = z.detach()
    b, n, _ = z.shape
    has = mask.any(dim=1)  # (B,)
    a = alpha[:, None, None]
    targets = (1 - a) * positives + a * expert[:, None, :]  # (B, P, Z)
    first = torch.zeros_like(mask)
    first[:, 0] = True
    valid = torch.where(has[:, None], mask, first)  # (B, P)
    targets = torch.where(has[:, None, None], targets, expert[:, None, :].expand_as(targets))
    to_targets = torch.cdist(z, targets)  # (B, N, P)
    to_others = torch.cdist(z, z)  # (B, N, N)
    pairs = valid[:, None, :].expand_as(to_targets)
    # the kernel's width from the scene's own positives (how far they lie from the expert), not from the
    # candidates: a width that grew with the candidates' spread would let them run away together
    spread = torch.linalg.vector_norm(positives - expert[:, None, :], dim=-1)  # (B, P)
    scale = (spread * mask).sum(dim=1) / mask.sum(dim=1).clamp(min=1)  # (B,)
    fallback = scale[has].mean() if has.any() else torch.ones((), device=z.device)
    scale = torch.where(has & (scale > 0), scale, fallback)
    tau = (temperature * scale).clamp(min=1e-6)[:, None, None]
    # equal mass: the N − 1 other candidates weigh as much in all as the P targets (exact at N = P), so a pool with
    # more candidates than positives does not push itself apart
    balance = torch.log(valid.sum(dim=1).float() / n)[:, None, None]  # (B, 1, 1)
    self_mask = torch.eye(n, dtype=torch.bool, device=z.device)[None]
    logits = torch.cat([(-to_targets / tau).masked_fill(~pairs, float("-inf")),
                        (-to_others / tau + balance).masked_fill(self_mask, float("-inf"))], dim=-1)  # (B, N, P + N)
    weights = torch.softmax(logits, dim=-1)
    w_pos, w_neg = weights[..., :targets.shape[1]], weights[..., targets.shape[1]:]  # (B, N, P), (B, N, N)
    attract = w_pos @ targets - w_pos.sum(dim=-1, keepdim=True) * z
    repel = w_neg @ z - w_neg.sum(dim=-1, keepdim=True) * z
    return attract - repel


def drift_loss(z: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """mean_i ‖z_i − V_i‖² over candidates and scenes."""
    return (z - target).square().sum(dim=-1).mean()


def trajectory_l1(candidates: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
    """(B, N, 8, 3), (B, 8, 3) → (B, N) mean per-waypoint |dx| + |dy| + 10 m/rad · |dheading| (headings unwrapped)."""
    b, n = candidates.shape[:2]
    cand = unwrap_heading(candidates.reshape(b * n, -1, 3)).reshape(b, n, -1, 3)
    gt = unwrap_heading(expert)[:, None]
    diff = (cand - gt).abs()
    return (diff[..., 0] + diff[..., 1] + HEADING_SCALE_M * diff[..., 2]).mean(dim=-1)


def wta_loss(candidates: torch.Tensor, expert: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """α · min_i ‖τ_i − τ_GT‖₁, averaged over scenes: only the closest candidate gets the gradient."""
    return (alpha * trajectory_l1(candidates, expert).min(dim=1).values).mean()
