"""One agent's policy step as one compiled call: the numpy backend's function without ~40 numpy calls per step.

A robot answers one observation at a time, and between two observations the DDS stack and the other processes run,
so each numpy call of a step meets cold caches: the numpy step takes ~33 us in a tight loop but adds ~0.1 ms to a
round trip (docs/DEPLOYMENT.md). ``stsr_ros/native/policy_step.c`` computes the same step in plain C (float32, the
weights of the export's ``<type>.npz`` in torch's layout) in one ctypes call, including the input and output checks.

The C file is compiled on first use with the system's C compiler (``$CC``, else ``cc``) into a cache directory
(``$STSR_NATIVE_CACHE``, else ``$XDG_CACHE_HOME/stsr`` or ``~/.cache/stsr``), under a name that carries the sha256
of the source, the compiler's version and the platform, so a changed source or compiler compiles again and two
versions never mix; the library is written under a temporary name and renamed, so a crash leaves no half file.
``NativeUnavailableError`` says why when there is no compiler or it fails: the ``auto`` backend then uses numpy.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import numpy.typing as npt

from stsr_ros.errors import PolicyExportError
from stsr_ros.numpy_policy import NumpyTypePolicy

__all__ = ["BAD_OBSERVATION", "BAD_OUTPUT", "EMPTY_MASK", "NativeTypePolicy", "NativeUnavailableError", "library"]

SOURCE = Path(__file__).parent / "native" / "policy_step.c"
BAD_OBSERVATION, EMPTY_MASK, BAD_OUTPUT = -1, -2, -3
"""Return codes of ``stsr_policy_step`` other than an action (see the C file)."""

Float32Array = npt.NDArray[np.float32]


class NativeUnavailableError(PolicyExportError):
    """The compiled step cannot be built or loaded here (no C compiler, a failed build); numpy can run the policy."""


class _Policy(ctypes.Structure):
    _fields_ = [
        ("obs_size", ctypes.c_int32),
        ("n_actions", ctypes.c_int32),
        ("embed_size", ctypes.c_int32),
        ("latent_size", ctypes.c_int32),
        ("hidden_size", ctypes.c_int32),
        ("normalize", ctypes.c_int32),
        ("clip", ctypes.c_float),
        *((name, ctypes.c_void_p) for name in ("shift", "divisor", "w_obs", "b_obs", "w_act", "w_shared")),
        *((name, ctypes.c_void_p) for name in ("b_shared", "w_ih", "w_hh", "b_ih", "b_hh", "w_head", "b_head")),
        *((name, ctypes.c_void_p) for name in ("x", "e", "latent", "gi", "gh")),
    ]


def _cache_dir() -> Path:
    if os.environ.get("STSR_NATIVE_CACHE"):
        return Path(os.environ["STSR_NATIVE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "stsr"


@functools.cache  # a failure raises and is not cached: the next policy load tries again
def library() -> ctypes.CDLL:
    """The compiled step (built on first use, then loaded from the cache); NativeUnavailableError says why not."""
    compiler = os.environ.get("CC") or "cc"
    if shutil.which(compiler) is None:
        raise NativeUnavailableError(f"no C compiler {compiler!r} on PATH to build {SOURCE.name}: set CC")
    try:
        version = subprocess.run(
            [compiler, "--version"], check=False, capture_output=True, text=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError) as error:
        raise NativeUnavailableError(f"C compiler {compiler!r} does not run: {error}") from error
    source = SOURCE.read_bytes()
    key = hashlib.sha256(source + version.encode() + platform.platform().encode() + sys.version.encode()).hexdigest()
    target = _cache_dir() / f"policy_step-{key[:16]}.so"
    if not target.is_file():
        try:
            _build(compiler, target)
        except OSError as error:  # a read-only or full cache directory: numpy still runs the policy
            raise NativeUnavailableError(
                f"cannot build {target.name} in {str(target.parent)!r} ({type(error).__name__}: {error}); set "
                "STSR_NATIVE_CACHE to a writable directory"
            ) from error
    try:
        loaded = ctypes.CDLL(str(target))
    except OSError as error:
        raise NativeUnavailableError(f"{target} cannot be loaded ({error}); delete it to build it again") from error
    step = loaded.stsr_policy_step
    step.restype = ctypes.c_int
    step.argtypes = [
        ctypes.POINTER(_Policy),
        ctypes.c_void_p,
        ctypes.c_char_p,
        ctypes.c_int32,
        ctypes.c_void_p,
        ctypes.c_void_p,
        ctypes.c_void_p,
    ]
    return loaded


def _build(compiler: str, target: Path) -> None:
    """Compile the C file into ``target``: written under a temporary name in the same directory, then renamed."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        built = Path(tmp) / target.name
        command = [compiler, "-O3", "-std=c99", "-shared", "-fPIC", str(SOURCE), "-o", str(built), "-lm"]
        try:
            done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=120)
        except subprocess.SubprocessError as error:
            raise NativeUnavailableError(f"{' '.join(command)} failed: {error}") from error
        if done.returncode != 0:
            raise NativeUnavailableError(f"{' '.join(command)} failed ({done.returncode}): {done.stderr.strip()}")
        built.replace(target)


def _f32(array: npt.ArrayLike) -> Float32Array:
    return np.ascontiguousarray(array, dtype=np.float32)


class NativeTypePolicy:
    """The compiled step over the weights of one type (an npz checked by ``NumpyTypePolicy``'s shape rules)."""

    def __init__(self, arrays: dict[str, Float32Array], obs_size: int, n_actions: int, hidden_size: int) -> None:
        NumpyTypePolicy(arrays, obs_size, n_actions, hidden_size)  # the same checks of names, shapes and dtypes
        self._step = library().stsr_policy_step
        embed, latent = arrays["adapter.obs_embed.weight"].shape[0], arrays["shared_layer.weight"].shape[0]
        normalize = "normalizer.shift" in arrays
        self._keep = {
            "shift": _f32(arrays.get("normalizer.shift", np.zeros(obs_size))),
            "divisor": _f32(arrays.get("normalizer.divisor", np.ones(obs_size))),
            "w_obs": _f32(arrays["adapter.obs_embed.weight"]),
            "b_obs": _f32(arrays["adapter.obs_embed.bias"]),
            "w_act": _f32(arrays["adapter.action_embed.weight"]),
            "w_shared": _f32(arrays["shared_layer.weight"]),
            "b_shared": _f32(arrays["shared_layer.bias"]),
            "w_ih": _f32(arrays["cell.weight_ih"]),
            "w_hh": _f32(arrays["cell.weight_hh"]),
            "b_ih": _f32(arrays["cell.bias_ih"]),
            "b_hh": _f32(arrays["cell.bias_hh"]),
            "w_head": _f32(arrays["head.weight"]),
            "b_head": _f32(arrays["head.bias"]),
            "x": np.zeros(obs_size, np.float32),
            "e": np.zeros(embed, np.float32),
            "latent": np.zeros(latent, np.float32),
            "gi": np.zeros(3 * hidden_size, np.float32),
            "gh": np.zeros(3 * hidden_size, np.float32),
        }
        clip = float(arrays["normalizer.clip"]) if normalize else float("inf")
        self._policy = _Policy(
            obs_size,
            n_actions,
            embed,
            latent,
            hidden_size,
            int(normalize),
            clip,
            *(array.ctypes.data for array in self._keep.values()),
        )
        self._policy_ref = ctypes.byref(self._policy)
        self.obs_size, self.n_actions, self.hidden_size = obs_size, n_actions, hidden_size

    @classmethod
    def load(cls, path: Path, obs_size: int, n_actions: int, hidden_size: int) -> NativeTypePolicy:
        return cls(NumpyTypePolicy.read_arrays(path), obs_size, n_actions, hidden_size)

    def step(self, observation: int, mask: bytes, last_action: int, *, hidden: int, hidden_out: int, q: int) -> int:
        """One step on raw addresses of float32 buffers of the right sizes (``mask``: one byte 0/1 per action)."""
        return int(self._step(self._policy_ref, observation, mask, last_action, hidden, hidden_out, q))
