"""ARS whose candidates of an iteration run side by side, as the rows of one vectorised env.

sb3-contrib's :class:`~sb3_contrib.ARS` evaluates the ``2 · n_delta`` perturbed policies of an
iteration one after the other on a single env (``evaluate_policy`` per candidate), at about a
thousand steps per second here: the policy's forward pass, ``VecNormalize`` and ``VecMonitor``
cost more than the simulator. :class:`BatchedARS` gives candidate ``j`` row ``j`` of an
``n_envs = 2 · n_delta`` env (the batched ``EMADegradation-v0``) and computes all candidates'
actions in one call (for ``LinearPolicy`` one ``einsum``, otherwise ``torch.func.vmap`` over the
candidates' parameter vectors), so an
iteration costs one episode of vector steps instead of ``2 · n_delta`` episodes of single steps.

What each candidate sees is what sb3-contrib's loop gives it: ``n_eval_episodes`` consecutive
episodes from one reset, deterministic actions clipped to the action space (or unscaled, with
``squash_output``), the return that ``evaluate_policy`` reports (``VecMonitor``'s raw episode
return when the env is monitored), ``num_timesteps`` counting every candidate's steps. With
``common_episodes`` (:class:`~train.rl.wrappers.CommonEpisodes` in ``shared_rows`` mode) every
row resets to the same seeded episode, so the candidates' returns are those of the sequential
algorithm on the same seeds (``tests/test_baselines.py`` checks this against sb3-contrib's own
loop). With ``n_envs = 1`` (or ``async_eval``) the algorithm is sb3-contrib's, unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import ARS
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import VecMonitor, is_vecenv_wrapped

__all__ = ["BatchedARS"]


class BatchedARS(ARS):
    """:class:`sb3_contrib.ARS` evaluating its ``2 · n_delta`` candidates in parallel rows.

    Same arguments as :class:`sb3_contrib.ARS`. The env must have ``num_envs`` equal to 1
    (sb3-contrib's sequential evaluation) or to ``2 · n_delta`` (one row per candidate).

    Raises:
        ValueError: ``num_envs`` is neither (at the first iteration).
    """

    def evaluate_candidates(self, candidate_weights: th.Tensor, callback: BaseCallback,
                            async_eval: Any) -> th.Tensor:
        """Episodic return of each candidate (``pop_size`` rows of ``candidate_weights``)."""
        n = self.env.num_envs
        if async_eval is not None or n == 1:
            return super().evaluate_candidates(candidate_weights, callback, async_eval)
        if n != self.pop_size:
            raise ValueError(f"n_envs must be 1 (one candidate at a time) or 2 * n_delta = {self.pop_size} "
                             f"(one row per candidate), got {n}")
        self.ep_info_buffer = []
        callback.on_rollout_start()
        returns, lengths = self._run_rows(candidate_weights, callback)
        for j in range(n):
            self._mimic_monitor_wrapper(np.asarray(returns[j]), np.asarray(lengths[j]))
        callback.on_rollout_end()
        total = [sum(r) + self.alive_bonus_offset * sum(ln) for r, ln in zip(returns, lengths)]
        return th.as_tensor(total, dtype=th.float32, device=self.device)

    def _batched_actor(self, candidate_weights: th.Tensor):
        """``obs (pop, obs_dim) -> actions (pop, act_dim)``, row ``j`` by candidate ``j``'s policy."""
        names, shapes, sizes = [], [], []
        for name, p in self.policy.named_parameters():  # the order of ``load_from_vector``
            names.append(name)
            shapes.append(p.shape)
            sizes.append(p.numel())
        chunks = th.split(candidate_weights.to(self.device), sizes, dim=1)
        params = {nm: c.reshape(len(candidate_weights), *sh) for nm, c, sh in zip(names, chunks, shapes)}
        policy = self.policy
        layers = list(policy.action_net)
        if (isinstance(self.action_space, spaces.Box) and len(layers) == 1 and isinstance(layers[0], th.nn.Linear)
                and isinstance(policy.features_extractor, FlattenExtractor)
                and len(self.observation_space.shape) == 1):  # LinearPolicy: W obs (+ b), as one einsum
            W = params["action_net.0.weight"]
            b = params.get("action_net.0.bias")
            return lambda obs: th.einsum("pao,po->pa", W, obs) + (0.0 if b is None else b)

        def one(p: dict[str, th.Tensor], obs: th.Tensor) -> th.Tensor:
            return th.func.functional_call(policy, p, (obs.unsqueeze(0),)).squeeze(0)

        batched = th.func.vmap(one)
        return lambda obs: batched(params, obs)

    def _run_rows(self, candidate_weights: th.Tensor, callback: BaseCallback) -> tuple[list, list]:
        """Every row's ``n_eval_episodes`` episodes; per row the lists of returns and lengths."""
        n = self.env.num_envs
        actor = self._batched_actor(candidate_weights)
        monitored = is_vecenv_wrapped(self.env, VecMonitor)
        box = isinstance(self.action_space, spaces.Box)
        returns: list[list[float]] = [[] for _ in range(n)]
        lengths: list[list[int]] = [[] for _ in range(n)]
        running = np.zeros(n)
        steps = np.zeros(n, dtype=int)
        obs = self.env.reset()
        while True:
            active = np.array([len(r) < self.n_eval_episodes for r in returns])
            if not active.any():
                break
            with th.no_grad():
                actions = actor(th.as_tensor(obs, dtype=th.float32, device=self.device)).cpu().numpy()
            if box:
                actions = (self.policy.unscale_action(actions) if self.policy.squash_output
                           else np.clip(actions, self.action_space.low, self.action_space.high))
            obs, rewards, dones, infos = self.env.step(actions)
            running += rewards
            steps += 1
            self.num_timesteps += int(active.sum())
            callback.on_step()  # as sb3-contrib's loop: once per env step, the return value unused
            for j in np.flatnonzero(dones):
                if active[j]:
                    ep = infos[j].get("episode") if monitored else None
                    returns[j].append(float(ep["r"]) if ep is not None else float(running[j]))
                    lengths[j].append(int(ep["l"]) if ep is not None else int(steps[j]))
                running[j] = 0.0
                steps[j] = 0
        return returns, lengths
