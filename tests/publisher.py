"""
A tiny publisher for tests that must not depend on the suite's nodes.

    python tests/publisher.py TOPIC [TOPIC...] --rate HZ [--kind float64|joint_state]

Publishes on every TOPIC at a fixed rate on a wall timer: Float64 ``data`` = 0, 1, 2, ...
or a JointState built by ``pam_ros.messages.joint_state`` whose stamp is the
message index in seconds. Prints ``publishing TOPIC...`` once the publishers exist,
and ``stopped cleanly after N messages`` and exit code 0 on SIGINT/SIGTERM.

It never outlives the test that started it: SIGINT and SIGTERM stop it even when it was
started with them blocked or ignored (a thread's signal mask, a shell's background job),
and it stops itself when the process that started it is gone (a test runner killed
without its teardown).
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
PARENT_POLL_PERIOD = 0.5  # s


def _interrupt(_signum, _frame):
    raise KeyboardInterrupt


# Before the slow imports: a stop signal during start-up stops it too.
for _signum in STOP_SIGNALS:
    signal.signal(_signum, _interrupt)
signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)

import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402

from pam_ros import messages  # noqa: E402
from pam_ros.node_main import spin_until_shutdown  # noqa: E402

RCLError = _rclpy.RCLError


def stop_when_orphaned(parent: int) -> None:
    """Send this process SIGTERM once ``parent`` is no longer its parent (it died)."""
    def watch():
        while os.getppid() == parent:
            threading.Event().wait(PARENT_POLL_PERIOD)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def build_message(kind: str, index: int):
    """Message number ``index`` of the stream: values a test can predict."""
    if kind == "float64":
        return messages.float64(float(index))
    if kind == "joint_state":
        return messages.joint_state(messages.stamp_from_ns(index * 1_000_000_000),
                                    0.001 * index, 0.01, 0.5, -0.25)
    raise ValueError(f"unknown kind {kind!r}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("topics", nargs="+")
    parser.add_argument("--rate", type=float, default=10.0, help="Hz")
    parser.add_argument("--kind", choices=["float64", "joint_state"], default="float64")
    args = parser.parse_args(argv)

    rclpy.init()  # its SIGINT/SIGTERM handler shuts the context down: a clean stop
    node = Node("pam_test_publisher")
    msg_type = type(build_message(args.kind, 0))
    publishers = [node.create_publisher(msg_type, topic, 10) for topic in args.topics]
    count = [0]

    def tick():
        msg = build_message(args.kind, count[0])
        try:
            for publisher in publishers:
                publisher.publish(msg)
        except RCLError:
            if node.context.ok():
                raise
            return  # a signal shut the context down between this tick's start and its publish
        count[0] += 1

    node.create_timer(1.0 / args.rate, tick)
    print(f"publishing {' '.join(args.topics)}", flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        spin_until_shutdown(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"stopped cleanly after {count[0]} messages", flush=True)
    return 0


if __name__ == "__main__":
    stop_when_orphaned(os.getppid())
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # a stop signal before rclpy took the signals over
        print("stopped during start-up", flush=True)
        sys.exit(0)
