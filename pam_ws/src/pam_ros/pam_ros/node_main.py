"""Start-up and shutdown shared by every PAM node.

``run_node(MyNode)`` does what ros2/examples' ``main()`` does: init, spin, a
clean shutdown on SIGINT or SIGTERM (rclpy's signal handlers cover both), plus
two things every node here needs: a parameter error ends the node with a clear
one-line message and exit code 2 instead of a traceback, and the node's
``shutdown()`` hook (if it has one) runs after spinning stops, so the driver
can put the valve in its safe state before the port closes. Once stopping has
begun, further SIGINT/SIGTERM are noted, not acted on: a second Ctrl-C used to
raise KeyboardInterrupt inside the hook and cut the driver's ramp short of
``V`` (and leave rclpy's threads to abort the process).
"""
from __future__ import annotations

import signal
import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class ParameterError(ValueError):
    """A node parameter is out of range or inconsistent; the message says which and why."""


def make_executor(kind: str):
    """'single' (SingleThreadedExecutor) or 'events' (rclpy.experimental.EventsExecutor).

    'events' is not the default: with rclpy 7.1.6 here its timers never fired and
    it ignored SIGINT/SIGTERM while spinning in the main thread (measured with a
    100 Hz timer: 0 callbacks in 2 s), which would silence watchdogs and skip the
    driver's safe-state shutdown.
    """
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind == "single":
        return SingleThreadedExecutor()
    raise ParameterError(f"unknown executor {kind!r}; use 'events' or 'single'")


def spin_until_shutdown(executor) -> None:
    """``executor.spin()``, ending quietly when a signal shuts the context down mid-spin.

    rclpy's SIGINT/SIGTERM handler shuts the context down from the signal; if that
    lands while the executor is building its wait set, rclpy raises RCLError ("the
    given context is not valid") instead of ExternalShutdownException (seen in a
    clean-clone CI run). That is the same clean stop, not an error.
    """
    try:
        executor.spin()
    except _rclpy.RCLError:
        if executor.context.ok():
            raise


def ignore_further_stop_signals(name: str) -> None:
    """From now on SIGINT/SIGTERM only say that the node is already stopping."""
    def already_stopping(signum, _frame):
        print(f"[{name}] {signal.Signals(signum).name}: already stopping", file=sys.stderr, flush=True)

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, already_stopping)


def run_node(node_factory: Callable[[], "rclpy.node.Node"], args=None, executor: str = "single") -> int:
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = node_factory()
        spinner = make_executor(executor)
        spinner.add_node(node)
        spin_until_shutdown(spinner)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as exc:
        name = node.get_name() if node is not None else getattr(node_factory, "__name__", "node")
        print(f"[{name}] parameter error: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        ignore_further_stop_signals(node.get_name() if node is not None else "node")
        if node is not None:
            hook = getattr(node, "shutdown", None)
            if callable(hook):
                hook()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def main_for(node_class, executor: str = "single") -> Callable[[], None]:
    """A console-script ``main`` for a node class: ``main = main_for(SimNode)``."""
    def main(args=None):
        sys.exit(run_node(node_class, args=args, executor=executor))
    main.__doc__ = f"Run {node_class.__name__} until SIGINT/SIGTERM."
    return main
