"""``origami-eval DIR [--episodes K] [--mcap FILE] [--plot FILE]``: evaluate a checkpoint.

Runs the deterministic policy on the checkpoint's final design (the environment is
deterministic, so every episode is the same one; ``--episodes`` repeats it and reports the
spread, which must be zero), prints a JSON summary (success, final and minimum distance,
collisions, steps, stiffness), optionally records the episode to MCAP (ROS 2 profile, the same
topics and types the ROS nodes publish) and draws the tip trajectory with the final arm shape,
goal and obstacles in 3-D.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def record_episode_mcap(ep, path, n_modules: int, period_s: float = 0.1) -> None:
    """Write an offline episode to MCAP as /tip_pose, /tendon_command and /collision."""
    from origami_ros.recording import write_offline_episode
    write_offline_episode(ep, path, n_modules=n_modules, period_s=period_s)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='origami-eval', description=__doc__.split('\n')[0])
    ap.add_argument('checkpoint', help='checkpoint directory (policy.zip, vecnormalize.pkl, design.json, ...)')
    ap.add_argument('--episodes', type=int, default=1)
    ap.add_argument('--mcap', default=None, help='record the episode to this MCAP file')
    ap.add_argument('--plot', default=None, help='write a 3-D plot (PNG) of the episode')
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error('--episodes must be >= 1')

    from origami_ros.coopt.checkpoint import load_policy
    from origami_ros.evaluation import plot_episode, run_episode

    try:
        policy = load_policy(args.checkpoint)
    except (FileNotFoundError, ValueError) as e:
        print(f'origami-eval: {e}', file=sys.stderr)
        return 2
    eps = [run_episode(policy) for _ in range(args.episodes)]
    s = eps[0].summary()
    finals = np.array([e.distances[-1] for e in eps])
    s.update({'checkpoint': str(args.checkpoint), 'task': policy.task, 'episodes': args.episodes,
              'success_rate': float(np.mean([e.summary()['success'] for e in eps])),
              'final_distance_spread_mm': float(finals.max() - finals.min())})
    if args.plot:
        plot_episode(eps[0], args.plot, title=f"{policy.task}: final distance {s['final_distance_mm']:.2f} mm")
        s['plot'] = args.plot
    if args.mcap:
        record_episode_mcap(eps[0], args.mcap, policy.n_modules)
        s['mcap'] = args.mcap
    print(json.dumps(s, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
