"""Fewer waitables: the QoS-event handlers rclpy adds to every publisher and subscription.

rclpy gives each publisher and subscription two default event handlers ("incompatible QoS",
"incompatible type") that log a warning; each is a waitable of its own. rclpy's Python
executor rebuilds its wait set from every waitable on every wake-up and then looks each one
up in a list, so with ~25 of them and ~1000 wake-ups a second (the samples, the states, the
action traffic) they were a tenth of ff_control's CPU. :func:`drop_default_handlers`
removes them from a node built; a handler asked for explicitly is passed in ``keep``.
"""

from __future__ import annotations

from rclpy.node import Node


def drop_default_handlers(node: Node, keep=()) -> int:
    """Remove the QoS-event handlers of the node's publishers and subscriptions.

    Args:
        node: a node whose publishers and subscriptions exist.
        keep: publishers or subscriptions whose handlers stay.

    Returns:
        The number of handlers removed.
    """
    removed = 0
    for entity in (*node.publishers, *node.subscriptions):
        if any(entity is k for k in keep):
            continue
        for handler in entity.event_handlers:
            node.remove_waitable(handler)
            handler.destroy()
            removed += 1
        # destroy_publisher/destroy_subscription remove what is listed here.
        entity.event_handlers = []
    return removed
