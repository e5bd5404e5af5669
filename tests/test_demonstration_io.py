"""On-disk demonstration format: exact round trips, validation, atomic writes."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bop_core.data.demonstration as demonstration_module
from bop_core.data.demonstration import (
    FORMAT_VERSION,
    Demonstration,
    Snapshot,
    load_demonstration,
    load_demonstrations,
    save_demonstration,
    save_demonstrations,
)
from bop_core.data.tagged_json import decode_value, encode_value
from bop_core.errors import DemonstrationError


def make_demo(demo_id: str = "demo-0", steps: int = 6, seed: int = 0) -> Demonstration:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, size=(12, 9, 3), dtype=np.uint8)
    return Demonstration(
        id=demo_id,
        times=np.linspace(0.0, 0.1 * (steps - 1), steps),
        actions=rng.normal(size=(steps, 3)).astype(np.float32),
        observations={"ee_to_pallet": rng.normal(size=(steps, 3)),
                      "fork_height": rng.normal(size=(steps,)),
                      "gripper_closed": rng.integers(0, 2, size=steps).astype(bool),
                      "camera.depth_mm": rng.integers(0, 5000, size=(steps, 2, 2),
                                                      dtype=np.uint16)},
        start=Snapshot(image=rgb, time=0.0, metadata={"camera": "front"},
                       ground_truth={"state": frozenset({("on", "p1", "ground"), ("free",)})}),
        end=Snapshot(image=rng.integers(0, 256, size=(12, 9), dtype=np.uint8), time=0.5,
                     ground_truth={"state": frozenset({("held", "p1")})}),
        frames=[rng.integers(0, 256, size=(12, 9, 4), dtype=np.uint8) for _ in range(3)],
        metadata={"action_names": ["dx", "dy", "dyaw"], "units": {"dx": "m"},
                  "waypoint_ids": (3, 7), 2: "integer key", "scale": np.float64(0.5)},
        ground_truth={"skill": "load_pallet"},
    )


def assert_same_demo(a: Demonstration, b: Demonstration) -> None:
    assert a.id == b.id
    for name in ("times", "actions"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y)
    assert list(a.observations) == list(b.observations)
    for key in a.observations:
        x, y = a.observations[key], b.observations[key]
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), key
    for sa, sb in ((a.start, b.start), (a.end, b.end)):
        assert (sa.image is None) == (sb.image is None)
        if sa.image is not None:
            assert sa.image.dtype == sb.image.dtype and np.array_equal(sa.image, sb.image)
        assert (sa.time, sa.metadata, sa.ground_truth) == (sb.time, sb.metadata, sb.ground_truth)
    assert len(a.frames) == len(b.frames)
    for fa, fb in zip(a.frames, b.frames, strict=True):
        assert fa.shape == fb.shape and np.array_equal(fa, fb)
    assert a.metadata == b.metadata and a.ground_truth == b.ground_truth


def hidden_entries(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.name.startswith("."))


def test_round_trip_is_exact(tmp_path: Path) -> None:
    demo = make_demo()
    target = save_demonstration(demo, tmp_path / "demo-0")
    assert {p.name for p in target.iterdir()} == {"meta.json", "arrays.npz", "start.png",
                                                  "end.png", "frames"}
    assert sorted(p.name for p in (target / "frames").iterdir()) == ["000.png", "001.png",
                                                                     "002.png"]
    loaded = load_demonstration(target)
    assert_same_demo(demo, loaded)
    # Hashable ground-truth states come back hashable and equal, tuples as tuples.
    assert loaded.start.ground_truth["state"] == frozenset({("on", "p1", "ground"), ("free",)})
    assert isinstance(loaded.metadata["waypoint_ids"], tuple)
    assert hidden_entries(tmp_path) == []


def test_snapshot_without_image_and_no_frames_round_trip(tmp_path: Path) -> None:
    demo = make_demo().model_copy(update={"start": Snapshot(time=0.0), "frames": []})
    loaded = load_demonstration(save_demonstration(demo, tmp_path / "d"))
    assert loaded.start.image is None and loaded.frames == []
    assert not (tmp_path / "d" / "start.png").exists()
    assert_same_demo(demo, loaded)


json_leaves = (st.none() | st.booleans() | st.integers(-10**12, 10**12) | st.text(max_size=8)
               | st.floats(allow_nan=False, allow_infinity=False))
hashables = st.recursive(json_leaves, lambda inner: st.tuples(inner, inner)
                         | st.frozensets(inner, max_size=3), max_leaves=6)
values = st.recursive(
    json_leaves | hashables,
    lambda inner: st.lists(inner, max_size=3) | st.tuples(inner, inner)
    | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    | st.dictionaries(st.integers(-5, 5) | hashables, inner, max_size=3),
    max_leaves=12)


@settings(max_examples=150, deadline=None)
@given(values)
def test_tagged_json_round_trips_values_exactly(value) -> None:
    text = json.dumps(encode_value(value), allow_nan=False)
    back = decode_value(json.loads(text))
    assert back == value
    assert type(back) is type(value)


@settings(max_examples=15, deadline=None)
@given(st.dictionaries(st.text(min_size=1, max_size=6), values, max_size=4))
def test_metadata_round_trips_through_disk(metadata) -> None:
    demo = make_demo(steps=2).model_copy(update={"metadata": metadata, "frames": []})
    with tempfile.TemporaryDirectory() as tmp:
        loaded = load_demonstration(save_demonstration(demo, Path(tmp) / "d"))
    assert loaded.metadata == metadata


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"actions": np.array([[0.0, np.nan, 0.0]] * 6)}, r"'actions' contains NaN"),
        ({"observations": {"p": np.full((6, 2), np.inf)}}, r"'observations/p' contains NaN or inf"),
        ({"times": np.zeros(0), "actions": np.zeros((0, 3)), "observations": {}},
         "empty demonstration"),
        ({"actions": np.zeros((5, 3))}, r"length mismatch: field 'actions' has 5 rows"),
        ({"observations": {"p": np.zeros((4, 2))}}, r"length mismatch: field 'observations/p'"),
        ({"times": np.array([0.0, 0.1, 0.05, 0.2, 0.3, 0.4])}, "'times' decreases at index 2"),
        ({"frames": [np.zeros((4, 4, 3))]}, r"'frames\[0\]' has dtype float64"),
        ({"metadata": {"matrix": np.eye(2)}}, r"metadata\['matrix'\]: array of shape"),
        ({"metadata": {"gain": float("nan")}}, r"metadata\['gain'\]: non-finite"),
        ({"observations": {"a/b": np.zeros(6)}}, "observation name 'a/b'"),
    ],
)
def test_save_refuses_invalid_demonstrations(tmp_path: Path, change: dict, message: str) -> None:
    demo = make_demo().model_copy(update=change)
    with pytest.raises(DemonstrationError, match=message) as info:
        save_demonstration(demo, tmp_path / "bad")
    assert str(tmp_path / "bad") in str(info.value)
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a partial directory


def test_existing_directory_is_not_clobbered(tmp_path: Path) -> None:
    first = make_demo("first", seed=1)
    target = save_demonstration(first, tmp_path / "d")
    with pytest.raises(DemonstrationError, match="already exists"):
        save_demonstration(make_demo("second", seed=2), target)
    assert load_demonstration(target).id == "first"
    save_demonstration(make_demo("second", seed=2), target, overwrite=True)
    assert_same_demo(load_demonstration(target), make_demo("second", seed=2))
    assert hidden_entries(tmp_path) == []


def test_failed_write_leaves_no_partial_directory_and_keeps_the_old_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = save_demonstration(make_demo("old", seed=1), tmp_path / "d")
    before = {p.relative_to(target): p.read_bytes() for p in target.rglob("*") if p.is_file()}
    calls = {"n": 0}
    real_write = demonstration_module._write_png

    def failing_write(image: np.ndarray, path: Path) -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full")
        real_write(image, path)

    monkeypatch.setattr(demonstration_module, "_write_png", failing_write)
    with pytest.raises(OSError, match="disk full"):
        save_demonstration(make_demo("new", seed=2), target, overwrite=True)
    with pytest.raises(OSError, match="disk full"):
        calls["n"] = 0
        save_demonstration(make_demo("fresh", seed=3), tmp_path / "fresh")
    after = {p.relative_to(target): p.read_bytes() for p in target.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


@pytest.fixture()
def saved(tmp_path: Path) -> Path:
    return save_demonstration(make_demo(), tmp_path / "demo")


def rewrite_meta(directory: Path, **changes) -> None:
    meta = json.loads((directory / "meta.json").read_text())
    meta.update(changes)
    (directory / "meta.json").write_text(json.dumps(meta))


def test_load_reports_missing_files(saved: Path) -> None:
    (saved / "frames" / "001.png").unlink()
    with pytest.raises(DemonstrationError, match=r"001\.png.*frames\[1\]"):
        load_demonstration(saved)
    (saved / "arrays.npz").unlink()
    with pytest.raises(DemonstrationError, match=r"arrays\.npz: missing file"):
        load_demonstration(saved)
    (saved / "meta.json").unlink()
    with pytest.raises(DemonstrationError, match=r"meta\.json: missing file"):
        load_demonstration(saved)


def test_load_rejects_unknown_format_version(saved: Path) -> None:
    rewrite_meta(saved, format_version=FORMAT_VERSION + 1)
    with pytest.raises(DemonstrationError, match=r"meta\.json: unknown format .* version 2"):
        load_demonstration(saved)


def test_load_reports_json_syntax_errors_with_line(saved: Path) -> None:
    (saved / "meta.json").write_text('{\n  "format_version": 1,\n  "id": oops\n}')
    with pytest.raises(DemonstrationError, match=r"meta\.json:3: invalid JSON"):
        load_demonstration(saved)


def test_load_rejects_nan_and_length_mismatch_in_arrays(saved: Path) -> None:
    with np.load(saved / "arrays.npz") as archive:
        arrays = {k: archive[k] for k in archive.files}
    arrays["observations/fork_height"] = arrays["observations/fork_height"].copy()
    arrays["observations/fork_height"][4] = np.nan
    np.savez(saved / "arrays.npz", **arrays)
    with pytest.raises(DemonstrationError,
                       match=r"arrays\.npz: field 'observations/fork_height' contains NaN"):
        load_demonstration(saved)
    arrays["observations/fork_height"] = np.zeros(6)
    arrays["actions"] = arrays["actions"][:-1]
    np.savez(saved / "arrays.npz", **arrays)
    with pytest.raises(DemonstrationError, match=r"arrays\.npz: length mismatch: field 'actions'"):
        load_demonstration(saved)


def test_load_cross_checks_meta_and_arrays(saved: Path) -> None:
    rewrite_meta(saved, observations=["ee_to_pallet"])
    with pytest.raises(DemonstrationError, match="unexpected fields"):
        load_demonstration(saved)
    rewrite_meta(saved, observations=["ee_to_pallet", "fork_height", "gripper_closed",
                                      "camera.depth_mm", "lidar"])
    with pytest.raises(DemonstrationError, match=r"missing fields \['observations/lidar'\]"):
        load_demonstration(saved)


def test_load_refuses_files_outside_the_directory(saved: Path) -> None:
    rewrite_meta(saved, frames=["../elsewhere.png"])
    with pytest.raises(DemonstrationError, match="must stay inside"):
        load_demonstration(saved)


def test_load_demonstrations_sorted_skipping_hidden(tmp_path: Path) -> None:
    save_demonstrations([make_demo("b-demo", seed=2), make_demo("a-demo", seed=1)], tmp_path)
    (tmp_path / ".c-demo.partial-0123").mkdir()  # an interrupted save
    loaded = load_demonstrations(tmp_path)
    assert [d.id for d in loaded] == ["a-demo", "b-demo"]
    assert_same_demo(loaded[0], make_demo("a-demo", seed=1))


def test_load_demonstrations_rejects_duplicates_and_empty_roots(tmp_path: Path) -> None:
    with pytest.raises(DemonstrationError, match="no demonstration directories"):
        load_demonstrations(tmp_path)
    save_demonstration(make_demo("same"), tmp_path / "x1")
    save_demonstration(make_demo("same"), tmp_path / "x2")
    with pytest.raises(DemonstrationError, match=r"x2: demonstration id 'same' is also used"):
        load_demonstrations(tmp_path)
    with pytest.raises(DemonstrationError, match="not usable as a directory name"):
        save_demonstrations([make_demo("../escape")], tmp_path / "other")
