"""Affine state-feedback laws: a design (``LQDesign``) and the one place where the law is applied.

Every analytic controller of the project acts by the time-varying affine feedback

    u_k = −K_k z_k + f_k − K_w w_k,                                                   (law)

on the augmented state ``z = [x; d]`` (n = 6), with ``w_k = [r_k … r_{k+H}]`` the observed
reference window (only the causal LQT uses ``K_w``; for the others it is zero). The exact and
the paper's LQT give ``K_k`` and ``f_k`` (eqs. (36)-(39) in the paper's form); the causal LQT
gives constant ``K_z`` and ``K_w``. :class:`FeedbackLaw` stacks the laws of several rows (episodes
or policies) and applies them in one vectorised expression, each row at its own step ``k``: it is
used by :meth:`LQDesign.control`, by :class:`controllers.LQTPolicy` and by the project's batched
evaluation, so the law is written once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["LQDesign", "FeedbackLaw", "affine_feedback"]


@dataclass(frozen=True, eq=False)
class LQDesign:
    """A time-varying affine state feedback ``u_k = −K_k z_k + f_k`` on ``z`` (float64).

    Attributes:
        K: (N, m, n) gains, or (1, m, n) for constant gains.
        f: (N, m) feed-forward.
        P0, v0, c0: value function at ``k = 0`` when the design is optimal for its cost
            (``None`` otherwise): ``J*(z_0) = z_0ᵀP0z_0 − 2v0ᵀz_0 + c0``.
        meta: how it was designed (method, horizon, weights …).
    """

    K: np.ndarray
    f: np.ndarray
    P0: np.ndarray | None = None
    v0: np.ndarray | None = None
    c0: float | None = None
    meta: dict = field(default_factory=dict)

    @property
    def N(self) -> int:
        return self.f.shape[0]

    def gain(self, k: int) -> np.ndarray:
        """``K_k`` (m, n)."""
        return self.K[0 if self.K.shape[0] == 1 else k]

    def control(self, k: int, z: np.ndarray) -> np.ndarray:
        """``u_k`` (m,) for a state ``z`` (n,), or (batch, m) for states (batch, n), by (law)."""
        z = np.asarray(z, dtype=np.float64)
        rows = z.reshape(-1, z.shape[-1])
        K = self.gain(k)  # (m, n)
        u = np.stack([affine_feedback(np.broadcast_to(K[j], rows.shape), np.broadcast_to(self.f[k, j], rows.shape[:1]),
                                      rows) for j in range(K.shape[0])], axis=-1)
        return u[0] if z.ndim == 1 else u

    def cost_to_go(self, z0: np.ndarray) -> float:
        """``J*(z_0)`` of the design's own problem (raises if the design is not optimal)."""
        if self.P0 is None:
            raise ValueError("this design carries no value function (it is not the exact optimum)")
        z0 = np.asarray(z0, dtype=np.float64)
        return float(z0 @ self.P0 @ z0 - 2.0 * self.v0 @ z0 + self.c0)


class FeedbackLaw:
    """The law (module docstring) for ``rows`` rows, single input (m = 1).

    Args:
        K: (rows, N, n) gains per row and step; a row with constant gains repeats them.
        f: (rows, N) feed-forward.
        Kw: (rows, W) gains on the reference window ``w = [r_k … r_{k+W−1}]`` (W = 0: none).
    """

    def __init__(self, K: np.ndarray, f: np.ndarray, Kw: np.ndarray) -> None:
        self.K = np.ascontiguousarray(K, dtype=np.float64)
        self.f = np.ascontiguousarray(f, dtype=np.float64)
        self.Kw = np.ascontiguousarray(Kw, dtype=np.float64)
        rows, N, n = self.K.shape
        if self.f.shape != (rows, N) or self.Kw.shape[0] != rows:
            raise ValueError(f"FeedbackLaw: K {self.K.shape}, f {self.f.shape} and Kw {self.Kw.shape} disagree")
        self.n = n
        self._rows = np.arange(rows)

    @property
    def N(self) -> int:
        """Number of steps the law covers."""
        return self.K.shape[1]

    @classmethod
    def from_designs(cls, designs: Sequence[LQDesign | tuple[np.ndarray, np.ndarray] | None], N: int | None = None,
                     window: int = 0) -> FeedbackLaw:
        """Stack per-row laws: an :class:`LQDesign`, a causal ``(K_z (1, n), K_w (1, W'))`` pair,
        or ``None`` (u = 0). ``N``: steps to cover (default: the longest design); ``window``: the
        width W of the reference window the rows observe (``K_w`` is zero-padded to it)."""
        lengths = [d.N for d in designs if isinstance(d, LQDesign)]
        if N is None:
            N = max(lengths) if lengths else 1
        n = next((d.K.shape[2] for d in designs if isinstance(d, LQDesign)),
                 next((d[0].shape[1] for d in designs if isinstance(d, tuple)), 6))
        rows = len(designs)
        K = np.zeros((rows, N, n))
        f = np.zeros((rows, N))
        Kw = np.zeros((rows, window))
        for i, d in enumerate(designs):
            if d is None:
                continue
            if isinstance(d, tuple):
                Kz, Kwi = d
                K[i] = Kz[0]
                if Kwi.shape[1] > window:
                    raise ValueError(f"row {i}: the law needs a reference window of {Kwi.shape[1]}, rows observe {window}")
                Kw[i, : Kwi.shape[1]] = Kwi[0]
                continue
            if d.K.shape[0] == 1:
                K[i] = d.K[0, 0]
            else:
                if d.N < N:
                    raise ValueError(f"row {i}: the design covers N = {d.N} steps, the law needs {N}")
                K[i] = d.K[:N, 0, :]
            if d.f.shape[0] < N:
                raise ValueError(f"row {i}: the design covers N = {d.f.shape[0]} steps, the law needs {N}")
            f[i] = d.f[:N, 0]
        return cls(K, f, Kw)

    def set_row(self, i: int, design: LQDesign | tuple[np.ndarray, np.ndarray] | None) -> None:
        """Replace row ``i``'s law (as in :meth:`from_designs`), e.g. at a new episode."""
        one = FeedbackLaw.from_designs([design], N=self.N, window=self.Kw.shape[1])
        self.K[i], self.f[i], self.Kw[i] = one.K[0], one.f[0], one.Kw[0]

    def control(self, k: np.ndarray | int, obs: np.ndarray) -> np.ndarray:
        """``u`` (rows,) in rad for observations ``obs`` (rows, ≥ n + W) laid out as
        ``[z, w]`` (the env's observation), each row at step ``k`` (an int or (rows,) ints)."""
        W = self.Kw.shape[1]
        if isinstance(k, (int, np.integer)):  # every row at the same step: views, no gather
            if not 0 <= k < self.N:
                raise IndexError(f"step k = {int(k)} is outside the law's N = {self.N} steps; reset at episode starts")
            K, f = self.K[:, k], self.f[:, k]
        else:
            k = np.asarray(k, dtype=np.int64)
            if k.shape != self._rows.shape:
                raise ValueError(f"k must be an int or have shape {self._rows.shape}, got {k.shape}")
            if k.size and (k.min() < 0 or k.max() >= self.N):
                raise IndexError(f"step k = {int(k.max())} is outside the law's N = {self.N} steps; reset at "
                                 "episode starts")
            K, f = self.K[self._rows, k], self.f[self._rows, k]
        return affine_feedback(K, f, obs[:, : self.n], self.Kw if W else None, obs[:, self.n : self.n + W] if W else None)


def affine_feedback(K: np.ndarray, f: np.ndarray, z: np.ndarray, Kw: np.ndarray | None = None,
                    w: np.ndarray | None = None) -> np.ndarray:
    """(law) row by row: ``u_i = f_i − K_i·z_i − Kw_i·w_i`` for ``K``, ``z`` (rows, n), ``f`` (rows,)
    and optionally ``Kw``, ``w`` (rows, W). Returns (rows,)."""
    u = f - np.einsum("ij,ij->i", K, z)
    if Kw is not None:
        u = u - np.einsum("ij,ij->i", Kw, w)
    return u
