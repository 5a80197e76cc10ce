"""Refuse lifecycle transitions that are invalid from the current state, instead of dying on them.

The rclpy of the Jazzy wheels in use raises ``RCLError`` out of the ``change_state`` service callback when a request
names a transition that the current state does not offer (``configure`` sent to an *active* node): the executor
re-raises it and the process exits 1 (ros2/rclpy issue 1209, fixed upstream by PR 1319, which catches the error and
answers ``success=False``). Anyone on the domain can send that request, so one request would kill a robot, and a
launcher that respawns it would spend its restarts on someone else's requests.

:func:`refuse_invalid_transitions` wraps the node's ``change_state`` service callback: a transition that is not among
the state machine's available transitions (by id, or by label when one is given, as rclpy resolves it) is answered
``success=False`` and logged (rate-limited), without touching the state machine; a valid one goes to rclpy's own
callback, and an ``RCLError`` that still escapes it (a transition that became invalid in between) is answered the
same way, which is what the upstream fix does. Valid transitions are served as before: who may ask for them is a
question of access control (SROS2, docs/DEPLOYMENT.md), not of this guard.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode

__all__ = ["REFUSAL_LOG_THROTTLE_S", "refuse_invalid_transitions", "transition_allowed"]

REFUSAL_LOG_THROTTLE_S = 5.0
"""At most one log line per this many seconds for refused requests (a storm of them must not flood the log)."""


def transition_allowed(available: list[tuple[Any, ...]], transition_id: int, label: str) -> bool:
    """Whether a request for ``transition_id`` (or ``label``, which rclpy prefers when it is not empty) is among
    ``available``: rcl's ``(id, label, start_id, start_label, goal_id, goal_label)`` tuples of the current state."""
    if label:
        return any(entry[1] == label for entry in available)
    return any(entry[0] == transition_id for entry in available)


def refuse_invalid_transitions(node: LifecycleNode) -> None:
    """Make ``node``'s ``change_state`` service answer ``success=False`` to a transition its state does not offer."""
    service = node._service_change_state  # the one change_state service rclpy builds
    served: Callable[[Any, Any], Any] = service.callback
    state_machine = node._state_machine
    logger = node.get_logger()

    def refuse(request: Any, response: Any, why: str) -> Any:
        state = state_machine.current_state[1]
        asked = request.transition.label or f"id {request.transition.id}"
        logger.warning(
            f"lifecycle request {asked!r} refused in state {state!r}: {why}; the node stays {state}",
            throttle_duration_sec=REFUSAL_LOG_THROTTLE_S,
        )
        response.success = False
        return response

    def guarded(request: Any, response: Any) -> Any:
        transition = request.transition
        if not transition_allowed(list(state_machine.available_transitions), int(transition.id), transition.label):
            return refuse(request, response, "no such transition from this state")
        try:
            return served(request, response)
        except _rclpy.RCLError as error:  # the upstream fix (ros2/rclpy PR 1319): an answer, not an exit
            return refuse(request, response, f"rcl refused it ({error})")

    service.callback = guarded
