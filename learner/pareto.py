"""The Pareto (multi-objective) step of Cao, Fu and Bayen in closed form.

Each region of Omega_beta = {beta L_f + eps_lb <= L_v <= beta L_f + eps_ub} has a
min-norm problem over two gradients (slides eqs. 23-31); their closed forms
(eqs. 32-37, with the typo of eq. 33 corrected: grad L_feas - grad L_vol) are
written out below exactly as in the table of DESIGN.md.
"""

from __future__ import annotations

import torch

INSIDE, ABOVE, BELOW = "inside", "above", "below"
REGION_CODES = {INSIDE: 0, ABOVE: 1, BELOW: -1}
_TINY = 1e-30


def _clipped_ratio(numerator: torch.Tensor, denominator: torch.Tensor) -> float:
    """clip(num/den, 0, 1), with 0/0 read as 1/2 (then every lambda gives the same d)."""
    den = float(denominator)
    if den <= _TINY:
        return 0.5
    return min(max(float(numerator) / den, 0.0), 1.0)


def region_of(loss_vol: float, loss_feas: float, beta: float, eps_lb: float, eps_ub: float) -> str:
    """Which side of Omega_beta the current losses lie on."""
    if loss_vol > beta * loss_feas + eps_ub:
        return ABOVE
    if loss_vol < beta * loss_feas + eps_lb:
        return BELOW
    return INSIDE


def pareto_direction(
    g_vol: torch.Tensor,
    g_feas: torch.Tensor,
    loss_vol: float,
    loss_feas: float,
    beta: float,
    eps_lb: float,
    eps_ub: float,
) -> tuple[torch.Tensor, float, str]:
    """The update direction d (theta <- theta + eta d), lambda and the region, for flat gradients."""
    region = region_of(loss_vol, loss_feas, beta, eps_lb, eps_ub)
    gv, gf = g_vol, g_feas
    if region == INSIDE:
        lam = _clipped_ratio((gf - gv) @ gf, (gv - gf) @ (gv - gf))
        d = -lam * gv - (1 - lam) * gf
    elif region == ABOVE:
        a = (1 + beta) * gf - gv
        lam = _clipped_ratio(a @ gf, a @ a)
        d = -lam * gv + (lam + lam * beta - 1) * gf
    else:
        a = gv + (1 - beta) * gf
        lam = _clipped_ratio(a @ gf, a @ a)
        d = lam * gv + (lam - lam * beta - 1) * gf
    return d, lam, region
