"""The compiled (numba) step of the simulator: clipping, dynamics, cost and termination of n rows.

:func:`step_rows` is the one implementation of a sample of ``EMADegradation-v0`` for a batch: the
batched simulator calls it (:meth:`ema_env.batched.BatchedEMA.step`, so the vector env and the
rollouts), and so does the compiled episode loop of affine policies (:func:`affine_rollout`, behind
:func:`ema_env.batched.run_affine`), once per sample. It reproduces the arithmetic of
:meth:`EMAModel.step_stacked` and :func:`ema_env.cost.stage_utility` /
:func:`ema_env.cost.terminal_cost`:

- dynamics: ``z_{k+1} = [z_k, u_k] · [Aᵀ; Bᵀ]`` as a multiply-add chain over the 7 entries in
  order (``"abs"``: the plant part the same way, ``d_{k+1} = e^{T0 dt} d_k + Σ_j |i_m(s_j)| w_j``
  with the node currents ``i_m(s_j) = [x_k, u_k] · ix7[:, j]`` and the sum over the nodes in four
  interleaved partial sums, ``(s_0 + s_2) + (s_1 + s_3)``). The multiply-adds are fused
  (``fastmath={"contract"}``): on an FMA machine this is the order in which OpenBLAS computes the
  same matrix products of two or more rows, so the states agree with the numpy formulas to the
  bit there (one row: about one unit in the last place, OpenBLAS then takes another kernel);
- cost: ``U = ((Q e) e + (R u) u) + (Q1 Δd) Δd`` unfused, term by term as numpy evaluates it, and
  ``+ Q_life Δa`` with ``Δa = dt · expm1(c · d_{k+1})`` (``c = ln 2 / h``) when ``Q_life > 0``
  (:func:`ema_env.insulation.ageing_increment`; ``Δa`` is computed for every row whatever ``Q_life``).

The parameters of a configuration travel as one tuple (:func:`plant_arrays`): ``par`` (the
scalars, indexed by the ``P_*`` constants), ``ABT`` (7×6), ``IX`` (7×S, the node currents; S = 0
for ``"linear"``), ``IW`` (S,), ``Q`` and ``S_N`` (1×1 for tracking, 5×5 for regulation), ``E``
(6,: ``Δd_N = E · z_N``) and ``bound`` (6,: the operating envelope).
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np

from .insulation import ageing_rate

# Indices into ``par``.
P_LIMIT, P_R, P_A4, P_DFAIL, P_N, P_TRACK, P_OUT, P_TERMINAL, P_PROC, P_H1, P_QLIFE, P_AGE_C, P_DT = range(13)
N_PAR = 13

# Rows of the float outputs of :func:`step_rows`.
(F_REWARD, F_UTILITY, F_TRACKING, F_INPUT, F_DEGRADATION, F_DELTA_D, F_REFERENCE, F_U, F_PHI, F_PHI_E, F_PHI_D,
 F_AGEING, F_AGEING_COST, F_INPUT_APPLIED) = range(14)
N_FLOAT_OUT = 14  # (the last row: u plus the process noise, scratch)
# Rows of its boolean outputs.
B_CLIPPED, B_TERMINATED, B_TRUNCATED = range(3)
N_BOOL_OUT = 3


def plant_arrays(config: Any) -> tuple:
    """The arrays the kernels read for :class:`ema_env.config.EnvConfig` ``config`` (module doc)."""
    model, weights = config.model, config.weights
    par = np.zeros(N_PAR)
    par[P_LIMIT] = config.action_limit
    par[P_R] = weights._r
    par[P_A4] = model._a4
    par[P_DFAIL] = config.failure_temperature
    par[P_N] = config.episode_steps
    par[P_TRACK] = 1.0 if weights.task == "track" else 0.0
    par[P_OUT] = model.output_index
    par[P_TERMINAL] = 1.0 if config.terminal_cost else 0.0
    par[P_PROC] = 1.0 if (config.process_std > 0 or config.temperature_std > 0) else 0.0
    par[P_H1] = config.preview_steps + 1
    par[P_QLIFE] = weights.Q_life
    par[P_AGE_C] = ageing_rate(weights.life_halving)
    par[P_DT] = model.dt
    if model.thermal_model == "abs":
        IX, IW = model._iw7, model._iw
    else:
        IX = np.zeros((7, 0))
        IW = np.zeros(0)
    # writable C-contiguous copies: a read-only array is another type to numba (another compilation)
    return tuple(np.array(x, dtype=np.float64, order="C") for x in (
        par, model._ABT, IX, IW, weights.Q, weights.S_N, model.E[0], config.envelope))


@nb.njit(cache=True, fastmath={"contract"})
def _plant_rows(w, uin, row, ABT, nxt):  # pragma: no cover - compiled
    """``nxt[:6, :] = [w[:6, :], uin[row]] · ABT``: per entry a multiply-add chain from zero over the 7
    inputs in order, vectorised over the rows (the buffers' columns)."""
    n = w.shape[1]
    for j in range(6):
        c0, c1, c2, c3, c4, c5, c6 = ABT[0, j], ABT[1, j], ABT[2, j], ABT[3, j], ABT[4, j], ABT[5, j], ABT[6, j]
        for i in range(n):
            s = 0.0
            s += w[0, i] * c0
            s += w[1, i] * c1
            s += w[2, i] * c2
            s += w[3, i] * c3
            s += w[4, i] * c4
            s += w[5, i] * c5
            s += uin[row, i] * c6
            nxt[j, i] = s


@nb.njit(cache=True, fastmath={"contract"})
def _node_current(x0, x1, x2, x3, x4, u, IX, j):  # pragma: no cover - compiled
    """``i_m(s_j) = [x, u] · IX[:, j]``: a multiply-add chain from zero, entry by entry."""
    s = 0.0
    s += x0 * IX[0, j]
    s += x1 * IX[1, j]
    s += x2 * IX[2, j]
    s += x3 * IX[3, j]
    s += x4 * IX[4, j]
    s += u * IX[6, j]  # (row 5 of IX, for d, is zero)
    return s


@nb.njit(cache=True, fastmath={"contract"})
def _abs_heat(w, i, u, IX, IW):  # pragma: no cover - compiled
    """``Σ_j |i_m(s_j)| IW[j]`` of row ``i`` in four interleaved partial sums ``(s_0 + s_2) + (s_1 + s_3)``."""
    S = IW.size
    a0 = a1 = a2 = a3 = 0.0
    x0, x1, x2, x3, x4 = w[0, i], w[1, i], w[2, i], w[3, i], w[4, i]
    j = 0
    while j + 4 <= S:
        a0 += abs(_node_current(x0, x1, x2, x3, x4, u, IX, j)) * IW[j]
        a1 += abs(_node_current(x0, x1, x2, x3, x4, u, IX, j + 1)) * IW[j + 1]
        a2 += abs(_node_current(x0, x1, x2, x3, x4, u, IX, j + 2)) * IW[j + 2]
        a3 += abs(_node_current(x0, x1, x2, x3, x4, u, IX, j + 3)) * IW[j + 3]
        j += 4
    while j < S:  # (when abs_panels · abs_nodes is not a multiple of 4)
        a0 += abs(_node_current(x0, x1, x2, x3, x4, u, IX, j)) * IW[j]
        j += 1
    return (a0 + a2) + (a1 + a3)


@nb.njit(cache=True, fastmath={"contract"})
def _plant_row(w, i, uin, row, ABT, nxt):  # pragma: no cover - compiled
    """Row ``i`` of :func:`_plant_rows` (the same chains, the six of the row interleaved)."""
    x0, x1, x2, x3, x4, x5, u = w[0, i], w[1, i], w[2, i], w[3, i], w[4, i], w[5, i], uin[row, i]
    for j in range(6):
        s = 0.0
        s += x0 * ABT[0, j]
        s += x1 * ABT[1, j]
        s += x2 * ABT[2, j]
        s += x3 * ABT[3, j]
        s += x4 * ABT[4, j]
        s += x5 * ABT[5, j]
        s += u * ABT[6, j]
        nxt[j, i] = s


@nb.njit(cache=True)
def _quadratic(W, z, i, track, out_index, r):  # pragma: no cover - compiled
    """The tracking term of row ``i`` of ``z``: ``(W e) e`` with ``e = z[out_index, i] − r``, or
    ``xᵀ W x`` (regulator)."""
    if track:
        e = z[out_index, i] - r
        return W[0, 0] * e * e
    s = 0.0
    for p in range(5):
        for q in range(5):
            s += z[p, i] * W[p, q] * z[q, i]
    return s


@nb.njit(cache=True)
def termination_code(z, i, bound, d_fail):  # pragma: no cover - compiled
    """0 while row ``i`` of ``z`` is inside the envelope; else 1 (envelope), 2 (winding failure)
    or 3 (non-finite state), the codes of :data:`ema_env.batched.REASONS`."""
    out = False
    for j in range(6):
        if not abs(z[j, i]) <= bound[j]:  # (NaN too)
            out = True
    if not out:
        return 0
    for j in range(6):
        if not np.isfinite(z[j, i]):
            return 3
    return 2 if z[5, i] > d_fail else 1


@nb.njit(cache=True, fastmath={"contract"})
def _terminal_dd(z, i, E):  # pragma: no cover - compiled
    s = 0.0
    for j in range(6):
        s += z[j, i] * E[j]
    return s


@nb.njit(cache=True)
def terminal_row(z, i, r_N, p_n, par, S_N, E):  # pragma: no cover - compiled
    """``(Φ_N, tracking term, degradation term)`` of row ``i`` (:func:`ema_env.cost.terminal_cost`)."""
    err = _quadratic(S_N, z, i, par[P_TRACK] != 0.0, int(par[P_OUT]), r_N)
    dd = _terminal_dd(z, i, E)
    deg = p_n * dd * dd
    return err + deg, err, deg


#: From this many rows on, :func:`step_rows` runs each phase over all rows (the plant column by
#: column, vectorised over the rows); below, all phases row by row. Both evaluate the same
#: expressions in the same order.
COLUMN_ROWS = 8


@nb.njit(cache=True, inline="always")
def _clip_input(a, limit):  # pragma: no cover - compiled
    """``(u, clipped)``: ``a`` clipped to [-1, 1] times the limit (NaN stays NaN, as with ``np.clip``)."""
    v = -1.0 if a < -1.0 else (1.0 if a > 1.0 else a)
    return v * limit, abs(a) > 1.0


@nb.njit(cache=True, inline="always")
def _utility(err, u, dd, r_w, q1, age, q_life):  # pragma: no cover - compiled
    """``(input term, degradation term, U)`` of :func:`ema_env.cost.stage_utility` (unfused, in order)."""
    inp = r_w * u * u
    deg = q1 * dd * dd
    U = (err + inp) + deg
    if q_life > 0.0:
        U = U + q_life * age
    return inp, deg, U


@nb.njit(cache=True)
def step_rows(a, active, w, nxt, k, refs_t, q1, p_n, proc_t, par, ABT, IX, IW, Q, S_N, E, bound,
              state, fout, bout, code):  # pragma: no cover - compiled
    """One sample of ``n`` rows: the step of :class:`ema_env.batched.BatchedEMA` and of
    :func:`affine_rollout`.

    Args:
        a: normalised actions (n,), clipped here to [-1, 1] and scaled by the action limit.
        active: (n,) booleans, or an empty array for all rows. Inactive rows keep their state and
            window, do not advance ``k`` and get zero utility.
        w, nxt: the current and next buffers, column ``i`` row ``i``'s ``[z, r_k … r_{k+H}(, log10 Q1)]``
            (width, n), C-contiguous: the transpose of the batch's column-major (n, width) buffer (one
            array type to numba for any n, 1 included).
        k: (n,) steps, advanced in place. refs_t: references (N + 1 + H, n). q1, p_n: the rows'
            ``Q1`` and ``P̄_N``. proc_t: process noise (N, 2, n), or an empty array.
        par … bound: :func:`plant_arrays`.
        state, fout, bout, code: outputs: the new states (n, 6); the ``F_*`` rows; the ``B_*``
            rows; the termination codes of the new states.

    Returns:
        ``(any row terminated, any row with a terminal cost)``.
    """
    # (Array arguments are passed to helpers only where the work is large or rare: a call with
    # arrays costs reference counts, which a small batch would feel.)
    n = a.size
    width = w.shape[0]
    H1 = int(par[P_H1])
    N = int(par[P_N])
    limit, r_w, a4 = par[P_LIMIT], par[P_R], par[P_A4]
    track = par[P_TRACK] != 0.0
    out_index = int(par[P_OUT])
    q00 = Q[0, 0]
    q_life, age_c, dt = par[P_QLIFE], par[P_AGE_C], par[P_DT]
    noisy = proc_t.shape[0] > 0
    heat = IW.size > 0
    if n >= COLUMN_ROWS:
        for i in range(n):  # the input (the plant gets u + w_k with process noise; the cost keeps u)
            u, clipped = _clip_input(a[i], limit)
            fout[F_U, i] = u
            bout[B_CLIPPED, i] = clipped
            fout[F_REFERENCE, i] = w[6, i]
            fout[F_INPUT_APPLIED, i] = u + proc_t[min(k[i], N - 1), 0, i] if noisy else u
        _plant_rows(w, fout, F_INPUT_APPLIED, ABT, nxt)
        if heat:  # "abs": d from the quadrature (the plant part is exact as above, A2 = 0)
            for i in range(n):
                nxt[5, i] = a4 * w[5, i] + _abs_heat(w, i, fout[F_INPUT_APPLIED, i], IX, IW)
        if noisy:  # the winding's disturbance w_d,k
            for i in range(n):
                nxt[5, i] += proc_t[min(k[i], N - 1), 1, i]
        for i in range(n):
            if track:
                e = w[out_index, i] - w[6, i]
                err = q00 * e * e
            else:
                err = _quadratic(Q, w, i, track, out_index, 0.0)  # (track is false here)
            dd = nxt[5, i] - w[5, i]
            age = dt * math.expm1(age_c * nxt[5, i])
            inp, deg, U = _utility(err, fout[F_U, i], dd, r_w, q1[i], age, q_life)
            fout[F_AGEING, i], fout[F_AGEING_COST, i] = age, q_life * age
            fout[F_TRACKING, i], fout[F_INPUT, i], fout[F_DEGRADATION, i] = err, inp, deg
            fout[F_DELTA_D, i], fout[F_UTILITY, i], fout[F_REWARD, i] = dd, U, -U
    else:
        for i in range(n):  # the same, row by row
            u, clipped = _clip_input(a[i], limit)
            fout[F_U, i] = u
            bout[B_CLIPPED, i] = clipped
            fout[F_REFERENCE, i] = w[6, i]
            fout[F_INPUT_APPLIED, i] = u + proc_t[min(k[i], N - 1), 0, i] if noisy else u
            _plant_row(w, i, fout, F_INPUT_APPLIED, ABT, nxt)
            if heat:
                nxt[5, i] = a4 * w[5, i] + _abs_heat(w, i, fout[F_INPUT_APPLIED, i], IX, IW)
            if noisy:
                nxt[5, i] += proc_t[min(k[i], N - 1), 1, i]
            if track:
                e = w[out_index, i] - w[6, i]
                err = q00 * e * e
            else:
                err = _quadratic(Q, w, i, track, out_index, 0.0)  # (track is false here)
            dd = nxt[5, i] - w[5, i]
            age = dt * math.expm1(age_c * nxt[5, i])
            inp, deg, U = _utility(err, u, dd, r_w, q1[i], age, q_life)
            fout[F_AGEING, i], fout[F_AGEING_COST, i] = age, q_life * age
            fout[F_TRACKING, i], fout[F_INPUT, i], fout[F_DEGRADATION, i] = err, inp, deg
            fout[F_DELTA_D, i], fout[F_UTILITY, i], fout[F_REWARD, i] = dd, U, -U
    all_rows = active.size == 0
    terminal = par[P_TERMINAL] != 0.0
    d_fail = par[P_DFAIL]
    any_terminated = False
    any_last = False
    if not all_rows:  # inactive rows: state and window kept, no utility
        for i in range(n):
            if not active[i]:
                fout[F_UTILITY, i] = fout[F_TRACKING, i] = fout[F_INPUT, i] = 0.0
                fout[F_DEGRADATION, i] = fout[F_DELTA_D, i] = 0.0
                fout[F_AGEING, i] = fout[F_AGEING_COST, i] = 0.0
                fout[F_REWARD, i] = -0.0
                for c in range(width):
                    nxt[c, i] = w[c, i]
    for i in range(n):  # the step counter and the next reference window
        if all_rows or active[i]:
            k[i] += 1
            for c in range(H1):
                nxt[6 + c, i] = refs_t[k[i] + c, i]
    for c in range(6 + H1, width):  # (log10 Q1 of the episode)
        for i in range(n):
            nxt[c, i] = w[c, i]
    for i in range(n):  # the envelope test, vectorised over the rows; the reason below where outside
        code[i] = 0
    for j in range(6):
        bj = bound[j]
        for i in range(n):
            v = nxt[j, i]
            state[i, j] = v
            if not abs(v) <= bj:  # (NaN too)
                code[i] = 1
    for i in range(n):  # termination and terminal cost
        on = all_rows or active[i]
        c = termination_code(nxt, i, bound, d_fail) if code[i] != 0 else 0
        code[i] = c
        terminated = on and c != 0
        truncated = on and k[i] >= N
        bout[B_TERMINATED, i] = terminated
        bout[B_TRUNCATED, i] = truncated
        any_terminated = any_terminated or terminated
        fout[F_PHI, i] = fout[F_PHI_E, i] = fout[F_PHI_D, i] = 0.0
        if terminal and truncated and not terminated:
            phi, phi_e, phi_d = terminal_row(nxt, i, refs_t[k[i], i], p_n[i], par, S_N, E)
            fout[F_PHI, i], fout[F_PHI_E, i], fout[F_PHI_D, i] = phi, phi_e, phi_d
            fout[F_REWARD, i] = fout[F_REWARD, i] - phi
            any_last = True
    return any_terminated, any_last


@nb.njit(cache=True)
def affine_rollout(w, nxt, k, refs_t, q1, p_n, proc_t, par, ABT, IX, IW, Q, S_N, E, bound,
                   K, gain_rows, f, Kw, T, round32, Z, U, terms, phi, steps, codes):  # pragma: no cover
    """Up to ``T`` samples of the ``m`` rows of the buffers ``w``/``nxt`` (as :func:`step_rows`),
    row ``j`` acting by the affine law on its observation ``[z, r_k … r_{k+H}]``:

        a_j = (f[j, k] − K[g, k]·z_j − Kw[g]·[r_k … r_{k+W−1}]) / action_limit,   g = gain_rows[j]

    (``K`` (G, NK, 6) and ``f`` (m, Nf): a table of length 1 is constant in ``k``), each sample one
    call of :func:`step_rows`. A row stops when it terminates or reaches ``N``; stopped rows are
    inactive for :func:`step_rows` (their state is kept, their costs are zero).

    Writes ``Z`` (T + 1, m, 6) states, ``U`` (T, m) inputs in rad, ``terms`` (5, T, m): tracking,
    input, degradation, Δd, ageing Δa; ``phi`` (2, m) the terminal terms; ``steps`` (m,) the samples each
    row took; ``codes`` (m,) its termination code (0: not terminated). The final buffer is left
    in ``w``. ``round32``: round each action to float32 (as an SB3-style ``predict`` returns it).
    """
    m = w.shape[1]
    N = int(par[P_N])
    limit = par[P_LIMIT]
    W = Kw.shape[1]
    timed_gain = K.shape[1] > 1
    timed_f = f.shape[1] > 1
    active, a, state, fout, bout, code = _scratch(m)
    left = _start_rows(w, k, N, active, Z, phi, steps, codes)
    cur, other = w, nxt
    t = 0
    while t < T and left > 0:
        for j in range(m):
            if not active[j]:
                a[j] = 0.0
                continue
            g = gain_rows[j]
            kg = k[j] if timed_gain else 0
            s = 0.0
            for c in range(6):
                s += K[g, kg, c] * cur[c, j]
            uj = f[j, k[j] if timed_f else 0] - s
            if W > 0:
                s = 0.0
                for c in range(W):
                    s += Kw[g, c] * cur[6 + c, j]
                uj = uj - s
            aj = uj / limit
            if round32:
                aj = np.float64(np.float32(aj))
            a[j] = aj
        step_rows(a, active, cur, other, k, refs_t, q1, p_n, proc_t, par, ABT, IX, IW, Q, S_N, E, bound,
                  state, fout, bout, code)
        cur, other = other, cur
        left -= _record_sample(t, active, state, fout, bout, code, Z, U, terms, phi, steps, codes)
        t += 1
    _final_into(w, cur, t)
    return t


#: ``post`` codes of :func:`network_policy_rollout`: the network's output as it is, clipped to the
#: action bounds, or squashed by ``tanh``.
POST_NONE, POST_CLIP, POST_TANH = 0, 1, 2
#: Activation codes of a layer of :func:`network_policy_rollout`: none, ``max(y, 0)``, ``tanh``.
ACT_NONE, ACT_RELU, ACT_TANH = 0, 1, 2
#: Columns of the ``layers`` table of :func:`network_policy_rollout`.
L_IN, L_OUT, L_W, L_B, L_ACT = 0, 1, 2, 3, 4


@nb.njit(cache=True)
def network_policy_rollout(w, nxt, k, refs_t, q1, p_n, proc_t, par, ABT, IX, IW, Q, S_N, E, bound,
                           net, layers, set_size, gain_rows, mean, std, clip_obs, round32, post, low, high, T,
                           Z, U, terms, phi, steps, codes):  # pragma: no cover - compiled
    """Up to ``T`` samples of the ``m`` rows of the buffers ``w``/``nxt`` (as :func:`affine_rollout`),
    row ``j`` acting by a feed-forward network on its observation ``o = w[:, j]``
    (``[z, r_k … r_{k+H}(, log10 Q1)]``, its first ``D = layers[0, L_IN]`` entries):

        x_c = float32(o_c) (if ``round32``),  x_c = clip((x_c − mean_c) / std_c, ±clip_obs) (if ``mean``),
        h⁰ = x,   hˡ⁺¹_o = act_l(Σ_c W_l[o, c] hˡ_c + b_l[o])   (a multiply-add chain from zero, then the bias),
        a_j = post(h^L_0),

    ``post``: :data:`POST_NONE`, :data:`POST_CLIP` (to ``[low, high]``) or :data:`POST_TANH`; the
    env then clips ``a`` to [-1, 1]. ``mean``/``std`` empty: no normalisation. Layer ``l`` is row
    ``l`` of ``layers``: its widths ``L_IN``, ``L_OUT``, the offsets of ``W_l`` (row-major, out × in)
    and ``b_l`` in ``net``, and its activation (:data:`ACT_NONE`, :data:`ACT_RELU`,
    :data:`ACT_TANH`); row ``j`` reads the weight set ``g = gain_rows[j]``, at ``g · set_size`` in
    ``net`` (a linear policy with gains per row: one layer, one set per row). Outputs as
    :func:`affine_rollout`.
    """
    m = w.shape[1]
    N = int(par[P_N])
    L = layers.shape[0]
    D = layers[0, L_IN]
    widest = D
    for ell in range(L):
        widest = max(widest, layers[ell, L_OUT])
    h = np.empty((2, widest))
    norm = mean.size > 0
    active, a, state, fout, bout, code = _scratch(m)
    left = _start_rows(w, k, N, active, Z, phi, steps, codes)
    cur, other = w, nxt
    t = 0
    while t < T and left > 0:
        for j in range(m):
            if not active[j]:
                a[j] = 0.0
                continue
            base = gain_rows[j] * set_size
            for c in range(D):
                x = cur[c, j]
                if round32:
                    x = np.float64(np.float32(x))
                if norm:
                    x = (x - mean[c]) / std[c]
                    x = -clip_obs if x < -clip_obs else (clip_obs if x > clip_obs else x)
                h[0, c] = x
            src = 0
            for ell in range(L):
                n_in, n_out = layers[ell, L_IN], layers[ell, L_OUT]
                wo, bo, act = base + layers[ell, L_W], base + layers[ell, L_B], layers[ell, L_ACT]
                for o in range(n_out):
                    s = 0.0
                    row = wo + o * n_in
                    for c in range(n_in):
                        s += net[row + c] * h[src, c]
                    y = s + net[bo + o]
                    if act == ACT_RELU:
                        y = 0.0 if y < 0.0 else y  # (NaN stays NaN, as with np.maximum)
                    elif act == ACT_TANH:
                        y = np.tanh(y)
                    h[1 - src, o] = y
                src = 1 - src
            y = h[src, 0]
            if post == POST_TANH:
                y = np.tanh(y)
            elif post == POST_CLIP:
                y = low if y < low else (high if y > high else y)
            a[j] = y
        step_rows(a, active, cur, other, k, refs_t, q1, p_n, proc_t, par, ABT, IX, IW, Q, S_N, E, bound,
                  state, fout, bout, code)
        cur, other = other, cur
        left -= _record_sample(t, active, state, fout, bout, code, Z, U, terms, phi, steps, codes)
        t += 1
    _final_into(w, cur, t)
    return t


@nb.njit(cache=True)
def _scratch(m):  # pragma: no cover - compiled
    """The per-sample buffers of a rollout kernel over ``m`` rows: ``active`` (all), the actions and
    :func:`step_rows`' outputs (``state``, ``fout``, ``bout``, ``code``)."""
    return (np.ones(m, dtype=np.bool_), np.zeros(m), np.empty((m, 6)), np.empty((N_FLOAT_OUT, m)),
            np.empty((N_BOOL_OUT, m), dtype=np.bool_), np.empty(m, dtype=np.int8))


@nb.njit(cache=True)
def _final_into(w, cur, t):  # pragma: no cover - compiled
    """The final buffer ``cur`` into ``w`` after ``t`` samples (after an odd count they differ)."""
    if t % 2 == 1:
        for j in range(w.shape[1]):
            for c in range(w.shape[0]):
                w[c, j] = cur[c, j]


@nb.njit(cache=True)
def _start_rows(w, k, N, active, Z, phi, steps, codes):  # pragma: no cover - compiled
    """The outputs' initial entries; rows already at ``N`` inactive. Returns the rows left to run."""
    left = 0
    for j in range(w.shape[1]):
        steps[j] = 0
        codes[j] = 0
        phi[0, j] = 0.0
        phi[1, j] = 0.0
        for c in range(6):
            Z[0, j, c] = w[c, j]
        if k[j] >= N:
            active[j] = False
        else:
            left += 1
    return left


@nb.njit(cache=True)
def _record_sample(t, active, state, fout, bout, code, Z, U, terms, phi, steps, codes):  # pragma: no cover
    """Sample ``t`` of :func:`step_rows`' outputs into the episode arrays; rows that ended become
    inactive. Returns how many ended."""
    ended = 0
    for j in range(active.size):
        for c in range(6):
            Z[t + 1, j, c] = state[j, c]
        if not active[j]:
            U[t, j] = 0.0
            for c in range(5):
                terms[c, t, j] = 0.0
            continue
        U[t, j] = fout[F_U, j]
        terms[0, t, j] = fout[F_TRACKING, j]
        terms[1, t, j] = fout[F_INPUT, j]
        terms[2, t, j] = fout[F_DEGRADATION, j]
        terms[3, t, j] = fout[F_DELTA_D, j]
        terms[4, t, j] = fout[F_AGEING, j]
        phi[0, j] += fout[F_PHI_E, j]
        phi[1, j] += fout[F_PHI_D, j]
        steps[j] = steps[j] + 1
        if bout[B_TERMINATED, j]:
            codes[j] = code[j]
            active[j] = False
            ended += 1
        elif bout[B_TRUNCATED, j]:
            active[j] = False
            ended += 1
    return ended
