"""colcon build of a copy of the package, and an executable started from the sourced workspace.

The launch file is checked without ``launch`` (not installed here) by running it against stub
``launch`` / ``launch_ros`` modules.

The started executable is ``stiffness_scheduler``, looked up the way ``ros2 run`` does it (through
``AMENT_PREFIX_PATH`` from ``install/setup.bash``), run from a directory outside the source tree
without the repository on ``PYTHONPATH``: it must import the installed copy, find its
configuration under ``install/origami_ros/share`` and publish /stiffness_ready. (sim_node would
first have to JIT-compile the model again for the new install location, ~20 s of CPU.)
"""
import ast
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import pytest
import yaml
from std_msgs.msg import Bool

from origami_ros.nodes import NODES
from origami_ros.nodes.common import QOS_LATCHED

from ros_helpers import REPO, NodeProcess, module_domain_id, ros_env

COLCON = Path(sys.executable).parent / 'colcon'
TOOLS = ('origami-bringup', 'origami-bag-info', 'origami-topic-echo')
LAUNCH = REPO / 'launch' / 'origami_bringup.launch.py'

IGNORE = shutil.ignore_patterns('.git', 'runs', 'out', 'checkpoints', 'build', 'install', 'log',
                                '__pycache__', '.pytest_cache', '*.egg-info', '.venv', 'episodes',
                                '*.nbi', '*.nbc')


def _clean_env(domain_id=None):
    env = ros_env(domain_id)
    env['PYTHONPATH'] = ''            # only what setup.bash puts there
    for k in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'ORIGAMI_ROS_CONFIG_DIR'):
        env.pop(k, None)
    return env


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    if not COLCON.exists():
        pytest.skip('colcon is not installed next to this Python')
    ws = tmp_path_factory.mktemp('ws')
    shutil.copytree(REPO, ws / 'src' / 'origami_ros', ignore=IGNORE)
    r = subprocess.run([str(COLCON), 'build', '--base-paths', str(ws / 'src'),
                        '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install'),
                        '--event-handlers', 'console_direct-'],
                       cwd=str(ws), env=_clean_env(), capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return ws


def test_executables_installed_where_ros2_run_looks(workspace):
    lib = workspace / 'install' / 'origami_ros' / 'lib' / 'origami_ros'
    for exe in NODES + TOOLS:
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe
    share = workspace / 'install' / 'origami_ros' / 'share'
    for f in ('origami_ros/package.xml', 'origami_ros/config/nodes.yaml',
              'origami_ros/config/bringup.yaml', 'origami_ros/config/model.yaml',
              'origami_ros/launch/origami_bringup.launch.py',
              'ament_index/resource_index/packages/origami_ros'):
        assert (share / f).is_file(), f
    assert (workspace / 'install' / 'setup.bash').is_file()


def test_executable_starts_from_sourced_workspace(workspace, test_node, request):
    tn = test_node
    ready = tn.collect(Bool, '/stiffness_ready', qos=QOS_LATCHED)
    run = tmp = workspace / 'elsewhere'
    tmp.mkdir(exist_ok=True)
    script = (
        f'source {workspace}/install/setup.bash && '
        # where the installed package is imported from
        'python3 -c "import origami_ros, origami_ros.locate as p; '
        'print(\'IMPORTED\', origami_ros.__file__); print(\'CONFIG\', p.config_dir())" && '
        # `ros2 run origami_ros stiffness_scheduler`: <prefix>/lib/<pkg>/<exe> on AMENT_PREFIX_PATH
        'for p in ${AMENT_PREFIX_PATH//:/ }; do '
        '  if [ -x "$p/lib/origami_ros/stiffness_scheduler" ]; then '
        '    exec "$p/lib/origami_ros/stiffness_scheduler" --ros-args -p target_stiffness:=[1.0]; '
        '  fi; '
        'done; echo "not found on AMENT_PREFIX_PATH"; exit 3')
    env = _clean_env(module_domain_id(request))
    # the venv's python3 first on PATH, as a sourced ROS install would have its own
    env['PATH'] = f'{Path(sys.executable).parent}{os.pathsep}{env.get("PATH", "")}'
    p = NodeProcess(['bash', '-c', script], env=None, cwd=str(run), name='ws_scheduler')
    p.env = env
    p.start()
    try:
        assert p.wait_for_output('new target stiffness', 30, tn.executor), p.output()
        out = p.output()
        install = str(workspace / 'install' / 'origami_ros')
        imported = [ln for ln in out.splitlines() if ln.startswith('IMPORTED')][0]
        config = [ln for ln in out.splitlines() if ln.startswith('CONFIG')][0]
        assert install in imported and str(REPO) not in imported, imported
        assert install in config, config
        assert tn.spin_until(lambda: ready.last is not None, 15), p.output()
        assert ready.last.data is False                # latched initial value
    finally:
        assert p.stop() == 0, p.output()


# ------------------------------------------------------------------------------------------
# launch file (no `launch` here: run it against stubs)
# ------------------------------------------------------------------------------------------

def _stub_launch_modules():
    class Action:
        def __init__(self, *args, **kw):
            self.args, self.kw = args, kw

    class LaunchConfiguration:
        values = {}

        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    mods = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.ModuleType('launch.actions'),
        'launch.substitutions': types.ModuleType('launch.substitutions'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.ModuleType('launch_ros.actions'),
    }
    mods['launch'].LaunchDescription = type('LaunchDescription', (Action,), {})
    mods['launch.actions'].DeclareLaunchArgument = type('DeclareLaunchArgument', (Action,), {})
    mods['launch.actions'].OpaqueFunction = type('OpaqueFunction', (Action,), {})
    mods['launch.substitutions'].LaunchConfiguration = LaunchConfiguration
    mods['launch_ros.actions'].Node = type('Node', (Action,), {})
    return mods


def _launch_actions(monkeypatch) -> tuple[list, dict]:
    """The launch file's actions and its declared arguments' defaults, run on the stubs."""
    for name, mod in _stub_launch_modules().items():
        monkeypatch.setitem(sys.modules, name, mod)
    ns = {'__file__': str(LAUNCH), '__name__': 'origami_bringup_launch'}
    exec(compile(LAUNCH.read_text(), str(LAUNCH), 'exec'), ns)
    actions = ns['generate_launch_description']().args[0]
    args = {a.args[0]: a.kw.get('default_value') for a in actions
            if type(a).__name__ == 'DeclareLaunchArgument'}
    return actions, args


def test_launch_file_starts_the_four_nodes(monkeypatch, tmp_path):
    src = LAUNCH.read_text()
    tree = ast.parse(src)                                      # syntactically valid
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not any('launch' in ast.unparse(n) for n in top)    # launch imported lazily
    for exe in NODES:
        assert f"'{exe}'" in src
    actions, args = _launch_actions(monkeypatch)
    assert set(args) == {'checkpoint', 'params_file', 'output_dir', 'demo', 'namespace',
                         'backend', 'servo_port', 'heater_port', 'arm_config'}
    assert args['backend'] == 'sim'
    assert args['params_file'].endswith(os.path.join('config', 'nodes.yaml'))
    opaque = [a for a in actions if type(a).__name__ == 'OpaqueFunction'][0]
    ck = tmp_path / 'ck'
    ck.mkdir()
    (ck / 'design.json').write_text('{"task": "two_obstacles", "n_modules": 5}')
    ctx = {'checkpoint': str(ck), 'params_file': args['params_file'], 'output_dir': 'eps',
           'demo': 'true', 'namespace': ''}
    nodes = opaque.kw['function'](ctx)
    by = {n.kw['executable']: n.kw for n in nodes}
    assert set(by) == set(NODES)
    assert all(kw['package'] == 'origami_ros' for kw in by.values())
    assert all(kw['parameters'][0] == args['params_file'] for kw in by.values())
    assert by['sim_node']['parameters'][1]['task'] == 'two_obstacles'
    assert by['sim_node']['parameters'][1]['tau'] == 0.1           # demo override
    assert by['stiffness_scheduler']['parameters'][1]['design_file'] == str(ck)
    assert by['policy_node']['parameters'][1]['checkpoint'] == str(ck)
    assert by['episode_recorder']['parameters'][1]['output_dir'] == 'eps'


def test_launch_file_refuses_a_sim_guard_below_the_policy_step(monkeypatch, tmp_path):
    """A parameter file whose sim_node max_command_step is below the policy's step: refused.

    ``ros2 launch`` prints the RuntimeError's message and exits 1, so the arm never refuses the
    policy's legitimate steps (which would stall the episode).
    """
    actions, args = _launch_actions(monkeypatch)
    opaque = [a for a in actions if type(a).__name__ == 'OpaqueFunction'][0]
    cfg = yaml.safe_load(Path(args['params_file']).read_text())
    cfg['/**/sim_node']['ros__parameters']['max_command_step'] = 0.004
    bad = tmp_path / 'nodes.yaml'
    bad.write_text(yaml.safe_dump(cfg))
    with pytest.raises(RuntimeError, match=r'max_command_step = 0\.004 m .*at least 0\.005 m'):
        opaque.kw['function'](dict(args, params_file=str(bad)))
    # a policy step_limit within the guard is fine (the launch argument's file and overrides)
    cfg['/**/policy_node']['ros__parameters']['step_limit'] = 0.004
    bad.write_text(yaml.safe_dump(cfg))
    assert len(opaque.kw['function'](dict(args, params_file=str(bad)))) == len(NODES)


@pytest.mark.parametrize('given', ['arm1', '/arm1'])
def test_launch_file_puts_every_node_in_the_namespace(monkeypatch, given):
    """namespace:=arm1 gives each node that namespace.

    The nodes' own names are all relative (test_namespaces.py checks that every topic and
    service of every node then resolves under /arm1), and the parameter file's keys match the
    nodes in any namespace.
    """
    actions, args = _launch_actions(monkeypatch)
    assert args['namespace'] == ''
    opaque = [a for a in actions if type(a).__name__ == 'OpaqueFunction'][0]
    nodes = opaque.kw['function'](dict(args, namespace=given))
    assert sorted(n.kw['executable'] for n in nodes) == sorted(NODES)
    for n in nodes:
        assert n.kw['namespace'] == 'arm1' and n.kw['name'] == n.kw['executable']
    params = yaml.safe_load(Path(args['params_file']).read_text())
    for node in NODES:
        # '/**/<node>' matches /arm1/<node> as well as /<node>
        assert f'/**/{node}' in params, f'{node} in nodes.yaml would not match /arm1/{node}'
    rec = params['/**/episode_recorder']['ros__parameters']
    schema = yaml.safe_load((REPO / 'config' / 'params' / 'episode_recorder.yaml').read_text())
    topics = rec.get('topics', schema['episode_recorder']['topics']['default_value'])
    assert topics and all(not t.startswith('/') for t in topics), topics


def test_launch_backend_switch(monkeypatch):
    """backend:= replaces sim_node; hardware refuses without its ports and arm file."""
    actions, args = _launch_actions(monkeypatch)
    opaque = next(a for a in actions if type(a).__name__ == 'OpaqueFunction')
    mock = sorted(n.kw['executable'] for n in opaque.kw['function'](dict(args, backend='mock')))
    assert mock == sorted(['mock_arm' if n == 'sim_node' else n for n in NODES])
    emu = [n.kw['executable'] for n in opaque.kw['function'](dict(args, backend='emulated'))]
    assert emu[0] == 'device_emulators' and 'hardware_node' in emu and 'sim_node' not in emu
    with pytest.raises(RuntimeError, match='servo_port:=.*heater_port:=.*arm_config:='):
        opaque.kw['function'](dict(args, backend='hardware'))
