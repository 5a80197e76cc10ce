"""ed25519 signatures of exported policies: who made an export, not only whether its files are intact.

The manifest already records each ONNX graph's sha256, so a signature over ``manifest.json``'s bytes covers every
graph too. ``manifest.json.sig`` holds it; a robot given a trusted public key refuses an export whose signature is
missing, made by another key or does not match the manifest (a graph with negated weights and an updated sha256 was
accepted before, since the sha256 only proves integrity). Only ``cryptography`` and the standard library: no torch,
so the robot verifies with what it already has.

    python -m stsr_ros.signing keygen KEY                 # writes KEY (private, mode 0600) and KEY.pub
    python -m stsr_ros.signing sign EXPORT_DIR --key KEY  # writes EXPORT_DIR/manifest.json.sig
    python -m stsr_ros.signing verify EXPORT_DIR --key KEY.pub
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from stsr_ros.errors import PolicyExportError, PolicySignatureError

__all__ = [
    "SIGNATURE_FILE",
    "SIGNATURE_FORMAT",
    "generate_key",
    "key_id",
    "load_public_key",
    "main",
    "sign_export",
    "verify_manifest",
]

SIGNATURE_FILE = "manifest.json.sig"
SIGNATURE_FORMAT = "stsr-export-signature"
_MANIFEST_FILE = "manifest.json"  # stsr_ros.export_manifest.MANIFEST_FILE, which imports this module


def key_id(public_key: Ed25519PublicKey) -> str:
    """A short name of a public key for messages: the first 16 hex digits of the sha256 of its raw 32 bytes."""
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def generate_key(private_path: Path) -> Path:
    """Write a new ed25519 key pair: ``private_path`` (PKCS#8 PEM, mode 0600) and ``<private_path>.pub``."""
    private_path = Path(private_path)
    public_path = private_path.with_name(private_path.name + ".pub")
    for path in (private_path, public_path):
        if path.exists():
            raise PolicySignatureError(f"key file {str(path)!r} already exists; give a new path (keys are kept)")
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    descriptor = os.open(private_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(descriptor, "wb") as stream:
        stream.write(pem)
    public_path.write_bytes(
        key.public_key().public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)
    )
    return public_path


def _load_private_key(path: Path) -> Ed25519PrivateKey:
    try:
        key = serialization.load_pem_private_key(Path(path).read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as error:
        raise PolicySignatureError(
            f"signing key {str(path)!r} cannot be read ({error}); give the private key written by "
            "`python -m stsr_ros.signing keygen`"
        ) from error
    if not isinstance(key, Ed25519PrivateKey):
        raise PolicySignatureError(f"signing key {str(path)!r} is a {type(key).__name__}, not an ed25519 key")
    return key


def load_public_key(path: Path | str) -> Ed25519PublicKey:
    """The ed25519 public key in the PEM file ``path``, or a :class:`PolicySignatureError` saying what is wrong."""
    try:
        key = serialization.load_pem_public_key(Path(path).read_bytes())
    except (OSError, ValueError, TypeError) as error:
        raise PolicySignatureError(
            f"trusted key {str(path)!r} cannot be read ({error}); give the .pub file written by "
            "`python -m stsr_ros.signing keygen`"
        ) from error
    if not isinstance(key, Ed25519PublicKey):
        raise PolicySignatureError(f"trusted key {str(path)!r} is a {type(key).__name__}, not an ed25519 public key")
    return key


def sign_export(export_dir: Path | str, private_key: Path | str) -> Path:
    """Sign ``export_dir/manifest.json`` after checking that every graph matches its sha256; returns the .sig path."""
    from stsr_ros.export_manifest import ExportManifest, file_sha256

    export_dir = Path(export_dir)
    key = _load_private_key(Path(private_key))
    ExportManifest.read(export_dir)  # refuses a missing or malformed manifest with its own message
    # The bytes signed are the bytes checked: parsed again from what is read here, not from a second read.
    manifest_bytes = (export_dir / _MANIFEST_FILE).read_bytes()
    manifest = ExportManifest.parse(manifest_bytes, export_dir / _MANIFEST_FILE)
    for entry in manifest.types:
        graph = export_dir / entry.graph_file
        if not graph.is_file() or file_sha256(graph) != entry.sha256:
            raise PolicySignatureError(
                f"graph {str(graph)!r} of type {entry.type_name!r} is missing or does not match the manifest's "
                "sha256; an export is signed only as it was written: re-export the run, then sign it"
            )
    signature = {
        "format": SIGNATURE_FORMAT,
        "algorithm": "ed25519",
        "signed_file": _MANIFEST_FILE,
        "key_id": key_id(key.public_key()),
        "signature": base64.b64encode(key.sign(manifest_bytes)).decode(),
    }
    path = export_dir / SIGNATURE_FILE
    path.write_text(json.dumps(signature, indent=2) + "\n")
    return path


def verify_manifest(export_dir: Path | str, manifest_bytes: bytes, trusted_key: Path | str) -> None:
    """Check that ``manifest_bytes`` (the manifest as read) carry a valid signature by ``trusted_key``.

    Raises :class:`PolicySignatureError` naming the export, the key and what to do when the signature file is
    missing or malformed, was made by another key, or does not match the manifest.
    """
    export_dir = Path(export_dir)
    public_key = load_public_key(trusted_key)
    trusted_id = key_id(public_key)
    path = export_dir / SIGNATURE_FILE
    if not path.is_file():
        raise PolicySignatureError(
            f"export {str(export_dir)!r} has no {SIGNATURE_FILE} and key {trusted_id} is trusted: unsigned exports are "
            f"refused. Sign it with `python -m stsr_ros.signing sign {export_dir} --key KEY`"
        )
    try:
        raw = json.loads(path.read_bytes())
        if not isinstance(raw, dict) or raw.get("format") != SIGNATURE_FORMAT or raw.get("algorithm") != "ed25519":
            raise ValueError(f"expected format {SIGNATURE_FORMAT!r} with algorithm 'ed25519'")
        signature = base64.b64decode(str(raw["signature"]), validate=True)
        signer = str(raw.get("key_id", ""))
    except (ValueError, KeyError, UnicodeDecodeError) as error:
        raise PolicySignatureError(
            f"{str(path)!r} is not a signature file ({error}); sign the export again with "
            "`python -m stsr_ros.signing sign`"
        ) from error
    if signer != trusted_id:
        raise PolicySignatureError(
            f"export {str(export_dir)!r} is signed by key {signer!r}, not by the trusted key {trusted_id!r}; use an "
            "export signed by the trusted key, or configure that signer's public key"
        )
    try:
        public_key.verify(signature, manifest_bytes)
    except InvalidSignature:
        raise PolicySignatureError(
            f"export {str(export_dir)!r}: {_MANIFEST_FILE} does not match its signature by key {trusted_id}; it was "
            "changed after signing (or the signature was copied from another export): do not run it, re-export and "
            "sign again"
        ) from None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m stsr_ros.signing", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    keygen = commands.add_parser("keygen", help="write a new ed25519 key pair KEY and KEY.pub")
    keygen.add_argument("key", type=Path)
    sign = commands.add_parser("sign", help="sign EXPORT_DIR/manifest.json with the private KEY")
    sign.add_argument("export_dir", type=Path)
    sign.add_argument("--key", type=Path, required=True)
    verify = commands.add_parser("verify", help="check EXPORT_DIR's signature against the public KEY.pub")
    verify.add_argument("export_dir", type=Path)
    verify.add_argument("--key", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        if args.command == "keygen":
            public = generate_key(args.key)
            print(f"wrote {args.key} (private: keep it off the robots) and {public} (give it to the robots)")
        elif args.command == "sign":
            print(f"wrote {sign_export(args.export_dir, args.key)}")
        else:
            from stsr_ros.export_manifest import ExportManifest

            ExportManifest.read(args.export_dir, trusted_key=args.key)
            print(f"{args.export_dir}: signed by key {key_id(load_public_key(args.key))}; manifest matches")
    except PolicyExportError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
