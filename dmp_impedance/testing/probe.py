"""An in-process rclpy node on its own context: subscriptions, services and parameters from a
test or a benchmark, spun on the caller's thread."""
from __future__ import annotations

import time
from typing import Any, Callable


class ProbeNode:
    """A node with its own rclpy context (so tests never share the global one) and executor.

    Create subscriptions on :attr:`node`; :meth:`spin` / :meth:`spin_until` run the callbacks.
    """

    def __init__(self, name: str, domain: int | None = None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        if domain is None:
            rclpy.init(context=self.context)
        else:
            rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.context)
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)

    def spin_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``cond()`` holds (True) or ``timeout`` s pass (False)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)
            if cond():
                return True
        return False

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> None:
        """Spin for ``seconds``, or until ``until()`` holds."""
        self.spin_until(until if until is not None else (lambda: False), seconds)

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 20.0) -> Any:
        """Call the service ``name`` and return its response (AssertionError if it does not answer)."""
        cli = self.node.create_client(srv_type, name)
        assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        fut = cli.call_async(request)
        self.ex.spin_until_future_complete(fut, timeout_sec=timeout)
        assert fut.done(), f"{name} did not answer"
        return fut.result()

    def set_params(self, node: str, **values: Any) -> list:
        """``set_parameters`` on ``/<node>``: the list of SetParametersResult."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        return self.call(SetParameters, f"/{node}/set_parameters", req).results

    def get_params(self, node: str, *names: str) -> list:
        """``get_parameters`` on ``/<node>``: the values as Python objects."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        res = self.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=list(names)))
        return [parameter_value_to_python(v) for v in res.values]

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)

    def __enter__(self) -> "ProbeNode":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
