"""Static checks as part of the suite: ruff over the tree (ruff.toml), mypy over the core."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

CORE = ['projective_servo/' + name for name in (
    'chain.py', 'control.py', 'displacement.py', 'epipolar.py', 'errors.py', 'features.py', 'files.py',
    'goal.py', 'joints.py', 'latency.py', 'model.py', 'observations.py', 'projection.py', 'servo.py',
    'servo_config.py', 'servo_status.py', 'tracking.py', 'launching.py', 'resources.py', 'testing.py',
    'calibration', 'bag')]


def test_ruff_is_clean():
    out = subprocess.run([sys.executable, '-m', 'ruff', 'check', 'projective_servo', 'sim_bridge', 'launch', 'test',
                          'benchmarks'], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


def test_mypy_is_clean_on_the_core():
    out = subprocess.run([sys.executable, '-m', 'mypy', '--ignore-missing-imports', '--follow-imports=silent',
                          '--no-error-summary', *CORE], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
