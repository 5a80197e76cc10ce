"""The manifest of an exported policy directory: what the exporter writes and what a robot reads.

An export directory holds per agent type one ONNX graph and the same policy's weights as an npz (the robot's numpy
backend, ``stsr_ros.numpy_policy``), and ``manifest.json`` with the sha256 of each file. The manifest is plain JSON
(nothing in it can execute code) and is the single description of the policies' interface, so
``stsr_train.robots.export`` writes it with these classes and ``stsr_ros.policy_runtime`` reads it with them. numpy
and json only: no torch, no rclpy.

Every graph has the same interface, with a batch axis B of any size:

- inputs: ``observation`` float32 [B, obs_size], ``last_action`` float32 [B, n_actions] (one-hot of the action taken at
  the previous step; all zeros at the first step of an episode), ``action_mask`` bool [B, n_actions],
  ``hidden`` float32 [B, hidden_size] (all zeros at the first step of an episode);
- outputs: ``q`` float32 [B, n_actions] (Q values, -inf where the mask forbids the action), ``action`` int64 [B]
  (the greedy action: first index of the largest allowed Q), ``hidden_out`` float32 [B, hidden_size].
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from stsr_ros.errors import PolicyExportError

__all__ = [
    "INPUT_NAMES",
    "MANIFEST_FILE",
    "MANIFEST_FORMAT",
    "MANIFEST_FORMAT_VERSION",
    "OUTPUT_NAMES",
    "ExportManifest",
    "TypePolicyManifest",
    "file_sha256",
]

MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "stsr-type-policies"
MANIFEST_FORMAT_VERSION = 1
INPUT_NAMES = ("observation", "last_action", "action_mask", "hidden")
OUTPUT_NAMES = ("q", "action", "hidden_out")


def file_sha256(path: Path) -> str:
    """The hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class TypePolicyManifest:
    """One agent type's exported policy graph and its interface sizes."""

    type_name: str
    agent_names: tuple[str, ...]
    obs_size: int
    n_actions: int
    action_names: tuple[str, ...]
    hidden_size: int
    safe_action: int
    """Index of the action sent when the policy cannot be used (bad input, failed integrity check)."""
    graph_file: str
    """File name of the ONNX graph, relative to the export directory."""
    sha256: str
    weights_file: str = ""
    """File name of the same policy's weights as an npz of float32 arrays (``stsr_ros.numpy_policy``, the robot's
    default backend); empty in exports written before it existed, which run with onnxruntime only."""
    weights_sha256: str = ""
    """The hex sha256 of ``weights_file``."""

    def __post_init__(self) -> None:
        if len(self.action_names) != self.n_actions:
            raise PolicyExportError(
                f"type {self.type_name!r}: {len(self.action_names)} action names for n_actions={self.n_actions}; "
                "the manifest must give one name per action (re-export the run)"
            )
        if min(self.obs_size, self.n_actions, self.hidden_size) <= 0:
            raise PolicyExportError(
                f"type {self.type_name!r}: obs_size={self.obs_size}, n_actions={self.n_actions}, "
                f"hidden_size={self.hidden_size}; all must be positive (re-export the run)"
            )
        if not 0 <= self.safe_action < self.n_actions:
            raise PolicyExportError(
                f"type {self.type_name!r}: safe_action={self.safe_action} is outside 0..{self.n_actions - 1}"
            )
        for kind, name in (("graph_file", self.graph_file), ("weights_file", self.weights_file)):
            if Path(name).name != name:
                raise PolicyExportError(
                    f"type {self.type_name!r}: {kind}={name!r} must be a bare file name inside the export directory"
                )


@dataclass(frozen=True)
class ExportManifest:
    """The whole export: where the policies came from and one entry per agent type."""

    opset: int
    source_run: str
    source_step: int
    scenario: str
    """Scenario the run was trained on (empty for external environments)."""
    state_size: int
    episode_limit: int
    types: tuple[TypePolicyManifest, ...]
    source_model_version: str = ""
    """The run's model version the policies come from (``model_versions/vNNNN``, written by ``retrain-model``); empty:
    the training checkpoint at ``source_step``."""
    format: str = MANIFEST_FORMAT
    format_version: int = MANIFEST_FORMAT_VERSION
    extras: dict[str, Any] = field(default_factory=dict)
    """Free-form provenance from the trainer (algorithm, config digest); never read by the runtime."""

    @property
    def type_names(self) -> tuple[str, ...]:
        return tuple(t.type_name for t in self.types)

    @property
    def agent_names(self) -> tuple[str, ...]:
        """All agents, types in order, agents of a type in order (the TeamSpec order)."""
        return tuple(a for t in self.types for a in t.agent_names)

    def type_policy(self, type_name: str) -> TypePolicyManifest:
        for entry in self.types:
            if entry.type_name == type_name:
                return entry
        raise PolicyExportError(
            f"agent type {type_name!r} is not in this export; it holds {self.type_names!r}: "
            "pass one of these as agent_type"
        )

    def type_of_agent(self, agent_name: str) -> TypePolicyManifest:
        for entry in self.types:
            if agent_name in entry.agent_names:
                return entry
        raise PolicyExportError(
            f"agent {agent_name!r} is not in this export's team {self.agent_names!r}; pass agent_type explicitly "
            "or use one of these names"
        )

    def write(self, export_dir: Path) -> Path:
        path = export_dir / MANIFEST_FILE
        path.write_text(json.dumps(asdict(self), indent=2) + "\n")
        return path

    @classmethod
    def read(cls, export_dir: Path) -> ExportManifest:
        """Read ``export_dir/manifest.json`` as it is, checking nothing but its format (a launcher's team roster).

        What a robot runs is checked through ``stsr_ros.export_integrity.open_export`` (one read of the manifest, its
        signature when a key is trusted, one read of each policy file): never through this.
        """
        path = Path(export_dir) / MANIFEST_FILE
        if not path.is_file():
            raise PolicyExportError(
                f"no {MANIFEST_FILE} in {str(export_dir)!r}; pass a directory written by `python -m stsr_train export`"
            )
        try:
            data = path.read_bytes()
        except OSError as error:
            raise PolicyExportError(f"{str(path)!r} cannot be read ({error}); re-copy the export directory") from error
        return cls.parse(data, path)

    @classmethod
    def parse(cls, data: bytes, path: Path) -> ExportManifest:
        """The manifest in ``data`` (the bytes of ``path``, which names the file in error messages)."""
        try:
            raw = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as error:  # ValueError: JSONDecodeError, huge ints
            raise PolicyExportError(
                f"{str(path)!r} is not UTF-8 JSON ({type(error).__name__}: {error}); re-export the run"
            ) from error
        if not isinstance(raw, dict) or raw.get("format") != MANIFEST_FORMAT:
            found = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
            raise PolicyExportError(f"{str(path)!r} has format {found!r}, expected {MANIFEST_FORMAT!r}")
        if raw.get("format_version") != MANIFEST_FORMAT_VERSION:
            raise PolicyExportError(
                f"{str(path)!r} has format_version {raw.get('format_version')!r}; this runtime reads version "
                f"{MANIFEST_FORMAT_VERSION}: re-export the run with this version of stsr"
            )
        try:
            types = tuple(
                TypePolicyManifest(
                    **{
                        **entry,
                        "agent_names": tuple(entry["agent_names"]),
                        "action_names": tuple(entry["action_names"]),
                    }
                )
                for entry in raw["types"]
            )
            return cls(**{**raw, "types": types})
        except (KeyError, TypeError, ValueError) as error:
            raise PolicyExportError(
                f"{str(path)!r} is missing or has unexpected fields ({error}); re-export the run"
            ) from error
