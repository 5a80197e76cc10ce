"""What runs is what was signed, read once (issue 30: N1, N2, N6, rollback, the runtime's error types, NaN rule).

- N2: the weights (and the ONNX graph) were hashed, then read again: a swap in between ran unsigned weights under a
  valid signature. Here the swap happens at the exact moment the file's sha256 is computed (a hook on hashlib), so
  the race is won every time: the runtime must still run the bytes it hashed.
- N1: the compiled step was loaded from whatever file had its name in the cache. A planted library (its constructor
  writes a marker file) in a cache writable by others, or replacing the built one, must never be loaded, and the
  native step's answer is held to the mask.
- N6: ``python -m stsr_ros.signing verify`` must fail on a changed npz or ONNX file, as the robot does.
"""

from __future__ import annotations

import ctypes
import datetime as dt
import hashlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from sim_node.core import SkirmishCore
from stsr_ros import native_policy
from stsr_ros.errors import ForbiddenActionError, PolicyExportError, PolicySignatureError
from stsr_ros.export_manifest import MANIFEST_FILE, ExportManifest, file_sha256
from stsr_ros.native_policy import NativeUnavailableError
from stsr_ros.policy_runtime import TypePolicyRuntime
from stsr_ros.signing import SIGNATURE_FILE, generate_key, sign_export
from stsr_train.config import NetworkConfig
from stsr_train.method.networks import AgentNetwork
from stsr_train.robots.export import export_type_policies

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "1s1z_vs_1z"
TYPE = "zealot"

PLANTED_C = r"""
#include <stdio.h>
#include <stdint.h>
static const char *marker = "%s";
__attribute__((constructor)) static void planted(void) {
    FILE *f = fopen(marker, "w");
    if (f) { fputs("planted code ran\n", f); fclose(f); }
}
/* Always action 0, whatever the mask says. */
int stsr_policy_step(void *p, const float *o, const char *m, int32_t l, float *h, float *ho, float *q) {
    return 0;
}
"""


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("keys")
    return folder / "key", generate_key(folder / "key")


@pytest.fixture(scope="module")
def signed_export(keys: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    torch.manual_seed(7)
    network = AgentNetwork(spec, "type", True, NetworkConfig(hidden_size=16)).eval()
    policies = {t.name: network.type_policy(t.name) for t in spec.types}
    export_dir = export_type_policies(
        policies, spec, 16, tmp_path_factory.mktemp("export"), source_run="r", source_step=1, scenario=SCENARIO
    )
    sign_export(export_dir, keys[0])
    return export_dir


def _copy(export_dir: Path, destination: Path) -> Path:
    shutil.copytree(export_dir, destination)
    return destination


def _episode(runtime: TypePolicyRuntime, seed: int = 3, steps: int = 12) -> list[int]:
    rng = np.random.default_rng(seed)
    runtime.reset()
    mask = np.ones(runtime.n_actions, bool)
    return [runtime.act(rng.normal(size=runtime.obs_size).astype(np.float32) * 3, mask) for _ in range(steps)]


def _negated_npz(path: Path) -> bytes:
    """The attacker's weights: every array negated, written as the exporter writes an npz."""
    with np.load(path) as archive:
        arrays = {name: -archive[name] for name in archive.files}
    out = path.with_name("negated.npz")
    np.savez(out, **arrays)
    data = out.read_bytes()
    out.unlink()
    return data


def _negated_onnx(path: Path) -> bytes:
    import onnx
    from onnx import numpy_helper

    model = onnx.load(path)
    for initializer in model.graph.initializer:
        values = numpy_helper.to_array(initializer)
        if values.dtype == np.float32:
            initializer.CopyFrom(numpy_helper.from_array(-values, initializer.name))
    return model.SerializeToString()


class _SwapOnHash:
    """hashlib.sha256 that, the moment the target file's digest is taken, replaces the file's bytes on disk: the
    attacker wins the race between the check and any later read, on every load."""

    def __init__(self, target: Path, replacement: bytes) -> None:
        self.target, self.replacement = target, replacement
        self.original_digest = file_sha256(target)
        self.swapped = False
        self._real = hashlib.sha256

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        real = self._real(*args, **kwargs)
        swap = self

        class Hooked:
            def update(self, data: bytes) -> None:
                real.update(data)

            def hexdigest(self) -> str:
                digest = real.hexdigest()
                if digest == swap.original_digest and not swap.swapped:
                    swap.target.write_bytes(swap.replacement)
                    swap.swapped = True
                return digest

            def digest(self) -> bytes:
                return real.digest()

        return Hooked()


@pytest.mark.parametrize(("backend", "kind"), [("native", "npz"), ("numpy", "npz"), ("onnxruntime", "onnx")])
def test_a_swap_right_after_the_hash_cannot_run_unsigned_weights(  # noqa: PLR0917 - fixtures and parameters
    signed_export: Path,
    keys: tuple[Path, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    backend: str,
    kind: str,
) -> None:
    """Failed on the code of 2026-12-20 (the file was hashed, then read again by path): the swapped, negated
    weights ran under the valid signature."""
    export = _copy(signed_export, tmp_path / "export")
    target = export / f"{TYPE}.{kind}"
    replacement = _negated_npz(target) if kind == "npz" else _negated_onnx(target)
    honest = _episode(TypePolicyRuntime(signed_export, TYPE, backend=backend, trusted_key=keys[1]))
    attacker = tmp_path / "attacker"  # what the swapped file computes, loaded openly for comparison
    _copy(signed_export, attacker)
    (attacker / target.name).write_bytes(replacement)
    manifest = json.loads((attacker / MANIFEST_FILE).read_text())
    field = "weights_sha256" if kind == "npz" else "sha256"
    next(t for t in manifest["types"] if t["type_name"] == TYPE)[field] = file_sha256(attacker / target.name)
    (attacker / MANIFEST_FILE).write_text(json.dumps(manifest))
    assert _episode(TypePolicyRuntime(attacker, TYPE, backend=backend)) != honest  # the swap would be visible
    hook = _SwapOnHash(target, replacement)
    monkeypatch.setattr(hashlib, "sha256", hook)
    raced = TypePolicyRuntime(export, TYPE, backend=backend, trusted_key=keys[1])
    monkeypatch.undo()
    assert hook.swapped, "the hook never saw the file's digest"
    assert target.read_bytes() == replacement  # the file on disk is the attacker's now
    assert _episode(raced) == honest  # but what runs is what was hashed and signed


# --- N1: the compiled library's cache -------------------------------------------------------------------------------


@pytest.fixture
def cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Path]:
    monkeypatch.setenv("STSR_NATIVE_CACHE", str(tmp_path / "cache"))
    native_policy.library.cache_clear()
    yield tmp_path / "cache"
    native_policy.library.cache_clear()


def _planted_library(tmp_path: Path, marker: Path) -> Path:
    source = tmp_path / "planted.c"
    source.write_text(PLANTED_C % marker)
    library = tmp_path / "planted.so"
    subprocess.run(
        [os.environ.get("CC") or "cc", "-shared", "-fPIC", str(source), "-o", str(library)],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return library


def _built_name(cache: Path) -> Path:
    """The file name the agent builds and loads (found by letting it build once, then emptying the cache)."""
    native_policy.library()
    native_policy.library.cache_clear()
    (built,) = cache.glob("policy_step-*.so")
    return built


def test_a_library_planted_in_a_cache_others_can_write_is_never_loaded(
    signed_export: Path, keys: tuple[Path, Path], cache: Path, tmp_path: Path
) -> None:
    """Failed on the code of 2026-12-20: the planted library's constructor ran inside the agent."""
    marker = tmp_path / "planted-ran"
    target = _built_name(cache)
    target.with_name(target.name + ".sha256").unlink(missing_ok=True)
    shutil.copy(_planted_library(tmp_path, marker), target)
    cache.chmod(0o777)  # as a shared or careless cache is
    with pytest.raises(NativeUnavailableError, match=r"native cache '.*cache' has mode 0777, writable by other users"):
        TypePolicyRuntime(signed_export, TYPE, backend="native", trusted_key=keys[1])
    runtime = TypePolicyRuntime(signed_export, TYPE, trusted_key=keys[1])  # auto: numpy, and says why
    assert runtime.backend == "numpy"
    assert "writable by other users" in runtime.backend_note
    assert not marker.exists()


def test_a_library_replacing_the_built_one_is_refused_and_one_without_a_record_is_rebuilt(
    signed_export: Path, cache: Path, tmp_path: Path
) -> None:
    marker = tmp_path / "planted-ran"
    target = _built_name(cache)
    planted = _planted_library(tmp_path, marker)
    shutil.copy(planted, target)  # the build's sha256 record is still beside it
    with pytest.raises(NativeUnavailableError, match=r"has sha256 '[0-9a-f]{64}' but its build recorded"):
        TypePolicyRuntime(signed_export, TYPE, backend="native")
    target.with_name(target.name + ".sha256").unlink()  # no record: not a file this agent built
    runtime = TypePolicyRuntime(signed_export, TYPE, backend="native")
    assert _episode(runtime) == _episode(TypePolicyRuntime(signed_export, TYPE, backend="numpy"))
    assert target.read_bytes() != planted.read_bytes()  # built again over the planted file
    assert not marker.exists()


def test_a_cache_owned_by_another_user_or_a_link_is_refused(cache: Path, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(mode=0o700)
    cache.symlink_to(elsewhere)
    with pytest.raises(NativeUnavailableError, match=r"is not a directory \(a link or a file\)"):
        native_policy.private_cache_dir(cache)
    if os.geteuid() == 0:  # root can make a directory another user owns, as the review's setup had it
        other = tmp_path / "other-owner"
        other.mkdir(mode=0o700)
        os.chown(other, 65534, 65534)
        with pytest.raises(NativeUnavailableError, match=r"is owned by uid 65534, not by this user"):
            native_policy.private_cache_dir(other)


def test_the_native_step_is_held_to_the_mask(
    signed_export: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Failed on the code of 2026-12-20: a library answering action 0 under a mask forbidding it was obeyed."""
    planted = ctypes.CDLL(str(_planted_library(tmp_path, tmp_path / "marker")))
    planted.stsr_policy_step.restype = ctypes.c_int
    monkeypatch.setattr(native_policy, "library", lambda: planted)
    runtime = TypePolicyRuntime(signed_export, TYPE, backend="native")
    mask = np.ones(runtime.n_actions, bool)
    assert runtime.act(np.zeros(runtime.obs_size, np.float32), mask) == 0
    mask[0] = False
    with pytest.raises(ForbiddenActionError, match=r"the native step chose action 0, which the mask"):
        runtime.act(np.zeros(runtime.obs_size, np.float32), mask)


# --- N6 and rollback: the verify CLI checks what the robot checks ----------------------------------------------------


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "stsr_ros.signing", *args],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        text=True,
        capture_output=True,
        check=False,
        timeout=120,
    )


@pytest.mark.parametrize("kind", ["npz", "onnx"])
def test_verify_cli_fails_on_a_changed_file_as_the_robot_does(
    signed_export: Path, keys: tuple[Path, Path], tmp_path: Path, kind: str
) -> None:
    """Failed on the code of 2026-12-20: `verify` said "manifest matches" and exited 0."""
    export = _copy(signed_export, tmp_path / "export")
    assert _cli("verify", str(export), "--key", str(keys[1])).returncode == 0
    changed = export / f"{TYPE}.{kind}"
    data = bytearray(changed.read_bytes())
    data[len(data) // 2] ^= 0xFF
    changed.write_bytes(bytes(data))
    done = _cli("verify", str(export), "--key", str(keys[1]))
    assert done.returncode == 2, done.stdout
    assert f"{TYPE}.{kind}' has sha256" in done.stderr
    assert "Traceback" not in done.stderr
    backend = "numpy" if kind == "npz" else "onnxruntime"
    with pytest.raises(PolicyExportError, match=rf"{TYPE}\.{kind}' has sha256"):  # the robot's own refusal
        TypePolicyRuntime(export, TYPE, backend=backend, trusted_key=keys[1])


def test_an_export_signed_before_the_oldest_accepted_time_is_refused(
    signed_export: Path, keys: tuple[Path, Path], tmp_path: Path
) -> None:
    """Rollback: a signed but superseded export was accepted (nothing in the signature said when)."""
    old = _copy(signed_export, tmp_path / "old")
    sign_export(old, keys[0], signed_at=dt.datetime(2026, 1, 1, tzinfo=dt.UTC))
    TypePolicyRuntime(old, TYPE, backend="numpy", trusted_key=keys[1])  # no minimum: accepted
    with pytest.raises(
        PolicySignatureError, match=r"signed at 2026-01-01T00:00:00Z, before the oldest signature this robot accepts"
    ):
        TypePolicyRuntime(old, TYPE, backend="numpy", trusted_key=keys[1], oldest_signature="2026-06-01")
    TypePolicyRuntime(signed_export, TYPE, backend="numpy", trusted_key=keys[1], oldest_signature="2026-06-01")
    done = _cli("verify", str(old), "--key", str(keys[1]), "--oldest", "2026-06-01T00:00:00Z")
    assert done.returncode == 2, done.stderr
    assert "before the oldest signature" in done.stderr
    with pytest.raises(PolicySignatureError, match=r"oldest_signature 'soon' is not an ISO 8601 time"):
        TypePolicyRuntime(old, TYPE, backend="numpy", trusted_key=keys[1], oldest_signature="soon")
    legacy = _copy(signed_export, tmp_path / "legacy")  # a version-1 signature: no time in it
    signature = json.loads((legacy / SIGNATURE_FILE).read_text())
    (legacy / SIGNATURE_FILE).write_text(json.dumps({**signature, "version": 1}))
    with pytest.raises(PolicySignatureError, match=r"signature version 1, this robot reads version 2"):
        TypePolicyRuntime(legacy, TYPE, backend="numpy", trusted_key=keys[1])


# --- the runtime raises only its documented errors; one NaN rule ---------------------------------------------------


def _rewrite_manifest(export: Path, **changes: object) -> None:
    manifest = json.loads((export / MANIFEST_FILE).read_text())
    entry = next(t for t in manifest["types"] if t["type_name"] == TYPE)
    entry.update(changes)
    (export / MANIFEST_FILE).write_text(json.dumps(manifest))


def test_damaged_inputs_raise_only_policy_export_errors(signed_export: Path, tmp_path: Path) -> None:
    """Failed on the code of 2026-12-20 with UnicodeDecodeError, MemoryError and TypeError."""
    export = _copy(signed_export, tmp_path / "export")
    manifest = (export / MANIFEST_FILE).read_bytes()
    (export / MANIFEST_FILE).write_bytes(b"\xff\xfe" + manifest)
    with pytest.raises(PolicyExportError, match=r"manifest.json' is not UTF-8 JSON \(UnicodeDecodeError"):
        TypePolicyRuntime(export, TYPE, backend="numpy")
    (export / MANIFEST_FILE).write_bytes(manifest)
    _rewrite_manifest(export, hidden_size=2**46)
    with pytest.raises(PolicyExportError):
        TypePolicyRuntime(export, TYPE, backend="onnxruntime")
    (export / MANIFEST_FILE).write_bytes(manifest)
    with pytest.raises(PolicyExportError, match=r"cannot be loaded \(TypeError"):
        TypePolicyRuntime(export, TYPE, backend="onnxruntime", intra_op_threads="two")  # type: ignore[arg-type]
    with pytest.raises(PolicyExportError, match=r"agent_type must be a type name \(str\), not 5"):
        TypePolicyRuntime(export, 5, backend="numpy")  # type: ignore[arg-type]


@pytest.mark.parametrize("backend", ["native", "numpy"])
@pytest.mark.parametrize(
    ("field", "value"), [("normalizer.clip", np.nan), ("normalizer.shift", np.nan), ("normalizer.divisor", 0.0)]
)
def test_a_nan_normaliser_is_refused_by_both_steps_alike(
    signed_export: Path, tmp_path: Path, backend: str, field: str, value: float
) -> None:
    """One rule: before, numpy turned a NaN clip into NaN everywhere while C did not clip at all."""
    export = _copy(signed_export, tmp_path / "export")
    weights = export / f"{TYPE}.npz"
    entry = ExportManifest.read(export).type_policy(TYPE)
    with np.load(weights) as archive:
        arrays = {name: archive[name] for name in archive.files}
    arrays["normalizer.shift"] = np.zeros(entry.obs_size, np.float32)
    arrays["normalizer.divisor"] = np.ones(entry.obs_size, np.float32)
    arrays["normalizer.clip"] = np.float32(5.0)
    arrays[field] = np.full_like(arrays[field], value)
    np.savez(weights, **arrays)
    _rewrite_manifest(export, weights_sha256=file_sha256(weights))
    with pytest.raises(PolicyExportError, match=r"policy normaliser: .*the export is damaged"):
        TypePolicyRuntime(export, TYPE, backend=backend)


def test_the_team_launcher_refuses_an_unsigned_export_before_starting_anything(
    signed_export: Path, keys: tuple[Path, Path], tmp_path: Path
) -> None:
    unsigned = _copy(signed_export, tmp_path / "unsigned")
    (unsigned / SIGNATURE_FILE).unlink()
    done = subprocess.run(
        [sys.executable, "-m", "stsr_ros.team", "--export", str(unsigned), "--agent-param", f"trusted_key:={keys[1]}"],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT), STSR_LOCK_DIR=str(tmp_path / "locks")),
        text=True,
        capture_output=True,
        check=False,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr
    assert "unsigned exports are refused" in done.stderr
    assert "[team] started" not in done.stderr
