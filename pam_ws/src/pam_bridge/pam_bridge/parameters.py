"""
Other nodes' parameters through their standard services, for the parameters capability.

Each node offers ``/NODE/list_parameters``, ``/NODE/get_parameters`` and
``/NODE/set_parameters`` (rcl_interfaces); rclpy's ``AsyncParameterClient`` calls them.
Everything runs on one worker thread that owns a helper node and its executor: jobs from
the WebSocket side are queued and answered through ``concurrent.futures`` futures;
``/parameter_events`` (subscribed on first use) reports changes made by anyone.
A node that does not answer within ``timeout`` is reported, not waited for again.
"""

from __future__ import annotations

import concurrent.futures
import queue
import threading
from typing import Callable

from rcl_interfaces.msg import ParameterEvent
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_parameter_events
from rcl_interfaces.msg import Parameter as ParameterMsg

from pam_bridge import parameter_values as pv

SPIN_PERIOD = 0.5  # s at most between looks at stop; a job wakes the worker at once


class ParameterWorker:
    """
    Get and set parameters of any node; report parameter events.

    Parameters
    ----------
    node : rclpy.node.Node
        The bridge node (context, name; its own nodes are left out of "all parameters").
    timeout : float
        s to wait for one node's answer.
    on_event : callable
        ``on_event(entries)`` with parameterValues entries of changed parameters; called
        on the worker thread.

    """

    def __init__(self, node: Node, timeout: float, on_event: Callable[[list[dict]], None]):
        self._helper = Node(
            f"{node.get_name()}_parameters",
            namespace=node.get_namespace(),
            context=node.context,
            start_parameter_services=False,
        )
        self._own = {node.get_fully_qualified_name()}
        self._timeout = timeout
        self._on_event = on_event
        self._clients: dict[str, AsyncParameterClient] = {}
        # nodes that did not answer a listing: left out of later "all parameters" requests (as
        # foxglove_bridge does), so one stuck node does not stall every client's panel
        self._unresponsive: set[str] = set()
        self._events = None
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(self._helper)
        self._wake = self._helper.create_guard_condition(lambda: None)
        self._thread = threading.Thread(target=self._run, name="bridge-parameters", daemon=True)

    def start(self) -> "ParameterWorker":
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._helper.context.ok():
            self._wake.trigger()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self._executor.shutdown(timeout_sec=0.5)
        self._helper.destroy_node()

    # -- any thread: jobs ------------------------------------------------------------
    def submit(self, fn, *args) -> concurrent.futures.Future:
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._jobs.put((fn, args, future))
        self._wake.trigger()
        return future

    def get(self, names: list[str]) -> concurrent.futures.Future:
        """-> (entries, problems): parameterValues entries and one line per failure."""
        return self.submit(self._get, list(names))

    def set(self, entries: list[dict]) -> concurrent.futures.Future:
        """-> (entries after the set, problems) for setParameters entries."""
        return self.submit(self._set, list(entries))

    def watch_events(self) -> concurrent.futures.Future:
        return self.submit(self._watch_events)

    # -- the worker thread -------------------------------------------------------------
    def _run(self) -> None:
        context = self._helper.context
        while not self._stop.is_set() and context.ok():
            try:
                self._executor.spin_once(timeout_sec=SPIN_PERIOD)
            except Exception:  # noqa: BLE001 - a shut-down context while stopping
                if not context.ok() or self._stop.is_set():
                    return
                raise
            while True:
                try:
                    fn, args, future = self._jobs.get_nowait()
                except queue.Empty:
                    break
                if not future.set_running_or_notify_cancel():
                    continue
                try:
                    future.set_result(fn(*args))
                except Exception as exc:  # noqa: BLE001 - handed to the waiting side
                    future.set_exception(exc)

    def _client(self, node_name: str) -> AsyncParameterClient:
        client = self._clients.get(node_name)
        if client is None:
            client = AsyncParameterClient(self._helper, node_name)
            self._clients[node_name] = client
        return client

    def _wait(self, future):
        self._executor.spin_until_future_complete(future, timeout_sec=self._timeout)
        if not future.done():
            future.cancel()
            return None
        return future.result()

    def _ready(self, node_name: str) -> AsyncParameterClient | None:
        client = self._client(node_name)
        if not client.wait_for_services(timeout_sec=self._timeout):
            return None
        return client

    def parameter_nodes(self) -> list[str]:
        """Fully qualified names of the nodes that offer parameter services, but the bridge."""
        found = []
        for name, namespace in self._helper.get_node_names_and_namespaces():
            fqn = (namespace.rstrip("/") + "/" + name) if namespace != "/" else "/" + name
            if fqn in self._own or fqn in self._unresponsive:
                continue
            services = {
                s for s, _ in self._helper.get_service_names_and_types_by_node(name, namespace)
            }
            if {f"{fqn}/list_parameters", f"{fqn}/get_parameters"} <= services:
                found.append(fqn)
        return sorted(set(found))

    def _values(self, node_name: str, names: list[str]):
        """Return the ParameterValues of ``names`` on the node, or None when it does not answer."""
        client = self._ready(node_name)
        if client is None:
            return None
        response = self._wait(client.get_parameters(names))
        return None if response is None else list(response.values)

    def _declared(self, node_name: str, params: list[str]):
        """
        Return (values of the declared ones, declared names, undeclared names) of ``params``.

        A node's get_parameters answers nothing at all when one name is not declared, so
        the names are split by its list of parameters first. None when it does not answer.
        """
        values = self._values(node_name, params)
        if values is None:
            return None
        if len(values) == len(params):
            return values, list(params), []
        listed = self._wait(self._client(node_name).list_parameters([], 0))
        if listed is None:
            return None
        names = set(listed.result.names)
        declared = [p for p in params if p in names]
        missing = [p for p in params if p not in names]
        values = self._values(node_name, declared) if declared else []
        if values is None or len(values) != len(declared):
            return None
        return values, declared, missing

    @staticmethod
    def _not_declared(node_name: str, missing: list[str], what: str) -> str:
        names = ", ".join(pv.join_name(node_name, p) for p in missing)
        return f"{names}: not found on {node_name}, which has no such parameter ({what})"

    def _get(self, names: list[str]) -> tuple[list[dict], list[str]]:
        problems: list[str] = []
        by_node: dict[str, list[str]] = {}
        if names:
            for full in names:
                try:
                    node_name, param = pv.split_name(full)
                except ValueError as exc:
                    problems.append(str(exc))
                    continue
                by_node.setdefault(node_name, []).append(param)
        else:
            for node_name in self.parameter_nodes():
                client = self._ready(node_name)
                listed = None if client is None else self._wait(client.list_parameters([], 0))
                if listed is None:
                    self._unresponsive.add(node_name)
                    problems.append(
                        f"{node_name} did not list its parameters within "
                        f"{self._timeout:g} s: left out of 'all parameters' from now on"
                    )
                    continue
                by_node[node_name] = sorted(listed.result.names)
        entries = []
        for node_name, params in by_node.items():
            if not params:
                continue
            found = self._declared(node_name, params)
            if found is None:
                problems.append(
                    f"{node_name} did not answer for its parameters within {self._timeout:g} s"
                )
                continue
            values, declared, missing = found
            if missing:
                problems.append(self._not_declared(node_name, missing, "not declared"))
            entries += [pv.to_ws(pv.join_name(node_name, p), v) for p, v in zip(declared, values)]
        return entries, problems

    def _set(self, entries: list[dict]) -> tuple[list[dict], list[str]]:
        problems: list[str] = []
        by_node: dict[str, list[tuple[str, dict]]] = {}
        for entry in entries:
            try:
                node_name, param = pv.split_name(entry["name"])
            except ValueError as exc:
                problems.append(str(exc))
                continue
            by_node.setdefault(node_name, []).append((param, entry))
        after = []
        for node_name, items in by_node.items():
            params = [p for p, _ in items]
            found = self._declared(node_name, params)
            if found is None:
                problems.append(
                    f"{node_name} did not answer within {self._timeout:g} s: "
                    f"{', '.join(params)} not set"
                )
                continue
            current, params, missing = found
            if missing:  # declaring parameters is not what a set may do: refused, not created
                problems.append(self._not_declared(node_name, missing, "not set"))
            by_name = dict(items)
            requests = []
            for param, now in zip(params, current):
                entry = by_name[param]
                try:
                    value = pv.from_ws(entry, now.type)
                except ValueError as exc:
                    problems.append(str(exc))
                    continue
                requests.append(ParameterMsg(name=param, value=value))
            if requests:
                response = self._wait(self._client(node_name).set_parameters(requests))
                if response is None:
                    problems.append(
                        f"{node_name} did not answer the set within {self._timeout:g} s"
                    )
                else:
                    for request, result in zip(requests, response.results):
                        if not result.successful:
                            problems.append(
                                f"{pv.join_name(node_name, request.name)}: {node_name} "
                                f"refused the set: {result.reason or 'no reason given'}"
                            )
            values = self._values(node_name, params)
            if values is not None:
                after += [pv.to_ws(pv.join_name(node_name, p), v) for p, v in zip(params, values)]
        return after, problems

    def _watch_events(self) -> bool:
        if self._events is None:
            self._events = self._helper.create_subscription(
                ParameterEvent,
                "/parameter_events",
                self._on_parameter_event,
                qos_profile_parameter_events,
            )
        return True

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        if event.node in self._own:
            return
        entries = [
            pv.to_ws(pv.join_name(event.node, p.name), p.value)
            for p in (*event.new_parameters, *event.changed_parameters)
        ]
        entries += [{"name": pv.join_name(event.node, p.name)} for p in event.deleted_parameters]
        if entries:
            self._on_event(entries)
