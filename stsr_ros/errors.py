"""Exceptions of the robot-side runtime and nodes.

Every message names the bad value, the rule it broke and what to do. Input faults that a running robot must survive
(a bad observation, a mask with no valid action) carry a ``counter`` name: the agent node counts them on its
diagnostics topic and answers with the safe action instead of crashing.
"""

from __future__ import annotations

__all__ = [
    "BadActionMaskError",
    "BadObservationError",
    "EmptyActionMaskError",
    "ForbiddenActionError",
    "InputFaultError",
    "MessageDefinitionError",
    "NonFiniteObservationError",
    "NonFiniteOutputError",
    "ParameterTypeError",
    "PolicyExportError",
    "PolicyIntegrityError",
    "PolicyOutputError",
    "PolicyRuntimeError",
    "PolicySignatureError",
    "RosNotInstalledError",
    "StsrRosError",
    "TeamLaunchError",
]


class StsrRosError(Exception):
    """Base class of every error raised by ``stsr_ros``."""


class PolicyExportError(StsrRosError):
    """An export directory or its manifest is missing, malformed or does not hold the requested type."""


class PolicyIntegrityError(PolicyExportError):
    """A policy graph's sha256 does not match the one recorded in the manifest."""


class PolicySignatureError(PolicyExportError):
    """An export's ed25519 signature is missing, by another key or does not match its manifest (stsr_ros.signing)."""


class ParameterTypeError(StsrRosError, ValueError):
    """A node parameter was given a value of the wrong type on the command line (``-p episodes:=abc``)."""


class PolicyRuntimeError(StsrRosError):
    """onnxruntime failed while running a type policy."""


class TeamLaunchError(StsrRosError):
    """The team launcher was given arguments it cannot start a team from."""


class InputFaultError(StsrRosError):
    """One observation that the policy cannot act on; the node answers with the safe action and counts ``counter``."""

    counter = "input_faults"


class BadObservationError(InputFaultError):
    """The observation vector has the wrong length for the agent's type."""

    counter = "bad_observation_size"


class BadActionMaskError(InputFaultError):
    """The action mask has the wrong length for the agent's type."""

    counter = "bad_action_mask_size"


class NonFiniteObservationError(InputFaultError):
    """The observation holds NaN or Inf values."""

    counter = "non_finite_observation"


class EmptyActionMaskError(InputFaultError):
    """The action mask allows no action at all."""

    counter = "empty_action_mask"


class MessageDefinitionError(StsrRosError, ValueError):
    """The stsr_msgs definitions cannot be found, or a bag holds a definition that differs from ours."""


class RosNotInstalledError(StsrRosError, ImportError):
    """rclpy or the stsr_msgs interfaces cannot be imported in this Python environment."""


class PolicyOutputError(StsrRosError):
    """The graph ran but its output cannot be sent (it would be a forbidden or undefined action); the node answers
    with a mask-valid safe action and counts ``counter``."""

    counter = "policy_output_faults"


class NonFiniteOutputError(PolicyOutputError):
    """Q values of allowed actions or the next hidden state hold NaN or Inf (e.g. after a finite but huge observation);
    the runtime has reset its recurrent state."""

    counter = "non_finite_output"


class ForbiddenActionError(PolicyOutputError):
    """The graph's greedy action is outside the action range or forbidden by the mask."""

    counter = "forbidden_action"
