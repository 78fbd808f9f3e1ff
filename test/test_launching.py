"""projective_servo.launching: the command line of a node, one NodeProcess for a spec or a module,
and a Launcher that names the node that died."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from projective_servo.launching import NODE_MODULES, Launcher, NodeProcess, NodeSpec, ros_value
from projective_servo.resources import config_file


def test_ros_values_are_yaml():
    assert ros_value(True) == 'true' and ros_value(False) == 'false'
    assert ros_value([1.0, 2]) == '[1.0, 2]' and ros_value(['a', 'b c']) == "[a, 'b c']"
    assert ros_value('runs/demo-1/MODEL.yaml') == 'runs/demo-1/MODEL.yaml' and ros_value('') == "''"


def test_a_spec_is_the_module_with_its_yaml_overrides_and_remaps():
    spec = NodeSpec('servo_node', {'gain': 0.5, 'joints': ['j1', 'j2'], 'publish_when_idle': True},
                    remap={'/stereo/features': '/cam/features'})
    command = spec.command()
    assert command[:4] == [sys.executable, '-m', NODE_MODULES['servo_node'][0], '--ros-args']
    assert command[command.index('--params-file') + 1] == str(config_file('servo_node.yaml'))
    params = [command[k + 1] for k, a in enumerate(command) if a == '-p']
    assert params == ['gain:=0.5', 'joints:=[j1, j2]', 'publish_when_idle:=true']
    assert command[-2:] == ['-r', '/stereo/features:=/cam/features']
    own = NodeSpec('servo_node', params_file=Path('/elsewhere/servo.yaml')).command()
    assert own[own.index('--params-file') + 1] == '/elsewhere/servo.yaml'


def test_one_node_process_for_a_spec_or_a_module(ros_domain, tmp_path):
    """Both forms run the node with the test's environment, log to the file, and stop by PID."""
    missing = tmp_path / 'no_bag_here'
    with Launcher(tmp_path / 'logs') as launcher:
        by_spec = launcher.start(NodeSpec('player_node', {'bag': str(missing)}))
        by_module = NodeProcess(NODE_MODULES['player_node'][0], '--ros-args', '-p', f'bag:={missing}',
                                log_path=tmp_path / 'module.log')
        deadline = time.monotonic() + 60
        while (by_spec.alive() or by_module.alive()) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not by_spec.alive() and not by_module.alive()
        assert by_spec.name == 'player_node' and by_module.name == NODE_MODULES['player_node'][0]
        assert by_spec.log_path == tmp_path / 'logs' / 'player_node.log'
        for proc in (by_spec, by_module):
            assert proc.stop() == 2 and str(missing) in proc.output(), proc.output()
        with pytest.raises(RuntimeError, match='player_node exited with code 2'):
            launcher.check_alive()
    assert launcher.stop_all() == {'player_node': 2}


def test_a_process_without_a_log_discards_its_output(ros_domain):
    with NodeProcess('projective_servo.nodes.player_node', '--ros-args', '-p', 'bag:=') as proc:
        assert proc.output() == '' and proc.pid > 0
    assert proc.proc.returncode is not None and not proc.alive()


def test_children_are_stopped_when_the_launcher_is_killed_outright(tmp_path):
    """A launcher killed by SIGKILL (a test timeout, kill -9 on the demo) leaves no node running."""
    import os
    import signal
    import subprocess
    import sys
    import time
    script = ("import sys, time\n"
              "from projective_servo.launching import NodeProcess\n"
              "child = NodeProcess('timeit', '-n', '1000000000', 'pass')\n"
              "print(child.pid, flush=True)\n"
              "time.sleep(120)\n")
    parent = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE, text=True)
    try:
        child_pid = int(parent.stdout.readline())
        os.kill(child_pid, 0)                       # running
        parent.send_signal(signal.SIGKILL)
        parent.wait(30)
        deadline = time.monotonic() + 30
        gone = False
        while time.monotonic() < deadline and not gone:
            try:
                os.kill(child_pid, 0)
                with open(f'/proc/{child_pid}/stat') as fh:     # a zombie waiting for init counts as gone
                    gone = fh.read().split()[2] == 'Z'
            except (ProcessLookupError, FileNotFoundError):
                gone = True
            time.sleep(0.05)
        assert gone, f'child {child_pid} outlived its killed launcher'
    finally:
        if parent.poll() is None:
            parent.kill()
        try:
            os.killpg(child_pid, signal.SIGKILL)
        except (ProcessLookupError, UnboundLocalError, PermissionError):
            pass
