"""The VecEnv's step as it was before its info dicts were built batch-wise (issue 25).

Kept as the reference the current step is checked against (``test_arm_kernels``,
``test_warm_batch``): one info dict per arm built row by row, the reset arms' observations from a
whole-batch ``observation()``. :func:`assert_same_steps` compares two rollouts' step results.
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


def assert_same_steps(new: list, old: list) -> tuple[int, int]:
    """Assert two rollouts' ``(obs, reward, done, infos)`` records are the same.

    Observations, rewards and tip positions to 1e-12, dones, stiffness and every info key and
    value (with its type) exactly. A record with reward None is a reset's (observations only).

    Returns:
        The number of collision infos and of finished episodes compared.
    """
    assert len(new) == len(old)
    n_coll = n_done = 0
    for (o1, r1, d1, i1), (o0, r0, d0, i0) in zip(new, old):
        np.testing.assert_allclose(o1, o0, rtol=0, atol=1e-12)
        if r1 is None:
            assert r0 is None
            continue
        np.testing.assert_allclose(r1, r0, rtol=0, atol=1e-12)
        assert r1.dtype == r0.dtype
        np.testing.assert_array_equal(d1, d0)
        for a, b in zip(i1, i0, strict=True):
            assert list(a) == list(b)
            for k in ('distance', 'collision', 'success', 'converged', 'TimeLimit.truncated',
                      'episode'):
                assert a.get(k) == b.get(k) and type(a.get(k)) is type(b.get(k))
            np.testing.assert_array_equal(a['stiffness'], b['stiffness'])
            np.testing.assert_allclose(a['tip_position'], b['tip_position'], rtol=0, atol=1e-12)
            if 'terminal_observation' in a:
                np.testing.assert_allclose(a['terminal_observation'], b['terminal_observation'],
                                           rtol=0, atol=1e-12)
            n_coll += a['collision']
            n_done += 'episode' in a
    return n_coll, n_done
