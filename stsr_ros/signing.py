"""ed25519 signatures of exported policies: who made an export and when, not only whether its files are intact.

The manifest records the sha256 of every graph and weights file, so a signature over ``manifest.json``'s bytes covers
every file too. ``manifest.json.sig`` holds a signed payload: the manifest's sha256 and the time it was signed (UTC).
A robot given a trusted public key refuses an export whose signature is missing, made by another key or does not
match the manifest (a graph with negated weights and an updated sha256 was accepted before, since the sha256 only
proves integrity); told the oldest signing time it accepts (``oldest_signature``), it refuses an older signed export
too (a rollback to a signed but superseded policy). Only ``cryptography`` and the standard library: no torch, so the
robot verifies with what it already has.

What is checked is ``stsr_ros.export_integrity``'s one rule (manifest read once, each file read once and hashed
from the bytes that are then used): ``sign`` refuses an export whose files do not match its manifest, and
``verify`` checks the signature and then every file exactly as a robot checks the one it runs, so it fails on a
changed npz or ONNX file as the robot does.

    python -m stsr_ros.signing keygen KEY                 # writes KEY (private, mode 0600) and KEY.pub
    python -m stsr_ros.signing sign EXPORT_DIR --key KEY  # writes EXPORT_DIR/manifest.json.sig
    python -m stsr_ros.signing verify EXPORT_DIR --key KEY.pub [--oldest 2026-12-21T00:00:00Z]
"""

from __future__ import annotations

import argparse
import base64
import binascii
import datetime as dt
import functools
import hashlib
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from stsr_ros.errors import PolicyExportError, PolicySignatureError
from stsr_ros.export_integrity import VerifiedExport, open_export, sha256_hex
from stsr_ros.export_manifest import MANIFEST_FILE

__all__ = [
    "SIGNATURE_FILE",
    "SIGNATURE_FORMAT",
    "SIGNATURE_VERSION",
    "SignatureInfo",
    "generate_key",
    "key_id",
    "load_public_key",
    "main",
    "open_signed_export",
    "parse_time",
    "sign_export",
    "verify_export",
    "verify_manifest",
]

SIGNATURE_FILE = "manifest.json.sig"
SIGNATURE_FORMAT = "stsr-export-signature"
SIGNATURE_VERSION = 2
"""2: the signature covers a payload with the manifest's sha256 and the signing time (1 signed the manifest's bytes
with no time, so a robot could not refuse a rollback; such files are refused: sign the export again)."""
MAX_SIGNATURE_FILE_BYTES = 1 << 16


@dataclass(frozen=True)
class SignatureInfo:
    """A checked signature: who signed (key id) and when."""

    key_id: str
    signed_at: dt.datetime


def parse_time(text: str, what: str = "time") -> dt.datetime:
    """An ISO 8601 time (``2026-12-21T15:00:00Z``; a date alone is its midnight; no zone is UTC), or a
    PolicySignatureError naming ``what`` and the text."""
    try:
        value = dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise PolicySignatureError(
            f"{what} {text!r} is not an ISO 8601 time; write e.g. 2026-12-21T15:00:00Z (UTC) or 2026-12-21"
        ) from None
    return value if value.tzinfo is not None else value.replace(tzinfo=dt.UTC)


def _iso(value: dt.datetime) -> str:
    return value.astimezone(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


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


def sign_export(export_dir: Path | str, private_key: Path | str, *, signed_at: dt.datetime | None = None) -> Path:
    """Sign ``export_dir``'s manifest after checking every file it names (``VerifiedExport.check_files``, the robot's
    own rule); the payload carries the manifest's sha256 and ``signed_at`` (now by default). Returns the .sig path."""
    export_dir = Path(export_dir)
    key = _load_private_key(Path(private_key))
    export = open_export(export_dir)  # refuses a missing or malformed manifest with its own message
    try:
        export.check_files()
    except PolicyExportError as error:
        raise PolicySignatureError(
            f"{error}. An export is signed only as it was written: re-export the run, then sign it"
        ) from error
    payload = json.dumps(
        {
            "signed_file": MANIFEST_FILE,
            "manifest_sha256": sha256_hex(export.manifest_bytes),  # the bytes checked above
            "signed_at": _iso(signed_at or dt.datetime.now(dt.UTC)),
        },
        sort_keys=True,
    ).encode()
    signature = {
        "format": SIGNATURE_FORMAT,
        "version": SIGNATURE_VERSION,
        "algorithm": "ed25519",
        "key_id": key_id(key.public_key()),
        "payload": base64.b64encode(payload).decode(),
        "signature": base64.b64encode(key.sign(payload)).decode(),
    }
    path = export_dir / SIGNATURE_FILE
    path.write_text(json.dumps(signature, indent=2) + "\n")
    return path


def _signature_file(export_dir: Path, trusted_id: str) -> tuple[bytes, bytes, str]:
    """(payload, signature, signer key id) of ``export_dir``'s signature file, or a PolicySignatureError."""
    path = export_dir / SIGNATURE_FILE
    if not path.is_file():
        raise PolicySignatureError(
            f"export {str(export_dir)!r} has no {SIGNATURE_FILE} and key {trusted_id} is trusted: unsigned exports are "
            f"refused. Sign it with `python -m stsr_ros.signing sign {export_dir} --key KEY`"
        )
    try:
        with path.open("rb") as stream:
            raw = json.loads(stream.read(MAX_SIGNATURE_FILE_BYTES).decode("utf-8"))
        if not isinstance(raw, dict) or raw.get("format") != SIGNATURE_FORMAT or raw.get("algorithm") != "ed25519":
            raise ValueError(f"expected format {SIGNATURE_FORMAT!r} with algorithm 'ed25519'")
        if raw.get("version") != SIGNATURE_VERSION:
            raise ValueError(
                f"signature version {raw.get('version', 1)!r}, this robot reads version {SIGNATURE_VERSION} (which "
                "carries the signing time)"
            )
        payload = base64.b64decode(str(raw["payload"]), validate=True)
        signature = base64.b64decode(str(raw["signature"]), validate=True)
        return payload, signature, str(raw.get("key_id", ""))
    except (OSError, ValueError, KeyError, binascii.Error) as error:  # ValueError: JSON and UTF-8 errors too
        raise PolicySignatureError(
            f"{str(path)!r} is not a signature file this robot reads ({error}); sign the export again with "
            "`python -m stsr_ros.signing sign`"
        ) from error


def verify_manifest(
    export_dir: Path | str, manifest_bytes: bytes, trusted_key: Path | str, *, oldest: dt.datetime | None = None
) -> SignatureInfo:
    """Check that ``manifest_bytes`` (the manifest as read) carry a valid signature by ``trusted_key``, made no
    earlier than ``oldest``; who signed and when.

    Raises :class:`PolicySignatureError` naming the export, the key and what to do when the signature file is
    missing or malformed, was made by another key, does not match the manifest, or is older than ``oldest``.
    """
    export_dir = Path(export_dir)
    public_key = load_public_key(trusted_key)
    trusted_id = key_id(public_key)
    payload, signature, signer = _signature_file(export_dir, trusted_id)
    if signer != trusted_id:
        raise PolicySignatureError(
            f"export {str(export_dir)!r} is signed by key {signer!r}, not by the trusted key {trusted_id!r}; use an "
            "export signed by the trusted key, or configure that signer's public key"
        )
    try:
        public_key.verify(signature, payload)
    except InvalidSignature:
        raise PolicySignatureError(
            f"export {str(export_dir)!r}: {SIGNATURE_FILE} is not a valid signature by key {trusted_id}; it was "
            "changed after signing: do not run it, sign the export again"
        ) from None
    try:
        signed = json.loads(payload.decode("utf-8"))
        manifest_sha256 = str(signed["manifest_sha256"])
        signed_at = parse_time(str(signed["signed_at"]), "signed_at")
    except (ValueError, KeyError, TypeError, PolicySignatureError) as error:
        raise PolicySignatureError(
            f"export {str(export_dir)!r}: the signed payload is malformed ({error}); sign the export again"
        ) from error
    if manifest_sha256 != sha256_hex(manifest_bytes):
        raise PolicySignatureError(
            f"export {str(export_dir)!r}: {MANIFEST_FILE} does not match its signature by key {trusted_id}; it was "
            "changed after signing (or the signature was copied from another export): do not run it, re-export and "
            "sign again"
        )
    if oldest is not None and signed_at < oldest:
        raise PolicySignatureError(
            f"export {str(export_dir)!r} was signed at {_iso(signed_at)}, before the oldest signature this robot "
            f"accepts ({_iso(oldest)}): a superseded export (a rollback) is refused; deploy a newer signed export"
        )
    return SignatureInfo(trusted_id, signed_at)


def open_signed_export(
    export_dir: Path | str, trusted_key: Path | str, *, oldest: dt.datetime | None = None
) -> VerifiedExport:
    """``export_integrity.open_export`` with this key's signature check on the manifest's bytes (the robot's path)."""
    check = functools.partial(verify_manifest, export_dir, trusted_key=trusted_key, oldest=oldest)
    return open_export(export_dir, verify=check)


def verify_export(
    export_dir: Path | str, trusted_key: Path | str, *, oldest: dt.datetime | None = None
) -> VerifiedExport:
    """Everything a robot checks before it runs any type of this export: the signature, then every file."""
    export = open_signed_export(export_dir, trusted_key, oldest=oldest)
    export.check_files()
    return export


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m stsr_ros.signing", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    keygen = commands.add_parser("keygen", help="write a new ed25519 key pair KEY and KEY.pub")
    keygen.add_argument("key", type=Path)
    sign = commands.add_parser("sign", help="sign EXPORT_DIR/manifest.json with the private KEY")
    sign.add_argument("export_dir", type=Path)
    sign.add_argument("--key", type=Path, required=True)
    verify = commands.add_parser(
        "verify", help="check EXPORT_DIR's signature against the public KEY.pub and every file against the manifest"
    )
    verify.add_argument("export_dir", type=Path)
    verify.add_argument("--key", type=Path, required=True)
    verify.add_argument("--oldest", default="", help="refuse a signature made before this ISO 8601 time")
    args = parser.parse_args(argv)
    try:
        if args.command == "keygen":
            public = generate_key(args.key)
            print(f"wrote {args.key} (private: keep it off the robots) and {public} (give it to the robots)")
        elif args.command == "sign":
            print(f"wrote {sign_export(args.export_dir, args.key)}")
        else:
            oldest = parse_time(args.oldest, "--oldest") if args.oldest else None
            export = verify_export(args.export_dir, args.key, oldest=oldest)
            info = export.signature
            assert isinstance(info, SignatureInfo)
            files = len(export.check_files())
            print(
                f"{args.export_dir}: signed by key {info.key_id} at {_iso(info.signed_at)}; manifest and {files} "
                "files match"
            )
    except PolicyExportError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
