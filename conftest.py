"""The one conftest of the repository: fixtures every test may use, and the hypothesis profile.

* ``ros_domain``: a ROS_DOMAIN_ID no other test (of this or a concurrent run) uses, with the
  environment of :func:`projective_servo.testing.ros_environment` set for the test;
* ``ros_context``: an initialised rclpy Context on that domain, shut down afterwards;
* ``world``: a simulated :class:`~sim_bridge.world.StereoArmWorld` (default scene, no rendering),
  one per test module; a module that needs another world overrides the fixture.

Helpers are importable modules of the packages (:mod:`projective_servo.testing`,
:mod:`sim_bridge.testing`, :mod:`projective_servo.launching`): no test edits ``sys.path``.
"""
from __future__ import annotations

import os

import pytest

from projective_servo.testing import DomainLease, ros_environment

try:
    from hypothesis import HealthCheck, settings
    settings.register_profile('project', deadline=None, derandomize=True,
                              suppress_health_check=[HealthCheck.too_slow])
    settings.load_profile('project')
except ImportError:  # pragma: no cover
    pass


@pytest.fixture
def ros_domain(tmp_path):
    """A ROS_DOMAIN_ID no other test (of this or a concurrent run) uses; env set for the test."""
    with DomainLease() as domain:
        env = ros_environment(domain, tmp_path / 'roslog')
        old = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            yield domain
        finally:
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


@pytest.fixture
def ros_context(ros_domain):
    """An initialised rclpy Context on the test's own domain; shut down afterwards."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture(scope='module')
def world():
    """The simulated arm and rig of the default scene, without rendering; closed after the module."""
    from sim_bridge.world import StereoArmWorld
    with StereoArmWorld(render=False) as w:
        yield w
