"""Signed exports: a graph changed together with its manifest hash passes the sha256 check but not the signature."""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper

from sim_node.core import SkirmishCore
from stsr_ros.errors import PolicySignatureError
from stsr_ros.export_manifest import MANIFEST_FILE, ExportManifest, file_sha256
from stsr_ros.policy_runtime import TypePolicyRuntime
from stsr_ros.signing import SIGNATURE_FILE, generate_key, open_signed_export, sign_export
from stsr_train.config import NetworkConfig
from stsr_train.method.networks import AgentNetwork
from stsr_train.robots.export import export_type_policies

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "1s1z_vs_1z"


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("keys")
    public = generate_key(folder / "export_key")
    return folder / "export_key", public


@pytest.fixture(scope="module")
def signed_export(keys: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    torch.manual_seed(5)
    network = AgentNetwork(spec, "type", True, NetworkConfig(hidden_size=16)).eval()
    policies = {t.name: network.type_policy(t.name) for t in spec.types}
    export_dir = export_type_policies(
        policies, spec, 16, tmp_path_factory.mktemp("export"), source_run="r", source_step=1, scenario=SCENARIO
    )
    sign_export(export_dir, keys[0])
    return export_dir


def _tamper(export_dir: Path, destination: Path) -> Path:
    """The attack of issue 13: negate every weight of the first graph and record the new sha256 in the manifest."""
    shutil.copytree(export_dir, destination)
    manifest = json.loads((destination / MANIFEST_FILE).read_text())
    entry = manifest["types"][0]
    model = onnx.load(destination / entry["graph_file"])
    for initializer in model.graph.initializer:
        values = numpy_helper.to_array(initializer)
        if values.dtype == np.float32:
            initializer.CopyFrom(numpy_helper.from_array(-values, initializer.name))
    onnx.save(model, destination / entry["graph_file"])
    entry["sha256"] = file_sha256(destination / entry["graph_file"])
    (destination / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return destination


def test_key_pair_files(keys: tuple[Path, Path]) -> None:
    private, public = keys
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    assert public.read_text().startswith("-----BEGIN PUBLIC KEY-----")
    with pytest.raises(PolicySignatureError, match=r"key file '.*export_key' already exists"):
        generate_key(private)


def test_signed_export_loads_with_its_key(signed_export: Path, keys: tuple[Path, Path]) -> None:
    type_name = open_signed_export(signed_export, keys[1]).manifest.types[0].type_name
    runtime = TypePolicyRuntime(signed_export, type_name, trusted_key=keys[1])
    action = runtime.act(np.zeros(runtime.obs_size, np.float32), np.ones(runtime.n_actions, bool))
    assert 0 <= action < runtime.n_actions


def test_negated_weights_with_updated_hash_pass_without_key_but_not_with_it(
    signed_export: Path, keys: tuple[Path, Path], tmp_path: Path
) -> None:
    tampered = _tamper(signed_export, tmp_path / "tampered")
    type_name = ExportManifest.read(tampered).types[0].type_name
    TypePolicyRuntime(tampered, type_name)  # the sha256 check alone accepts it (integrity, not authenticity)
    with pytest.raises(
        PolicySignatureError,
        match=rf"export '{tampered}': manifest.json does not match its signature "
        r"by key [0-9a-f]{16}; it was changed after signing",
    ):
        TypePolicyRuntime(tampered, type_name, trusted_key=keys[1])
    with pytest.raises(PolicySignatureError, match="does not match its signature"):
        open_signed_export(tampered, keys[1])


def test_unsigned_and_foreign_signatures_are_refused(
    signed_export: Path, keys: tuple[Path, Path], tmp_path: Path
) -> None:
    unsigned = tmp_path / "unsigned"
    shutil.copytree(signed_export, unsigned)
    (unsigned / SIGNATURE_FILE).unlink()
    with pytest.raises(
        PolicySignatureError,
        match=rf"export '{unsigned}' has no manifest.json.sig and key "
        r"[0-9a-f]{16} is trusted: unsigned exports are refused",
    ):
        open_signed_export(unsigned, keys[1])
    other_public = generate_key(tmp_path / "other_key")
    with pytest.raises(PolicySignatureError, match=r"is signed by key '[0-9a-f]{16}', not by the trusted key"):
        open_signed_export(signed_export, other_public)
    (unsigned / SIGNATURE_FILE).write_text("{not json")
    with pytest.raises(PolicySignatureError, match=r"manifest.json.sig' is not a signature file"):
        open_signed_export(unsigned, keys[1])
    with pytest.raises(PolicySignatureError, match=r"trusted key '.*missing.pub' cannot be read"):
        open_signed_export(signed_export, tmp_path / "missing.pub")


def test_signing_refuses_an_export_whose_graph_does_not_match(
    signed_export: Path, keys: tuple[Path, Path], tmp_path: Path
) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(signed_export, broken)
    graph = broken / ExportManifest.read(broken).types[0].graph_file
    graph.write_bytes(graph.read_bytes() + b"\0")
    with pytest.raises(
        PolicySignatureError,
        match=r"but the manifest records '[0-9a-f]{64}'.*An export is signed only as it was written",
    ):
        sign_export(broken, keys[0])


def test_cli_keygen_sign_verify(signed_export: Path, tmp_path: Path) -> None:
    export = tmp_path / "export"
    shutil.copytree(signed_export, export)
    env = dict(os.environ, PYTHONPATH=str(ROOT))

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "stsr_ros.signing", *args],
            cwd=ROOT,
            env=env,
            text=True,
            capture_output=True,
            check=False,
            timeout=60,
        )

    assert cli("keygen", str(tmp_path / "k")).returncode == 0
    assert cli("sign", str(export), "--key", str(tmp_path / "k")).returncode == 0
    ok = cli("verify", str(export), "--key", str(tmp_path / "k.pub"))
    assert ok.returncode == 0, ok.stderr
    assert re.search(r"signed by key [0-9a-f]{16} at 20\d\d-\d\d-\d\dT.*Z; manifest and 4 files match", ok.stdout)
    _tamper(export, tmp_path / "tampered")
    refused = cli("verify", str(tmp_path / "tampered"), "--key", str(tmp_path / "k.pub"))
    assert refused.returncode == 2
    assert "does not match its signature" in refused.stderr
    assert "Traceback" not in refused.stderr
