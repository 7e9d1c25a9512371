"""
How well a fit determines its quantities: calibrated intervals, combinations it cannot split.

Intervals. Each window is simulated from its own measured start, so its residuals share
that start's error and are correlated over the window; across windows they are nearly
independent. The covariance is the sandwich over windows (cluster-robust):
``(J^T J)^-1 (sum_w s_w s_w^T) (J^T J)^-1``, ``s_w = J_w^T r_w``, with the small-sample
factor ``G/(G-p) (n-1)/(n-p)`` (the scores at the optimum have lost about p of the G
windows' freedom), never below the Jacobian's own ``sigma^2 (J^T J)^-1``, and
the 95 % quantile of Student's t with G - p degrees of freedom (G windows, p quantities).

Combinations. The Jacobian's columns are scaled to unit length and decomposed (Belsley,
Kuh and Welsch's collinearity diagnostics): a singular direction with a condition index
(largest singular value over its own) above ``CONDITION`` is a dependency, and its members
are the quantities with at least ``PROPORTION`` of their variance in it. With one payload
the force scale is an exact symmetry of the model, so a dependency that holds one of
``FORCE_GROUP`` holds all of them, whatever share the decomposition gives each (two
dependencies of similar condition index split the symmetry between them arbitrarily:
``damping_gain`` was left out with 0.36 of its variance in one, and reported identified 4.5 %
off with a 4.4 % interval); dependencies sharing a member are one combination. Where a
member's 95 % half-width is over ``COMBINATION_WIDTH`` of its value, the direction is one
a small model error moves far (the error is amplified by the condition index), so its
members are reported as not separately identifiable; what the data do determine are
their ratios to one member (``anchor``), each with its interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from pam_model.identification.space import FORCE_GROUP, ParameterSpace

CONDITION = 30.0  # condition index above which a direction is a dependency (Belsley's "strong")
PROPORTION = 0.5  # share of a quantity's variance in that direction that makes it a member
# a dependency whose members are all known to this fraction of their values is split by the run;
# a wider one is where a model error, amplified by the condition index, moves the members
# together further than their intervals say (the force scale with one payload: 15 % off with
# intervals of 2.5 % on a DDS run)
COMBINATION_WIDTH = 0.02


@dataclass
class Covariance:
    """The fit's covariance over the free quantities (q units) and its 95 % quantile."""

    matrix: np.ndarray
    quantile: float  # 95 % two-sided: half-width = quantile * std
    windows: int
    inflation: float  # median std of the sandwich over the Jacobian's own (>= 1)


@dataclass
class Combination:
    """Quantities the run moves together: what it determines is their ratios to ``anchor``."""

    members: tuple  # names
    anchor: str
    condition: float  # condition index of the direction
    ratios: dict  # member name -> (value, 95 % half-width) of member / anchor (SI / SI)
    split_by: str  # the run that would tell the members apart


def window_covariance(jac: np.ndarray, residual: np.ndarray, window_of: np.ndarray,
                      sigma2: float) -> Covariance:
    """
    Return the cluster-robust covariance over windows (module docstring).

    Parameters
    ----------
    jac : array (n, p)
        d residual / d q at the optimum.
    residual : array (n,)
        m, per sample.
    window_of : array (n,) of int
        Each residual's window.
    sigma2 : float
        m^2, the residual variance the Jacobian-only covariance uses (a floor).

    """
    n, p = jac.shape
    bread = np.linalg.pinv(jac.T @ jac)
    count = int(window_of.max()) + 1 if len(window_of) else 1
    scores = np.zeros((count, p))
    np.add.at(scores, window_of, jac * residual[:, None])
    used = max(int(np.count_nonzero(np.any(scores != 0.0, axis=1))), 2)
    # at the optimum the windows' scores sum to zero and have lost about p of their G
    # degrees of freedom (the mean leverage of a window is p / G): G / (G - p), not G / (G - 1)
    correction = used / max(used - p, 1) * (n - 1) / max(n - p, 1)
    sandwich = correction * bread @ (scores.T @ scores) @ bread
    own = sigma2 * np.diag(bread)
    ratio = np.sqrt(np.maximum(own, 0.0) / np.maximum(np.diag(sandwich), 1e-300))
    scale = np.maximum(ratio, 1.0)  # a few windows can underestimate a variance by chance
    matrix = sandwich * np.outer(scale, scale)
    inflation = float(np.median(np.sqrt(np.diag(matrix) / np.maximum(own, 1e-300))))
    return Covariance(matrix, float(stats.t.ppf(0.975, max(used - p, 1))), used, inflation)


def combinations(jac: np.ndarray, idx: np.ndarray, space: ParameterSpace, theta: np.ndarray,
                 cov: Covariance, payloads: int) -> list:
    """
    Return the ``Combination`` of each dependency among the free quantities (module docstring).

    Parameters
    ----------
    jac : array (n, p)
        d residual / d q over the free quantities ``idx``.
    idx : array (p,) of int
        The free quantities' indices into ``space``.
    space : ParameterSpace
        The fit's space (names, reference magnitudes).
    theta : array
        The fitted quantities (SI), all of them.
    cov : Covariance
        Over the free quantities.
    payloads : int
        Distinct payloads in the run (for the advice on what would split a combination).

    """
    norms = np.linalg.norm(jac, axis=0)
    if len(idx) < 2 or not np.all(norms > 0.0):
        return []
    theta_cov = cov.matrix * np.outer(space.reference[idx], space.reference[idx])
    widths = [_relative_width(space, j, theta, cov, i) for i, j in enumerate(idx)]
    out = []
    for members, condition, lead in _dependencies(jac / norms, idx, space, payloads):
        names = [space.names[idx[i]] for i in members]
        if len(members) < 2 or max(widths[i] for i in members) <= COMBINATION_WIDTH:
            continue
        anchor = ("force_gain" if "force_gain" in names
                  else names[int(np.argmax(lead[members]))])
        a = members[names.index(anchor)]
        ratios = {}
        for i, name in zip(members, names):
            if name != anchor:
                ratios[name] = _ratio(theta[idx[i]], theta[idx[a]], theta_cov, i, a, cov.quantile)
        force = bool(set(names) & set(FORCE_GROUP))
        split_by = ("a second run with another known payload (pam identify run --payload KG)"
                    if force and payloads < 2 else
                    "a run that moves them differently (other pressures, loads or speeds)")
        out.append(Combination(tuple(names), anchor, condition, ratios, split_by))
    return out


def _dependencies(scaled: np.ndarray, idx: np.ndarray, space: ParameterSpace,
                  payloads: int) -> list:
    """
    Return (members, condition index, variance proportions) of each dependency (docstring).

    ``scaled`` is the Jacobian with unit columns; members are column indices, sorted;
    dependencies sharing a member are merged (the largest condition index and the
    proportions of its direction are kept).
    """
    _, s, vt = np.linalg.svd(scaled, full_matrices=False)
    with np.errstate(divide="ignore"):
        condition = np.where(s > 0.0, s[0] / s, math.inf)
        phi = vt.T**2 / np.maximum(s, 1e-300) ** 2  # (quantity, direction)
    proportion = phi / phi.sum(axis=1, keepdims=True)
    force = {i for i, j in enumerate(idx) if space.names[j] in FORCE_GROUP}
    found = []  # [set of members, condition, proportions]
    for k in np.argsort(-condition):
        if condition[k] < CONDITION:
            break
        members = {int(i) for i in np.nonzero(proportion[:, k] >= PROPORTION)[0]}
        if payloads < 2 and members & force:
            # one payload: the force scale is an exact symmetry, it moves the whole group
            members |= force
        if len(members) < 2:
            continue
        overlapping = [d for d in found if d[0] & members]  # in falling condition index
        if not overlapping:
            found.append([members, float(condition[k]), proportion[:, k]])
            continue
        for other in overlapping[1:]:
            overlapping[0][0] |= other[0]
            found.remove(other)
        overlapping[0][0] |= members
    return [(sorted(m), c, p) for m, c, p in found]


def _relative_width(space: ParameterSpace, j: int, theta: np.ndarray, cov: Covariance,
                    i: int) -> float:
    """95 % half-width of quantity ``j`` (column ``i`` of the covariance) over its scale."""
    quantity = space.quantities[j]
    scale = space.reference[j] if quantity.absolute else abs(theta[j])
    half = cov.quantile * math.sqrt(max(cov.matrix[i, i], 0.0)) * space.reference[j]
    return half / scale if scale > 0.0 else math.inf


def _ratio(top: float, bottom: float, theta_cov: np.ndarray, i: int, a: int,
           quantile: float) -> tuple:
    """(top / bottom, 95 % half-width) by the delta method over the covariance (SI)."""
    if bottom == 0.0:
        return math.nan, math.inf
    r = top / bottom
    gradient = np.zeros(len(theta_cov))
    gradient[i], gradient[a] = 1.0 / bottom, -top / bottom**2
    return r, quantile * math.sqrt(max(float(gradient @ theta_cov @ gradient), 0.0))
