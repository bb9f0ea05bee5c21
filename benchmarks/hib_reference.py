"""A plain reference H-IB solver for benchmarks: docs/hib.md written out directly.

Dense matrices, a loop over levels, the composition p(s_i|s_k) formed explicitly, all clusters
kept (no merging). Slow (O(N^3) per level and iteration): only for checking `solve_hib`.
It shares the solver's conventions: Kronecker start, log(0) floored at 1e-300, clusters whose
mass falls below MASS_FLOOR die, |change| < tol stopping, and zero-mass members reported with
the prior as their row.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.special import xlogy

from ashita.ib.hib import MASS_FLOOR, KLDirection, chain_relevance

FLOOR = 1e-300


def reference_hib(
    relevance: np.ndarray,
    chain: Sequence[np.ndarray],
    beta: float,
    direction: KLDirection = KLDirection.PAPER,
    p_x: np.ndarray | None = None,
    min_iters: int = 10,
    max_iters: int = 1000,
    tol: float = 1e-8,
) -> dict:
    """Maps p(s_k|s_{k-1}) (all N x N), masses, p(t_k|s_k), the objective trace, iterations."""
    n_x = relevance.shape[0]
    p_x = np.full(n_x, 1.0 / n_x) if p_x is None else np.asarray(p_x, dtype=np.float64)
    links = [link / link.sum(axis=1, keepdims=True) for link in chain]
    rel = [r / r.sum(axis=1, keepdims=True) for r in chain_relevance(relevance, links)]
    n = len(rel)
    maps = [np.eye(n_x) for _ in range(n)]  # maps[k - 1] = p(s_k | s_{k-1})

    def levels_state():
        """p(s_j|x), p(s_j) and p(t_i|s_j) for every level j = 0..n and relevance i."""
        given_x = [np.eye(n_x)]
        for m in maps:
            given_x.append(given_x[-1] @ m)
        mass = [p_x @ g for g in given_x]
        cond = []
        for g, ms in zip(given_x, mass, strict=True):
            x_given_s = (g * p_x[:, None]) / np.maximum(ms, FLOOR)[None, :]
            cond.append([x_given_s.T @ r for r in rel])
        return given_x, mass, cond

    def kl_matrix(q_members, q_clusters):
        """K[m, c] = KL(q_c || q_m) (paper) or KL(q_m || q_c) (textbook)."""
        if direction is KLDirection.PAPER:
            return (
                np.sum(xlogy(q_clusters, q_clusters), axis=1)[None, :]
                - np.log(np.maximum(q_members, FLOOR)) @ q_clusters.T
            )
        return (
            np.sum(xlogy(q_members, q_members), axis=1)[:, None]
            - q_members @ np.log(np.maximum(q_clusters, FLOOR)).T
        )

    trace: list[float] = []
    converged = False
    for iteration in range(1, max_iters + 1):
        for k in range(1, n + 1):
            _, mass, cond = levels_state()
            distance = kl_matrix(cond[k - 1][k - 1], cond[k][k - 1])
            for i in range(k + 1, n + 1):
                s_i_given_s_k = np.eye(maps[k].shape[0])
                for j in range(k, i):
                    s_i_given_s_k = s_i_given_s_k @ maps[j]
                distance += kl_matrix(cond[k - 1][i - 1], cond[i][i - 1]) @ s_i_given_s_k.T
            with np.errstate(divide="ignore"):
                logits = np.log(mass[k])[None, :] - beta * distance
            probs = np.exp(logits - logits.max(axis=1, keepdims=True))
            probs /= probs.sum(axis=1, keepdims=True)
            new_mass = mass[k - 1] @ probs
            dying = (new_mass > 0) & (new_mass < MASS_FLOOR)
            if dying.any():
                probs[:, dying] = 0.0
                probs /= probs.sum(axis=1, keepdims=True)
            maps[k - 1] = probs
        given_x, mass, cond = levels_state()
        objective = 0.0
        for k in range(1, n + 1):
            joint_ss = mass[k - 1][:, None] * maps[k - 1]
            ratio = maps[k - 1] / np.where(mass[k] > 0, mass[k], 1.0)[None, :]
            objective += float(np.sum(xlogy(joint_ss, ratio)))
            joint_ts = cond[k][k - 1] * mass[k][:, None]
            p_t = p_x @ rel[k - 1]
            objective -= beta * float(
                np.sum(xlogy(joint_ts, joint_ts / np.maximum(np.outer(mass[k], p_t), FLOOR)))
            )
        trace.append(objective)
        if iteration >= max(min_iters, 2) and abs(trace[-2] - trace[-1]) < tol:
            converged = True
            break
    _, mass, cond = levels_state()
    out_maps = []
    for k in range(1, n + 1):
        rows = maps[k - 1].copy()
        rows[mass[k - 1] <= 0] = mass[k]  # zero-mass members: the prior
        out_maps.append(rows)
    t_given_s = []
    for k in range(1, n + 1):
        q = cond[k][k - 1].copy()
        q[mass[k] <= 0] = 1.0 / q.shape[1]
        t_given_s.append(q)
    return {
        "maps": out_maps,
        "p_s": mass[1:],
        "p_t_given_s": t_given_s,
        "objective": np.asarray(trace),
        "iterations": len(trace),
        "converged": converged,
    }
