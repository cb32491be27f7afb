"""`edgefleet bench control` and `edgefleet bench tick` run whole, on small settings: each writes its JSON
and finds what it compares identical or in agreement."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from edgefleet.cli import main


@pytest.mark.timeout(120)
def test_bench_control_cli_writes_the_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "control.json"
    argv = ["bench", "control", "--json", str(out), "--n-agreement", "300", "--repeats", "2"]
    assert main([*argv, "--skfuzzy-calls", "5"]) == 0
    results = json.loads(out.read_text())
    for key in (
        "skfuzzy_us",
        "fast_us_single",
        "fast_us_batch100",
        "exact_us_batch100",
        "speedup_single",
        "speedup_batch100",
        "max_diff_frac",
        "n_agreement",
    ):
        assert key in results, key
    assert results["n_agreement"] == 300
    assert results["max_diff_frac"] <= 1e-3
    assert {"python", "numpy", "platform"} <= set(results["machine"])
    assert results["speedup_single"] > 1.0
    assert "scikit-fuzzy compute()" in capsys.readouterr().out


def test_bench_tick_times_both_fleets_and_finds_them_identical(tmp_path: Path) -> None:
    from edgefleet.cli import build_parser

    out = tmp_path / "tick.json"
    args = build_parser().parse_args(
        ["bench", "tick", "--robots", "3", "--warmup", "20", "--rounds", "30", "--quiet", "--json", str(out)]
    )
    assert args.__dict__["_benchmark_module"] == "benchmarks.tick"
    from benchmarks import tick

    assert tick.run(args) == 0
    result = json.loads(out.read_text())
    assert result["identical"] is True and result["diverged_at_round"] is None
    assert result["tick_cpu_ms_compiled"] > 0 and result["tick_cpu_ms_numpy"] > 0
    assert result["robots"] == 3 and sum(result["modes"].values()) == 3
