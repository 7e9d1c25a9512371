"""
Start-up and shutdown shared by every PAM node.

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
import yaml
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from pam_core.settings import help_text
from pam_ros.closed_pipe import run_quietly


class ParameterError(ValueError):
    """A node parameter is out of range or inconsistent; the message says which and why."""


def ros_arguments(args: list[str]) -> list[list[str]]:
    """Return the argument lists of each ``--ros-args ... [--]`` section of ``args``."""
    sections, current = [], None
    for arg in args:
        if arg == "--ros-args":
            current = []
            sections.append(current)
        elif arg == "--" and current is not None:
            current = None
        elif current is not None:
            current.append(arg)
    return sections


def params_files(args: list[str]) -> list[str]:
    """Return the ``--params-file FILE`` paths given in the ROS arguments."""
    files = []
    for section in ros_arguments(args):
        for flag, value in zip(section, section[1:]):
            if flag == "--params-file":
                files.append(value)
    return files


def check_params_file(path: str) -> None:
    """
    Refuse a params file rcl could not load, in one line naming the file and the line.

    rcl would end in a traceback ("Couldn't parse params file") without saying where.
    The layout is rcl's: ``NODE_NAME`` (or a ``/**`` wildcard, a namespaced
    ``/ns/node``) -> ``ros__parameters`` -> parameters.
    """
    try:
        with open(path, encoding="utf-8") as handle:
            document = yaml.safe_load(handle)
    except FileNotFoundError:
        raise ParameterError(f"params file {path!r} does not exist") from None
    except OSError as exc:
        raise ParameterError(f"params file {path!r} cannot be read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ParameterError(f"params file {path!r}{where}: not valid YAML ({problem})") from None
    if not isinstance(document, dict) or not document:
        raise ParameterError(f"params file {path!r}: expected a mapping of node names to "
                             "'ros__parameters', found " + type(document).__name__)
    for node_name, section in document.items():
        body = section
        while isinstance(body, dict) and "ros__parameters" not in body and len(body) == 1:
            body = next(iter(body.values()))   # nested namespace keys
        if not isinstance(body, dict) or not isinstance(body.get("ros__parameters"), dict):
            raise ParameterError(f"params file {path!r}: section {node_name!r} has no "
                                 "'ros__parameters' mapping")


def make_executor(kind: str):
    """
    Create the executor: 'single' (SingleThreadedExecutor) or 'events' (EventsExecutor).

    'events' is not the default: with rclpy 7.1.6 here its timers never fired and
    it ignored SIGINT/SIGTERM while spinning in the main thread (measured with a
    100 Hz timer: 0 callbacks in 2 s), which would silence watchdogs and skip the
    driver's safe-state shutdown.
    """
    if kind == "events":
        return EventsExecutor()
    if kind == "single":
        return SingleThreadedExecutor()
    raise ParameterError(f"unknown executor {kind!r}; use 'events' or 'single'")


def spin_until_shutdown(executor) -> None:
    """
    Spin ``executor``, ending quietly when a signal shuts the context down mid-spin.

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
        try:
            print(f"[{name}] {signal.Signals(signum).name}: already stopping", file=sys.stderr,
                  flush=True)
        except OSError:  # stderr gone (a closed pipe): raising here would abort the shutdown
            pass

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, already_stopping)


def run_node(node_factory: Callable[[], "rclpy.node.Node"], args=None,
             executor: str = "single") -> int:
    """Init, build the node, spin until SIGINT/SIGTERM, run its ``shutdown()``; the exit code."""
    argv = list(sys.argv if args is None else args)
    name = getattr(node_factory, "NODE_NAME", getattr(node_factory, "__name__", "node"))
    try:
        for path in params_files(argv):
            check_params_file(path)
        rclpy.init(args=argv)
    except ParameterError as exc:
        print(f"[{name}] parameter error: {exc}", file=sys.stderr, flush=True)
        return 2
    except _rclpy.RCLError as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"[{name}] bad ROS arguments: {reason}", file=sys.stderr, flush=True)
        return 2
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
        name = node.get_name() if node is not None else name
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


def wants_help(args: list[str]) -> bool:
    """``-h``/``--help`` among the program's own arguments (not inside ``--ros-args``)."""
    inside = False
    for arg in args[1:]:
        if arg == "--ros-args":
            inside = True
        elif arg == "--":
            inside = False
        elif not inside and arg in ("-h", "--help"):
            return True
    return False


def main_for(node_class, executor: str = "single") -> Callable[[], None]:
    """
    Make the console-script ``main`` of a node class.

    Used as ``main = main_for(SimNode)``. ``--help`` prints the class's
    ``DESCRIPTION`` (what the node is for, in a user's words; else the first
    paragraph of its docstring) and the parameters
    of its ``SETTINGS`` dataclass (their one declaration), and exits without
    starting ROS; a closed pipe (``--help | head``) ends it quietly.
    """
    def run(args=None) -> int:
        argv = list(sys.argv if args is None else args)
        settings_class = getattr(node_class, "SETTINGS", None)
        if settings_class is not None and wants_help(argv):
            description = getattr(node_class, "DESCRIPTION", None) or \
                (node_class.__doc__ or "").strip().split("\n\n")[0]
            print(f"{description.strip()}\n" if description else "")
            print(help_text(settings_class, getattr(node_class, "NODE_NAME", node_class.__name__)))
            return 0
        return run_node(node_class, args=argv, executor=executor)

    def main(args=None):
        sys.exit(run_quietly(run, args))
    main.__doc__ = f"Run {node_class.__name__} until SIGINT/SIGTERM."
    return main
