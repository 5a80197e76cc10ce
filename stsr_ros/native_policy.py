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

The cache holds code the agent runs, so it is the agent's own (the second review loaded a library planted by another
user in a 0777 cache as root, and it ran): the directory is created 0700; it must be a directory (not a link) owned
by the agent's user, writable by nobody else (one that is only readable by others is tightened to 0700), and every
directory above it owned by that user or root and not writable by others unless sticky (``/tmp``); otherwise it is
refused with a ``NativeUnavailableError`` naming it. The build records the library's sha256 beside it
(``<name>.so.sha256``); a load reads the library once, checks those bytes against the record and loads the same bytes
(from an anonymous in-memory file, ``memfd_create``), so a library swapped or planted in the cache is never loaded
(a library without a record is built again). ``$STSR_NATIVE_CACHE`` is for a directory the agent's user owns.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import numpy.typing as npt

from stsr_ros.errors import PolicyExportError
from stsr_ros.numpy_policy import NumpyTypePolicy

__all__ = [
    "BAD_OBSERVATION",
    "BAD_OUTPUT",
    "EMPTY_MASK",
    "NativeTypePolicy",
    "NativeUnavailableError",
    "library",
    "private_cache_dir",
]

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


def _refuse(directory: Path, why: str) -> NativeUnavailableError:
    return NativeUnavailableError(
        f"native cache {str(directory)!r} {why}: a library there could be replaced by someone else, so it is not "
        "loaded; set STSR_NATIVE_CACHE to a directory only this user can write (it is created 0700)"
    )


def private_cache_dir(directory: Path) -> Path:
    """``directory``, created 0700 if missing, after checking that only this user (and root) can change what is in
    it; a NativeUnavailableError naming the directory and the reason otherwise."""
    user = os.geteuid()
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        info = os.lstat(directory)
    except OSError as error:
        raise NativeUnavailableError(
            f"cannot create the native cache {str(directory)!r} ({type(error).__name__}: {error}); set "
            "STSR_NATIVE_CACHE to a writable directory"
        ) from error
    if not stat.S_ISDIR(info.st_mode):
        raise _refuse(directory, "is not a directory (a link or a file)")
    if info.st_uid != user:
        raise _refuse(directory, f"is owned by uid {info.st_uid}, not by this user (uid {user})")
    if info.st_mode & 0o022:
        raise _refuse(directory, f"has mode {stat.S_IMODE(info.st_mode):04o}, writable by other users")
    if info.st_mode & 0o077:
        os.chmod(directory, 0o700)  # only readable by others: nothing could have been planted; keep it private
    for parent in directory.resolve().parents:
        above = os.stat(parent)
        if above.st_uid not in (user, 0):
            raise _refuse(directory, f"lies in {str(parent)!r}, owned by uid {above.st_uid}")
        if above.st_mode & 0o022 and not above.st_mode & stat.S_ISVTX:
            raise _refuse(directory, f"lies in {str(parent)!r}, writable by other users (mode {above.st_mode:o})")
    return directory


def _read_library(path: Path) -> bytes | None:
    """The bytes of the cached library ``path`` if it exists, is a regular file of this user and matches the sha256
    its build recorded; None when there is no library or no record (build it again)."""
    record = path.with_name(path.name + ".sha256")
    try:
        descriptor = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except FileNotFoundError:
        return None
    except OSError as error:
        raise NativeUnavailableError(
            f"{str(path)!r} cannot be opened ({error}); delete it to build it again"
        ) from error
    with os.fdopen(descriptor, "rb") as stream:
        info = os.fstat(stream.fileno())
        if not stat.S_ISREG(info.st_mode) or info.st_uid != os.geteuid():
            raise _refuse(path.parent, f"holds {path.name}, which is not a regular file of this user")
        data = stream.read()
    try:
        expected = record.read_text().strip()
    except FileNotFoundError:
        return None
    digest = hashlib.sha256(data).hexdigest()
    if digest != expected:
        raise NativeUnavailableError(
            f"{str(path)!r} has sha256 {digest!r} but its build recorded {expected!r}: the library was replaced after "
            "it was built, so it is not loaded; delete it (and its .sha256) to build it again"
        )
    return data


def _load_bytes(data: bytes, name: str) -> ctypes.CDLL:
    """Load the library in ``data`` (checked bytes) from an anonymous in-memory file: nothing on disk can change it
    between the check and the load."""
    if hasattr(os, "memfd_create"):
        descriptor = os.memfd_create(name, 0)
        try:
            os.write(descriptor, data)
            return ctypes.CDLL(f"/proc/self/fd/{descriptor}")
        finally:
            os.close(descriptor)
    with tempfile.TemporaryDirectory() as private:  # 0700, this process's own: a private copy of the checked bytes
        copy = Path(private) / name
        copy.write_bytes(data)
        return ctypes.CDLL(str(copy))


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
    target = private_cache_dir(_cache_dir()) / f"policy_step-{key[:16]}.so"
    data = _read_library(target)
    if data is None:
        try:
            data = _build(compiler, target)
        except OSError as error:  # a read-only or full cache directory: numpy still runs the policy
            raise NativeUnavailableError(
                f"cannot build {target.name} in {str(target.parent)!r} ({type(error).__name__}: {error}); set "
                "STSR_NATIVE_CACHE to a writable directory"
            ) from error
    try:
        loaded = _load_bytes(data, target.name)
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


def _build(compiler: str, target: Path) -> bytes:
    """Compile the C file into ``target`` and record its sha256 beside it (each written under a temporary name in
    the same directory, then renamed); the library's bytes as built."""
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        built = Path(tmp) / target.name
        command = [compiler, "-O3", "-std=c99", "-shared", "-fPIC", str(SOURCE), "-o", str(built), "-lm"]
        try:
            done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=120)
        except subprocess.SubprocessError as error:
            raise NativeUnavailableError(f"{' '.join(command)} failed: {error}") from error
        if done.returncode != 0:
            raise NativeUnavailableError(f"{' '.join(command)} failed ({done.returncode}): {done.stderr.strip()}")
        data = built.read_bytes()
        record = Path(tmp) / (target.name + ".sha256")
        record.write_text(hashlib.sha256(data).hexdigest() + "\n")
        record.replace(target.with_name(target.name + ".sha256"))
        built.replace(target)
    return data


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
    def load(cls, data: bytes, name: str, obs_size: int, n_actions: int, hidden_size: int) -> NativeTypePolicy:
        """The policy from ``data``, the checked bytes of the weights file ``name`` (named in error messages)."""
        return cls(NumpyTypePolicy.read_arrays(data, name), obs_size, n_actions, hidden_size)

    def step(self, observation: int, mask: bytes, last_action: int, *, hidden: int, hidden_out: int, q: int) -> int:
        """One step on raw addresses of float32 buffers of the right sizes (``mask``: one byte 0/1 per action)."""
        return int(self._step(self._policy_ref, observation, mask, last_action, hidden, hidden_out, q))
