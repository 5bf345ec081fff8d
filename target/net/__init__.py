"""The target's Zenoh transport: :class:`TargetNode` and the :class:`TargetService` it serves."""

from hapticbox.target.net.node import NodeStats, TargetNode, TargetService

__all__ = ["NodeStats", "TargetNode", "TargetService"]
