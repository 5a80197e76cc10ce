"""The export's modules import in one direction (issue 26: signing and export_manifest imported each other through
function-level imports, and signing restated the manifest's file name to dodge the cycle).

export_manifest is a pure data format; export_integrity reads it; signing reads both; the runtime reads all three.
Checked on grimp's graph, function-level imports included.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.layers import build_graph

ORDER = (
    "stsr_ros.export_manifest",
    "stsr_ros.export_integrity",
    "stsr_ros.signing",
    "stsr_ros.policy_runtime",
)


@pytest.mark.parametrize("lower", range(len(ORDER)))
def test_no_module_of_the_export_chain_imports_one_above_it(lower: int) -> None:
    graph = build_graph(["stsr_ros"])
    for upper in ORDER[lower + 1 :]:
        chain = graph.find_shortest_chain(importer=ORDER[lower], imported=upper)
        assert chain is None, f"{ORDER[lower]} imports {upper} via {chain}"


def test_signing_does_not_restate_the_manifest_file_name() -> None:
    from stsr_ros import signing

    assert '"manifest.json"' not in Path(signing.__file__).read_text()
