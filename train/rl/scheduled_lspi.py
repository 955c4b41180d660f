"""Least-squares policy iteration conditioned on the trade-off: one affine policy per ``Q1`` node,
interpolated in ``log10 Q1`` (a gain-scheduled agent for envs with ``q1_range``).

The env draws ``Q1`` per episode (``q1_range``, log-uniform) and shows ``q = log10 Q1`` as the
observation's last entry; the policy is :class:`~train.rl.gain_schedule.ScheduledLinearPolicy`,
``a = Σ_i w_i(q) (W_i x + b_i)``. The dynamics do not depend on ``Q1``, only the stage cost
does, and it does so in a known way (eq. (4)): ``U_k = e_kᵀ Q e_k + u_kᵀ R u_k + Q1 Δd_k²``.
So every transition, whatever ``Q1`` it was collected at, is a transition of the task at node
``Q1_i`` with the cost **relabelled** to ``c_i = tracking + input + Q1_i Δd_k²`` (the env's
``info`` terms ``tracking_cost``, ``input_cost``, ``delta_d``): one batch of data serves every
node (as hindsight relabelling does across goals; Andrychowicz et al. 2017). Per iteration:

1. **Data**: ``n_steps`` steps of every sub-environment with ``a = clip(π(x, q) + σ ε)`` (the
   scheduled policy at the episode's own ``Q1``), into the buffer of :class:`~train.rl.lspi.LSPI`.
2. **Evaluation, per node** (LSTD-Q): ``H_i`` of ``Q^{π_i}`` with ``π_i(x) = W_i x + b_i``
   from ``(Σ φ (φ − γ φ'_i)ᵀ + λ_i I) θ_i = Σ φ c_i``, ``φ`` the monomials of ``z = [x / s; a; 1]``
   (``q`` left out: it is constant at a node). The next action ``a'_i = π_i(x')`` is *not*
   clipped to the action bound: the Q-function of an affine policy on a linear plant with
   quadratic cost is exactly quadratic, that of a clipped one is not, and the transitions where
   the clip would act are those of far-off states (an episode run by a poor policy of another
   node), whose biased targets had made low-``Q1`` nodes unstable and then non-convex for good
   (seed 1 with the clipped targets). The data's own actions are what was applied (clipped). ``Σ φ φᵀ`` and the part of ``Σ φ φ'ᵀ`` that does not
   involve the next action are shared by the nodes; only the monomials of ``a'_i = π_i(x')``
   are computed per node.
3. **Improvement, per node**: ``π_i(x) = argmin_a x̃ᵀ H_i x̃``; a node whose ``H_i,aa`` is not
   positive definite (its policy's discounted cost diverged, seed 1 of the first runs) restarts
   from the new policy of its nearest convex neighbour.

With one node and ``Q1`` fixed this is :class:`~train.rl.lspi.LSPI` on relabelled costs. The
nodes share the discount, the exploration and the action bound (the env's ``action_limit``:
large enough for the lowest ``Q1``, whose optimum commands the most). The env must not add a
terminal cost (its ``Q1``-dependent weight is not relabelled).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from .gain_schedule import ScheduledLinearPolicy, check_nodes, scheduled_action
from .lspi import LSPI, quadratic_features, symmetric_matrix

__all__ = ["DEFAULT_NODES", "ScheduledLSPI"]

#: One node per decade of the paper's range (``log10 Q1`` = 2 … 9).
DEFAULT_NODES = tuple(float(q) for q in range(2, 10))


class ScheduledLSPI(LSPI):
    """LSPI with one quadratic Q-function and one affine policy per ``Q1`` node (module docstring).

    Args:
        policy: ``"ScheduledLinearPolicy"`` (the only one).
        env: a VecEnv of ``EMADegradation-v0`` with ``q1_range`` (the observation's last entry is
            ``log10 Q1``) whose infos carry ``tracking_cost``, ``input_cost`` and ``delta_d``
            (:class:`ema_env.sb3.EMADegradationSB3VecEnv`), without ``terminal_cost``.
        q1_nodes: the nodes ``log10 Q1_i``, strictly increasing.
        gamma, n_steps, exploration_std, buffer_size, ridge: as :class:`~train.rl.lspi.LSPI`.

    Raises:
        ValueError: an argument outside its range, or an env whose infos do not carry the cost
            terms (at the first step) or that adds a terminal cost (at the first episode end).
    """

    policy_aliases = {"ScheduledLinearPolicy": ScheduledLinearPolicy}  # noqa: RUF012 - SB3's class attribute

    def __init__(self, policy: str | type[ScheduledLinearPolicy], env: VecEnv | str,
                 q1_nodes: Sequence[float] = DEFAULT_NODES, **kwargs: Any) -> None:
        self.q1_nodes = [float(v) for v in check_nodes(q1_nodes)]
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(self.observation_space, self.action_space, q1_nodes=self.q1_nodes)
        self.policy = self.policy.to(self.device)

    # ------------------------------------------------------------------ data
    def _behaviour(self) -> Any:
        nodes, W, b = self.policy.gains()
        return lambda x: scheduled_action(x, nodes, W, b)

    def _costs(self, rewards: np.ndarray, infos: list[dict[str, Any]]) -> np.ndarray:
        """``[tracking + input, Δd²]`` per step (n, 2): the stage cost at any ``Q1`` is
        ``c[:, 0] + Q1 · c[:, 1]``."""
        out = np.empty((len(infos), 2))
        for i, info in enumerate(infos):
            if "terminal_cost" in info:
                raise ValueError("ScheduledLSPI relabels the stage cost per Q1 node: the env must not add a "
                                 "terminal cost (terminal_cost=False)")
            try:
                out[i, 0] = info["tracking_cost"] + info["input_cost"]
                out[i, 1] = info["delta_d"] ** 2
            except KeyError as err:
                raise ValueError(f"ScheduledLSPI needs the env's per-step info {err.args[0]!r} "
                                 "(EMADegradationSB3VecEnv's infos carry it)") from None
        return out

    # ------------------------------------------------------------------ evaluation and improvement
    def _lstdq_nodes(self, W: np.ndarray, b: np.ndarray, chunk: int = 10_000) -> list[np.ndarray]:
        """``H_i`` of every node's ``Q^{π_i}`` from the buffer (step 2 of the module docstring)."""
        s = self.obs_scale[:-1]  # the last entry, log10 Q1, is not a feature
        d, m = len(s), self.action_space.shape[0]
        dim = d + m + 1
        p = dim * (dim + 1) // 2
        iu, ju = np.triu_indices(dim)
        has_a = ((iu >= d) & (iu < d + m)) | ((ju >= d) & (ju < d + m))  # monomials with the action
        ia, ja = iu[has_a], ju[has_a]
        twice = np.where(ia == ja, 1.0, 2.0)  # quadratic_features' weights of those monomials
        n = len(self.q1_nodes)
        q1 = 10.0 ** np.array(self.q1_nodes)
        G = np.zeros((p, p))  # Σ φ φᵀ
        S = np.zeros((p, int((~has_a).sum())))  # Σ φ φ'ᵀ on the monomials without a'
        R = np.zeros((n, p, int(has_a.sum())))  # Σ φ φ'_iᵀ on the monomials with a'_i
        v = np.zeros((2, p))  # Σ φ [tracking + input, Δd²]
        for start in range(0, len(self.buffer[2]), chunk):
            X, A, C, Xn, T = (arr[start:start + chunk] for arr in self.buffer)
            one = np.ones((len(C), 1))
            phi = quadratic_features(np.hstack([X[:, :-1] / s, A, one]))
            G += phi.T @ phi
            v += (phi.T @ C).T
            live = (~T)[:, None]
            zn = np.hstack([Xn[:, :-1] / s, np.zeros((len(C), m)), one])
            S += phi.T @ (quadratic_features(zn)[:, ~has_a] * live)
            for i in range(n):
                zn[:, d:d + m] = Xn[:, :-1] @ W[i].T + b[i]  # unclipped: the affine policy's own Q
                R[i] += phi.T @ (zn[:, ia] * zn[:, ja] * twice * live)  # = quadratic_features(zn)[:, has_a]
        out = []
        for i in range(n):
            M = G.copy()
            M[:, ~has_a] -= self.gamma * S
            M[:, has_a] -= self.gamma * R[i]
            M += self.ridge * np.trace(M) / p * np.eye(p)
            rhs = v[0] + q1[i] * v[1]
            try:
                theta = np.linalg.solve(M, rhs)
            except np.linalg.LinAlgError:  # singular (a feature that never varies): minimum norm
                theta = np.linalg.lstsq(M, rhs, rcond=None)[0]
            out.append(symmetric_matrix(theta, dim))
        return out

    def _improve(self) -> bool:
        """One evaluation + improvement per node; True if every node's ``H_aa`` was positive definite.

        A node whose fit is not convex in the action takes the new policy of the nearest node
        (in ``log10 Q1``) whose fit is: a non-convex fit is the mark of a policy whose discounted
        cost diverges (an unstable one), which LSTD-Q cannot evaluate, so keeping it would leave
        the node stuck there; its neighbour's is a stabilising policy of a nearby task to restart
        from. With no convex node every policy is kept."""
        _, W, b = self.policy.gains()
        d, m = len(self.obs_scale) - 1, self.action_space.shape[0]
        convex = []
        for i, H in enumerate(self._lstdq_nodes(W, b)):
            Haa = H[d:d + m, d:d + m]
            try:
                np.linalg.cholesky(Haa)
            except np.linalg.LinAlgError:
                continue
            W[i] = -np.linalg.solve(Haa, H[d:d + m, :d]) / self.obs_scale[:-1]
            b[i] = -np.linalg.solve(Haa, H[d:d + m, d + m])
            convex.append(i)
        if convex:
            nodes = np.array(self.q1_nodes)
            for i in sorted(set(range(len(nodes))) - set(convex)):
                j = min(convex, key=lambda c: (abs(nodes[c] - nodes[i]), c))
                W[i], b[i] = W[j], b[j]
        self.policy.set_gains(W, b)
        self.logger.record("train/convex_nodes", len(convex))
        return len(convex) == len(self.q1_nodes)

    def _gain(self) -> tuple[np.ndarray, np.ndarray]:  # LSPI's single-policy view
        raise TypeError("ScheduledLSPI has one (W, b) per node: use policy.gains()")
