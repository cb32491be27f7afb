"""`edgefleet bench versions`: a map version's planning tables from its base map's against from scratch."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from edgefleet.cli import main


def test_the_cli_measures_both_sides_and_refuses_bad_arguments(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    out = tmp_path / "versions.json"
    args = ["bench", "versions", "--scenario", "scenarios/warehouse-small.toml", "--versions", "2"]
    assert main([*args, "--problems", "3", "--obstacles", "2", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["command"].startswith("edgefleet bench versions --scenario scenarios/warehouse-small.toml")
    assert data["length_mismatches"] == 0 and data["versions"] == 2
    for side in ("graph_derived", "graph_scratch", "field_summed", "field_whole"):
        assert len(data["times_s"][side]) == 2 and data[f"{side}_s"] > 0
    assert data["graph_ratio"] > 0 and data["field_ratio"] > 0
    assert main([*args, "--problems", "0"]) == 2
    assert "--problems must be at least 1" in caplog.text
    assert main(["bench", "versions", "--scenario", str(tmp_path / "none.toml")]) == 2
