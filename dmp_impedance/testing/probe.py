"""An in-process rclpy node on its own context: subscriptions, services and parameters from a
test or a benchmark, spun on the caller's thread (or, once asked, on a thread of its own)."""
from __future__ import annotations

import threading
import time
from typing import Any, Callable


class ProbeNode:
    """A node with its own rclpy context (so tests never share the global one) and executor.

    :meth:`record` subscribes and keeps what arrives; other subscriptions and publishers go on
    :attr:`node`. :meth:`spin` / :meth:`spin_until` run the callbacks on the caller's thread,
    unless :meth:`spin_in_background` started a thread that spins until :meth:`close`.
    ``use_sim_time`` makes :attr:`node`'s clock follow ``/clock``. ``events``: spin rclpy's
    EventsExecutor (default); False for callbacks that take the message info, which rclpy
    7.1.6's EventsExecutor cannot call ("SystemError: null argument to internal routine").
    """

    def __init__(self, name: str, domain: int | None = None, use_sim_time: bool = False,
                 events: bool = True) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor
        from rclpy.parameter import Parameter

        self.rclpy = rclpy
        self.context = rclpy.Context()
        if domain is None:
            rclpy.init(context=self.context)
        else:
            rclpy.init(context=self.context, domain_id=domain)
        overrides = [Parameter("use_sim_time", value=True)] if use_sim_time else []
        self.node = rclpy.create_node(name, context=self.context, parameter_overrides=overrides)
        # rclpy's EventsExecutor (C++ event queue) when spun on the caller's thread: probes take
        # 1 kHz streams, and the SingleThreadedExecutor rebuilds its wait set in Python for every
        # callback (:meth:`spin_in_background` swaps it for one)
        self.ex: Any = (EventsExecutor if events else SingleThreadedExecutor)(context=self.context)
        self.ex.add_node(self.node)
        #: held while :meth:`record` appends: take it to read a consistent snapshot of several
        #: recordings while the node spins in the background
        self.lock = threading.Lock()
        self._spinner: threading.Thread | None = None
        self._clients: dict[tuple[Any, str], Any] = {}

    def record(self, msg_type: Any, topic: str, qos: Any, convert: Callable[[Any], Any] | None = None,
               keep: int | None = None) -> list:
        """Subscribe to ``topic`` and return the list that every message (or ``convert(msg)``)
        is appended to, in arrival order, under :attr:`lock`. With ``keep``, once the list
        holds more than ``keep`` items the oldest third of ``keep`` is dropped (long runs)."""
        store: list = []

        def add(msg: Any) -> None:
            item = msg if convert is None else convert(msg)
            with self.lock:
                store.append(item)
                if keep is not None and len(store) > keep:
                    del store[:keep // 3]

        self.node.create_subscription(msg_type, topic, add, qos)
        return store

    def spin_in_background(self) -> None:
        """Spin on a daemon thread from now until :meth:`close`, for callers that sleep or
        publish on their own thread while messages keep arriving; :meth:`spin_until`,
        :meth:`spin` and :meth:`call` then wait instead of spinning."""
        # a SingleThreadedExecutor here: with rclpy's EventsExecutor.spin() on a second thread the
        # caller's thread stopped running (rclpy 7.1.6: nothing was recorded, close() hung)
        from rclpy.executors import SingleThreadedExecutor

        self.ex.remove_node(self.node)
        self.ex.shutdown()
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self._spinner = threading.Thread(target=self.ex.spin, daemon=True)
        self._spinner.start()

    def spin_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``cond()`` holds (True) or ``timeout`` s pass (False)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self._spinner is not None:
                if cond():
                    return True
                time.sleep(0.01)
                continue
            self.ex.spin_once(timeout_sec=0.02)
            if cond():
                return True
        return False

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> None:
        """Spin for ``seconds``, or until ``until()`` holds."""
        self.spin_until(until if until is not None else (lambda: False), seconds)

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 20.0) -> Any:
        """Call the service ``name`` and return its response (AssertionError if it does not
        answer within ``timeout`` s). The client is made once per service and kept."""
        cli = self._clients.get((srv_type, name))
        if cli is None:
            cli = self._clients[(srv_type, name)] = self.node.create_client(srv_type, name)
        assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        fut = cli.call_async(request)
        assert self.spin_until(fut.done, timeout), f"{name} did not answer"
        return fut.result()

    def set_params(self, node: str, **values: Any) -> list:
        """``set_parameters`` on ``/<node>``: the list of SetParametersResult."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        return self.call(SetParameters, f"/{node}/set_parameters", req).results

    def get_params(self, node: str, *names: str, timeout: float = 20.0) -> list:
        """``get_parameters`` on ``/<node>``: the values as Python objects."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        res = self.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=list(names)),
                        timeout)
        return [parameter_value_to_python(v) for v in res.values]

    def close(self) -> None:
        self.ex.shutdown()
        if self._spinner is not None:
            self._spinner.join(timeout=2.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "ProbeNode":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
