"""The rclpy nodes of projective_servo: thin shells that turn messages into core arrays and back.

One module per node (a Node subclass and ``main``); the pieces every node shares, each in one place:

* :mod:`.parameters`: the node's ROS parameters declared from its settings dataclasses
  (:mod:`projective_servo.settings`: one field per setting), validated before they are applied;
* :mod:`.running`: :func:`~.running.run_node`, every ``main()`` (signals, exit codes);
* :mod:`.conversions`: every message <-> array conversion, and the ``~/status`` DiagnosticStatus;
* :mod:`.graph`: whether a command would reach a listener other than the bag recorder;
* :mod:`projective_servo.topics`: every topic, service and node name.
"""
