"""Run one agent type's exported policy on a robot: compiled C, numpy or onnxruntime, never torch.

``TypePolicyRuntime`` loads the type's policy from an export directory after checking its sha256 against the
manifest: with ``backend="native"`` the weights file in one compiled call per step (``stsr_ros.native_policy``, built
on first use with the system's C compiler), with ``backend="numpy"`` the same weights with numpy
(``stsr_ros.numpy_policy``), with ``backend="onnxruntime"`` the ONNX graph; ``"auto"`` (default) is native where it
builds, else numpy, and says why in ``backend_note``. onnxruntime is imported only by its own backend. All compute
the same function (to 1e-5, the same greedy actions; tested) and every check below applies to each. It carries the
recurrent state of one agent from step to step, exactly as the trainer's greedy evaluation does: at the first step
of an episode the hidden state and the last action are zeros; after each step the hidden state is the policy's
``hidden_out`` and the last action is the one-hot of the action that was sent.

The outputs are checked as well as the inputs: a finite observation can still drive the network out of float32 range
(all values 3.4e38 give NaN Q values and a NaN hidden state). Then the recurrent state is reset to zeros, since NaN
would stay in it for the rest of the episode, and ``NonFiniteOutputError`` is raised; a greedy action that the mask
forbids raises ``ForbiddenActionError``. ``safe_action_for`` gives the fallback that the mask allows.
"""

from __future__ import annotations

import array
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from stsr_ros.errors import (
    BadActionMaskError,
    BadObservationError,
    EmptyActionMaskError,
    ForbiddenActionError,
    NonFiniteObservationError,
    NonFiniteOutputError,
    PolicyExportError,
    PolicyRuntimeError,
    StsrRosError,
)
from stsr_ros.export_integrity import VerifiedExport, open_export
from stsr_ros.export_manifest import TypePolicyManifest
from stsr_ros.native_policy import BAD_OBSERVATION, BAD_OUTPUT, EMPTY_MASK, NativeTypePolicy, NativeUnavailableError
from stsr_ros.numpy_policy import NumpyTypePolicy

__all__ = ["BACKENDS", "TypePolicyRuntime", "open_policy_export", "safe_action_for"]

BACKENDS = ("auto", "native", "numpy", "onnxruntime")
"""How a runtime evaluates the policy: the export's weights in one compiled call (native, stsr_ros.native_policy),
with numpy, or its ONNX graph; auto (default) is native where it builds here, else numpy."""

# (observation, last_action, action_mask, hidden) -> (q, action, hidden_out), each with a batch axis of 1
_Step = Callable[
    [npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.bool_], npt.NDArray[np.float32]],
    tuple[npt.NDArray[np.float32], npt.NDArray[np.int64], npt.NDArray[np.float32]],
]


def safe_action_for(action_mask: npt.ArrayLike, safe_action: int, n_actions: int | None = None) -> int:
    """The fallback action for this mask: ``safe_action`` (stop) if the mask allows it, else the first allowed action.

    A mask that cannot be judged (wrong length for ``n_actions``, or allowing nothing) gives ``safe_action``: the
    answer is flagged as a fallback either way, and the simulator treats a forbidden action as a no-op.
    """
    mask = np.asarray(action_mask, dtype=np.bool_).ravel()
    if (n_actions is not None and mask.size != n_actions) or not mask.any():
        return safe_action
    if 0 <= safe_action < mask.size and mask[safe_action]:
        return safe_action
    return int(np.flatnonzero(mask)[0])


def open_policy_export(
    export_dir: Path | str, *, trusted_key: Path | str | None = None, oldest_signature: str = ""
) -> VerifiedExport:
    """The robot's one way to open an export: the manifest read once and, with ``trusted_key``, its signature checked
    on those bytes (``stsr_ros.signing``, imported only then: cryptography is needed only with a key) and no older
    than ``oldest_signature`` (ISO 8601, empty: any). Raises ``PolicyExportError`` or a subclass."""
    if trusted_key is None:
        if oldest_signature:
            raise PolicyExportError(
                f"oldest_signature={oldest_signature!r} needs trusted_key: without a key no signature is checked"
            )
        return open_export(export_dir)
    from stsr_ros.signing import open_signed_export, parse_time  # noqa: PLC0415 - cryptography, only with a key

    oldest = parse_time(oldest_signature, "oldest_signature") if oldest_signature else None
    return open_signed_export(export_dir, trusted_key, oldest=oldest)


def _mask_bytes(action_mask: npt.ArrayLike) -> bytes:
    return np.asarray(action_mask, dtype=np.bool_).reshape(-1).tobytes()


class TypePolicyRuntime:
    """The greedy policy of one agent of one type, with its recurrent state.

    ``act(observation, action_mask)`` validates the input (raising an ``InputFaultError`` subclass that leaves the state
    untouched), runs one step and returns the greedy action. ``record_action(a)`` overrides the last action when the
    robot sent something else (a fallback), so the next step sees what was really executed.
    """

    def __init__(
        self,
        export: Path | str | VerifiedExport,
        agent_type: str,
        *,
        backend: str = "auto",
        intra_op_threads: int = 1,
        trusted_key: Path | str | None = None,
        oldest_signature: str = "",
    ) -> None:
        """``export``: an export directory, opened here (with ``trusted_key``, only if signed by it, no earlier than
        ``oldest_signature``), or one the caller opened already with ``open_policy_export`` (the agent: the
        signature is verified once). Raises only ``PolicyExportError`` and its subclasses."""
        try:
            self._load(
                export,
                agent_type,
                backend=backend,
                intra_op_threads=intra_op_threads,
                trusted_key=trusted_key,
                oldest_signature=oldest_signature,
            )
        except StsrRosError:
            raise
        except (TypeError, ValueError, OverflowError, MemoryError, UnicodeDecodeError, OSError) as error:
            raise PolicyExportError(
                f"policy {agent_type!r} of {str(getattr(export, 'export_dir', export))!r} cannot be loaded "
                f"({type(error).__name__}: {error}); check the arguments, or re-export the run"
            ) from error

    def _load(
        self,
        export: Path | str | VerifiedExport,
        agent_type: str,
        *,
        backend: str,
        intra_op_threads: int,
        trusted_key: Path | str | None,
        oldest_signature: str,
    ) -> None:
        if not isinstance(export, VerifiedExport):
            export = open_policy_export(export, trusted_key=trusted_key, oldest_signature=oldest_signature)
        elif trusted_key is not None and export.signature is None:
            raise PolicyExportError(
                f"export {str(export.export_dir)!r} was opened without a signature check but trusted_key is set; "
                "open it with open_policy_export(..., trusted_key=...)"
            )
        if not isinstance(agent_type, str):
            raise PolicyExportError(f"agent_type must be a type name (str), not {agent_type!r}")
        self.export = export
        self.export_dir = export.export_dir
        self.manifest = export.manifest
        self.type_policy: TypePolicyManifest = self.manifest.type_policy(agent_type)
        spec = self.type_policy
        self._native: NativeTypePolicy | None = None
        self.backend_note = ""
        """Why ``auto`` fell back to numpy (empty otherwise)."""
        if backend in ("auto", "native"):
            try:
                self._native = self._native_backend()
                backend = "native"
            except NativeUnavailableError as error:
                if backend == "native":
                    raise
                self.backend_note = f"native step unavailable, numpy used: {error}"
                backend = "numpy"
        if backend == "numpy":
            self._run = self._numpy_backend()
        elif backend == "onnxruntime":
            self._run = self._onnxruntime_backend(intra_op_threads)
        elif backend != "native":
            raise PolicyExportError(
                f"backend {backend!r} is not one of {BACKENDS!r}; pass auto (the default), native, numpy or onnxruntime"
            )
        self.backend = backend
        self._hidden = np.zeros((1, spec.hidden_size), dtype=np.float32)
        self._hidden_next = np.zeros((1, spec.hidden_size), dtype=np.float32)
        self._last_action = np.zeros((1, spec.n_actions), dtype=np.float32)
        self._last_index = -1
        self.last_q: npt.NDArray[np.float32] = np.zeros(spec.n_actions, dtype=np.float32)
        self._q = np.zeros(spec.n_actions, dtype=np.float32)
        # The native step's buffers by address (fixed arrays; the two hidden states swap after each step).
        self._addresses = (self._hidden.ctypes.data, self._hidden_next.ctypes.data)
        self._q_address = self._q.ctypes.data

    def _weights(self) -> bytes:
        """The type's weights file, read once and checked: the bytes every backend but onnxruntime loads."""
        return self.export.file_bytes(self.type_policy, "weights")

    def _numpy_backend(self) -> _Step:
        spec = self.type_policy
        arrays = NumpyTypePolicy.read_arrays(self._weights(), str(self.export_dir / spec.weights_file))
        return NumpyTypePolicy(arrays, spec.obs_size, spec.n_actions, spec.hidden_size).step

    def _native_backend(self) -> NativeTypePolicy:
        spec = self.type_policy
        if not spec.weights_file:  # an old export: auto falls back to numpy, which then says to re-export
            raise NativeUnavailableError(f"export {str(self.export_dir)!r} has no weights file")
        name = str(self.export_dir / spec.weights_file)
        return NativeTypePolicy.load(self._weights(), name, spec.obs_size, spec.n_actions, spec.hidden_size)

    def _onnxruntime_backend(self, intra_op_threads: int) -> _Step:
        # Imported here: a robot on the numpy backend never loads onnxruntime (about 35 MB and 0.1 s of its start).
        import onnxruntime  # noqa: PLC0415 - onnxruntime only for the onnx backend

        spec = self.type_policy
        graph_path = self.export_dir / spec.graph_file
        graph = self.export.file_bytes(spec, "graph")  # read once, checked, and given to onnxruntime as these bytes
        options = onnxruntime.SessionOptions()
        # One robot runs one small policy per step; a thread pool only adds wake-up latency and memory.
        options.intra_op_num_threads = intra_op_threads
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        try:
            session = onnxruntime.InferenceSession(graph, sess_options=options, providers=["CPUExecutionProvider"])
        except Exception as error:  # onnxruntime raises its own unexported exception classes
            raise PolicyExportError(
                f"graph {str(graph_path)!r} of type {spec.type_name!r} matches its sha256 but onnxruntime cannot load "
                f"it ({type(error).__name__}: {error}); the export is damaged or from an incompatible exporter: "
                "re-export the run"
            ) from error

        def run(
            obs: npt.NDArray[np.float32],
            last_action: npt.NDArray[np.float32],
            mask: npt.NDArray[np.bool_],
            hidden: npt.NDArray[np.float32],
        ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64], npt.NDArray[np.float32]]:
            try:
                q, action, hidden_out = session.run(
                    None, {"observation": obs, "last_action": last_action, "action_mask": mask, "hidden": hidden}
                )
            except Exception as error:  # onnxruntime raises its own unexported exception classes
                raise PolicyRuntimeError(
                    f"onnxruntime failed on type {spec.type_name!r}: {error}; the export may not match "
                    "this onnxruntime version: re-export the run"
                ) from error
            return q, action, hidden_out

        return run

    @property
    def obs_size(self) -> int:
        return self.type_policy.obs_size

    @property
    def n_actions(self) -> int:
        return self.type_policy.n_actions

    @property
    def safe_action(self) -> int:
        return self.type_policy.safe_action

    def reset(self) -> None:
        """Start a new episode: zero hidden state, no last action."""
        self._hidden[:] = 0.0
        self._last_action[:] = 0.0
        self._last_index = -1

    def check_input(
        self, observation: npt.ArrayLike, action_mask: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
        """The observation and mask as [1, size] arrays, or an ``InputFaultError`` naming what is wrong."""
        name = self.type_policy.type_name
        try:
            obs = np.asarray(observation, dtype=np.float32).reshape(1, -1)
        except (TypeError, ValueError, OverflowError) as error:
            raise BadObservationError(
                f"observation for type {name!r} is not a vector of numbers ({type(error).__name__}: {error})"
            ) from error
        try:
            mask = np.asarray(action_mask, dtype=np.bool_).reshape(1, -1)
        except (TypeError, ValueError) as error:
            raise BadActionMaskError(
                f"action mask for type {name!r} is not a vector of booleans ({type(error).__name__}: {error})"
            ) from error
        if obs.shape[1] != self.obs_size:
            raise BadObservationError(
                f"observation of length {obs.shape[1]} for type {name!r}, which observes {self.obs_size} values; "
                "check that the robot runs the policy of its own type"
            )
        if mask.shape[1] != self.n_actions:
            raise BadActionMaskError(
                f"action mask of length {mask.shape[1]} for type {name!r}, which has {self.n_actions} actions; "
                "check that the robot runs the policy of its own type"
            )
        if not np.isfinite(obs).all():
            bad = np.flatnonzero(~np.isfinite(obs[0]))
            raise NonFiniteObservationError(
                f"observation holds non-finite values at indices {bad[:8].tolist()!r} "
                f"(e.g. {float(obs[0, bad[0]])!r}); observations must be finite: check the sensor pipeline"
            )
        if not mask.any():
            raise EmptyActionMaskError(
                f"action mask for type {name!r} allows none of its {self.n_actions} actions; at least one must be "
                "allowed (a dead agent's mask allows no_op)"
            )
        return obs, mask

    def act(self, observation: npt.ArrayLike, action_mask: npt.ArrayLike) -> int:
        """One greedy step: validate, run the graph, advance the recurrent state, return the action index.

        Raises an ``InputFaultError`` (state untouched) for bad input, ``NonFiniteOutputError`` (state reset) when Q
        of an allowed action or the next hidden state is not finite, ``ForbiddenActionError`` (state untouched) when
        the greedy action is not allowed by the mask. The caller then sends and records a fallback action.
        """
        if self._native is not None:
            return self._act_native(observation, action_mask)
        obs, mask = self.check_input(observation, action_mask)
        q, action, hidden_out = self._run(obs, self._last_action, mask, self._hidden)
        name = self.type_policy.type_name
        q_row = np.asarray(q[0], dtype=np.float32)
        next_hidden = np.ascontiguousarray(hidden_out, dtype=np.float32)
        allowed = mask[0]
        if not (np.isfinite(q_row[allowed]).all() and np.isfinite(next_hidden).all()):
            self.reset()
            bad_q = np.flatnonzero(allowed & ~np.isfinite(q_row))
            raise NonFiniteOutputError(
                f"type {name!r}: the policy output is not finite (Q of allowed actions {bad_q[:8].tolist()!r}, "
                f"{int((~np.isfinite(next_hidden)).sum())} of {next_hidden.size} hidden values) for an observation "
                f"with max |value| {float(np.abs(obs).max())!r}; the recurrent state was reset: check the sensor "
                "pipeline's scaling"
            )
        chosen = int(action[0])
        if not (0 <= chosen < self.n_actions and allowed[chosen]):
            raise ForbiddenActionError(
                f"type {name!r}: the graph chose action {chosen!r}, which the mask {allowed.astype(int).tolist()!r} "
                "forbids or which is out of range; the export may be damaged: re-export the run"
            )
        self._hidden = next_hidden
        self.last_q = q_row
        self.record_action(chosen)
        return chosen

    def _act_native(self, observation: npt.ArrayLike, action_mask: npt.ArrayLike) -> int:
        """`act` in one compiled call: the same checks, errors and state rules (the C file returns a code)."""
        if isinstance(observation, array.array) and observation.typecode == "f":
            obs_address, obs_size = observation.buffer_info()  # a message's float32[] field: no copy
        else:
            obs = np.ascontiguousarray(self.check_input(observation, action_mask)[0]).reshape(-1)
            obs_address, obs_size = obs.ctypes.data, obs.size
        try:  # a message's bool[] field is a list of bools: one byte each; anything else as numpy reads it
            mask = bytes(action_mask) if isinstance(action_mask, list) else _mask_bytes(action_mask)
        except (TypeError, ValueError):
            mask = _mask_bytes(self.check_input(observation, action_mask)[1])
        if obs_size != self.obs_size or len(mask) != self.n_actions:
            self.check_input(observation, action_mask)  # raises the error that names what is wrong
        assert self._native is not None
        hidden, hidden_next = self._addresses
        code = self._native.step(
            obs_address, mask, self._last_index, hidden=hidden, hidden_out=hidden_next, q=self._q_address
        )
        if code in {BAD_OBSERVATION, EMPTY_MASK}:
            self.check_input(observation, action_mask)  # raises NonFiniteObservationError / EmptyActionMaskError
            raise PolicyRuntimeError(f"native step refused an input that check_input accepts (code {code})")
        if code == BAD_OUTPUT or code < 0:
            allowed = np.frombuffer(mask, dtype=np.uint8) != 0
            bad_q = np.flatnonzero(allowed & ~np.isfinite(self._q))
            bad_hidden = int((~np.isfinite(self._hidden_next)).sum())
            largest = float(np.abs(np.asarray(observation, dtype=np.float32)).max())
            self.reset()
            raise NonFiniteOutputError(
                f"type {self.type_policy.type_name!r}: the policy output is not finite (Q of allowed actions "
                f"{bad_q[:8].tolist()!r}, {bad_hidden} of {self._hidden_next.size} hidden values) for an observation "
                f"with max |value| {largest!r}; the recurrent state was reset: check the sensor pipeline's scaling"
            )
        if code >= self.n_actions or not mask[code]:
            # The compiled step is code loaded from a cache: its answer is held to the mask as numpy's is.
            raise ForbiddenActionError(
                f"type {self.type_policy.type_name!r}: the native step chose action {code!r}, which the mask "
                f"{list(np.frombuffer(mask, dtype=np.uint8) != 0)!r} forbids or which is out of range; the compiled "
                "library may be damaged: delete the native cache or run backend numpy"
            )
        self._hidden, self._hidden_next = self._hidden_next, self._hidden
        self._addresses = self._addresses[::-1]
        self.last_q = self._q.copy()
        self.record_action(code)
        return code

    def record_action(self, action: int) -> None:
        """Make ``action`` the last action seen by the next step (the one-hot input of the graph)."""
        if not 0 <= action < self.n_actions:
            raise PolicyRuntimeError(
                f"action {action!r} is outside 0..{self.n_actions - 1} of type {self.type_policy.type_name!r}"
            )
        self._last_index = action
        if self._native is None:  # the one-hot input of the numpy and onnxruntime steps
            self._last_action[:] = 0.0
            self._last_action[0, action] = 1.0
