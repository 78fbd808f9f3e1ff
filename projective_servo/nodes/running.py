"""One ``main()`` for every node: :func:`run_node`, with one exit contract.

The jazzy pattern of demo_nodes_py (``rclpy.init(args=args)`` / try / ``except (KeyboardInterrupt,
ExternalShutdownException)`` / finally ``destroy_node()`` + ``rclpy.try_shutdown()``), with the
node's own SIGINT/SIGTERM handling instead of rclpy's: rclpy's handler shuts the context down at
the signal, while a callback may still be publishing (the simulator's frame: "publisher's context
is invalid") and before a node can leave anything behind (the servo's zero command, the player's
last log line, the recorder's closed bag). Here a signal only ends the spin loop between two
callbacks; the node's ``before_shutdown()`` (if it has one) then runs with the context still
valid, then the node is destroyed and the context shut down. A second signal ends the process at
once.

Exit codes
    0: stopped by SIGINT or SIGTERM, by an external shutdown, or the node finished (its
    ``finished`` attribute became true, e.g. the player at the end of its bag);
    2: the node could not start: a parameter or input it was given is invalid (one log line
    ``<node>: cannot start: <what is wrong, naming the parameter>``, no traceback).
    Anything else is a bug and ends with Python's traceback (exit code 1).
"""
from __future__ import annotations

import signal
import threading
from collections.abc import Callable

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from ..errors import ProjectiveServoError

__all__ = ['EXIT_CONFIGURATION', 'EXIT_OK', 'run_node']

EXIT_OK = 0
#: the node could not start with the parameters or inputs it was given
EXIT_CONFIGURATION = 2
#: how often (s) the spin loop looks for a signal or a finished node when no callback is due
POLL_PERIOD = 0.1

#: what a node raises on start-up for a bad configuration (rclpy raises the last two for a parameter
#: override whose type or range its descriptor refuses)
CONFIGURATION_ERRORS = (ProjectiveServoError, InvalidParameterValueException, InvalidParameterTypeException)


def run_node(factory: Callable, name: str, args=None) -> int:
    """Create the node with ``factory()``, spin it until a signal or it finishes; the exit code.

    ``name`` is the node's name, for the start-up error line (the node does not exist then).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    received: list[int] = []

    def on_signal(signum, _frame):
        received.append(signum)
        signal.signal(signum, signal.SIG_DFL)       # a second signal ends the process at once

    previous = {}
    if threading.current_thread() is threading.main_thread():     # (Python handles signals there only)
        previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = None
    try:
        try:
            node = factory()
        except CONFIGURATION_ERRORS as exc:
            rclpy.logging.get_logger(name).fatal(f'{name}: cannot start: {exc}')
            return EXIT_CONFIGURATION
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not received and rclpy.ok() and not getattr(node, 'finished', False):
            executor.spin_once(timeout_sec=POLL_PERIOD)
        if received:
            node.get_logger().info(f'{signal.Signals(received[0]).name} received: shutting down')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            before = getattr(node, 'before_shutdown', None)
            if before is not None and rclpy.ok():
                try:
                    before()
                except Exception as exc:  # noqa: BLE001 - shutting down: say it, then clean up
                    node.get_logger().error(f'shutting down: {type(exc).__name__}: {exc}')
            if executor is not None:
                executor.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            if handler is not None:
                signal.signal(sig, handler)
    return EXIT_OK
