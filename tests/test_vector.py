"""The native vector env and the SB3 adapter reproduce the single env, sub-env i <-> seed s + i."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from ema_env.sb3 import EMADegradationSB3VecEnv

ENV_ID = "EMADegradation-v0"
N_ENVS = 4
EPISODE = 25
T = 80  # about three episodes per sub-environment
SEED = 40

# Mixed endings: failure_temperature=0.3 K; sub-env 0 is pushed hard (winding failure), sub-env 3 is
# pushed negative (linear model: cools below -0.3 K, envelope), 1 and 2 mostly reach the time limit.
BASE = {
    "episode_steps": EPISODE,
    "failure_temperature": 0.3,
    "preview_steps": 2,
    "terminal_cost": True,
    "observation_dtype": np.float64,
    "reference_kwargs": {"min_dwell": 0.03, "max_dwell": 0.09},
}
CONFIGS = {
    "linear": BASE,
    "abs": {**BASE, "thermal_model": "abs"},
    "regulate": {k: v for k, v in BASE.items() if k != "reference_kwargs"} | {"task": "regulate"},
}


def _actions(n=N_ENVS, steps=T, seed=0):
    rng = np.random.default_rng(seed)
    offset = np.array([1.2, 0.2, 0.0, -1.1, 0.5, -0.3, 0.0, 0.8])[:n]
    noise = np.array([0.6, 0.1, 0.05, 0.6, 0.2, 0.2, 0.2, 0.2])[:n]
    return (offset + noise * rng.uniform(-1.0, 1.0, size=(steps, n))).astype(np.float32)[..., None]


def _close(actual, desired, rtol=1e-12):
    desired = np.asarray(desired, dtype=float)
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=rtol * max(np.abs(desired).max(), 1.0))


def _assert_obs(vec_obs, single_obs):
    """States to rtol 1e-12 (batched matmul vs matvec), references exactly."""
    _close(vec_obs[:6], single_obs[:6])
    np.testing.assert_array_equal(vec_obs[6:], single_obs[6:])


def _singles(kwargs, n, seed):
    envs = [gym.make(ENV_ID, **kwargs) for _ in range(n)]
    obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    return envs, obs


_NONE = np.zeros(16, dtype=bool)  # an absent info mask: no sub-environment has the key


def _check_step_info(vinfo, i, info, single_reward, vreward):
    _close(vinfo["state"][i], info["state"])
    _close(vreward, single_reward)
    assert vinfo["step"][i] == info["step"]
    assert vinfo["reference"][i] == info["reference"]
    assert vinfo["u"][i] == info["u"]
    assert vinfo["action_clipped"][i] == info["action_clipped"]
    _close(vinfo["utility"][i], info["utility"])
    if "termination_reason" in info:
        assert vinfo["_termination_reason"][i]
        assert vinfo["termination_reason"][i] == info["termination_reason"]
    else:
        assert not vinfo.get("_termination_reason", _NONE)[i]
    if "terminal_cost" in info:
        assert vinfo["_terminal_cost"][i]
        _close(vinfo["terminal_cost"][i], info["terminal_cost"])
    else:
        assert not vinfo.get("_terminal_cost", _NONE)[i]


class Coverage:
    def __init__(self):
        self.terminated = self.truncated = self.resets = 0
        self.reasons: set[str] = set()

    def record(self, te, tr, info):
        self.terminated += te
        self.truncated += tr
        if te:
            self.reasons.add(info["termination_reason"])

    def check(self):
        assert self.terminated >= 1 and self.truncated >= 1 and self.resets >= N_ENVS
        assert "winding_failure" in self.reasons


# --------------------------------------------------------------------------- Gymnasium vector env
@pytest.mark.parametrize("config", list(CONFIGS))
def test_vector_next_step_matches_single(config):
    kwargs = CONFIGS[config]
    vec = gym.make_vec(ENV_ID, num_envs=N_ENVS, vectorization_mode="vector_entry_point", **kwargs)
    assert vec.single_observation_space == gym.make(ENV_ID, **kwargs).observation_space
    singles, s_obs = _singles(kwargs, N_ENVS, SEED)
    v_obs, v_info = vec.reset(seed=SEED)
    for i in range(N_ENVS):
        np.testing.assert_array_equal(v_obs[i], s_obs[i])
        np.testing.assert_array_equal(vec.reference_trajectories[i], singles[i].unwrapped.reference_trajectory[:, 0])
    prev_done = np.zeros(N_ENVS, dtype=bool)
    cov = Coverage()
    for a in _actions():
        v_obs, v_rew, v_te, v_tr, v_info = vec.step(a)
        for i, env in enumerate(singles):
            if prev_done[i]:  # NEXT_STEP: this step only resets sub-env i, the action is ignored
                obs, info = env.reset()
                np.testing.assert_array_equal(v_obs[i], obs)
                assert v_rew[i] == 0.0 and not v_te[i] and not v_tr[i]
                np.testing.assert_array_equal(v_info["state"][i], info["state"])
                assert v_info["step"][i] == 0
                np.testing.assert_array_equal(
                    vec.reference_trajectories[i], env.unwrapped.reference_trajectory[:, 0]
                )
                prev_done[i] = False
                cov.resets += 1
                continue
            obs, rew, te, tr, info = env.step(a[i])
            _assert_obs(v_obs[i], obs)
            assert (bool(v_te[i]), bool(v_tr[i])) == (te, tr)
            _check_step_info(v_info, i, info, rew, v_rew[i])
            cov.record(te, tr, info)
            prev_done[i] = te or tr
    cov.check()


@pytest.mark.parametrize("config", ["linear", "abs"])
def test_vector_same_step_matches_single(config):
    kwargs = CONFIGS[config]
    vec = gym.make_vec(
        ENV_ID, num_envs=N_ENVS, vectorization_mode="vector_entry_point", autoreset_mode="same_step", **kwargs
    )
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    singles, s_obs = _singles(kwargs, N_ENVS, SEED)
    v_obs, _ = vec.reset(seed=SEED)
    np.testing.assert_array_equal(v_obs, np.array(s_obs))
    cov = Coverage()
    for a in _actions(seed=1):
        v_obs, v_rew, v_te, v_tr, v_info = vec.step(a)
        for i, env in enumerate(singles):
            obs, rew, te, tr, info = env.step(a[i])
            assert (bool(v_te[i]), bool(v_tr[i])) == (te, tr)
            _check_step_info(v_info, i, info, rew, v_rew[i])
            cov.record(te, tr, info)
            if te or tr:
                assert v_info["_final_obs"][i]
                _assert_obs(v_info["final_obs"][i], obs)
                _close(v_info["final_info"]["state"][i], info["state"])
                obs, _ = env.reset()
                np.testing.assert_array_equal(v_obs[i], obs)  # the new episode, same step
                cov.resets += 1
            else:
                assert "_final_obs" not in v_info or not v_info["_final_obs"][i]
                _assert_obs(v_obs[i], obs)
    cov.check()


def test_vector_disabled_autoreset_with_reset_mask():
    kwargs = {**BASE, "failure_temperature": 100.0}
    n = 3
    vec = gym.make_vec(
        ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode="disabled", **kwargs
    )
    singles, s_obs = _singles(kwargs, n, SEED)
    v_obs, _ = vec.reset(seed=SEED)
    np.testing.assert_array_equal(v_obs, np.array(s_obs))
    actions = _actions(n, 200, seed=2)
    t = 0

    def step_all():
        nonlocal t, v_obs
        v_obs, v_rew, v_te, v_tr, v_info = vec.step(actions[t])
        done = []
        for i, env in enumerate(singles):
            obs, rew, te, tr, info = env.step(actions[t, i])
            _assert_obs(v_obs[i], obs)
            assert (bool(v_te[i]), bool(v_tr[i])) == (te, tr)
            _check_step_info(v_info, i, info, rew, v_rew[i])
            done.append(te or tr)
        t += 1
        return np.array(done)

    for _ in range(7):
        step_all()
    # reset only sub-env 0 in the middle of everyone's episode
    before = v_obs.copy()
    mask = np.array([True, False, False])
    v_obs, v_info = vec.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(v_info["_state"], mask)
    np.testing.assert_array_equal(v_obs[1:], before[1:])  # untouched
    obs0, info0 = singles[0].reset()
    np.testing.assert_array_equal(v_obs[0], obs0)
    np.testing.assert_array_equal(v_info["state"][0], info0["state"])
    # run until sub-envs 1 and 2 hit the time limit (sub-env 0 is 7 steps behind)
    for _ in range(EPISODE - 7):
        done = step_all()
    np.testing.assert_array_equal(done, [False, True, True])
    with pytest.raises(RuntimeError, match="reset_mask"):
        vec.step(actions[t])
    v_obs, _ = vec.reset(options={"reset_mask": done})
    for i in (1, 2):
        np.testing.assert_array_equal(v_obs[i], singles[i].reset()[0])
    for _ in range(7):
        done = step_all()
    np.testing.assert_array_equal(done, [True, False, False])


def test_vector_seed_list_and_reseed():
    kwargs = {"episode_steps": 10, "initial_state": "random"}
    vec = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    v_obs, _ = vec.reset(seed=[5, 17, 2])
    for i, s in enumerate([5, 17, 2]):
        obs, _ = gym.make(ENV_ID, **kwargs).reset(seed=s)
        np.testing.assert_array_equal(v_obs[i], obs)
    assert len({tuple(o) for o in v_obs}) == 3


def test_vector_winding_failure_reported_like_single():
    kwargs = {"failure_temperature": 0.3, "episode_steps": 100}
    single = gym.make(ENV_ID, **kwargs)
    single.reset(seed=0)
    k_fail = 0
    while True:
        _, _, te, tr, info = single.step(np.ones(1, dtype=np.float32))
        if te or tr:
            break
        k_fail += 1
    assert te and info["termination_reason"] == "winding_failure" and k_fail > 3
    actions = np.array([[1.0], [0.0]], dtype=np.float32)

    vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    vec.reset(seed=0)
    for k in range(k_fail + 1):
        _, _, v_te, _, v_info = vec.step(actions)
        if k < k_fail:
            assert not v_te.any()
    np.testing.assert_array_equal(v_te, [True, False])
    assert v_info["termination_reason"][0] == "winding_failure" and v_info["_termination_reason"][0]
    assert not v_info["_termination_reason"][1]
    assert v_info["state"][0][5] > 0.3

    sb3 = EMADegradationSB3VecEnv(n_envs=2, seed=0, **kwargs)
    sb3.reset()
    for k in range(k_fail + 1):
        _, _, dones, infos = sb3.step(actions)
        if k < k_fail:
            assert not dones.any()
    np.testing.assert_array_equal(dones, [True, False])
    assert infos[0]["termination_reason"] == "winding_failure"
    assert infos[0]["TimeLimit.truncated"] is False
    assert infos[0]["terminal_observation"][5] > 0.3
    assert "terminal_observation" not in infos[1]


def test_failure_on_the_last_step_is_a_termination():
    """Failure exactly at the time limit: terminated (and truncated); SB3 must not call it a time-out."""
    kwargs = {"failure_temperature": 0.3, "episode_steps": 100}
    single = gym.make(ENV_ID, **kwargs)
    single.reset(seed=0)
    n_fail = 1
    while not single.step(np.ones(1, dtype=np.float32))[2]:
        n_fail += 1
    kwargs["episode_steps"] = n_fail
    actions = np.ones((2, 1), dtype=np.float32)
    single = gym.make(ENV_ID, **kwargs)
    single.reset(seed=0)
    vec = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    vec.reset(seed=0)
    sb3 = EMADegradationSB3VecEnv(n_envs=2, seed=0, **kwargs)
    sb3.reset()
    for _ in range(n_fail):
        _, _, te, tr, info = single.step(actions[0])
        _, _, v_te, v_tr, _ = vec.step(actions)
        _, _, dones, infos = sb3.step(actions)
    assert te and tr and info["termination_reason"] == "winding_failure"
    assert v_te[0] and v_tr[0]
    assert dones[0] and infos[0]["TimeLimit.truncated"] is False
    assert infos[0]["termination_reason"] == "winding_failure"


# --------------------------------------------------------------------------- SB3 adapter
@pytest.mark.parametrize("config", ["linear", "abs"])
def test_sb3_adapter_matches_single(config):
    kwargs = CONFIGS[config]
    venv = EMADegradationSB3VecEnv(n_envs=N_ENVS, seed=SEED, **kwargs)
    singles, s_obs = _singles(kwargs, N_ENVS, SEED)
    v_obs = venv.reset()
    np.testing.assert_array_equal(v_obs, np.array(s_obs))
    cov = Coverage()
    for a in _actions(seed=3):
        v_obs, v_rew, v_dones, v_infos = venv.step(a)
        assert v_rew.dtype == np.float64
        for i, env in enumerate(singles):
            obs, rew, te, tr, info = env.step(a[i])
            _close(v_rew[i], rew)
            assert bool(v_dones[i]) == (te or tr)
            assert v_infos[i]["TimeLimit.truncated"] == (tr and not te)
            assert v_infos[i]["u"] == info["u"]
            assert v_infos[i]["action_clipped"] == info["action_clipped"]
            _close(v_infos[i]["utility"], info["utility"])
            cov.record(te, tr, info)
            if te or tr:
                _assert_obs(v_infos[i]["terminal_observation"], obs)
                if te:
                    assert v_infos[i]["termination_reason"] == info["termination_reason"]
                else:
                    _close(v_infos[i]["terminal_cost"], info["terminal_cost"])
                obs, _ = env.reset()
                np.testing.assert_array_equal(v_obs[i], obs)  # same-step autoreset
                cov.resets += 1
            else:
                assert "terminal_observation" not in v_infos[i]
                _assert_obs(v_obs[i], obs)
            ref = venv.get_attr("reference_trajectory", i)[0]
            np.testing.assert_array_equal(ref, env.unwrapped.reference_trajectory)
            assert venv.get_attr("elapsed_steps", i)[0] == env.unwrapped.elapsed_steps
    cov.check()


def test_sb3_adapter_float32_observations():
    venv = EMADegradationSB3VecEnv(n_envs=2, seed=0, episode_steps=5)
    obs = venv.reset()
    assert obs.dtype == np.float32 and obs.shape == (2, 7)
    assert venv.observation_space == gym.make(ENV_ID).observation_space
    obs, _, _, _ = venv.step(np.zeros((2, 1), dtype=np.float32))
    for i, state in enumerate(venv.get_attr("state")):
        np.testing.assert_array_equal(obs[i, :6], state.astype(np.float32))


def test_sb3_reset_without_seed_continues_generators():
    kwargs = {"episode_steps": 5, "initial_state": "random"}
    venv = EMADegradationSB3VecEnv(n_envs=2, seed=3, **kwargs)
    first = venv.reset()
    second = venv.reset()
    singles, s_obs = _singles(kwargs, 2, 3)
    np.testing.assert_array_equal(first, np.array(s_obs))
    np.testing.assert_array_equal(second, np.array([env.reset()[0] for env in singles]))
    assert not np.array_equal(first, second)
    venv.seed(3)
    np.testing.assert_array_equal(venv.reset(), first)


def test_sb3_seed_rows_gives_each_row_its_seed():
    """``seed_rows([s, s, t])``: rows 0 and 1 start the episode of gymnasium's ``reset(seed=s)``,
    row 2 that of ``t``; bad seeds are refused, naming the argument."""
    kwargs = {"episode_steps": 5, "initial_state": "random"}
    venv = EMADegradationSB3VecEnv(n_envs=3, seed=0, **kwargs)
    venv.seed_rows([11, 11, 12])
    obs = venv.reset()
    for row, seed in zip(obs, (11, 11, 12)):
        np.testing.assert_array_equal(row, gym.make(ENV_ID, **kwargs).reset(seed=seed)[0])
    with pytest.raises(ValueError, match="seeds must hold num_envs = 3"):
        venv.seed_rows([1, 2])
    with pytest.raises(ValueError, match=r"seeds\[1\] must be an integer >= 0"):
        venv.seed_rows([1, -2, 3])


def test_sb3_ppo_smoke_and_evaluate_policy():
    import stable_baselines3
    from stable_baselines3.common.evaluation import evaluate_policy

    venv = EMADegradationSB3VecEnv(n_envs=4, seed=0, episode_steps=50)
    model = stable_baselines3.PPO("MlpPolicy", venv, n_steps=32, batch_size=64, seed=0, device="cpu")
    model.learn(128)
    assert model.num_timesteps >= 128

    eval_env = EMADegradationSB3VecEnv(n_envs=2, seed=100, episode_steps=50)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Monitor.*")
        returns, lengths = evaluate_policy(
            model, eval_env, n_eval_episodes=2, deterministic=True, return_episode_rewards=True
        )
    assert lengths == [50, 50]
    # the same policy run by hand on single envs seeded 100 + i
    expected = []
    for i in range(2):
        env = gym.make(ENV_ID, episode_steps=50)
        obs, _ = env.reset(seed=100 + i)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, te, tr, _ = env.step(action)
            total += reward
            done = te or tr
        expected.append(total)
    np.testing.assert_allclose(sorted(returns), sorted(expected), rtol=1e-5)


def test_sb3_adapter_elapsed_steps_counts_each_row_like_the_single_env():
    """``make_sb3_vec_env(...).elapsed_steps`` after steps and an auto-reset, against single envs
    stepped with the same actions (their own ``elapsed_steps``)."""
    import gymnasium as gym

    from ema_env.sb3 import make_sb3_vec_env

    kw = {"episode_steps": 30, "failure_temperature": 0.3}  # row 0 (full input) fails first: the counts part
    venv = make_sb3_vec_env(n_envs=2, seed=3, **kw)
    venv.reset()
    singles = [gym.make("EMADegradation-v0", **kw).unwrapped for _ in range(2)]
    for i, e in enumerate(singles):
        e.reset(seed=3 + i)
    actions = np.array([[1.0], [0.0]], dtype=np.float32)
    differed = False
    for k in range(40):
        venv.step(actions)
        for e, a in zip(singles, actions):
            _, _, term, trunc, _ = e.step(a)
            if term or trunc:
                e.reset()
        np.testing.assert_array_equal(venv.elapsed_steps, [e.elapsed_steps for e in singles], err_msg=f"step {k}")
        differed |= bool(venv.elapsed_steps[0] != venv.elapsed_steps[1])
    assert differed
