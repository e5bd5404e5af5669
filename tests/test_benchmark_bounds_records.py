"""``benchmarks/abstraction.py --bounds``: per-family pinned bounds records are read with
errors that name the file, the family and the field."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from bop_core.abstraction.types import AbstractionBounds

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("abstraction_benchmark",
                                              ROOT / "benchmarks" / "abstraction.py")
benchmark = importlib.util.module_from_spec(spec)
spec.loader.exec_module(benchmark)


def test_the_shipped_records_pin_hanoi_and_gripper():
    records = benchmark.read_bounds_records(ROOT / "benchmarks" / "abstraction_bounds.json")
    assert set(records) == {"hanoi1op", "gripper3ops"}
    assert records["hanoi1op"]["bounds"] == AbstractionBounds(
        num_objects=5, max_predicates=2, max_action_arity=3)
    assert records["hanoi1op"]["effective_adds"] is True


@pytest.mark.parametrize("content, named", [
    ("{not json", "cannot read"),
    ('{"hanoi1op": {"bounds": {"num_objects": -1}}}', "hanoi1op"),
    ('{"hanoi1op": {"bounds": {"objects": 5}}}', "objects"),
    ('{"hanoi1op": {"effective_adds": "yes"}}', "effective_adds"),
    ('{"hanoi1op": {"bound": {}}}', "'bounds'"),
    ("[1, 2]", "JSON object"),
])
def test_bad_records_name_the_file_and_what_is_wrong(tmp_path, content, named):
    path = tmp_path / "records.json"
    path.write_text(content)
    with pytest.raises(SystemExit) as raised:
        benchmark.read_bounds_records(path)
    assert str(path) in str(raised.value)
    assert named in str(raised.value)


def test_records_round_trip_through_json(tmp_path):
    path = tmp_path / "records.json"
    path.write_text(json.dumps({"grid1ops": {"bounds": {"num_objects": 6}}}))
    records = benchmark.read_bounds_records(path)
    assert records["grid1ops"]["bounds"].num_objects == 6
    assert records["grid1ops"]["effective_adds"] is False
