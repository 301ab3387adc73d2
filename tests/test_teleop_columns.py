"""Teleop column roles: defaults, explicit specs over LeRobot vectors, errors that list the columns."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from annotate.sources.teleop.columns import Catalog, ColumnError, Pick, column_values, extract, resolve_role

LEROBOT_SCHEMA = pa.schema([
    ("observation.state", pa.list_(pa.float32(), 8)),
    ("observation.joints", pa.list_(pa.float32(), 6)),
    ("action", pa.list_(pa.float32(), 7)),
    ("timestamp", pa.float32()),
    ("frame_index", pa.int64()),
])
LEROBOT_NAMES = {"observation.state": ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"],
                 "observation.joints": {"motors": ["j1", "j2", "j3", "j4", "j5", "j6"]}["motors"]}


def test_defaults_resolve_plain_scalar_columns() -> None:
    cat = Catalog.from_schema(pa.schema([(n, pa.float64()) for n in ("time", "x", "y", "z", "roll", "pitch", "yaw", "gripper")]))
    assert resolve_role("timestamp", None, cat)[0] == "time"
    assert resolve_role("position", None, cat)[1] == [Pick("x", None), Pick("y", None), Pick("z", None)]
    assert resolve_role("orientation", None, cat)[0] == "roll,pitch,yaw"
    assert resolve_role("gripper", None, cat)[0] == "gripper"


def test_defaults_resolve_named_entries_of_a_lerobot_state() -> None:
    cat = Catalog.from_schema(LEROBOT_SCHEMA, LEROBOT_NAMES)
    spec, picks = resolve_role("orientation", None, cat)
    assert spec == "qx,qy,qz,qw" and [p.entry for p in picks] == [3, 4, 5, 6]
    assert resolve_role("gripper", None, cat)[1] == [Pick("observation.state", 7)]


@pytest.mark.parametrize(
    ("spec", "entries"),
    [("observation.state[0:3]", [0, 1, 2]), ("observation.state[x],observation.state[y],observation.state[z]", [0, 1, 2]),
     ("observation.state[-8],observation.state[1],observation.state[2]", [0, 1, 2])],
)
def test_explicit_specs_pick_vector_entries(spec: str, entries: list[int]) -> None:
    cat = Catalog.from_schema(LEROBOT_SCHEMA, LEROBOT_NAMES)
    _, picks = resolve_role("position", spec, cat)
    assert [p.column for p in picks] == ["observation.state"] * 3 and [p.entry for p in picks] == entries


def test_an_unresolvable_role_lists_the_columns_found() -> None:
    cat = Catalog.from_schema(pa.schema([("t", pa.float64()), ("px", pa.float64()), ("grip", pa.float64())]))
    with pytest.raises(ColumnError) as err:
        resolve_role("position", None, cat)
    msg = str(err.value)
    assert "columns found: t, px, grip" in msg and "--position" in msg
    with pytest.raises(ColumnError, match="vector columns: observation.state\\[8\\] \\(x, y, z, qx"):
        resolve_role("gripper", "grip_width", Catalog.from_schema(LEROBOT_SCHEMA, LEROBOT_NAMES))


def test_a_spec_of_the_wrong_size_says_so() -> None:
    cat = Catalog.from_schema(LEROBOT_SCHEMA, LEROBOT_NAMES)
    with pytest.raises(ColumnError, match="gives 2 values, the position needs 3"):
        resolve_role("position", "observation.state[0:2]", cat)


def test_extract_reads_vectors_scalars_and_wall_clock_times() -> None:
    table = pa.table({
        "state": pa.FixedSizeListArray.from_arrays(pa.array(np.arange(6, dtype=np.float32)), 3),
        "g": pa.array([0.5, 1.0]),
        "stamp": pa.array([0, 1500], pa.timestamp("ms", tz="UTC")),
    })
    values = extract(table, [Pick("state", 2), Pick("g", None), Pick("state", 0)])
    assert np.array_equal(values, [[2, 0.5, 0], [5, 1.0, 3]])
    assert np.allclose(column_values(table, "stamp"), [0.0, 1.5])
    ragged = pa.table({"v": pa.array([[1.0, 2.0], [3.0]])})
    with pytest.raises(ColumnError, match="rows of different lengths"):
        column_values(ragged, "v")
