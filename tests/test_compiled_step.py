"""The compiled step (ema_env._kernels) and the compiled affine episode loop (run_affine).

References written out here, independently of ``ema_env``: the exact zero-order hold by
``scipy.linalg.expm`` of the block matrix of the paper's continuous model (``paper_model``), the
``abs`` winding temperature by Gauss-Legendre quadrature of the exact intra-sample current, and the
stage utility of eq. (25) by hand; and the single env's own ``info``. The affine loop is checked
against the env stepped by ``LQTPolicy.predict`` and against the batched simulator stepped one
sample at a time with ``FeedbackLaw.control``.
"""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import paper_model as pm
import pytest
import scipy.linalg

from controllers import LQTPolicy
from controllers.policy import step_counter
from ema_env.batched import BatchedEMA, run_affine
from ema_env.config import make_config

ENV_ID = "EMADegradation-v0"
Q, R, Q1, LIMIT = 4000.0, 1.0, 1e8, 50.0


def _close(actual, desired, rtol=1e-12):
    desired = np.asarray(desired, dtype=float)
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=rtol * max(np.abs(desired).max(), 1.0))


class Reference:
    """The plant of the paper (Table 1, Ts = 0.01 s) stepped by formulas written out here."""

    def __init__(self, thermal: str, panels: int = 200, nodes: int = 4) -> None:
        p = pm.params()
        Ac, Bc = pm.augmented(p)
        M = np.zeros((7, 7))
        M[:6, :6], M[:6, 6:] = Ac, Bc
        Md = scipy.linalg.expm(M * pm.TS)  # [[A, B], [0, I]]
        self.A, self.B = Md[:6, :6], Md[:6, 6]
        self.thermal = thermal
        if thermal == "abs":  # i_m(s) = e1ᵀ (e^{A1c s} x + ∫_0^s e^{A1c σ} dσ B1c u) at the nodes
            g, wg = np.polynomial.legendre.leggauss(nodes)
            h = pm.TS / panels
            s = (np.arange(panels)[:, None] * h + 0.5 * h * (g[None, :] + 1.0)).ravel()
            P = np.zeros((6, 6))
            P[:5, :5], P[:5, 5:] = pm.A1c(p), pm.B1c(p)
            rows = np.array([scipy.linalg.expm(P * sj)[0] for sj in s])  # (S, 6): [e1ᵀe^{A1c s}, ∫…B1c]
            self.ix, self.iu = rows[:, :5], rows[:, 5]
            self.weight = p["R0"] * np.tile(0.5 * h * wg, panels) * np.exp(p["T0"] * (pm.TS - s))
            self.a4 = np.exp(p["T0"] * pm.TS)

    def step(self, z: np.ndarray, u: float) -> np.ndarray:
        zn = self.A @ z + self.B * u
        if self.thermal == "abs":
            i_m = self.ix @ z[:5] + self.iu * u
            zn[5] = self.a4 * z[5] + self.weight @ np.abs(i_m)
        return zn

    def delta_d_final(self, z: np.ndarray) -> float:
        """Δd_N = A3 x_N + (A4 − 1) d_N (docs/model.md §2), from the linear ZOH."""
        return float(self.A[5, :5] @ z[:5] + (self.A[5, 5] - 1.0) * z[5])


REFERENCES = {name: Reference(name) for name in ("linear", "abs")}
STEPS = 12


def _started(cfg, n: int, first_seed: int = 0) -> BatchedEMA:
    """A batched simulator of ``n`` rows, row ``i`` reset with seed ``first_seed + i``."""
    core = BatchedEMA(cfg, n)
    for i in range(n):
        core.seed(i, first_seed + i)
        core.reset_env(i)
    return core


def _core(thermal: str, n: int, **kw) -> BatchedEMA:
    cfg = make_config(thermal_model=thermal, initial_state="random", init_kwargs={"theta": 0.5, "d": 2.0},
                      episode_steps=STEPS, terminal_cost=True, preview_steps=2, **kw)
    return _started(cfg, n, first_seed=70)


@pytest.mark.parametrize("thermal", ["linear", "abs"])
@pytest.mark.parametrize("n", [1, 5, 64])
def test_step_matches_the_formulas(thermal, n):
    """Every output of BatchedEMA.step (the kernel) against the ZOH by expm and eq. (25) by hand,
    with clipped actions and the terminal cost at the last step (1e-12)."""
    ref = REFERENCES[thermal]
    core = _core(thermal, n)
    rng = np.random.default_rng(n)
    r_all = np.stack([core.reference(i) for i in range(n)])
    for k in range(STEPS):
        z = core.z.copy()
        a = rng.uniform(-1.6, 1.6, n)
        out = core.step(a)
        u = np.clip(a, -1.0, 1.0) * LIMIT
        zn = np.array([ref.step(z[i], u[i]) for i in range(n)])
        r = r_all[:, k]
        tracking = Q * (z[:, 3] - r) ** 2
        dd = zn[:, 5] - z[:, 5]
        _close(out["state"], zn)
        _close(core.z, zn)
        np.testing.assert_array_equal(out["u"], u)
        np.testing.assert_array_equal(out["action_clipped"], np.abs(a) > 1.0)
        np.testing.assert_array_equal(out["reference"], r)
        np.testing.assert_array_equal(out["step"], np.full(n, k + 1))
        _close(out["tracking_cost"], tracking)
        _close(out["input_cost"], R * u**2)
        _close(out["delta_d"], dd, rtol=1e-9)  # (a difference of two close temperatures)
        _close(out["degradation_cost"], Q1 * dd**2, rtol=1e-9)
        _close(out["utility"], tracking + R * u**2 + Q1 * dd**2)
        np.testing.assert_array_equal(out["terminated"], np.zeros(n, bool))
        np.testing.assert_array_equal(out["truncated"], np.full(n, k == STEPS - 1))
        assert out["termination_reason"] is None
        if k < STEPS - 1:
            assert out["terminal_cost"] is None
            _close(out["reward"], -out["utility"])
            np.testing.assert_array_equal(core.observe64()[:, 6:9], r_all[:, k + 1 : k + 4])
        else:  # Φ_N = S̄_N (θ_l,N − r_N)² + P̄_N Δd_N², S̄_N = Q, P̄_N = Q1
            dd_N = np.array([ref.delta_d_final(zn[i]) for i in range(n)])
            phi_e, phi_d = Q * (zn[:, 3] - r_all[:, STEPS]) ** 2, Q1 * dd_N**2
            _close(out["terminal_tracking_cost"], phi_e)
            _close(out["terminal_degradation_cost"], phi_d, rtol=1e-9)
            _close(out["terminal_cost"], phi_e + phi_d, rtol=1e-9)
            _close(out["reward"], -(out["utility"] + phi_e + phi_d), rtol=1e-9)
    assert core.done.all()


def test_inactive_rows_keep_state_and_window():
    """active=False rows: state, window and step kept, zero utility; the others stepped."""
    core = _core("linear", 4)
    before = core.observe64().copy()
    k0 = core.k.copy()
    active = np.array([True, False, True, False])
    out = core.step(np.array([0.3, 0.9, -0.2, 2.0]), active=active)
    after = core.observe64()
    np.testing.assert_array_equal(after[~active], before[~active])
    np.testing.assert_array_equal(core.k, k0 + active)
    for key in ("utility", "tracking_cost", "input_cost", "degradation_cost", "delta_d", "reward"):
        np.testing.assert_array_equal(out[key][~active], 0.0)
    _close(after[active, :6], [REFERENCES["linear"].step(before[i, :6], u) for i, u in ((0, 15.0), (2, -10.0))])


def test_terminations_and_their_reasons():
    """Winding failure, envelope and a non-finite state (a NaN action), as the single env reports
    them; no reason array when nothing terminated, even with states beyond the smallest bound."""
    kw = {"episode_steps": 50, "failure_temperature": 0.3}
    cfg = make_config(**kw)
    env_box = cfg.envelope
    edge = {"x0": [0, 0, 0, 0.99 * env_box[3], 0.99 * env_box[4]]}  # θ_l at the edge, moving out
    options = [None, edge, None, None]
    core = BatchedEMA(cfg, 4)
    envs = [gym.make(ENV_ID, **kw) for _ in range(4)]
    for i in range(4):
        core.seed(i, i)
        core.reset_env(i, options[i])
        envs[i].reset(seed=i, options=options[i])
    # row 0 heats up (full input); row 3 moves without heating much: its θ passes 0.3 rad first
    a = np.array([1.0, 0.0, np.nan, 0.05])
    out = core.step(a)
    want = ["", "envelope", "non_finite_state", ""]
    np.testing.assert_array_equal(out["terminated"], [w != "" for w in want])
    assert out["termination_reason"].tolist() == want
    info = envs[1].step(np.zeros(1, dtype=np.float32))[4]
    assert info["termination_reason"] == "envelope"
    assert np.isnan(core.z[2]).all()
    np.testing.assert_array_equal(core.done, out["terminated"])
    active = ~core.done
    reasons = {}
    beyond_smallest_bound = False
    for _ in range(40):
        out = core.step(a, active=active)
        if out["termination_reason"] is None:
            assert not out["terminated"].any()
            beyond_smallest_bound |= bool(np.abs(core.z[active][:, :5]).max() > 0.3)
        else:
            for i in np.flatnonzero(out["terminated"]):
                reasons[int(i)] = out["termination_reason"][i]
        active &= ~out["terminated"]
    assert reasons == {0: "winding_failure"}
    assert beyond_smallest_bound  # (the smallest bound is d's 0.3 K: θ went beyond 0.3 rad meanwhile)
    single = envs[0]
    for _ in range(41):
        _, _, terminated, _, info = single.step(np.ones(1, dtype=np.float32))
        if terminated:
            break
    assert info["termination_reason"] == "winding_failure"


@pytest.mark.parametrize("thermal", ["linear", "abs"])
@pytest.mark.parametrize("terminal", [False, True])
def test_vector_env_equals_single_envs(thermal, terminal):
    """The native vector env (compiled step) against single envs of the same seeds, info by info
    (1e-12), through winding failures and truncations."""
    kw = {"thermal_model": thermal, "terminal_cost": terminal, "episode_steps": 40, "failure_temperature": 0.3,
          "observation_dtype": np.float64, "preview_steps": 1}
    n = 3
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    singles = [gym.make(ENV_ID, **kw) for _ in range(n)]
    vobs, _ = venv.reset(seed=11)
    for i, env in enumerate(singles):
        obs, _ = env.reset(seed=11 + i)
        np.testing.assert_array_equal(vobs[i], obs)
    alive = np.ones(n, bool)
    ended = {"terminated": 0, "truncated": 0, "terminal_cost": 0}
    rng = np.random.default_rng(0)
    for _ in range(40):
        acts = np.array([1.0, 0.02, -0.02]) + np.array([0.2, 0.01, 0.01]) * rng.uniform(-1, 1, n)
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(acts[:, None].astype(np.float32))
        for i in np.flatnonzero(alive):
            obs, rew, term, trunc, info = singles[i].step(np.array([acts[i]], dtype=np.float32))
            _close(vobs[i], obs)
            _close(vrew[i], rew)
            assert (vterm[i], vtrunc[i]) == (term, trunc)
            for key in ("state", "utility", "tracking_cost", "input_cost", "degradation_cost", "u"):
                _close(vinfo[key][i], info[key])
            _close(vinfo["delta_d"][i], info["delta_d"], rtol=1e-10)
            if "termination_reason" in info:
                assert vinfo["_termination_reason"][i]
                assert vinfo["termination_reason"][i] == info["termination_reason"]
            else:
                assert not vinfo.get("_termination_reason", np.zeros(n, bool))[i]
            if "terminal_cost" in info:
                _close(vinfo["terminal_cost"][i], info["terminal_cost"])
                ended["terminal_cost"] += 1
            ended["terminated"] += term
            ended["truncated"] += trunc and not term
            alive[i] = not (term or trunc)
        if not alive.any():
            break
    assert ended["terminated"] >= 1  # row 0 fails
    assert ended["truncated"] >= 1
    assert ended["terminal_cost"] == (ended["truncated"] if terminal else 0)


def test_vector_env_elapsed_steps_and_policy_counter():
    """elapsed_steps: each sub-environment's step in its episode (0 after an autoreset), as the
    single envs count them; LQTPolicy's step counter reads it."""
    kw = {"episode_steps": 5}
    venv = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", **kw)
    singles = [gym.make(ENV_ID, **kw) for _ in range(3)]
    venv.reset(seed=0)
    for i, env in enumerate(singles):
        env.reset(seed=i)
    counter = step_counter(venv)
    seen = []
    for _ in range(8):
        steps = venv.unwrapped.elapsed_steps
        assert steps.dtype == np.int64 and steps.shape == (3,)
        want = [env.unwrapped.elapsed_steps for env in singles]
        np.testing.assert_array_equal(steps, want)
        np.testing.assert_array_equal(counter(), want)
        seen.append(steps.copy())
        venv.step(np.zeros((3, 1), dtype=np.float32))
        for env in singles:
            if env.unwrapped.elapsed_steps == 5:
                env.reset()
            else:
                env.step(np.zeros(1, dtype=np.float32))
    assert [s[0] for s in seen] == [0, 1, 2, 3, 4, 5, 0, 1]  # the next-step autoreset shows 5, then 0
    steps = venv.unwrapped.elapsed_steps
    steps[:] = 99  # a copy
    assert venv.unwrapped.elapsed_steps.max() < 99


def _episode_by_policy(kw, seed):
    env = gym.make(ENV_ID, **kw)
    policy = LQTPolicy(env, method="exact")
    obs, _ = env.reset(seed=seed)
    J, Z, U = 0.0, [env.unwrapped.state], []
    done = False
    while not done:
        action, _ = policy.predict(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        J -= reward
        Z.append(info["state"])
        U.append(info["u"])
        done = terminated or truncated
    return J, np.array(Z), np.array(U), policy


@pytest.mark.parametrize("thermal", ["linear", "abs"])
def test_run_affine_equals_the_env_stepped_by_the_exact_lqt(thermal):
    """run_affine with the exact LQT's FeedbackLaw: the J, states and inputs of gym.make(...)
    stepped by LQTPolicy(env, method="exact").predict over a full episode (J to 1e-10)."""
    kw = {"thermal_model": thermal, "terminal_cost": True, "episode_steps": 2000, "observation_dtype": np.float64}
    J, Z, U, policy = _episode_by_policy(kw, seed=5)
    core = _started(make_config(**kw), 1, first_seed=5)
    law = policy.law([core.reference(0)[: core.N + 1]])
    res = run_affine(core, law.K, law.f, law.Kw, action_dtype=np.float32)  # predict returns float32
    assert res.steps.tolist() == [2000] and res.reason.tolist() == [""]
    assert abs(res.J[0] - J) <= 1e-10 * abs(J)
    _close(res.Z[:, 0], Z, rtol=1e-9)
    _close(res.U[:, 0], U, rtol=1e-9)
    assert res.terminal_tracking[0] > 0.0  # the terminal cost is in J
    assert core.done[0] and core.k[0] == 2000
    _close(core.z[0], Z[-1], rtol=1e-9)


def _law_rows(core, policy, causal):
    """The exact LQT on rows 0-1 (time-varying K), the causal LQT's constant gains on rows 2-3."""
    N = core.N
    exact = policy.law([core.reference(i)[: N + 1] for i in range(2)])
    Kz, Kw = causal.causal_gains
    K = np.concatenate([exact.K, np.broadcast_to(Kz[0], (1, N, 6))])  # gain rows 0, 1, 2
    f = np.concatenate([exact.f, np.zeros((2, N))])
    W = np.zeros((3, Kw.shape[1]))
    W[2] = Kw[0]
    return K, f, W, np.array([0, 1, 2, 2])


def test_run_affine_equals_stepping_the_batched_env():
    """Four rows, two laws (time-varying gains, and constant gains with a preview shared by two
    rows through gain_rows), one row driven to a winding failure: run_affine against
    BatchedEMA.step one sample at a time with FeedbackLaw.control, row by row."""
    cfg = make_config(episode_steps=300, preview_steps=3, failure_temperature=0.3, terminal_cost=True)
    policy = LQTPolicy(cfg, method="exact")
    causal = LQTPolicy(cfg, method="causal")

    core = _started(cfg, 4, first_seed=30)
    K, f, W, g = _law_rows(core, policy, causal)
    f[1] += 40.0  # row 1 pushed: its winding fails
    a_by_row = []
    ref = _started(cfg, 4, first_seed=30)
    alive = np.ones(4, bool)
    J = np.zeros(4)
    steps = np.zeros(4, int)
    reasons = [""] * 4
    for k in range(cfg.episode_steps):
        obs = ref.observe64()
        u = f[np.arange(4), k] - np.einsum("ij,ij->i", K[g, k], obs[:, :6]) - np.einsum("ij,ij->i", W[g], obs[:, 6:10])
        a = np.where(alive, u / cfg.action_limit, 0.0)
        a_by_row.append(a)
        out = ref.step(a, active=alive.copy())
        J += out["utility"] + (0.0 if out["terminal_cost"] is None else out["terminal_cost"])
        steps += alive
        for i in np.flatnonzero(out["terminated"]):
            reasons[i] = out["termination_reason"][i]
        alive &= ~(out["terminated"] | out["truncated"])
    res = run_affine(core, K, f, W, gain_rows=g)
    assert reasons[1] == "winding_failure" and res.reason.tolist() == reasons
    np.testing.assert_array_equal(res.steps, steps)
    assert steps[1] < 300 and steps[0] == 300
    np.testing.assert_allclose(res.J, J, rtol=1e-10)
    _close(core.z, ref.z, rtol=1e-10)
    np.testing.assert_array_equal(core.k, ref.k)
    assert core.done.all()
    np.testing.assert_array_equal(res.U[steps[1]:, 1], 0.0)  # nothing after the end
    _close(res.Z[-1], ref.z, rtol=1e-10)


def test_run_affine_rows_subset_leaves_the_others():
    """rows=[2, 0]: those rows run (in that order), rows 1 and 3 are untouched."""
    cfg = make_config(episode_steps=50)
    core = _started(cfg, 4)
    before = core.observe64().copy()
    policy = LQTPolicy(cfg, method="exact")
    law = policy.law([core.reference(i)[:51] for i in (2, 0)])
    res = run_affine(core, law.K, law.f, law.Kw, rows=[2, 0])
    np.testing.assert_array_equal(core.observe64()[[1, 3]], before[[1, 3]])
    np.testing.assert_array_equal(core.k, [50, 0, 50, 0])
    alone = _started(cfg, 1, first_seed=2)
    one = run_affine(alone, law.K[:1], law.f[:1], law.Kw[:1])
    np.testing.assert_array_equal(res.Z[:, 0], one.Z[:, 0])  # (the same samples, to the bit)
    for key in ("U", "tracking", "input", "degradation", "delta_d"):
        np.testing.assert_array_equal(getattr(res, key)[:, 0], getattr(one, key)[:, 0])


def test_run_affine_refuses_bad_input():
    core = _started(make_config(episode_steps=10), 2)
    K, f = np.zeros((2, 10, 6)), np.zeros((2, 10))
    cases = [
        ({"K": np.zeros((2, 10, 5))}, "K must have shape (G, NK, 6)"),
        ({"f": np.zeros((3, 10))}, "f must have shape (2, Nf)"),
        ({"f": np.zeros((2, 4))}, "f covers 4 steps"),
        ({"Kw": np.zeros((2, 2))}, "Kw must have shape (2, W) with W <= preview_steps + 1 = 1"),
        ({"gain_rows": [0, 2]}, "gain_rows must be (2,) indices in [0, 2)"),
        ({"rows": [0, 0]}, "rows must be distinct indices"),
        ({"action_dtype": np.float16}, "action_dtype must be float32 or float64"),
    ]
    for change, message in cases:
        args = {"K": K, "f": f, **change}
        with pytest.raises(ValueError, match=re.escape(message)):
            run_affine(core, args.pop("K"), args.pop("f"), **args)
    run_affine(core, K, f)
    with pytest.raises(ValueError, match="no running episode"):
        run_affine(core, K, f)
    out = _started(make_config(episode_steps=10, observation="output"), 1)
    with pytest.raises(ValueError, match="observation='output'"):
        run_affine(out, K[:1], f[:1])

