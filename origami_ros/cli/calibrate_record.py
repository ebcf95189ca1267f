"""``origami-calibrate record``: an excitation plan through the ROS graph, into one MCAP file.

``sim_node`` runs the arm file (its physics and its sensors), ``episode_recorder`` records its
topics plus ``calibration_step`` and ``diagnostics`` (when something publishes it), and a small
runner node publishes what the plan says: ``vsj_heater_setpoints`` (re-sent every second, as a
heater controller would), ``tendon_command`` (m) and ``calibration_step``
(std_msgs/Int32MultiArray ``[episode, step, heldout, open]``, opening and closing each
measurement window). The nodes run in one process on one executor, like ``origami-bringup``.

``time_scale`` k > 1 (simulation only): the simulated arm's ``tau`` is divided by k (its arm
file is copied to ``sim_arm.yaml`` with that change) and so is every heating wait; the commands'
dwells are unchanged. ``recording.yaml`` says so, and the fit multiplies the recorded times by k,
so the fitted ``tau`` is the arm's (an exact change of time variable for a first-order lag).
"""
from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import yaml

from origami_ros.calibration.arm_file import ArmFile
from origami_ros.calibration.plan import Plan

MM = 1e-3
EXTRA_TOPICS = ['calibration_step', 'diagnostics']
EXTRA_TYPES = ['calibration_step=std_msgs/msg/Int32MultiArray']


def record_plan(plan: Plan, arm: ArmFile, out: str | Path, time_scale: float = 1.0,
                timeout: float = 3600.0, namespace: str = '', seed: int = 0, rate_hz: float = 20.0,
                log=None) -> dict:
    """Run ``plan`` on the simulated ``arm`` and record it (module docstring).

    Returns:
        ``{'exit_code', 'recording', 'files', 'windows', 'wall_s', ...}`` (0: recorded).
    """
    import rclpy  # noqa: PLC0415
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415
    from std_msgs.msg import Float64MultiArray, Int32MultiArray  # noqa: PLC0415
    from std_srvs.srv import Trigger  # noqa: PLC0415

    from origami_ros.cli.bringup import node_parameters  # noqa: PLC0415
    from origami_ros.model.warmup import warm  # noqa: PLC0415
    from origami_ros.nodes import node_class  # noqa: PLC0415
    from origami_ros.nodes.common import QOS_DEFAULT, StartupError, param_overrides  # noqa: PLC0415

    log = log or (lambda s: print(f'[calibrate] {s}', file=sys.stderr, flush=True))
    if not time_scale >= 1.0:
        return {'exit_code': 2, 'error': f'--time-scale must be >= 1, got {time_scale}'}
    out = Path(out).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    plan.save(out / 'plan.yaml')
    th = arm.thermal_params()
    sim_arm = arm if time_scale == 1.0 else replace(
        arm, thermal={**dict(arm.thermal), 'tau': th.tau / time_scale})
    sim_arm.save(out / 'sim_arm.yaml')
    n = arm.n_modules
    params = node_parameters(overrides=False)
    params['sim_node'].update(n_modules=n, arm_config=str(out / 'sim_arm.yaml'),
                              noise_seed=int(seed), task='', marker_rate_hz=0.0,
                              rate_hz=float(rate_hz))
    rec_p = params['episode_recorder']
    topics = list(rec_p.get('topics') or []) or None
    if topics is None:
        from origami_ros.node_support.parameter_schema import load_schema  # noqa: PLC0415
        topics = list(load_schema('episode_recorder').defs['topics'].default)
    rec_p.update(output_dir=str(out), auto_start=True, n_modules=n, task='', scene=False,
                 file_prefix='calibration', episode_done_topic='',
                 topics=topics + [t for t in EXTRA_TOPICS if t not in topics],
                 topic_types=EXTRA_TYPES)
    warm(n, log=log)
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    rclpy.init(args=['origami-calibrate'], signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    result: dict = {'plan': plan.name, 'arm': arm.name, 'backend': 'sim',
                    'time_scale': time_scale}
    try:
        try:
            sim = node_class('sim_node')(namespace=ns or None,
                                         parameter_overrides=param_overrides(params['sim_node']))
            nodes.append(sim)
            rec = node_class('episode_recorder')(
                namespace=ns or None, parameter_overrides=param_overrides(rec_p))
            nodes.append(rec)
        except StartupError as e:
            result.update(exit_code=2, error=str(e))
            return result
        runner = rclpy.create_node('calibration_runner', namespace=ns or None)
        nodes.append(runner)
        pub_cmd = runner.create_publisher(Float64MultiArray, 'tendon_command', QOS_DEFAULT)
        pub_sp = runner.create_publisher(Float64MultiArray, 'vsj_heater_setpoints', QOS_DEFAULT)
        pub_step = runner.create_publisher(Int32MultiArray, 'calibration_step', QOS_DEFAULT)
        ex = SingleThreadedExecutor()
        for nd in nodes:
            ex.add_node(nd)
        deadline = t_start + timeout
        state = {'sp': [float(th.ambient)] * (3 * n), 'last_sp': -1e9}

        def spin_for(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                if time.monotonic() > deadline:
                    raise TimeoutError
                if time.monotonic() - state['last_sp'] >= 1.0:
                    pub_sp.publish(Float64MultiArray(data=state['sp']))
                    state['last_sp'] = time.monotonic()
                ex.spin_once(timeout_sec=min(0.01, max(end - time.monotonic(), 0.0)))

        def wait_subscribed() -> bool:
            end = time.monotonic() + 30.0
            while time.monotonic() < end:
                if all(p.get_subscription_count() > 0 for p in (pub_cmd, pub_sp, pub_step)) \
                        and sim.pub_tip.get_subscription_count() > 0 \
                        and sim.pub_js.get_subscription_count() > 0 \
                        and sim.pub_temp.get_subscription_count() > 0:
                    return True
                ex.spin_once(timeout_sec=0.05)
            return False

        if not wait_subscribed():
            result.update(exit_code=3, error='the recorder did not subscribe within 30 s')
            return result
        sim._on_reset(Trigger.Request(), Trigger.Response())
        state['last_sp'] = -1e9
        spin_for(0.5)
        windows = 0
        log(f'plan {plan.name}: {len(plan.episodes)} episodes, {plan.n_windows} windows, '
            f'{plan.duration_s / 60:.1f} min of arm time at time scale {time_scale:g}')
        for e, ep in enumerate(plan.episodes):
            state['sp'] = [float(x) for x in ep.setpoints]
            state['last_sp'] = -1e9
            pub_cmd.publish(Float64MultiArray(data=[0.0, 0.0, 0.0]))
            log(f'episode {e + 1}/{len(plan.episodes)} {ep.name}: heating {ep.heat_s:g} s '
                f'(/{time_scale:g}), {len(ep.commands)} commands')
            spin_for(ep.heat_s / time_scale)
            for i, D in enumerate(ep.commands):
                pub_cmd.publish(Float64MultiArray(data=[float(x) * MM for x in D]))
                spin_for(plan.dwell_s - plan.window_s)
                pub_step.publish(Int32MultiArray(data=[e, i, int(ep.heldout), 1]))
                spin_for(plan.window_s)
                pub_step.publish(Int32MultiArray(data=[e, i, int(ep.heldout), 0]))
                windows += 1
        pub_cmd.publish(Float64MultiArray(data=[0.0, 0.0, 0.0]))
        state['sp'] = [float(th.ambient)] * (3 * n)
        state['last_sp'] = -1e9
        spin_for(0.3)
        path = rec.stop_episode('calibration plan done')
        files = [Path(p).name for p in rec.finished] or ([Path(path).name] if path else [])
        info = {'plan': plan.name, 'arm': arm.name, 'backend': 'sim', 'n_modules': n,
                'time_scale': float(time_scale), 'ambient': float(th.ambient),
                'files': files, 'windows': windows,
                'refused_commands': int(getattr(sim, 'refused_commands', 0))}
        (out / 'recording.yaml').write_text(yaml.safe_dump(info, sort_keys=False))
        result.update(exit_code=0 if files else 1, recording=str(out), files=files,
                      windows=windows, refused_commands=info['refused_commands'])
        return result
    except TimeoutError:
        result.update(exit_code=3, error=f'timeout after {timeout:g} s')
        return result
    except KeyboardInterrupt:
        result.update(exit_code=130, error='interrupted')
        return result
    finally:
        result['wall_s'] = round(time.monotonic() - t_start, 2)
        for nd in reversed(nodes):
            try:
                nd.destroy_node()
            except Exception as exc:  # pragma: no cover
                log(f'destroying {nd.get_name()} failed: {exc}')
        rclpy.try_shutdown()
