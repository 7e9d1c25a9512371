"""Small helpers for tests that talk to nodes over DDS."""
from __future__ import annotations

import time

from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter


def spin_until(node, predicate, timeout: float) -> bool:
    """Spin ``node`` until ``predicate()`` holds or ``timeout`` seconds pass."""
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.05)
        return predicate()
    finally:
        executor.remove_node(node)




def call_service(node, client, request, timeout: float):
    """Call ``client`` until it answers or ``timeout`` s pass; return the response.

    A reply sent before the server has matched our reply reader is lost (a known DDS
    service race), so the request is sent again every few seconds.
    """
    assert spin_until(node, client.service_is_ready, timeout), f"no service {client.srv_name}"
    deadline = time.monotonic() + timeout
    while True:
        future = client.call_async(request)
        if spin_until(node, future.done, min(5.0, max(0.1, deadline - time.monotonic()))):
            return future.result()
        client.remove_pending_request(future)
        assert time.monotonic() < deadline, f"{client.srv_name} did not answer"


def set_parameters(node, target: str, values: dict, timeout: float = 30.0) -> list:
    """Set parameters of the node ``target`` (``/ns/name``) through its standard service.

    Returns the SetParametersResult of each, in order.
    """
    client = node.create_client(SetParameters, f"{target}/set_parameters")
    try:
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()
                                                    for name, value in values.items()])
        return list(call_service(node, client, request, timeout).results)
    finally:
        node.destroy_client(client)
