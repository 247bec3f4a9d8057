"""Set and get another node's parameters, as ``ros2 param`` does.

    era param set /policy_node policy pd
    era param get /policy_node policy

For machines without ros2cli; in a full ROS 2 install ``ros2 param set``
talks to the same parameter services. Values are parsed like ``ros2 param``
does (YAML scalars: ``3`` is an int, ``3.0`` a float, ``true`` a bool, the
rest strings).
"""

from __future__ import annotations

import math
import os
import re
import sys
import time
from typing import Any

import yaml


def parse_value(text: str) -> Any:
    """A command-line value as ``ros2 param set`` reads it (YAML scalar)."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if value is None:
        return text
    if isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, list) and value and all(isinstance(v, type(value[0])) for v in value):
        return value
    return text


def _spin_for(executor, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)


_WRONG_TYPE = re.compile(r"Wrong parameter type, expected '(\d+)' got '(\d+)'")


def readable_reason(reason: str, target: str, name: str, value: Any) -> str:
    """rclpy's refusals in words: its type mismatch names the types by number
    ("expected '2' got '4'"), its undeclared parameter lists nothing."""
    from rclpy.parameter import Parameter

    def type_name(code: str) -> str:
        try:
            return Parameter.Type(int(code)).name.lower().replace("_", " ")
        except ValueError:
            return f"type {code}"
    def a(word: str) -> str:
        return f"{'an' if word[:1] in 'aeiou' else 'a'} {word}"
    m = _WRONG_TYPE.match(reason)
    if m:
        return (f"{name} takes {a(type_name(m.group(1)))}, got {a(type_name(m.group(2)))} ({value!r:.60}) "
                f"[{reason}]")
    if reason.startswith("Invalid access to undeclared parameter"):
        return f"{target} has no parameter {name!r} [{reason}]"
    return reason


class ParameterClient:
    """Another node's ``get_parameters`` and ``set_parameters`` services, from
    ``node`` (any node of ours spun by ``executor``), one client each for as
    long as it is open (:meth:`close` destroys them).

    A get that has no answer after :attr:`ATTEMPT_S` is sent again, until its
    timeout: a request or its reply can be lost where the server has not yet
    matched a new client's endpoints when it answers (rmw checks only that
    the server is there: ros2/rmw_cyclonedds#74, the same race on every rmw),
    and a stress run of `era param set` on a loaded machine waited out its
    whole 30 s on one lost get (2 of 6 runs). A late answer to an earlier
    request is taken too. A set is sent once (it stays exposed to that race):
    policy_node refuses a second while the first is loading."""

    #: seconds a get waits for its reply before it is sent again
    ATTEMPT_S = 2.0

    def __init__(self, node, executor, target: str) -> None:
        from rcl_interfaces.srv import GetParameters, SetParameters

        self.node, self.executor, self.target = node, executor, target
        base = target.rstrip("/")
        self._get = node.create_client(GetParameters, f"{base}/get_parameters")
        self._set = node.create_client(SetParameters, f"{base}/set_parameters")
        #: requests sent by the last set or get (2 or more: an earlier one had no answer)
        self.attempts = 0

    def close(self) -> None:
        for c in (self._get, self._set):
            self.node.destroy_client(c)

    def __enter__(self) -> "ParameterClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _ready(self, client, deadline: float, timeout: float) -> None:
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise TimeoutError(f"parameter services of {self.target} not available after {timeout:.1f} s")
            self.executor.spin_once(timeout_sec=0.02)

    def _answer(self, futures: list, deadline: float):
        """The first reply to any of ``futures`` (a slow answer to an earlier
        request counts too), or None when ``deadline`` passes first."""
        while True:
            for f in futures:
                if f.done():
                    return f.result()
            if time.monotonic() > deadline:
                return None
            self.executor.spin_once(timeout_sec=0.02)

    def _call(self, client, request, timeout: float, attempt: float):
        """The reply to ``request``, sent again after each ``attempt`` seconds
        without one, or None after ``timeout``; no request stays pending."""
        deadline = time.monotonic() + timeout
        self._ready(client, deadline, timeout)
        sent: list = []
        try:
            while True:
                now = time.monotonic()
                if now > deadline:
                    return None
                sent.append(client.call_async(request))
                response = self._answer(sent, min(deadline, now + attempt))
                if response is not None:
                    return response
        finally:
            self.attempts = len(sent)
            for f in sent:                        # answered or not: none is waited for any more
                client.remove_pending_request(f)

    def set(self, name: str, value: Any, timeout: float = 10.0):
        """Set ``name`` (one request); return (successful, reason), rclpy's
        refusals in words (:func:`readable_reason`)."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        response = self._call(self._set, request, timeout, attempt=math.inf)
        if response is None:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for set {self.target} {name}")
        result = response.results[0]
        ok = bool(result.successful)
        return ok, result.reason if ok else readable_reason(result.reason, self.target, name, value)

    def get(self, name: str, timeout: float = 10.0):
        """The value of ``name`` (KeyError where the node has none)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        response = self._call(self._get, GetParameters.Request(names=[name]), timeout, attempt=self.ATTEMPT_S)
        if response is None:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for get {self.target} {name} "
                               f"({self.attempts} requests, none answered)")
        if not response.values:
            raise KeyError(f"{self.target} has no parameter {name}")
        return parameter_value_to_python(response.values[0])


def set_parameter(node, executor, target: str, name: str, value: Any, timeout: float = 10.0):
    """Set ``name`` on node ``target`` (:meth:`ParameterClient.set`)."""
    with ParameterClient(node, executor, target) as client:
        return client.set(name, value, timeout)


def get_parameter(node, executor, target: str, name: str, timeout: float = 10.0):
    """The value of ``name`` on node ``target`` (:meth:`ParameterClient.get`)."""
    with ParameterClient(node, executor, target) as client:
        return client.get(name, timeout)


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("param", help="set or get a running node's parameter (like ros2 param)")
    sub = p.add_subparsers(dest="param_cmd", required=True)
    s = sub.add_parser("set", help="set a parameter: era param set /policy_node policy pd")
    s.add_argument("node")
    s.add_argument("name")
    s.add_argument("value")
    s.add_argument("--timeout", type=float, default=10.0)
    g = sub.add_parser("get", help="get a parameter: era param get /policy_node policy")
    g.add_argument("node")
    g.add_argument("name")
    g.add_argument("--timeout", type=float, default=10.0)
    p.set_defaults(func=run_param_command)


def run_param_command(args) -> int:
    from era_sim.dds import prepare_process

    prepare_process()  # DDS on loopback, before our participant exists
    import rclpy
    from rclpy.exceptions import NameValidationException
    from rclpy.node import Node

    from era_sim.rosutil import close_node, make_executor

    rclpy.init()
    node = Node(f"era_param_{os.getpid()}")
    executor = make_executor()
    executor.add_node(node)
    client = None
    try:
        client = ParameterClient(node, executor, args.node)
        if args.param_cmd == "set":
            from .policy_node import BACKGROUND_LOAD

            value = parse_value(args.value)
            ok, reason = client.set(args.name, value, args.timeout)
            if ok:
                print("Set parameter successful")
                return 0
            if reason.startswith(BACKGROUND_LOAD):
                # policy_node sets it itself once the policy has loaded: wait for that
                deadline = time.monotonic() + args.timeout
                while time.monotonic() < deadline:
                    if client.get(args.name, max(deadline - time.monotonic(), 0.1)) == value:
                        print("Set parameter successful (loaded in the background)")
                        return 0
                    _spin_for(executor, 0.1)
                reason = f"still loading after {args.timeout:g} s ({reason})"
            print(f"Setting parameter failed: {reason}", file=sys.stderr)
            return 1
        print(client.get(args.name, args.timeout))
        return 0
    except (TimeoutError, KeyError) as exc:
        print(f"era param: {exc}", file=sys.stderr)
        return 1
    except NameValidationException as exc:      # a node name no service can have
        print(f"era param: {args.node!r} is not a node name: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    finally:
        if client is not None:
            client.close()
        close_node(executor, node)
        rclpy.shutdown()
