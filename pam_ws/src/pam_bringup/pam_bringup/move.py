"""
`pam move`: send the tracker a trajectory and wait for how it ends.

    pam move POSITION [--duration S] [--elbow]     # one point, POSITION in m (rad with --elbow)
    pam move --file FILE                            # YAML or CSV of (time s, position)

Publishes a stamped ``trajectory_msgs/JointTrajectory`` (joint ``muscle``, or ``elbow``) on
``tracker/joint_trajectory`` (under ``--namespace``), starting ``--start-delay`` s from now;
follows its status on ``tracker/trajectory_status`` (the goal whose stamp is ours) and
prints each status, then the outcome with the final error (from the tracker's
``/diagnostics``). Exit code 0 only on SUCCEEDED; 1 if it was aborted or canceled, no
tracker listens or no outcome came in time; 2 for bad arguments or a bad file.

File formats: see FILE_LAYOUT (printed by ``pam move --help``).
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import signal
import sys
import time
from pathlib import Path

import yaml
from action_msgs.msg import GoalStatusArray
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from pam_ros import messages

STATUS_NAMES = {1: "ACCEPTED", 2: "EXECUTING", 3: "CANCELING", 4: "SUCCEEDED", 5: "CANCELED",
                6: "ABORTED"}
FINAL = (4, 5, 6)
DISCOVERY_TIMEOUT = 10.0   # s to wait for the tracker's subscription
ERROR_WAIT = 1.0           # s to wait for the diagnostics that carry the final error


FILE_LAYOUT = """\
--file layouts (time in s from the start; position in m of contraction, or rad
of elbow angle with --elbow or joint: elbow; velocity and acceleration optional,
in the same units per s and per s^2; the last point is held):

  YAML, a list of points, each a mapping or a [time, position, ...] list:
    - {time: 0.5, position: 0.01}
    - {time: 1.5, position: 0.03, velocity: 0.0}
    - [2.5, 0.02]

  YAML, the joint named in the file:
    joint: elbow
    points:
      - {time: 1.0, position: 1.2}

  CSV (.csv or any other suffix), rows time,position[,velocity[,acceleration]];
  a header row and # comments are allowed:
    time,position
    0.5,0.01
    1.5,0.03
"""

POINT_LAYOUT = "{time: S, position: P} or [S, P] (optionally velocity, acceleration)"


class MoveError(RuntimeError):
    """The move cannot be sent or did not end well; the message says why (one line)."""


class UsageError(ValueError):
    """Bad arguments or a bad file (exit code 2)."""


# --- pure parts --------------------------------------------------------------------

def _number(text, where: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise UsageError(f"{where}: not a number: {text!r}") from None
    if not math.isfinite(value):
        raise UsageError(f"{where}: not finite: {text!r}")
    return value


def load_points(path: str) -> tuple[str | None, list[tuple]]:
    """
    Read a trajectory file; return (joint or None, [(time, position, velocity, acceleration)]).

    Velocity and acceleration are None where not given.

    Raises
    ------
    UsageError
        Naming the file (and the line of a CSV) for a missing file or a bad value.

    """
    file = Path(path)
    if not file.is_file():
        raise UsageError(f"{path}: no such file")
    if file.suffix.lower() in (".yaml", ".yml"):
        return _yaml_points(file)
    points = []
    with file.open(newline="") as handle:
        for line_no, row in enumerate(csv.reader(handle), start=1):
            if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            if not points and line_no == 1:
                try:
                    float(row[0])
                except ValueError:
                    continue               # a header
            if len(row) < 2:
                raise UsageError(f"{path}:{line_no}: need at least time, position")
            values = [_number(v, f"{path}:{line_no}") for v in row[:4]]
            points.append(tuple(values[:2]) + tuple(values[2:]) + (None,) * (4 - len(values)))
    if not points:
        raise UsageError(f"{path}: no (time, position) rows")
    return None, points


def _yaml_points(file: Path):
    try:
        document = yaml.safe_load(file.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise UsageError(f"{file}{where}: not valid YAML") from None
    joint = None
    if isinstance(document, dict):
        joint = document.get("joint")
        document = document.get("points")
    if not isinstance(document, list) or not document:
        raise UsageError(f"{file}: expected a list of points, each {POINT_LAYOUT}, or "
                         "{joint: muscle|elbow, points: [...]} (pam move --help shows the "
                         "layouts)")
    points = []
    for i, point in enumerate(document):
        where = f"{file}: point {i}"
        if isinstance(point, list) and 2 <= len(point) <= 4:
            point = dict(zip(("time", "position", "velocity", "acceleration"), point))
        if not isinstance(point, dict) or "time" not in point or "position" not in point:
            raise UsageError(f"{where}: got {point!r}; each point is {POINT_LAYOUT}")
        points.append((_number(point["time"], where), _number(point["position"], where),
                       None if point.get("velocity") is None
                       else _number(point["velocity"], where),
                       None if point.get("acceleration") is None
                       else _number(point["acceleration"], where)))
    return joint, points


def build_trajectory(joint: str, points, stamp_ns: int):
    """Return the ``JointTrajectory`` of ``points`` for ``joint``, stamped ``stamp_ns``."""
    msg = JointTrajectory()
    msg.header.stamp = messages.stamp_from_ns(stamp_ns)
    msg.joint_names = [joint]
    for t, position, velocity, acceleration in points:
        point = JointTrajectoryPoint(positions=[float(position)])
        if velocity is not None:
            point.velocities = [float(velocity)]
        if acceleration is not None:
            point.accelerations = [float(acceleration)]
        sec = int(math.floor(t))
        point.time_from_start = Duration(sec=sec, nanosec=int(round((t - sec) * 1e9)))
        msg.points.append(point)
    return msg


def outcome_line(status: int, values: dict) -> str:
    """Return the line that reports how a trajectory ended (the tracker's diagnostics values)."""
    words = STATUS_NAMES.get(status, str(status))
    error = values.get("last_trajectory_final_error")
    if error is not None and error not in ("nan", ""):
        words += f": final error {float(error) * 1e3:.3f} mm"
    reason = values.get("last_trajectory_reason")
    if reason and reason != "none":
        words += f" ({reason})" if status == 4 else f": {reason}"
    return words


def topic(namespace: str, name: str) -> str:
    """Return ``name`` under ``namespace`` ('' for the root)."""
    namespace = namespace.rstrip("/")
    return f"{namespace}/{name}" if namespace else f"/{name}"


# --- talking to the tracker --------------------------------------------------------------

def move(joint: str, points, namespace: str, start_delay: float, timeout: float,
         out=sys.stdout) -> int:
    """Send the trajectory, follow its status; return the exit code (see the module)."""
    # rclpy: 0.1-0.2 s to import (at the top, `pam move --help` took 0.2 s longer), which
    # `--help` and a refused --file do not wait for
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node(f"_pam_move_{os.getpid()}", context=context, start_parameter_services=False)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    statuses: dict = {}
    diagnostics: list = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    try:
        trajectory_topic = topic(namespace, "tracker/joint_trajectory")
        publisher = node.create_publisher(JointTrajectory, trajectory_topic, 10)
        node.create_subscription(GoalStatusArray, topic(namespace, "tracker/trajectory_status"),
                                 lambda m: statuses.update(
                                     {messages.ns_from_stamp(s.goal_info.stamp): s.status
                                      for s in m.status_list}), latched)
        node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 20)

        def spin_until(done, seconds):
            deadline = time.monotonic() + seconds
            while not done() and time.monotonic() < deadline and context.ok():
                executor.spin_once(timeout_sec=0.05)
            return done()

        discovery = min(DISCOVERY_TIMEOUT, timeout)
        if not spin_until(lambda: publisher.get_subscription_count() > 0, discovery):
            raise MoveError(f"no tracker subscribes to {trajectory_topic} "
                            f"(waited {discovery:g} s)")
        stamp = time.time_ns() + round(start_delay * 1e9)
        publisher.publish(build_trajectory(joint, points, stamp))
        shown = set()

        def ended():
            status = statuses.get(stamp)
            if status is not None and status not in shown:
                shown.add(status)
                if status not in FINAL:
                    print(STATUS_NAMES.get(status, str(status)), file=out, flush=True)
            return status in FINAL

        wait = start_delay + points[-1][0] + timeout
        if not spin_until(ended, wait):
            raise MoveError(f"no outcome from the tracker within {wait:g} s")
        status = statuses[stamp]

        def report():
            for array in reversed(diagnostics):
                for s in array.status:
                    values = {kv.key: kv.value for kv in s.values}
                    if (s.name.endswith("tracker: control")
                            and values.get("last_trajectory_stamp_ns") == str(stamp)
                            and not values.get("last_trajectory", "").endswith(
                                ("ACCEPTED", "EXECUTING"))):
                        return values
            return None

        spin_until(lambda: report() is not None, ERROR_WAIT)
        line = outcome_line(status, report() or {})
        print(line, file=out if status == 4 else sys.stderr, flush=True)
        return 0 if status == 4 else 1
    finally:
        executor.remove_node(node)
        node.destroy_node()
        context.try_shutdown()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pam move", description="Send the tracker a trajectory and wait for its outcome "
        "(exit 0 only on SUCCEEDED).", epilog=FILE_LAYOUT,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("position", nargs="?", type=float,
                        help="where to go: contraction in m (elbow angle in rad with --elbow)")
    parser.add_argument("--duration", type=float, default=1.0,
                        help="time to get there, s (default 1)")
    parser.add_argument("--elbow", action="store_true", help="POSITION is the elbow angle, rad")
    parser.add_argument("--file", help="YAML or CSV of (time s, position[, velocity[, "
                        "acceleration]]): the layouts are below")
    parser.add_argument("--namespace", default="", help="the rig's namespace (e.g. /left)")
    parser.add_argument("--start-delay", type=float, default=0.5,
                        help="the trajectory starts this long after it is sent, s")
    parser.add_argument("--timeout", type=float, default=10.0,
                        help="wait this long for a tracker, and past the motion's end for the "
                        "outcome, s")
    return parser


def _stop_on_signal(_signum, _frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        if args.file is not None:
            if args.position is not None:
                raise UsageError("give a POSITION or --file, not both")
            joint, points = load_points(args.file)
            joint = joint or ("elbow" if args.elbow else "muscle")
        else:
            if args.position is None:
                raise UsageError("give a POSITION (m, rad with --elbow) or --file FILE")
            if not (math.isfinite(args.position) and math.isfinite(args.duration)
                    and args.duration > 0.0):
                raise UsageError("POSITION must be finite and --duration > 0 s")
            joint, points = ("elbow" if args.elbow else "muscle"), [
                (args.duration, args.position, None, None)]
        if joint not in ("muscle", "elbow"):
            raise UsageError(f"joint must be muscle or elbow, got {joint!r}")
        if not (args.start_delay >= 0.0 and args.timeout > 0.0):
            raise UsageError("--start-delay must be >= 0 s and --timeout > 0 s")
    except UsageError as exc:
        print(f"pam move: {exc}", file=sys.stderr, flush=True)
        return 2
    signal.signal(signal.SIGINT, _stop_on_signal)
    signal.signal(signal.SIGTERM, _stop_on_signal)
    try:
        return move(joint, points, args.namespace, args.start_delay, args.timeout)
    except MoveError as exc:
        print(f"pam move: {exc}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print("pam move: interrupted before the outcome (the tracker goes on)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
