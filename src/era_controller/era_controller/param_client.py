"""Set and get another node's parameters, as ``ros2 param`` does.

    era param set /policy_node policy pd
    era param get /policy_node policy

For machines without ros2cli; in a full ROS 2 install ``ros2 param set``
talks to the same parameter services. Values are parsed like ``ros2 param``
does (YAML scalars: ``3`` is an int, ``3.0`` a float, ``true`` a bool, the
rest strings).
"""

from __future__ import annotations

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


def _wait(executor, future, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not future.done():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
        executor.spin_once(timeout_sec=0.02)
    return future.result()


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


def set_parameter(node, executor, target: str, name: str, value: Any, timeout: float = 10.0):
    """Set ``name`` on node ``target``; return (successful, reason), rclpy's
    refusals in words (:func:`readable_reason`).

    ``node`` is any node of ours spun by ``executor`` (it hosts the client).
    """
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, target)
    try:
        if not client.wait_for_services(timeout_sec=timeout):
            raise TimeoutError(f"parameter services of {target} not available after {timeout:.1f} s")
        future = client.set_parameters([Parameter(name, value=value)])
        response = _wait(executor, future, timeout, f"set {target} {name}")
        result = response.results[0]
        ok = bool(result.successful)
        return ok, result.reason if ok else readable_reason(result.reason, target, name, value)
    finally:
        client.destroy() if hasattr(client, "destroy") else None


def get_parameter(node, executor, target: str, name: str, timeout: float = 10.0):
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, target)
    if not client.wait_for_services(timeout_sec=timeout):
        raise TimeoutError(f"parameter services of {target} not available after {timeout:.1f} s")
    response = _wait(executor, client.get_parameters([name]), timeout, f"get {target} {name}")
    if not response.values:
        raise KeyError(f"{target} has no parameter {name}")
    return parameter_value_to_python(response.values[0])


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
    from rclpy.node import Node

    from era_sim.rosutil import close_node, make_executor

    rclpy.init()
    node = Node(f"era_param_{os.getpid()}")
    executor = make_executor()
    executor.add_node(node)
    try:
        if args.param_cmd == "set":
            from .policy_node import BACKGROUND_LOAD

            value = parse_value(args.value)
            ok, reason = set_parameter(node, executor, args.node, args.name, value, args.timeout)
            if ok:
                print("Set parameter successful")
                return 0
            if reason.startswith(BACKGROUND_LOAD):
                # policy_node sets it itself once the policy has loaded: wait for that
                deadline = time.monotonic() + args.timeout
                while time.monotonic() < deadline:
                    if get_parameter(node, executor, args.node, args.name, args.timeout) == value:
                        print("Set parameter successful (loaded in the background)")
                        return 0
                    _spin_for(executor, 0.1)
                reason = f"still loading after {args.timeout:g} s ({reason})"
            print(f"Setting parameter failed: {reason}", file=sys.stderr)
            return 1
        print(get_parameter(node, executor, args.node, args.name, args.timeout))
        return 0
    except (TimeoutError, KeyError) as exc:
        print(f"era param: {exc}", file=sys.stderr)
        return 1
    finally:
        close_node(executor, node)
        rclpy.shutdown()
