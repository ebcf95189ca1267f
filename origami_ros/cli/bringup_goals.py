"""``origami-bringup --goals``: the any-goal flow for each goal in turn (:func:`run_goals`).

For each goal a ``/goal_pose`` to the policy node, which plans, releases the tendons, sends the
new stiffness to the scheduler, waits for ``/stiffness_ready`` and drives
(:mod:`origami_ros.nodes.policy_node`); one MCAP per goal, one JSON line per goal and a summary
(:mod:`origami_ros.cli.bringup` says what they hold and the exit statuses).
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.cli import bringup_config as bc
from origami_ros.cli.points import parse_points
from origami_ros.node_support.process import RaiseOnSignal, StartupError
from origami_ros.nodes import NODES, node_class

if TYPE_CHECKING:
    from origami_ros.design.goal_rules import GoalVerdict
    from origami_ros.envs.tasks import TaskSpec
    from origami_ros.nodes.policy_node import PolicyNode

__all__ = ['run_goals', 'parse_goals', 'check_goals', 'ANY_GOAL_TOPICS']

ANY_GOAL_TOPICS = ['goal_pose', 'target_stiffness', 'vsj_heater_setpoints', 'vsj_temperature',
                   'goal_status']


def parse_goals(text: str) -> list:
    """``"x,y,z;x,y,z"`` (mm) -> list of (3,) arrays; ``ValueError`` naming the bad entry."""
    return parse_points(text, '--goals')


def check_goals(goals: Sequence[np.ndarray], spec: TaskSpec) -> tuple[list, str]:
    """The goal rule (``docs/goals.md``) for every goal before anything starts.

    Returns:
        ``(verdicts, error)``: ``error`` names the first goal outside the workspace (the whole
        command is then refused at once, exit status 2, with the closest reachable point known).
    """
    from origami_ros.design.goal_rules import check_run_time_goal  # noqa: PLC0415
    verdicts = [check_run_time_goal(g, spec) for g in goals]
    for i, v in enumerate(verdicts):
        if v.refused:
            return verdicts, f'--goals entry {i + 1}: {v.message}'
    return verdicts, ''


def run_goals(goals: Sequence[np.ndarray], checkpoint: str | None = None, out: str | None = None,
              timeout: float | None = None, emit: Callable[[dict], None] | None = None,
              log: Callable[[str], None] | None = None, namespace: str = '',
              extra: dict | None = None, scene: str | None = None) -> dict:
    """The any-goal flow for each goal in turn (module docstring); returns the summary.

    Args:
        goals: goals (3,) in mm.
        checkpoint: an any-goal checkpoint (default ``checkpoints/<task>/any_goal``, task of
            config/bringup.yaml).
        out: directory of the recordings.
        timeout: seconds per goal.
        emit: ``emit(dict)`` for each goal's result line (default: print JSON).
        log: ``log(text)`` for progress lines (default: stderr).
        namespace: ROS namespace of the nodes.
        extra: more parameter overrides, ``{node: {name: value}}`` (``--arm-config``).
        scene: a scene file (``docs/scenes.md``): the sim node, the planner and the guard use
            its boxes instead of the task's walls (``scene_file`` of ``sim_node`` and
            ``policy_node``; the sim node publishes it on ``/scene``, which is recorded).

    Returns:
        The summary (``goals``, ``feasible``, ``reached``, ``exit_code``, ...).
    """
    log = log or bc.stderr_log
    emit = emit or (lambda d: print(json.dumps(d), flush=True))
    t_start = time.monotonic()
    prep = _prepare(goals, checkpoint, out, extra, scene, log)
    if 'error' in prep:
        return prep
    checkpoint, design, task, verdicts, params = (
        prep['checkpoint'], prep['design'], prep['task'], prep['verdicts'], prep['params'])
    per_goal = float(timeout if timeout is not None else 120.0)
    R = bc.ros()
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    nodes = []
    summary: dict = {'checkpoint': checkpoint, 'task': design['task'], 'goals': len(goals)}
    results: list = []
    with RaiseOnSignal() as intr:
        R.rclpy.init(args=['origami-bringup'], signal_handler_options=R.SignalHandlerOptions.NO)
        try:
            _goal_loop(goals, verdicts, params, ns, nodes, results, per_goal, task, emit, log)
            summary.update(_summary(results, len(goals)))
        except (KeyboardInterrupt, R.ExternalShutdownException):
            intr.quiet()
            summary.update(_summary(results, len(goals)), exit_code=130, error='interrupted',
                           interrupted_at_goal=len(results) + 1)
        except _StartFailed as e:
            summary.update(exit_code=2, error=str(e))
        finally:
            intr.quiet()
            bc.destroy_nodes(nodes, log)
            R.rclpy.try_shutdown()
    summary['wall_s'] = round(time.monotonic() - t_start, 2)
    return summary


def _prepare(goals: Sequence[np.ndarray], checkpoint: str | None, out: str | None,
             extra: dict | None, scene: str | None, log: Callable[[str], None]) -> dict:
    """The checkpoint, its task, the goals' verdicts and the nodes' parameters, or the error."""
    bs = bc.bringup_settings()
    checkpoint, design, error = bc.resolve_checkpoint(
        checkpoint, str(bs.get('task', 'one_obstacle')), 'any_goal')
    if error:
        return {'exit_code': 2, 'error': error}
    if not design.get('any_goal'):
        return {'exit_code': 2, 'error': f'checkpoint {checkpoint} is not an any-goal checkpoint'}
    from origami_ros.envs.tasks import load_task  # noqa: PLC0415 - numba: not for --help
    task = load_task(design['task'], int(design['n_modules']))
    verdicts, why = check_goals(goals, task)
    if why:
        return {'exit_code': 2, 'error': why, 'checkpoint': checkpoint, 'task': design['task']}
    for i, v in enumerate(verdicts):
        if v.message:
            log(f'warning: goal {i + 1}: {v.message}')
    bc.ros()
    out = str(Path(out or bs.get('out', 'out/bringup')).expanduser().resolve())
    # no start-up target: the joints are heated once, to each goal's planned stiffness (the
    # checkpoint's fixed design would be heated first and then left at once)
    params = bc.run_parameters(design, checkpoint, heat_design=False)
    if scene:
        from origami_ros.envs.scene import SceneError, load_scene  # noqa: PLC0415 - lazy
        try:
            load_scene(scene)
        except SceneError as e:
            return {'exit_code': 2, 'error': str(e)}
        scene = str(Path(scene).expanduser().resolve())
        params['sim_node']['scene_file'] = scene
        params['policy_node']['scene_file'] = scene
    topics = bc.configured_recorder_topics(params)
    params['episode_recorder'].update(output_dir=out, auto_start=False, file_prefix='goal',
                                      topics=topics + [t for t in ANY_GOAL_TOPICS
                                                       if t not in topics])
    why = bc.finish_parameters(params, extra, float(task.action_max_mm))
    if why:
        return {'exit_code': 2, 'error': why}
    return {'checkpoint': checkpoint, 'design': design, 'task': task, 'verdicts': verdicts,
            'params': params}


class _StartFailed(RuntimeError):
    pass


def _summary(results: list, n_goals: int) -> dict:
    feas = [r for r in results if r['feasible']]
    reached = [r for r in feas if r['success']]
    timeouts = [r for r in results if 'error' in r]
    # as origami-reach: 0 only when every goal was reached (a goal no design reaches counts
    # as not reached, exit 1)
    return {'feasible': len(feas), 'reached': len(reached), 'timeouts': len(timeouts),
            'done': len(results),
            'exit_code': 0 if len(reached) == n_goals == len(results) else 1}


def _goal_loop(goals: Sequence[np.ndarray], verdicts: Sequence[GoalVerdict], params: dict,
               ns: str, nodes: list, results: list, per_goal: float, task: TaskSpec,
               emit: Callable[[dict], None], log: Callable[[str], None]) -> None:
    R = bc.ros()
    try:
        for name in NODES:
            nodes.append(node_class(name)(namespace=ns or None,
                                          parameter_overrides=R.param_overrides(params[name])))
    except StartupError as e:
        raise _StartFailed(str(e)) from None
    by = dict(zip(NODES, nodes))
    rec, pol = by['episode_recorder'], by['policy_node']
    client = R.rclpy.create_node('bringup_goals', namespace=ns or None)
    nodes.append(client)
    pub_goal = client.create_publisher(R.PoseStamped, 'goal_pose', 10)
    statuses: list = []            # (monotonic receive time, status)
    client.create_subscription(R.String, 'goal_status',
                               lambda m: statuses.append((time.monotonic(), json.loads(m.data))),
                               R.QOS_STATUS)
    ex = R.SingleThreadedExecutor()
    for nd in nodes:
        ex.add_node(nd)
    spin = partial(bc.spin_until, ex)

    spin(lambda: pub_goal.get_subscription_count() > 0, time.monotonic() + 10.0)
    for i, (g, verdict) in enumerate(zip(goals, verdicts)):
        gid = i + 1
        t_goal = time.monotonic()
        path = rec.start_episode()
        spin(lambda: False, time.monotonic() + 0.3)   # recorder subscriptions settle
        msg = R.PoseStamped()
        msg.header.frame_id = str(params['policy_node'].get('frame_id', 'base_link'))
        msg.header.stamp = client.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) * 1e-3
                                                                         for v in g)
        msg.pose.orientation.w = 1.0
        log(f'goal {gid}: {np.round(g, 2).tolist()} mm')
        pub_goal.publish(msg)

        def mine(gid: int = gid) -> list:
            return [(t, s) for t, s in statuses if s.get('goal_id') == gid]

        def final(gid: int = gid) -> dict | None:
            return next((s for _, s in mine(gid) if s.get('status') in ('done', 'refused')),
                        None)
        ok = spin(lambda: final() is not None, time.monotonic() + per_goal)
        st = final() or {}
        if st.get('status') == 'done':       # the recorder stops stop_delay after done
            spin(lambda: rec.writer is None, time.monotonic() + 5.0)
        rec.stop_episode(f'goal {gid}')
        res = _goal_result(g, verdict, st, mine(gid), str(path), task, ns, pol)
        if not ok:
            res['error'] = f'timeout after {per_goal:g} s'
        res['wall_s'] = round(time.monotonic() - t_goal, 2)
        results.append(res)
        emit(res)


def _goal_result(g: np.ndarray, verdict: GoalVerdict, st: dict, mine: list, path: str,
                 task: TaskSpec, ns: str, pol: PolicyNode) -> dict:
    """One goal's JSON line: the fields of the single-episode line (module docstring)."""
    at = {}
    for t, s in mine:
        at.setdefault(s.get('status'), t)
    done = st.get('status') == 'done'

    def span(a: str, b: str) -> float | None:
        return round(at[b] - at[a], 2) if a in at and b in at else None
    res = {'goal_mm': np.round(g, 4).tolist(), **verdict.fields(), 'feasible': done,
           'steps': int(st.get('steps', 0) or 0),
           'done_reason': st.get('reason') or ('refused' if st.get('status') == 'refused'
                                               else None),
           'plan_s': st.get('plan_s'), 'heating_s': span('heating', 'driving'),
           'episode_s': span('driving', 'done'),
           'stiffness': st.get('stiffness'), 'final_tip_mm': st.get('final_tip_mm'),
           'final_distance_mm': st.get('final_distance_mm'),
           'collided': bool(st.get('collided', False)),
           'success': bool(st.get('success', False)), 'success_mm': float(task.success_mm),
           'recording': path, 'policy_rate_hz': pol.params.rate_hz}
    if res['plan_s'] is None:
        res['plan_s'] = span('planning', 'releasing' if done else 'refused')
    if st.get('status') == 'refused':
        res['closest_tip_mm'] = st.get('closest_tip_mm')
        res['closest_distance_mm'] = st.get('closest_distance_mm')
    if done and Path(path).is_file():
        info = bc.read_episode(path, ns)
        res.update(recorded_tip_poses=info.get('tip_count'),
                   recorded_commands=info.get('command_count'))
    return res
