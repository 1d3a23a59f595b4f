"""benchmarks/live_optimise.py: its seeded weights, and the committed cold searches cover every case."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("live_optimise", ROOT / "benchmarks" / "live_optimise.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def test_weights_are_seeded_and_in_their_ranges():
    vectors = bench.weight_vectors(10, 0)
    assert vectors == bench.weight_vectors(10, 0) and vectors != bench.weight_vectors(10, 1)
    assert len(set(vectors)) == 10
    for vector in vectors:
        for value, (low, high) in zip(map(float, vector.split(",")), bench.RANGES.values(), strict=True):
            assert low <= value <= high


def test_the_committed_cold_searches_are_the_default_cases():
    cold = json.loads((ROOT / bench.COLD_FILE).read_text())["searches"]
    cases = bench.cases(10, 0)
    assert {f"{site} {weights}" for site, weights in cases} == set(cold)
    assert {site for site, _ in cases} == set(bench.SITES)
    assert all(c["cold_evaluations"] == bench.COLD_BUDGET and c["cold_return"] > 0 for c in cold.values())
