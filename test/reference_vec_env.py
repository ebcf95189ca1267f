"""The VecEnv's step as it was before its info dicts were built batch-wise (issue 25).

Kept as the reference the current step is checked against (``test_arm_kernels``,
``test_warm_batch``): one info dict per arm built row by row, the reset arms' observations from a
whole-batch ``observation()``.
"""
from __future__ import annotations

import numpy as np

from origami_ros.envs.vec_env import OrigamiReachVecEnv


class OldStepVecEnv(OrigamiReachVecEnv):
    """The VecEnv with its step before the batched info building."""

    def step_wait(self):
        r, term, trunc, info = self.core.step(self._actions)
        self._collided |= info['collision']
        self._ep_ret += r
        self._ep_len += 1
        done = term | trunc
        obs = self.core.observation()
        infos = []
        for i in range(self.num_envs):
            d = {'tip_position': info['tip_position'][i], 'distance': float(info['distance'][i]),
                 'collision': bool(info['collision'][i]), 'converged': bool(info['converged'][i]),
                 'success': bool(info['success'][i]) and not self._collided[i],
                 'stiffness': self.core.stiffness[i].copy()}
            if done[i]:
                d['terminal_observation'] = obs[i].copy()
                d['TimeLimit.truncated'] = bool(trunc[i])
                d['episode'] = {'r': float(self._ep_ret[i]), 'l': int(self._ep_len[i])}
            infos.append(d)
        idx = np.where(done)[0]
        if len(idx):
            self.core.reset(idx)
            self._collided[idx] = False
            self._ep_ret[idx] = 0.0
            self._ep_len[idx] = 0
            obs[idx] = self.core.observation()[idx]
        return obs, r.astype(np.float32), done, infos
