"""The ROS ``policy_node`` with the ``peer:`` specs registered.

``policies/__init__`` does not import this package, so a plain
``policy_node`` does not know ``peer:...`` specs; run it through here:

    python -m era_controller.peers.policy_node_main --ros-args -p policy:=peer:dqn:runs/peers/dqn_n5/best -p n:=5

(or ``import era_controller.peers`` in any process before ``load_policy``).
"""
from __future__ import annotations

import sys

from . import _register  # noqa: F401  (registering happens on package import)


def main(args=None) -> int:
    from ..policy_node import main as node_main
    return node_main(args)


if __name__ == "__main__":
    sys.exit(main())
