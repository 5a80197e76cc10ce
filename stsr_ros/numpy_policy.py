"""One agent type's exported policy evaluated with numpy: the function of its ONNX graph, without onnxruntime.

The exporter writes each type's weights as ``<type>.npz`` (arrays only, read with ``allow_pickle=False``, so the file
cannot execute code; its sha256 is in the manifest, which a signature covers). The policy is small and fixed
(``stsr_train.method.networks.TypePolicy``), so its step is a few lines here:

    x      = clip((observation - shift) / divisor, -clip, clip)        (only when the run normalised observations)
    e      = relu(x W_obs^T + b_obs + last_action W_act^T)             (the type's adapter)
    latent = relu(e W_shared^T + b_shared)                             (the shared layer)
    hidden_out = GRUCell(latent, hidden)                               (torch's gate layout: r, z, n)
    q      = hidden_out W_head^T + b_head, -inf where the mask forbids; action = first index of the largest q

which is what the graph computes (checked against the torch module and onnxruntime at export and in the tests, to
1e-5). Without onnxruntime a robot process starts sooner and holds about 30 MB less (bench/bench_deploy.py); a step
costs about the same CPU as the graph's ``session.run``.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import numpy.typing as npt

from stsr_ros.errors import PolicyExportError

__all__ = ["WEIGHT_NAMES", "NumpyTypePolicy", "weight_shapes"]

Float32Array = npt.NDArray[np.float32]

# The torch state-dict names of the type policy's parameters (the normaliser's only when it is enabled).
WEIGHT_NAMES = (
    "adapter.obs_embed.weight",
    "adapter.obs_embed.bias",
    "adapter.action_embed.weight",
    "shared_layer.weight",
    "shared_layer.bias",
    "cell.weight_ih",
    "cell.weight_hh",
    "cell.bias_ih",
    "cell.bias_hh",
    "head.weight",
    "head.bias",
)
NORMALIZER_NAMES = ("normalizer.shift", "normalizer.divisor", "normalizer.clip")


def weight_shapes(
    arrays: dict[str, Float32Array], obs_size: int, n_actions: int, hidden_size: int
) -> dict[str, tuple[int, ...]]:
    """The shape every array must have for these interface sizes (embedding and latent widths read from the file)."""
    embed = arrays["adapter.obs_embed.weight"].shape[0] if "adapter.obs_embed.weight" in arrays else 0
    latent = arrays["shared_layer.weight"].shape[0] if "shared_layer.weight" in arrays else 0
    shapes: dict[str, tuple[int, ...]] = {
        "adapter.obs_embed.weight": (embed, obs_size),
        "adapter.obs_embed.bias": (embed,),
        "adapter.action_embed.weight": (embed, n_actions),
        "shared_layer.weight": (latent, embed),
        "shared_layer.bias": (latent,),
        "cell.weight_ih": (3 * hidden_size, latent),
        "cell.weight_hh": (3 * hidden_size, hidden_size),
        "cell.bias_ih": (3 * hidden_size,),
        "cell.bias_hh": (3 * hidden_size,),
        "head.weight": (n_actions, hidden_size),
        "head.bias": (n_actions,),
    }
    if any(name in arrays for name in NORMALIZER_NAMES):
        shapes.update({"normalizer.shift": (obs_size,), "normalizer.divisor": (obs_size,), "normalizer.clip": ()})
    return shapes


def _check_normalizer(arrays: dict[str, Float32Array]) -> None:
    """The one rule for the observation normaliser, which the numpy and the native step both load through: shift
    and divisor finite, divisor > 0, clip > 0 (inf: no clipping); NaN anywhere is a damaged export, refused at load
    (the two steps treated a NaN clip differently: numpy made every value NaN, C did not clip)."""
    if "normalizer.shift" not in arrays:
        return
    shift, divisor, clip = arrays["normalizer.shift"], arrays["normalizer.divisor"], arrays["normalizer.clip"]
    bad = []
    if not np.isfinite(shift).all():
        bad.append(f"shift holds {int((~np.isfinite(shift)).sum())} non-finite values")
    if not (np.isfinite(divisor).all() and (divisor > 0).all()):
        bad.append("divisor holds values that are not finite and > 0")
    if not float(clip) > 0:  # NaN fails this too
        bad.append(f"clip is {float(clip)!r}")
    if bad:
        raise PolicyExportError(
            f"policy normaliser: {'; '.join(bad)}; a trained normaliser has finite shifts, positive divisors and a "
            "positive clip: the export is damaged, re-export the run"
        )


class NumpyTypePolicy:
    """The exported graph's step, ``(observation, last_action, action_mask, hidden) -> (q, action, hidden_out)``,
    on arrays with a batch axis, as the graph's interface (``stsr_ros.export_manifest``) describes."""

    def __init__(self, arrays: dict[str, Float32Array], obs_size: int, n_actions: int, hidden_size: int) -> None:
        expected = weight_shapes(arrays, obs_size, n_actions, hidden_size)
        missing = sorted(set(expected) - set(arrays))
        unexpected = sorted(set(arrays) - set(expected))
        if missing or unexpected:
            raise PolicyExportError(
                f"policy weights lack {missing!r} and hold unknown arrays {unexpected!r}; the file was not written by "
                "this exporter: re-export the run"
            )
        for name, shape in expected.items():
            if arrays[name].shape != shape or arrays[name].dtype != np.float32:
                raise PolicyExportError(
                    f"policy weight {name!r} is {arrays[name].dtype} {arrays[name].shape!r}, expected float32 "
                    f"{shape!r} for obs_size={obs_size}, n_actions={n_actions}, hidden_size={hidden_size}: re-export "
                    "the run"
                )
        _check_normalizer(arrays)
        self.hidden_size = hidden_size
        self._normalize = "normalizer.shift" in arrays
        self._shift = arrays.get("normalizer.shift", np.zeros(obs_size, np.float32))
        self._divisor = arrays.get("normalizer.divisor", np.ones(obs_size, np.float32))
        self._clip = float(arrays.get("normalizer.clip", np.float32(np.inf)))
        # Fewer, larger products, since each numpy call costs about a microsecond whatever its size: the adapter's two
        # Linear layers as one on [x, last_action], and the GRU's two on [latent, hidden], whose columns are
        # [r and z gates (input + hidden parts summed by the product), n's input part, n's hidden part]. The r and z
        # columns are halved so that sigmoid(v) = (1 + tanh(v / 2)) / 2 needs no extra scaling (and cannot overflow).
        h = hidden_size
        self._adapter = np.ascontiguousarray(
            np.concatenate([arrays["adapter.obs_embed.weight"], arrays["adapter.action_embed.weight"]], axis=1).T
        )
        self._adapter_bias = arrays["adapter.obs_embed.bias"]
        self._shared = np.ascontiguousarray(arrays["shared_layer.weight"].T)
        self._shared_bias = arrays["shared_layer.bias"]
        w_ih, w_hh = arrays["cell.weight_ih"].T, arrays["cell.weight_hh"].T  # (latent, 3H), (H, 3H)
        b_ih, b_hh = arrays["cell.bias_ih"], arrays["cell.bias_hh"]
        latent = w_ih.shape[0]
        gates = np.zeros((latent + h, 4 * h), np.float32)
        gates[:latent, : 2 * h] = w_ih[:, : 2 * h] * 0.5
        gates[latent:, : 2 * h] = w_hh[:, : 2 * h] * 0.5
        gates[:latent, 2 * h : 3 * h] = w_ih[:, 2 * h :]
        gates[latent:, 3 * h :] = w_hh[:, 2 * h :]
        self._gates = gates
        self._gates_bias = np.concatenate([(b_ih[: 2 * h] + b_hh[: 2 * h]) * 0.5, b_ih[2 * h :], b_hh[2 * h :]])
        self._head = np.ascontiguousarray(arrays["head.weight"].T)
        self._head_bias = arrays["head.bias"]

    @classmethod
    def load(cls, path: Path, obs_size: int, n_actions: int, hidden_size: int) -> NumpyTypePolicy:
        """Read ``path`` (an .npz of float32 arrays; pickled objects are refused): the exporter's own check."""
        return cls(cls.read_arrays(Path(path).read_bytes(), str(path)), obs_size, n_actions, hidden_size)

    @staticmethod
    def read_arrays(data: bytes, name: str) -> dict[str, Float32Array]:
        """The arrays of an export's weights file from its bytes ``data`` (read once, hashed, then parsed from the
        same bytes: ``stsr_ros.export_integrity``), or a PolicyExportError naming ``name`` (pickles are refused)."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as archive:
                return {name: archive[name] for name in archive.files}
        except (OSError, ValueError, TypeError, KeyError, MemoryError, zipfile.BadZipFile, EOFError) as error:
            raise PolicyExportError(
                f"weights {name!r} cannot be read as an npz of arrays ({type(error).__name__}: {error}); the "
                "export is damaged or was not written by this exporter: re-export the run"
            ) from error

    def step(
        self,
        observation: Float32Array,
        last_action: Float32Array,
        action_mask: npt.NDArray[np.bool_],
        hidden: Float32Array,
    ) -> tuple[Float32Array, npt.NDArray[np.int64], Float32Array]:
        """One step for a batch: masked Q (-inf where forbidden), greedy action, next hidden state."""
        # Overflow to inf or NaN is a possible outcome for extreme inputs; the caller checks the outputs.
        with np.errstate(all="ignore"):
            x = observation
            if self._normalize:
                x = x - self._shift
                x /= self._divisor
                # maximum/minimum rather than np.clip: the same result (NaN stays NaN), without its ~9 us of checks
                np.maximum(x, -self._clip, out=x)
                np.minimum(x, self._clip, out=x)
            embedding = np.concatenate([x, last_action], axis=1) @ self._adapter
            embedding += self._adapter_bias
            np.maximum(embedding, 0.0, out=embedding)
            latent = embedding @ self._shared
            latent += self._shared_bias
            np.maximum(latent, 0.0, out=latent)
            size = self.hidden_size
            gates = np.concatenate([latent, hidden], axis=1) @ self._gates
            gates += self._gates_bias
            reset_update = gates[:, : 2 * size]
            np.tanh(reset_update, out=reset_update)
            reset_update += 1.0
            reset_update *= 0.5
            candidate = reset_update[:, :size] * gates[:, 3 * size :]  # r * (W_hn h + b_hn)
            candidate += gates[:, 2 * size : 3 * size]
            np.tanh(candidate, out=candidate)
            hidden_out = hidden - candidate  # h' = (1 - z) n + z h = n + z (h - n)
            hidden_out *= reset_update[:, size:]
            hidden_out += candidate
            q = hidden_out @ self._head
            q += self._head_bias
            q = np.where(action_mask, q, np.float32(-np.inf))
        return q, np.argmax(q, axis=-1), hidden_out
