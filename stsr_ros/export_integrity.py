"""The one owner of an export's integrity: what the robot runs is what the manifest (and its signature) names.

Every check of an export directory goes through here: the agent and ``TypePolicyRuntime`` before they run a policy,
``python -m stsr_ros.signing sign`` before it signs, and ``python -m stsr_ros.signing verify`` (so the tool a user
trusts says what the robot would say). The rule, one read per file:

- ``manifest.json`` is read once; its signature (when a trusted key is set: ``stsr_ros.signing``) is checked on those
  bytes and the manifest is parsed from the same bytes;
- each file a robot runs (a type's npz weights or ONNX graph) is read once into memory, hashed from those bytes and
  handed on as those bytes: the weights are parsed from them, the graph given to onnxruntime as them; nothing reads
  the path again, so a file swapped after the check is never run (the second review ran unsigned weights under a
  valid signature in 39 of 400 loads when the file was hashed, then read again).

numpy-free and cryptography-free: the signature check is passed in (``verify``), so a robot without a trusted key
never imports cryptography, and ``stsr_ros.signing`` imports this module, never the reverse.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from stsr_ros.errors import PolicyExportError, PolicyIntegrityError
from stsr_ros.export_manifest import MANIFEST_FILE, ExportManifest, TypePolicyManifest

__all__ = ["MAX_POLICY_FILE_BYTES", "FileKind", "VerifiedExport", "open_export", "sha256_hex"]

FileKind = Literal["weights", "graph"]
MAX_POLICY_FILE_BYTES = 1 << 30
"""Largest manifest or policy file read into memory (1 GiB; a type policy is a few hundred kB): a larger one is
refused with a PolicyExportError rather than a MemoryError."""

Verifier = Callable[[bytes], object]
"""Checks the manifest's bytes (a signature) and raises a PolicyExportError subclass when they fail; its result is
kept as ``VerifiedExport.signature``."""


def sha256_hex(data: bytes) -> str:
    """The hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def _read_once(path: Path, what: str, of: str = "") -> bytes:
    """The bytes of ``path`` in one read, or a PolicyExportError naming the file (``what`` it is, ``of`` what)."""
    try:
        with path.open("rb") as stream:
            data = stream.read(MAX_POLICY_FILE_BYTES + 1)
    except FileNotFoundError:
        raise PolicyExportError(f"{what} {str(path)!r}{of} is missing; re-export the run into this directory") from None
    except (OSError, MemoryError) as error:
        raise PolicyExportError(
            f"{what} {str(path)!r}{of} cannot be read ({type(error).__name__}: {error}); re-copy the export directory"
        ) from error
    if len(data) > MAX_POLICY_FILE_BYTES:
        raise PolicyExportError(
            f"{what} {str(path)!r}{of} is larger than {MAX_POLICY_FILE_BYTES} bytes; no export is that large: it is "
            "not one written by the exporter"
        )
    return data


@dataclass(frozen=True)
class VerifiedExport:
    """An export directory whose manifest was read once (and, with a verifier, its signature checked on those bytes)."""

    export_dir: Path
    manifest: ExportManifest
    manifest_bytes: bytes
    signature: object | None = None
    """What the verifier returned (``stsr_ros.signing.SignatureInfo``); None when no signature was checked."""

    def file_bytes(self, entry: TypePolicyManifest, kind: FileKind) -> bytes:
        """The bytes of ``entry``'s weights or graph, read once and checked against the manifest's sha256.

        Raises ``PolicyExportError`` when the manifest names no such file (an export older than weights files) or
        it cannot be read, ``PolicyIntegrityError`` when its sha256 differs from the manifest's.
        """
        name, expected = (
            (entry.weights_file, entry.weights_sha256) if kind == "weights" else (entry.graph_file, entry.sha256)
        )
        if not name:
            raise PolicyExportError(
                f"export {str(self.export_dir)!r} has no {kind} file for type {entry.type_name!r} (it was written "
                "before exports carried one); re-export the run, or run this export with backend onnxruntime"
            )
        path = self.export_dir / name
        data = _read_once(path, kind, f" of type {entry.type_name!r}")
        digest = sha256_hex(data)
        if digest != expected:
            raise PolicyIntegrityError(
                f"{kind} {str(path)!r} has sha256 {digest!r} but the manifest records {expected!r}; the file was "
                "changed or corrupted: re-export or re-copy the directory"
            )
        return data

    def check_files(self) -> list[str]:
        """Check every file the manifest names (each type's graph, and its weights where it has them) as the robot
        checks the one it runs; the names checked, or the first failure's error."""
        checked = []
        for entry in self.manifest.types:
            kinds: tuple[FileKind, ...] = ("graph", "weights") if entry.weights_file else ("graph",)
            for kind in kinds:
                self.file_bytes(entry, kind)
                checked.append(entry.graph_file if kind == "graph" else entry.weights_file)
        return checked


def open_export(export_dir: Path | str, *, verify: Verifier | None = None) -> VerifiedExport:
    """Read ``export_dir/manifest.json`` once, check it with ``verify`` (a signature check) and parse those bytes."""
    export_dir = Path(export_dir)
    path = export_dir / MANIFEST_FILE
    if not path.is_file():
        raise PolicyExportError(
            f"no {MANIFEST_FILE} in {str(export_dir)!r}; pass a directory written by `python -m stsr_train export`"
        )
    data = _read_once(path, "manifest")
    signature = verify(data) if verify is not None else None
    return VerifiedExport(export_dir, ExportManifest.parse(data, path), data, signature)
