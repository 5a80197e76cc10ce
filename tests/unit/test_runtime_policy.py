"""The robot-side runtime, on every backend (native, the default where a C compiler builds it; numpy; onnxruntime):
same greedy actions as the torch policy, input faults that leave its state intact, integrity and manifest errors
that say what to do, and no torch (nor, on the native and numpy backends, onnxruntime) anywhere on the robot."""

from __future__ import annotations

import hashlib
import json
import shutil
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from sim_node.core import SkirmishCore
from stsr_ros.contract import TeamSpec
from stsr_ros.errors import (
    BadActionMaskError,
    BadObservationError,
    EmptyActionMaskError,
    ForbiddenActionError,
    NonFiniteObservationError,
    NonFiniteOutputError,
    PolicyExportError,
    PolicyIntegrityError,
)
from stsr_ros.export_manifest import file_sha256
from stsr_ros.policy_runtime import TypePolicyRuntime, safe_action_for
from stsr_train.config import NetworkConfig
from stsr_train.method.networks import AgentNetwork
from stsr_train.robots.export import MaskedTypePolicy, export_type_policies

pytestmark = pytest.mark.slow  # the native backend compiles its C step: make test-fast skips this file

SCENARIO = "1s1z_vs_1z"
HIDDEN = 16
BACKENDS = ("native", "numpy", "onnxruntime")


@pytest.fixture(scope="module")
def team() -> tuple[TeamSpec, AgentNetwork]:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    torch.manual_seed(11)
    return spec, AgentNetwork(spec, "type", True, NetworkConfig(hidden_size=HIDDEN)).eval()


@pytest.fixture(scope="module")
def export_dir(team: tuple[TeamSpec, AgentNetwork], tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec, network = team
    policies = {t.name: network.type_policy(t.name) for t in spec.types}
    return export_type_policies(
        policies, spec, HIDDEN, tmp_path_factory.mktemp("export"), source_run="r", source_step=1, scenario=SCENARIO
    )


def _torch_greedy(policy: MaskedTypePolicy, observations: np.ndarray, masks: np.ndarray) -> list[int]:
    """The trainer's semantics: zero hidden state and zero last action at the start, one-hot of the action after."""
    n_actions = masks.shape[1]
    hidden, last, actions = torch.zeros(1, HIDDEN), torch.zeros(1, n_actions), []
    with torch.no_grad():
        for obs, mask in zip(observations, masks, strict=True):
            _, action, hidden = policy(torch.from_numpy(obs[None]), last, torch.from_numpy(mask[None]), hidden)
            actions.append(int(action[0]))
            last = torch.nn.functional.one_hot(action, n_actions).float()
    return actions


def _episode(rng: np.random.Generator, obs_size: int, n_actions: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    observations = rng.normal(size=(steps, obs_size)).astype(np.float32)
    masks = rng.random((steps, n_actions)) < 0.6
    masks[:, 1] = True
    return observations, masks


@pytest.mark.parametrize("backend", BACKENDS)
def test_runtime_reproduces_torch_greedy_actions_across_episodes(
    team: tuple[TeamSpec, AgentNetwork], export_dir: Path, backend: str
) -> None:
    spec, network = team
    rng = np.random.default_rng(0)
    for agent_type in spec.types:
        runtime = TypePolicyRuntime(export_dir, agent_type.name, backend=backend)
        policy = MaskedTypePolicy(network.type_policy(agent_type.name)).eval()
        for _ in range(2):  # the second episode checks that reset() really restarts the recurrent state
            observations, masks = _episode(rng, agent_type.obs_size, agent_type.n_actions, 30)
            runtime.reset()
            got = [runtime.act(o, m) for o, m in zip(observations, masks, strict=True)]
            assert got == _torch_greedy(policy, observations, masks)
            assert len(set(got)) > 1  # a policy that always answers the same would make this test vacuous


def test_backends_agree_with_torch_on_observations_recorded_from_the_simulator(
    team: tuple[TeamSpec, AgentNetwork], export_dir: Path
) -> None:
    """Whole episodes of the simulator, driven by the numpy runtime: at every step both backends' Q values equal the
    torch module's (1e-5) with the recurrent state carried, and the actions are the same."""
    spec, network = team
    core = SkirmishCore(SCENARIO, num_worlds=1)
    runtimes = {
        backend: {t.name: TypePolicyRuntime(export_dir, t.name, backend=backend) for t in spec.types}
        for backend in BACKENDS
    }
    policies = {t.name: MaskedTypePolicy(network.type_policy(t.name)).eval() for t in spec.types}
    steps = 0
    for seed in (0, 1):
        core.reset([seed])
        for by_type in runtimes.values():
            for runtime in by_type.values():
                runtime.reset()
        hidden = {t.name: torch.zeros(1, HIDDEN) for t in spec.types}
        last = {t.name: torch.zeros(1, t.n_actions) for t in spec.types}
        while not core.done[0]:
            observations, masks = core.observations(), core.action_masks()
            actions = {}
            for t in spec.types:
                obs, mask = observations[t.name][0, 0], masks[t.name][0, 0]
                chosen = {backend: by_type[t.name].act(obs, mask) for backend, by_type in runtimes.items()}
                with torch.no_grad():
                    q_ref, action_ref, hidden[t.name] = policies[t.name](
                        torch.from_numpy(obs[None]), last[t.name], torch.from_numpy(mask[None]), hidden[t.name]
                    )
                assert chosen == dict.fromkeys(BACKENDS, int(action_ref[0]))
                for by_type in runtimes.values():
                    np.testing.assert_allclose(by_type[t.name].last_q[mask], q_ref[0].numpy()[mask], atol=1e-5, rtol=0)
                last[t.name] = torch.nn.functional.one_hot(action_ref, t.n_actions).float()
                actions[t.name] = np.array([[chosen["numpy"]]])
            core.step(actions)
            steps += 1
    assert steps > 20


@pytest.mark.parametrize("backend", BACKENDS)
def test_input_faults_name_the_problem_and_leave_the_state_untouched(export_dir: Path, backend: str) -> None:
    runtime = TypePolicyRuntime(export_dir, "stalker", backend=backend)
    good_obs, good_mask = np.zeros(runtime.obs_size, np.float32), np.ones(runtime.n_actions, bool)
    reference = TypePolicyRuntime(export_dir, "stalker", backend=backend)
    with pytest.raises(BadObservationError, match=r"observation of length 3 for type 'stalker', which observes 91"):
        runtime.act(np.zeros(3), good_mask)
    with pytest.raises(BadActionMaskError, match=r"action mask of length 2 for type 'stalker', which has 11 actions"):
        runtime.act(good_obs, [True, True])
    bad = good_obs.copy()
    bad[[4, 9]] = [np.nan, np.inf]
    with pytest.raises(NonFiniteObservationError, match=r"non-finite values at indices \[4, 9\] \(e\.g\. nan\)"):
        runtime.act(bad, good_mask)
    with pytest.raises(EmptyActionMaskError, match=r"allows none of its 11 actions"):
        runtime.act(good_obs, np.zeros(runtime.n_actions, bool))
    rng = np.random.default_rng(5)
    observations, masks = _episode(rng, runtime.obs_size, runtime.n_actions, 10)
    assert [runtime.act(o, m) for o, m in zip(observations, masks, strict=True)] == [
        reference.act(o, m) for o, m in zip(observations, masks, strict=True)
    ]


@pytest.mark.parametrize(
    ("backend", "suffix", "what"),
    [("native", "npz", "weights"), ("numpy", "npz", "weights"), ("onnxruntime", "onnx", "graph")],
)
def test_a_changed_policy_file_fails_its_sha256(
    export_dir: Path, tmp_path: Path, backend: str, suffix: str, what: str
) -> None:
    copy = tmp_path / "export"
    shutil.copytree(export_dir, copy)
    changed = copy / f"zealot.{suffix}"
    data = changed.read_bytes()
    changed.write_bytes(data[:-1] + bytes([data[-1] ^ 0xFF]))
    with pytest.raises(
        PolicyIntegrityError,
        match=rf"^{what} '.*zealot\.{suffix}' has sha256 '[0-9a-f]{{64}}' but the "
        "manifest records",
    ):
        TypePolicyRuntime(copy, "zealot", backend=backend)
    TypePolicyRuntime(copy, "stalker", backend=backend)  # the other type's file is intact and still loads
    (copy / f"stalker.{suffix}").unlink()
    with pytest.raises(PolicyExportError, match=rf"^{what} '.*stalker\.{suffix}' of type 'stalker' is missing"):
        TypePolicyRuntime(copy, "stalker", backend=backend)


def _with_manifest(export_dir: Path, destination: Path, **changes: str) -> Path:
    """A copy of the export whose manifest entry of type zealot has ``changes``."""
    shutil.copytree(export_dir, destination)
    manifest = json.loads((destination / "manifest.json").read_text())
    for entry in manifest["types"]:
        if entry["type_name"] == "zealot":
            entry.update(changes)
    (destination / "manifest.json").write_text(json.dumps(manifest))
    return destination


def test_an_export_without_weights_runs_with_onnxruntime_and_the_numpy_backend_says_so(
    export_dir: Path, tmp_path: Path
) -> None:
    """An export written before the weights files existed (no weights entry in its manifest)."""
    old = _with_manifest(export_dir, tmp_path / "old", weights_file="", weights_sha256="")
    with pytest.raises(
        PolicyExportError,
        match=r"has no weights file for type 'zealot' .*; re-export the run, or run "
        "this export with backend onnxruntime",
    ):
        TypePolicyRuntime(old, "zealot")
    runtime = TypePolicyRuntime(old, "zealot", backend="onnxruntime")
    assert runtime.act(np.zeros(runtime.obs_size, np.float32), np.ones(runtime.n_actions, bool)) >= 0
    refused = r"backend 'torch' is not one of \('auto', 'native', 'numpy', 'onnxruntime'\)"
    with pytest.raises(PolicyExportError, match=refused):
        TypePolicyRuntime(export_dir, "zealot", backend="torch")


def test_weights_that_are_not_plain_arrays_are_refused(export_dir: Path, tmp_path: Path) -> None:
    """A weights file that matches its sha256 but holds a pickled object (which could run code when loaded) or is
    not an npz at all is refused with the reason; it never runs."""
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, **{"head.bias": np.array([{"code": "run me"}], dtype=object)})
    not_npz = tmp_path / "not_npz.npz"
    not_npz.write_bytes(b"not an npz")
    for source, message in (
        (pickled, r"Object arrays cannot be loaded when allow_pickle=False"),
        (not_npz, r"cannot be read as an npz of arrays"),
    ):
        copy = _with_manifest(export_dir, tmp_path / source.stem, weights_sha256=file_sha256(source))
        shutil.copyfile(source, copy / "zealot.npz")
        with pytest.raises(PolicyExportError, match=message):
            TypePolicyRuntime(copy, "zealot")
    wrong_shape = dict(np.load(export_dir / "zealot.npz", allow_pickle=False))
    wrong_shape["head.bias"] = wrong_shape["head.bias"][:-1]
    copy = tmp_path / "wrong_shape"
    shutil.copytree(export_dir, copy)
    np.savez(copy / "zealot.npz", **wrong_shape)
    copy = _with_manifest(copy, tmp_path / "wrong_shape_hashed", weights_sha256=file_sha256(copy / "zealot.npz"))
    with pytest.raises(
        PolicyExportError,
        match=r"policy weight 'head.bias' is float32 \(8,\), expected float32 "
        r"\(9,\) for obs_size=62, n_actions=9, hidden_size=16: re-export",
    ):
        TypePolicyRuntime(copy, "zealot")


def test_manifest_errors_say_what_to_do(export_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(PolicyExportError, match=r"no manifest\.json in .*python -m stsr_train export"):
        TypePolicyRuntime(tmp_path, "stalker")
    with pytest.raises(
        PolicyExportError, match=r"agent type 'marine' is not in this export; it holds \('stalker', 'zealot'\)"
    ):
        TypePolicyRuntime(export_dir, "marine")
    copy = tmp_path / "old"
    shutil.copytree(export_dir, copy)
    raw = json.loads((copy / "manifest.json").read_text())
    raw["format_version"] = 99
    (copy / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(PolicyExportError, match=r"format_version 99; this runtime reads version 1"):
        TypePolicyRuntime(copy, "stalker")


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_finite_but_huge_observation_raises_a_non_finite_output_and_resets_the_state(
    export_dir: Path, backend: str
) -> None:
    """3.4e38 everywhere passes the input check; Q and the GRU state became NaN and the graph's argmax picked a
    forbidden action (0) that the old runtime returned, with the NaN state carried into every later step."""
    runtime = TypePolicyRuntime(export_dir, "zealot", backend=backend)
    reference = TypePolicyRuntime(export_dir, "zealot", backend=backend)
    rng = np.random.default_rng(3)
    observations, masks = _episode(rng, runtime.obs_size, runtime.n_actions, 8)
    masks[:, 0] = False
    runtime.act(observations[0], masks[0])
    with pytest.raises(
        NonFiniteOutputError,
        match=r"policy output is not finite .* max \|value\| 3\.39.*e\+38; the "
        r"recurrent state was reset",
    ):
        runtime.act(np.full(runtime.obs_size, 3.4e38, np.float32), masks[1])
    runtime.record_action(safe_action_for(masks[1], runtime.safe_action))
    reference.record_action(safe_action_for(masks[1], runtime.safe_action))
    got = [runtime.act(o, m) for o, m in zip(observations[2:], masks[2:], strict=True)]
    assert got == [reference.act(o, m) for o, m in zip(observations[2:], masks[2:], strict=True)]
    assert all(masks[2 + i, a] for i, a in enumerate(got))


def _with_constant_action(export_dir: Path, tmp_path: Path, type_name: str, action: int) -> Path:
    """A copy of the export whose graph for ``type_name`` always answers ``action``, whatever the mask (a damaged or
    wrongly built graph), with the manifest's sha256 updated so it loads."""
    import onnx
    from onnx import TensorProto, helper

    copy = tmp_path / "constant_action"
    shutil.copytree(export_dir, copy)
    graph_path = copy / f"{type_name}.onnx"
    model = onnx.load(str(graph_path))
    for node in model.graph.node:
        node.output[:] = ["unused_action" if name == "action" else name for name in node.output]
    constant = helper.make_tensor("forced", TensorProto.INT64, [1], [action])
    model.graph.node.append(helper.make_node("Constant", [], ["action"], value=constant))
    onnx.save(model, str(graph_path))
    manifest = json.loads((copy / "manifest.json").read_text())
    for entry in manifest["types"]:
        if entry["type_name"] == type_name:
            entry["sha256"] = file_sha256(graph_path)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    return copy


def test_a_greedy_action_that_the_mask_forbids_is_never_returned(export_dir: Path, tmp_path: Path) -> None:
    # The graph is the one that could choose anything; the numpy backend takes its argmax over allowed actions only.
    runtime = TypePolicyRuntime(
        _with_constant_action(export_dir, tmp_path, "zealot", 0), "zealot", backend="onnxruntime"
    )
    mask = np.ones(runtime.n_actions, bool)
    assert runtime.act(np.zeros(runtime.obs_size, np.float32), mask) == 0
    mask[0] = False
    with pytest.raises(ForbiddenActionError, match=r"the graph chose action 0, which the mask \[0, 1, 1, .*forbids"):
        runtime.act(np.zeros(runtime.obs_size, np.float32), mask)


def test_safe_action_is_stop_where_the_mask_allows_it_else_the_first_allowed_action() -> None:
    assert safe_action_for([True, True, False], 1) == 1
    assert safe_action_for([False, False, True], 1) == 2
    assert safe_action_for([False, False, False], 1) == 1  # nothing allowed: stop, flagged by the caller
    assert safe_action_for([False, True], 1, n_actions=3) == 1  # a mask of the wrong length cannot be judged


def test_a_graph_that_onnxruntime_cannot_load_is_an_export_error(export_dir: Path, tmp_path: Path) -> None:
    copy = tmp_path / "export"
    shutil.copytree(export_dir, copy)
    (copy / "zealot.onnx").write_bytes(b"not an onnx graph")
    manifest = json.loads((copy / "manifest.json").read_text())
    for entry in manifest["types"]:
        if entry["type_name"] == "zealot":
            entry["sha256"] = hashlib.sha256(b"not an onnx graph").hexdigest()
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(
        PolicyExportError,
        match=r"zealot\.onnx' of type 'zealot' matches its sha256 but onnxruntime "
        r"cannot load it \(.*\); the export is damaged",
    ):
        TypePolicyRuntime(copy, "zealot", backend="onnxruntime")


# Torch (and onnxruntime, for the default numpy backend) are made unimportable before anything else runs, so any
# import of them on the robot path fails loudly. The node module itself loads neither numpy nor cryptography: numpy
# comes with the policy at configure, cryptography only with a trusted key.
_NO_TORCH = """
import sys
sys.modules["torch"] = None
sys.modules["onnxruntime"] = None
import stsr_ros.agent_node
assert "numpy" not in sys.modules and "cryptography" not in sys.modules, "the node module imports numpy/cryptography"
import numpy as np
import stsr_ros.team
from stsr_ros.policy_runtime import TypePolicyRuntime
runtime = TypePolicyRuntime(sys.argv[1], "zealot")
action = runtime.act(np.zeros(runtime.obs_size, np.float32), np.ones(runtime.n_actions, bool))
assert sys.modules["torch"] is None and not [m for m in sys.modules if m.startswith("torch.")]
assert sys.modules["onnxruntime"] is None and not [m for m in sys.modules if m.startswith("onnxruntime.")]
print("action", action)
"""


def test_robot_side_runs_where_torch_cannot_be_imported(export_dir: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-c", _NO_TORCH, str(export_dir)], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("action ")
    # The check is real: the same wrapper makes a torch import fail.
    probe = subprocess.run(
        [sys.executable, "-c", 'import sys; sys.modules["torch"] = None; import torch'],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert probe.returncode != 0
    assert "ModuleNotFoundError" in probe.stderr or "ImportError" in probe.stderr


@pytest.fixture
def fresh_native(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Path]:
    """The native step built anew into a cache directory of this test (and the process's usual one again after)."""
    from stsr_ros import native_policy

    monkeypatch.setenv("STSR_NATIVE_CACHE", str(tmp_path / "cache"))
    native_policy.library.cache_clear()
    yield tmp_path / "cache"
    native_policy.library.cache_clear()


def test_the_native_step_is_built_once_into_its_cache(export_dir: Path, fresh_native: Path) -> None:
    from stsr_ros import native_policy

    runtime = TypePolicyRuntime(export_dir, "stalker")  # auto
    assert runtime.backend == "native"
    assert runtime.backend_note == ""
    built = sorted(fresh_native.glob("policy_step-*.so"))
    assert len(built) == 1
    # No temporary left beside it; the sha256 its build recorded, which every later load checks.
    assert sorted(fresh_native.iterdir()) == [built[0], built[0].with_name(built[0].name + ".sha256")]
    assert stat.S_IMODE(fresh_native.stat().st_mode) == 0o700
    assert native_policy.library() is native_policy.library()
    stamp = built[0].stat().st_mtime_ns
    native_policy.library.cache_clear()
    TypePolicyRuntime(export_dir, "stalker", backend="native")  # a new process loads the cached file, no rebuild
    assert built[0].stat().st_mtime_ns == stamp


def test_without_a_compiler_auto_runs_numpy_and_says_why(
    export_dir: Path, fresh_native: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from stsr_ros.native_policy import NativeUnavailableError

    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(NativeUnavailableError, match=r"no C compiler .*no-such-cc.* on PATH"):
        TypePolicyRuntime(export_dir, "stalker", backend="native")
    runtime = TypePolicyRuntime(export_dir, "stalker")
    assert runtime.backend == "numpy"
    assert "native step unavailable, numpy used: no C compiler" in runtime.backend_note
    assert runtime.act(np.zeros(runtime.obs_size, np.float32), [True] * runtime.n_actions) >= 0


def test_a_failing_compiler_is_reported_and_leaves_no_file(
    export_dir: Path, fresh_native: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from stsr_ros.native_policy import NativeUnavailableError

    broken = tmp_path / "broken-cc"
    broken.write_text(
        '#!/bin/sh\n[ "$1" = --version ] && echo broken 1.0 && exit 0\necho "internal error" >&2\nexit 4\n'
    )
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    with pytest.raises(NativeUnavailableError, match=r"failed \(4\): internal error"):
        TypePolicyRuntime(export_dir, "stalker", backend="native")
    assert not any(fresh_native.glob("**/*.so"))


def test_native_masks_given_as_lists_of_ints_or_arrays_mean_what_numpy_reads(export_dir: Path) -> None:
    native = TypePolicyRuntime(export_dir, "zealot", backend="native")
    numpy_runtime = TypePolicyRuntime(export_dir, "zealot", backend="numpy")
    rng = np.random.default_rng(3)
    for step in range(20):
        obs = rng.normal(size=native.obs_size).astype(np.float32)
        allowed = rng.random(native.n_actions) < 0.5
        allowed[1] = True
        mask: object = [int(v) * 2 for v in allowed] if step % 2 else allowed  # 2 is allowed, as bool(2) is True
        assert native.act(obs, mask) == numpy_runtime.act(obs, allowed)  # type: ignore[arg-type]
    with pytest.raises(BadActionMaskError):
        native.act(np.zeros(native.obs_size, np.float32), [True] * (native.n_actions + 1))


def test_an_unwritable_cache_falls_back_to_numpy_and_names_the_variable(
    export_dir: Path, fresh_native: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("a file where the cache directory should be\n")
    monkeypatch.setenv("STSR_NATIVE_CACHE", str(blocker / "cache"))
    runtime = TypePolicyRuntime(export_dir, "stalker")
    assert runtime.backend == "numpy"
    assert "STSR_NATIVE_CACHE" in runtime.backend_note
