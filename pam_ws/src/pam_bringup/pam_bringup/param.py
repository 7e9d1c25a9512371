"""
`pam param list|get|set|describe|dump|load|delete`: the `ros2 param` verbs, without ros2cli.

- ``pam param list [NODE] [--param-type]``: the node's parameter names (every
  node's, under ``/node:`` headings, without NODE).
- ``pam param get NODE NAME [--hide-type]``: ``Double value is: 0.01``.
- ``pam param set NODE NAME VALUE``: VALUE is read as YAML, as `ros2 param set`
  does (``0.01`` a double, ``1`` an integer, ``true`` a bool, ``[1.0, 2.0]`` an
  array, anything else a string), with one difference: ``1e-9`` is a double, as
  ``-p period:=1e-9`` and params files read it (rcl's parser), where YAML 1.1 and
  `ros2 param set` read a string the node then refuses. An integer for a double
  parameter is sent as a double, as ``-p`` overrides are; any value for a string
  parameter is sent as a string (the text given when YAML reads no string). A
  mapping, a null or a mixed list is no parameter value: refused in one line.
  Prints ``Set parameter successful`` or ``Setting parameter failed: <reason>``.
- ``pam param describe NODE NAME...``: type, description, constraints
  (read-only, range, additional constraints), as `ros2 param describe`.
- ``pam param dump NODE``: YAML that ``--ros-args --params-file`` loads back
  (``/ns/node:`` -> ``ros__parameters:`` -> values), as `ros2 param dump`.
- ``pam param load NODE FILE [--no-use-wildcard]``: set the values a params file
  gives NODE (its own section and, unless ``--no-use-wildcard``, ``/**``), one
  ``Set parameter NAME successful`` or ``Set parameter NAME failed: <reason>``
  line each, as `ros2 param load`.
- ``pam param delete NODE NAME``: ask the node to undeclare NAME, as `ros2 param
  delete`; ``Deleted parameter successfully`` or ``Deleting parameter failed:
  <reason>`` (this project's nodes declare every parameter with a fixed type, so
  they refuse).

NODE is a node name, namespaced or not (``tracker``, ``/left/tracker``).
Everything goes through the node's standard rcl_interfaces services
(``/NODE/list_parameters``, ``get_parameters``, ``set_parameters``,
``describe_parameters``); a load or a delete is a ``set_parameters`` call.
Waits are bounded by ``--timeout`` (for the node to appear, then for each
answer). Exit codes: 0 done, 1 the node, a parameter, a set, a load or a
delete failed (its lines on stderr), 2 usage error.
"""
from __future__ import annotations

import argparse
import re
import signal
import sys

import yaml
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.parameter import parameter_dict_from_yaml_file, parameter_value_to_python

from pam_bringup.graph import GraphError, GraphNode, absolute_node_name
from pam_core.settings import unknown_message

DEFAULT_TIMEOUT = 5.0  # s: discovery without a daemon takes a second or two

TYPE_NAMES = {  # rcl_interfaces/msg/ParameterType -> ros2 param's words
    0: "not set", 1: "boolean", 2: "integer", 3: "double", 4: "string", 5: "byte array",
    6: "boolean array", 7: "integer array", 8: "double array", 9: "string array",
}
GET_LABELS = {  # as ros2 param get prints them
    1: "Boolean value is:", 2: "Integer value is:", 3: "Double value is:",
    4: "String value is:", 5: "Byte values are:", 6: "Boolean values are:",
    7: "Integer values are:", 8: "Double values are:", 9: "String values are:",
}


class ParamError(RuntimeError):
    """A parameter verb cannot be done; the message says why in one line."""


class _ValueLoader(yaml.SafeLoader):
    """YAML 1.1 as ros2 reads it, plus YAML 1.2's floats without a dot (``1e-9``, ``5E3``)."""


_ValueLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


# ---------------------------------------------------------------- pure parts

def parse_value(text: str):
    """
    Return the ``ParameterValue`` VALUE stands for, read as YAML like `ros2 param set`.

    Text that is not valid YAML is a string, as in ros2; ``1e-9`` is a double (see the
    module docstring). A list of integers and doubles is a double array.

    Raises
    ------
    ParamError
        For YAML that is no parameter value (a mapping, a null, a list of mixed kinds).

    """
    try:
        value = yaml.load(text, Loader=_ValueLoader)   # noqa: S506 (a SafeLoader)
    except yaml.YAMLError:
        value = text
    kinds = {bool: (ParameterType.PARAMETER_BOOL, "bool_value"),
             int: (ParameterType.PARAMETER_INTEGER, "integer_value"),
             float: (ParameterType.PARAMETER_DOUBLE, "double_value"),
             str: (ParameterType.PARAMETER_STRING, "string_value")}
    arrays = {bool: (ParameterType.PARAMETER_BOOL_ARRAY, "bool_array_value"),
              int: (ParameterType.PARAMETER_INTEGER_ARRAY, "integer_array_value"),
              float: (ParameterType.PARAMETER_DOUBLE_ARRAY, "double_array_value"),
              str: (ParameterType.PARAMETER_STRING_ARRAY, "string_array_value")}
    if type(value) in kinds:
        kind, field = kinds[type(value)]
        return ParameterValue(type=kind, **{field: value})
    if isinstance(value, list) and value:
        item_types = {type(item) for item in value}
        if item_types == {int, float}:
            item_types, value = {float}, [float(item) for item in value]
        if len(item_types) == 1 and next(iter(item_types)) in arrays:
            kind, field = arrays[next(iter(item_types))]
            return ParameterValue(type=kind, **{field: value})
    what = ("an empty list" if value == [] else "a list of mixed kinds"
            if isinstance(value, list) else "a mapping" if isinstance(value, dict)
            else "null" if value is None else type(value).__name__)
    raise ParamError(f"Setting parameter failed: {text!r} is {what}, not a parameter value "
                     "(a bool, an integer, a number, a string or a list of one kind); quote it "
                     "to send it as a string")


def string_value(text: str):
    """
    Return the string ``ParameterValue`` of VALUE for a string parameter.

    YAML's reading when it is a string (``'0.5'`` quoted is ``0.5``), else the text as
    given (``poles -25``, ``reference {a: 1}``: the node judges the words).
    """
    try:
        value = parse_value(text)
    except ParamError:
        value = None
    if value is not None and value.type == ParameterType.PARAMETER_STRING:
        return value
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=text)


def widened(value, declared_type: int):
    """
    Return ``value`` as a double (array) when the parameter is one and ``value`` an integer.

    ``pam param set /tracker amplitude 0`` then means 0.0, as ``-p amplitude:=0``
    does at start; every other combination is left for the node to judge.
    """
    if declared_type == ParameterType.PARAMETER_DOUBLE and \
            value.type == ParameterType.PARAMETER_INTEGER:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                              double_value=float(value.integer_value))
    if declared_type == ParameterType.PARAMETER_DOUBLE_ARRAY and \
            value.type == ParameterType.PARAMETER_INTEGER_ARRAY:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                              double_array_value=[float(v) for v in value.integer_array_value])
    return value


def python_value(value):
    """Return the plain Python value of a ``ParameterValue`` (lists for arrays, None unset)."""
    result = parameter_value_to_python(value)
    if isinstance(result, (list, tuple)) or hasattr(result, "tolist"):
        return [item.item() if hasattr(item, "item") else item for item in result]
    return result


def format_get(value, hide_type: bool = False) -> str:
    """Return what `ros2 param get` prints for a ``ParameterValue``."""
    shown = python_value(value)
    if hide_type:
        return str(shown)
    label = GET_LABELS.get(value.type)
    if label is None:
        return "Parameter not set."
    return f"{label} {shown}"


def format_descriptor(descriptor) -> str:
    """Return what `ros2 param describe` prints for a ``ParameterDescriptor``."""
    lines = [f"Parameter name: {descriptor.name}",
             f"  Type: {TYPE_NAMES.get(descriptor.type, descriptor.type)}"]
    if descriptor.description:
        lines.append(f"  Description: {descriptor.description}")
    lines.append("  Constraints:")
    if descriptor.read_only:
        lines.append("    Read only: true")
    if descriptor.dynamic_typing:
        lines.append("    Dynamic typing: true")
    ranges = list(descriptor.floating_point_range) + list(descriptor.integer_range)
    if ranges:
        lines.append(f"    Min value: {ranges[0].from_value}")
        lines.append(f"    Max value: {ranges[0].to_value}")
        if ranges[0].step:
            lines.append(f"    Step: {ranges[0].step}")
    if descriptor.additional_constraints:
        lines.append(f"    Additional constraints: {descriptor.additional_constraints}")
    return "\n".join(lines)


def dump_document(node_name: str, values: dict) -> tuple[dict, list[str]]:
    """
    Return the params-file document of a node's values, and the names left out.

    Names with ``.`` nest, as rcl reads them. Empty arrays are left out: rcl
    reads ``[]`` as a parameter without a type, which a typed parameter refuses.

    Parameters
    ----------
    node_name : str
        The node's absolute name, the document's key.
    values : dict
        Parameter name -> plain Python value.

    """
    body: dict = {}
    left_out = []
    for name in sorted(values):
        value = values[name]
        if value is None or (isinstance(value, list) and not value):
            left_out.append(name)
            continue
        *parents, leaf = name.split(".")
        level = body
        for part in parents:
            level = level.setdefault(part, {})
        level[leaf] = value
    return {node_name: {"ros__parameters": body}}, left_out


def dump_text(node_name: str, values: dict) -> str:
    """Return the YAML `pam param dump` prints (comments name what was left out)."""
    document, left_out = dump_document(node_name, values)
    text = yaml.safe_dump(document, default_flow_style=False, sort_keys=False)
    if left_out:
        text += ("# left out (an empty or unset value does not load back; the node's default "
                 f"applies): {', '.join(left_out)}\n")
    return text


def unknown_parameter(node: str, name: str, known) -> str:
    """Return the one line for a parameter ``node`` does not declare, with the closest name."""
    return f"node {node}: " + unknown_message(name, [k for k in known])


# ---------------------------------------------------------------- ROS parts

def _service(node: str, suffix: str) -> str:
    return f"{node}/{suffix}"


def _find_node(graph: GraphNode, node: str, timeout: float) -> None:
    if graph.wait_for_node(node, timeout):
        return
    others = graph.node_names()
    seen = f"; nodes seen: {', '.join(others)}" if others else "; no nodes seen"
    raise ParamError(f"node {node} not found (waited {timeout:g} s){seen}")


def list_names(graph: GraphNode, node: str, timeout: float) -> list[str]:
    """Return the names ``node`` declares, sorted (ListParameters, recursive)."""
    response = graph.call(ListParameters, _service(node, "list_parameters"),
                          ListParameters.Request(depth=ListParameters.Request.DEPTH_RECURSIVE),
                          timeout)
    return sorted(response.result.names)


def get_values(graph: GraphNode, node: str, names: list[str], timeout: float) -> list:
    """Return the ``ParameterValue`` of each name; ParamError naming one it does not declare."""
    response = graph.call(GetParameters, _service(node, "get_parameters"),
                          GetParameters.Request(names=names), timeout)
    if len(response.values) != len(names):  # rclpy answers nothing if one is undeclared
        known = list_names(graph, node, timeout)
        missing = next(name for name in names if name not in known)
        raise ParamError(unknown_parameter(node, missing, known))
    return list(response.values)


def describe(graph: GraphNode, node: str, names: list[str], timeout: float) -> list:
    """Return the ``ParameterDescriptor`` of each name; ParamError for an undeclared one."""
    response = graph.call(DescribeParameters, _service(node, "describe_parameters"),
                          DescribeParameters.Request(names=names), timeout)
    if len(response.descriptors) != len(names):
        known = list_names(graph, node, timeout)
        missing = next(name for name in names if name not in known)
        raise ParamError(unknown_parameter(node, missing, known))
    return list(response.descriptors)


def set_value(graph: GraphNode, node: str, name: str, text: str, timeout: float):
    """Set ``name`` on ``node`` from VALUE text; return the ``SetParametersResult``."""
    try:
        descriptor, = describe(graph, node, [name], timeout)
    except ParamError as exc:
        raise ParamError(f"Setting parameter failed: {exc}") from None
    if descriptor.type == ParameterType.PARAMETER_STRING:
        value = string_value(text)
    else:
        value = widened(parse_value(text), descriptor.type)
    response = graph.call(SetParameters, _service(node, "set_parameters"),
                          SetParameters.Request(parameters=[Parameter(name=name, value=value)]),
                          timeout)
    if len(response.results) != 1:
        raise ParamError(f"Setting parameter failed: {node} answered {len(response.results)} "
                         "results for one parameter")
    return response.results[0]


def file_parameters(path: str, node: str, use_wildcard: bool) -> list:
    """
    Return the ``Parameter`` messages a params file gives ``node``, in the file's order.

    Raises
    ------
    ParamError
        When the file cannot be read or is not a ROS params file.

    """
    try:
        found = parameter_dict_from_yaml_file(path, use_wildcard, target_nodes=[node])
    except FileNotFoundError:
        raise ParamError(f"no params file {path}") from None
    except (OSError, RuntimeError, yaml.YAMLError, TypeError, ValueError) as exc:
        raise ParamError(f"cannot load {path}: {exc}") from None
    return list(found.values())


def set_parameters(graph: GraphNode, node: str, parameters: list, timeout: float) -> list:
    """Send ``parameters`` in one ``set_parameters`` call; one ``SetParametersResult`` each."""
    response = graph.call(SetParameters, _service(node, "set_parameters"),
                          SetParameters.Request(parameters=parameters), timeout)
    if len(response.results) != len(parameters):
        raise ParamError(f"{node} answered {len(response.results)} results for "
                         f"{len(parameters)} parameters")
    return list(response.results)


def load_lines(names: list[str], results: list) -> tuple[list[str], list[str]]:
    """Return what `ros2 param load` prints: the lines of stdout and those of stderr."""
    done, failed = [], []
    for name, result in zip(names, results):
        reason = f": {result.reason}" if result.reason else ""
        if result.successful:
            done.append(f"Set parameter {name} successful{reason}")
        else:
            failed.append(f"Set parameter {name} failed{reason}")
    return done, failed


# ---------------------------------------------------------------- verbs

def run_list(graph: GraphNode, args) -> int:
    if args.node is None:
        graph.spin_for(args.spin_time)
        nodes = graph.node_names()
        if not nodes:
            raise ParamError(f"no nodes seen in {args.spin_time:g} s")
    else:
        nodes = [args.node]
        _find_node(graph, args.node, args.timeout)
    for node in nodes:
        try:
            names = list_names(graph, node, args.timeout)
        except GraphError as exc:
            if args.node is not None:
                raise
            print(f"{node}: {exc}", file=sys.stderr, flush=True)
            continue
        if args.node is None:
            print(f"{node}:")
        types = {}
        if args.param_type and names:
            types = {d.name: TYPE_NAMES.get(d.type, d.type)
                     for d in describe(graph, node, names, args.timeout)}
        for name in names:
            print(f"  {name} (type: {types[name]})" if args.param_type else f"  {name}",
                  flush=True)
    return 0


def run_get(graph: GraphNode, args) -> int:
    _find_node(graph, args.node, args.timeout)
    value, = get_values(graph, args.node, [args.name], args.timeout)
    print(format_get(value, args.hide_type), flush=True)
    return 0


def run_set(graph: GraphNode, args) -> int:
    _find_node(graph, args.node, args.timeout)
    result = set_value(graph, args.node, args.name, args.value, args.timeout)
    if result.successful:
        print("Set parameter successful" + (f": {result.reason}" if result.reason else ""),
              flush=True)
        return 0
    raise ParamError("Setting parameter failed" + (f": {result.reason}" if result.reason else ""))


def run_describe(graph: GraphNode, args) -> int:
    _find_node(graph, args.node, args.timeout)
    for descriptor in describe(graph, args.node, args.names, args.timeout):
        print(format_descriptor(descriptor), flush=True)
    return 0


def run_dump(graph: GraphNode, args) -> int:
    _find_node(graph, args.node, args.timeout)
    names = list_names(graph, args.node, args.timeout)
    values = get_values(graph, args.node, names, args.timeout) if names else []
    text = dump_text(args.node, {n: python_value(v) for n, v in zip(names, values)})
    sys.stdout.write(text)
    sys.stdout.flush()
    return 0


def run_load(graph: GraphNode, args) -> int:
    parameters = file_parameters(args.parameter_file, args.node, not args.no_use_wildcard)
    if not parameters:
        raise ParamError(f"{args.parameter_file} sets nothing for {args.node} (no section "
                         f"{args.node}:" + ("" if args.no_use_wildcard else " or /**:") + ")")
    _find_node(graph, args.node, args.timeout)
    known = {d.name: d for d in describe_known(graph, args.node, args.timeout)}
    for parameter in parameters:
        if parameter.name in known:
            parameter.value = widened(parameter.value, known[parameter.name].type)
    done, failed = load_lines([p.name for p in parameters],
                              set_parameters(graph, args.node, parameters, args.timeout))
    for line in done:
        print(line, flush=True)
    for line in failed:
        print(line, file=sys.stderr, flush=True)
    return 1 if failed else 0


def describe_known(graph: GraphNode, node: str, timeout: float) -> list:
    """Return the descriptors of every parameter ``node`` declares."""
    names = list_names(graph, node, timeout)
    return describe(graph, node, names, timeout) if names else []


def run_delete(graph: GraphNode, args) -> int:
    _find_node(graph, args.node, args.timeout)
    known = list_names(graph, args.node, args.timeout)
    if args.name not in known:  # rclpy's own answer names no parameter: name it and the closest
        raise ParamError(unknown_parameter(args.node, args.name, known))
    unset = Parameter(name=args.name, value=ParameterValue(type=ParameterType.PARAMETER_NOT_SET))
    result, = set_parameters(graph, args.node, [unset], args.timeout)
    reason = f": {result.reason}" if result.reason else ""
    if result.successful:
        print(f"Deleted parameter successfully{reason}", flush=True)
        return 0
    print(f"Deleting parameter failed{reason}", file=sys.stderr, flush=True)
    return 1


# ---------------------------------------------------------------- command line

def _node_name(text: str) -> str:
    try:
        return absolute_node_name(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pam param", description=__doc__.strip().splitlines()[0])
    verbs = parser.add_subparsers(dest="verb",
                                  metavar="{list,get,set,describe,dump,load,delete}")
    verbs.required = True

    def verb(name: str, help_: str, run):
        sub = verbs.add_parser(name, help=help_)
        sub.set_defaults(run=run)
        sub.add_argument("--timeout", type=_positive, default=DEFAULT_TIMEOUT, metavar="S",
                         help="wait this long for the node, then for each answer "
                              f"(default {DEFAULT_TIMEOUT:g} s)")
        return sub

    p_list = verb("list", "names of a node's parameters (every node's without NODE)", run_list)
    p_list.add_argument("node", nargs="?", type=_node_name, help="node name, e.g. /tracker")
    p_list.add_argument("--param-type", action="store_true", help="print each parameter's type")
    p_list.add_argument("--spin-time", type=_positive, default=2.0, metavar="S",
                        help="without NODE: seconds of discovery before listing (default 2)")

    p_get = verb("get", "a parameter's value", run_get)
    p_get.add_argument("node", type=_node_name)
    p_get.add_argument("name")
    p_get.add_argument("--hide-type", action="store_true", help="print the value only")

    p_set = verb("set", "set a parameter on the running node", run_set)
    p_set.add_argument("node", type=_node_name)
    p_set.add_argument("name")
    p_set.add_argument("value", help="YAML: 0.01 (double), 1 (integer), true, [1.0, 2.0], text")

    p_describe = verb("describe", "type, description and constraints of parameters",
                      run_describe)
    p_describe.add_argument("node", type=_node_name)
    p_describe.add_argument("names", nargs="+", metavar="name")

    p_dump = verb("dump", "every parameter as a params file (--params-file loads it)", run_dump)
    p_dump.add_argument("node", type=_node_name)

    p_load = verb("load", "set the values a params file gives the node", run_load)
    p_load.add_argument("node", type=_node_name)
    p_load.add_argument("parameter_file", help="ROS params file (what `pam param dump` writes)")
    p_load.add_argument("--no-use-wildcard", action="store_true",
                        help="do not load the file's /** section into the node")

    p_delete = verb("delete", "undeclare a parameter (the node may refuse)", run_delete)
    p_delete.add_argument("node", type=_node_name)
    p_delete.add_argument("name")
    return parser


def _stop_on_signal(_signum, _frame):
    raise KeyboardInterrupt


def main(argv: list[str]) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for usage errors
        return int(exc.code or 0)
    signal.signal(signal.SIGINT, _stop_on_signal)
    signal.signal(signal.SIGTERM, _stop_on_signal)
    try:
        with GraphNode("param") as graph:
            return args.run(graph, args)
    except (ParamError, GraphError) as exc:
        text = str(exc)
        # set and delete fail with ros2's words; the other verbs name themselves
        failed = {"set": "Setting parameter failed", "delete": "Deleting parameter failed"}
        lead = failed.get(args.verb)
        if lead is None:
            text = f"pam param {args.verb}: {text}"
        elif not text.startswith(lead):
            text = f"{lead}: {text}"
        print(text, file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        return 130
