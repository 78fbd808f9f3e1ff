"""Helpers of the test suite and the benchmarks that know the metric truth (tests may; the core may not).

Modules
-------
``synthetic``  metric rigid motions, twists, a PUMA-like chain and the paper's rig in plain linear
               algebra (no simulator), and :func:`~sim_bridge.testing.synthetic.projective_scene`,
               the same seen in a random projective frame.
``scenes``     analytic calibration scenes (a metric chain and pinhole rig) producing observations.
``sim_rig``    :class:`~sim_bridge.testing.sim_rig.SimRig`: calibration observations from the simulator.
``servo_plant``  the servo tests' plant: that scene's exact model, a start and a goal, noisy frames.
``truth``      the exact projective model of a simulated world, the Cramér–Rao bound of the joints.
``run_bag``    a recorded run (acquisition and servoing) written into a bag without ROS.
``images``     synthetic images of shaded spheres with known centres, for the tracker.
``tag_images`` synthetic images of printed fiducial tags with known corners, for the tag detector.
``delayed_loop``  the servo in one process against the simulated arm, with a live graph's latencies.

The simulator world the tests share is the ``world`` fixture of the root ``conftest.py``.
"""
