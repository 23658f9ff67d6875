"""The one `main()` body every node of the suite shares (the ros2/examples pattern, written once).

init with the process arguments (so `--ros-args` works), construct the node (a bad parameter or
config -> one line on stderr and exit code 2), spin (single- or multi-threaded), and on Ctrl-C,
SIGTERM or an external shutdown destroy the node and shut down cleanly (exit code 0).
"""
from __future__ import annotations

import signal
import sys
from typing import Callable

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node

EXIT_OK, EXIT_BAD_CONFIGURATION = 0, 2
STARTUP_ERRORS = (ValueError, OSError, KeyError, InvalidParameterTypeException,
                  InvalidParameterValueException)


def raise_keyboard_interrupt(signum, frame):
    """SIGTERM handler: stop as on Ctrl-C."""
    raise KeyboardInterrupt


def shut_down_during_wait(error: Exception, context=None) -> bool:
    """Whether ``error`` is a clean shutdown in disguise: when SIGINT shuts the context down
    between an executor's check of it and its wait, rclpy raises RCLError ("the given context is
    not valid") instead of ExternalShutdownException."""
    return isinstance(error, RCLError) and not rclpy.ok(context=context)


def run_node(make_node: Callable[[], Node], name: str, args=None, threads: int = 1,
             startup_errors: tuple[type[BaseException], ...] = STARTUP_ERRORS) -> int:
    """Run one node until shutdown; returns the process exit code."""
    rclpy.init(args=args if args is not None else sys.argv)
    signal.signal(signal.SIGTERM, raise_keyboard_interrupt)
    try:
        node = make_node()
    except startup_errors as error:
        print(f'{name}: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_BAD_CONFIGURATION
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError as error:
        if not shut_down_during_wait(error, node.context):
            raise
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return EXIT_OK
