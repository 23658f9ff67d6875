"""The one `main()` body every node of the suite shares (the ros2/examples pattern, written once).

init with the process arguments (so `--ros-args` works), construct the node (a bad parameter or
config -> one line on stderr and exit code 2), spin (single- or multi-threaded) until SIGINT,
SIGTERM or an external shutdown, then stop: goals in flight are made to end (ABORTED or CANCELED,
with a message, see `guards`), the node is destroyed, logs "stopped (SIGINT), exit 0" (the
line's stamp is when the stop was over) and the process exits 0 within `StopConfig.goal_stop_s`
+ a fraction of a second.

Signals are handled here rather than by rclpy: SIGINT and SIGTERM get a handler whatever
disposition the process inherited (a background job of a non-interactive shell starts with SIGINT
ignored, and `timeout` or a supervisor may hand down an ignored SIGTERM), and the context stays
valid while the goals end, so their results still reach the clients. A second signal exits at once.
Only public rclpy API is used.

The objects a node holds once it is constructed (rclpy, torch, numpy, the models and the cell: about
200,000 in the scheduler) are frozen out of the cyclic garbage collector (`gc.freeze`): a full
collection would traverse them all, 126 ms in the scheduler, whose planning makes enough garbage
for such a pause in an n = 40 first plan (one was measured holding a DDS request 145 ms longer).
Collections then look at what was made since.

A stop that hangs in the middleware still ends: Fast DDS 2.14 can deadlock in an entity's
destructor (its event thread and a receive thread wait on each other, eProsima/Fast-DDS#6502) while
the main thread holds the GIL, so no Python signal handler runs again. A C-level watchdog
(faulthandler, armed when the stop begins) then prints every thread's stack and exits with code 1.
"""
from __future__ import annotations

import contextlib
import faulthandler
import gc
import logging
import os
import signal
import sys
from dataclasses import dataclass
from typing import Callable, Sequence

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from dual_arm_sim.ros.guards import guards_of
from dual_arm_sim.ros.params import ParamSpec, print_help_if_asked

EXIT_OK, EXIT_BAD_CONFIGURATION = 0, 2
STARTUP_ERRORS = (ValueError, OSError, KeyError, InvalidParameterTypeException,
                  InvalidParameterValueException)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@dataclass(frozen=True)
class StopConfig:
    """How a node stops: bounded, so that every node is gone within 2 s of a signal."""

    spin_period_s: float = 0.1   # how often the spin loop looks at the stop flag
    goal_stop_s: float = 1.5     # how long goals in flight may take to end after the signal
    stop_watchdog_s: float = 5.0  # a stop still running after this hangs: stacks, exit code 1


class StopSignals:
    """SIGINT / SIGTERM -> a flag the spin loop polls; the second signal exits immediately.

    The handler takes no lock and sets the flag first: Python runs a handler between two bytecodes
    of the main thread, so a second signal can run its handler inside the first one's. Had the
    first taken a lock (a threading.Event's), the second would wait on it forever in the thread
    that holds it (an orphaned cost_predictor was found so, in three nested handlers)."""

    def __init__(self, signals: tuple[int, ...] = STOP_SIGNALS) -> None:
        self.stopping = False
        self.signal_name = ''
        for signum in signals:
            signal.signal(signum, self._on_signal)

    def _on_signal(self, signum: int, frame) -> None:
        if self.stopping:
            os._exit(128 + signum)
        self.stopping = True
        self.signal_name = signal.Signals(signum).name

    def is_set(self) -> bool:
        return self.stopping


def init_without_signal_handlers(args=None) -> StopSignals:
    """rclpy.init with rclpy's own signal handlers off, and this module's installed instead."""
    stop = StopSignals()
    rclpy.init(args=args if args is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    return stop


def shut_down_during_wait(error: Exception, context=None) -> bool:
    """Whether ``error`` is a clean shutdown in disguise: when the context is shut down between an
    executor's check of it and its wait, rclpy raises its RCLError (a RuntimeError: "the given
    context is not valid") instead of ExternalShutdownException."""
    return isinstance(error, RuntimeError) and not rclpy.ok(context=context)


def spin_until_stopped(executor, node: Node, stop: StopSignals, config: StopConfig) -> None:
    """Spin until a stop signal or an external shutdown (both clean)."""
    try:
        while not stop.is_set() and rclpy.ok(context=node.context):
            executor.spin_once(timeout_sec=config.spin_period_s)
    except ExternalShutdownException:
        pass
    except RuntimeError as error:
        if not shut_down_during_wait(error, node.context):
            raise


def end_goals(executor, node: Node, stop: StopSignals, config: StopConfig) -> bool:
    """Make the goals in flight end and keep spinning until their results are out; True when none
    is left (False: one ignored the stop within goal_stop_s)."""
    guards = guards_of(node)
    guards.stop(f'{node.get_name()} stopping ({stop.signal_name or "shutdown"})')
    if not guards.goals_in_flight or not rclpy.ok(context=node.context):
        return guards.goals_in_flight == 0

    def spin_once() -> None:
        try:
            executor.spin_once(timeout_sec=0.02)
        except (ExternalShutdownException, RuntimeError):
            pass
    idle = guards.wait_idle(config.goal_stop_s, spin_once)
    for _ in range(5):   # the last result response goes out on the next turns
        spin_once()
    return idle


def log_stopped(logger, stop: StopSignals, code: int) -> None:
    """The process's last log line, "stopped (SIGINT), exit 0": its stamp (the ROS log's wall
    clock) is when the stop was over as the process itself saw it; a supervisor on a loaded machine
    sees the exit only when it next runs."""
    logger.info(f'stopped ({stop.signal_name or "shutdown"}), exit {code}')


def exit_process(code: int) -> None:
    """Leave the process now: flush output (and a subprocess coverage run's data), skip the
    interpreter's finalization, which frees pybullet, torch and scipy state for up to a second of
    CPU and broke the 2 s stop bound on a loaded machine. Coverage is looked up, not imported: a
    run under coverage has it loaded already, and importing it costs 0.1 s of CPU (over a second
    beside CPU hogs)."""
    logging.shutdown()
    coverage = sys.modules.get('coverage')
    with contextlib.suppress(Exception):
        current = coverage.Coverage.current() if coverage is not None else None
        if current is not None:
            current.stop()
            current.save()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run_node(make_node: Callable[[], Node], name: str, args=None, threads: int = 1,
             startup_errors: tuple[type[BaseException], ...] = STARTUP_ERRORS,
             config: StopConfig = StopConfig(), specs: Sequence[ParamSpec] = (),
             purpose: str = '') -> int:
    """Run one node until stopped and return the exit code; when it runs as the process's own main
    (args None: sys.argv), the process exits right here (exit_process). `--help` prints `purpose`
    and the parameter table `specs` and returns 0 before anything starts."""
    if print_help_if_asked(args, name, purpose, specs):
        return EXIT_OK
    stop = init_without_signal_handlers(args)
    try:
        node = make_node()
    except startup_errors as error:
        lines = str(error).strip().splitlines()
        print(f'{name}: {lines[0] if lines else type(error).__name__}', file=sys.stderr)
        rclpy.try_shutdown()
        if args is None:
            exit_process(EXIT_BAD_CONFIGURATION)
        return EXIT_BAD_CONFIGURATION
    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    executor.add_node(node)
    gc.freeze()   # the startup objects out of the collector's way (module docstring)
    try:
        spin_until_stopped(executor, node, stop, config)
    finally:
        if args is None:   # the process's own main: nothing may keep it from exiting
            faulthandler.dump_traceback_later(config.stop_watchdog_s, exit=True)
        idle = end_goals(executor, node, stop, config)
        if not idle:
            node.get_logger().error(f'a goal did not end within {config.goal_stop_s} s of the stop')
            exit_process(1)   # its worker thread would keep the interpreter alive
        executor.shutdown(timeout_sec=config.goal_stop_s)
        logger = node.get_logger()
        node.destroy_node()
        rclpy.try_shutdown()
        gc.unfreeze()   # a node run in-process (args given) leaves its objects collectable
        log_stopped(logger, stop, EXIT_OK)
    if args is None:
        exit_process(EXIT_OK)
    return EXIT_OK
