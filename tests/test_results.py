"""The results contract (``fem_torus.results``): both solvers meet it; the states file round-trips.

The shooting reference builds its own ``path.csv`` row (it may import nothing of fem_torus but
the scene format), so it is checked against the contract here, beside the FE state.
"""

from __future__ import annotations

import numpy as np
import pytest

from fem_torus import load_scene
from fem_torus.app import SOLVERS
from fem_torus.output import PathWriter
from fem_torus.results import (
    COMPARED,
    EVENT_COLUMNS,
    FIELD_NAMES,
    PATH_COLUMNS,
    STATES,
    STATES_PART,
    PathResult,
    State,
    encode_record,
    encode_states_npz,
    missing_columns,
    read_folder,
    read_records,
    read_state_records,
    read_states,
    stack,
    unstack,
)

# a short free path on a coarse mesh: the contract is about names, not accuracy
SHORT = ["path.P_max=1.0", "output.at_P=[0.5, 1.0]", "output.at_rho0=[]", "fe.elements=16"]


@pytest.fixture(scope="module")
def results():
    scene = load_scene("paper-free-C0.3", SHORT)
    return scene, {name: solver.trace_path(scene) for name, solver in SOLVERS.items()}


@pytest.mark.parametrize("name", ["fe", "shooting"])
def test_both_solvers_meet_the_contract(results, name):
    scene, by_name = results
    result = by_name[name]
    assert isinstance(result, PathResult)
    assert result.completed, result.reason
    assert [s.step for s in result.states] == list(range(len(result.states)))
    for state in result.states:
        assert isinstance(state, State)
        row = state.row()
        assert missing_columns(row) == []
        # the required columns come first and in the contract's order
        assert list(row)[: len(PATH_COLUMNS)] == PATH_COLUMNS
        # everything compared between the solvers is in every row
        assert [q for q in COMPARED if q not in row] == []
        assert row["step"] == state.step and row["P"] == state.P
        fields = state.fields()
        assert list(fields)[0] == "theta"
        assert [f for f in FIELD_NAMES if f not in fields] == []
        n = fields["theta"].size
        assert all(np.asarray(fields[f]).shape == (n,) for f in FIELD_NAMES)
    for event in result.events:
        assert set(EVENT_COLUMNS) <= set(event)
    # both land on the requested pressures exactly (to 1e-12, the solvers' landing tolerance)
    landed = sorted(s.P for s in result.states if s.requested)
    assert landed == pytest.approx(scene.output.at_P, abs=1e-12)


def test_the_two_solvers_agree_on_the_short_path(results):
    # the contract's columns mean the same thing in both: rho(0) at P = 1 of 16 P2 elements
    # against the shooting reference, within the coarse mesh's error (~1e-5 at h = 0.2)
    _, by_name = results
    at = {name: next(s.row() for s in r.states if s.requested and s.P == 1.0)
          for name, r in by_name.items()}
    for q in ("rho0", "rho_pi", "l1_0", "l2_pi"):
        assert at["fe"][q] == pytest.approx(at["shooting"][q], rel=1e-4), q


def test_missing_columns_are_named():
    row = {c: 0.0 for c in PATH_COLUMNS if c not in ("rho_pi", "requested")}
    assert missing_columns(row) == ["rho_pi", "requested"]


def _records():
    """Three states: shared theta, one with another point count, integer codes, an extra field."""
    theta = np.linspace(0.0, np.pi, 5)
    recs = []
    for step, n in ((0, 5), (3, 5), (7, 9)):
        th = theta if n == 5 else np.linspace(0.0, np.pi, n)
        rec = {"step": step, "P": 0.25 * step + 1e-17, "theta": th,
               "rho": 1.0 + 0.5 * np.cos(th) + step * np.sin(th) ** 2 / 3.0,
               "wrinkle": np.arange(n, dtype=np.int64) % 3}
        if step == 3:
            rec["extra"] = np.full(n, np.nextafter(1.0, 2.0))
        recs.append(rec)
    return recs


def _assert_same(a: list[dict], b: list[dict]):
    assert [r["step"] for r in a] == [r["step"] for r in b]
    for ra, rb in zip(a, b, strict=True):
        assert ra["P"] == rb["P"]  # bit for bit: float64 is stored as is
        assert set(ra) == set(rb)
        for key in ra:
            if key in ("step", "P"):
                continue
            np.testing.assert_array_equal(ra[key], rb[key])
            assert np.asarray(ra[key]).dtype.kind == np.asarray(rb[key]).dtype.kind, key


def test_states_file_round_trip(tmp_path):
    recs = _records()
    # records file, as a run writes it
    (tmp_path / STATES_PART).write_bytes(b"".join(
        encode_record(r["step"], r["P"], {k: v for k, v in r.items() if k not in ("step", "P")})
        for r in recs))
    back, end = read_records(tmp_path / STATES_PART)
    assert end == (tmp_path / STATES_PART).stat().st_size
    _assert_same(recs, back)
    # the stacked layout: theta shared only if all agree (here they do not), ragged per step
    arrays = stack(recs)
    assert arrays["step"].tolist() == [0, 3, 7]
    assert "rho_7" in arrays and "theta_7" in arrays and "extra_3" in arrays
    _assert_same(recs, unstack(arrays))
    # states.npz, alone and beside a states.part whose records win for the same step
    (tmp_path / STATES).write_bytes(encode_states_npz(recs))
    _assert_same(recs, read_state_records(tmp_path))
    (tmp_path / STATES_PART).unlink()
    _assert_same(recs, read_state_records(tmp_path))
    _assert_same(recs, unstack(read_states(tmp_path)))
    # theta first in every state, as in the protocol
    assert all(list(r)[2] == "theta" for r in unstack(read_states(tmp_path)))


def test_a_torn_record_ends_the_records(tmp_path):
    recs = _records()
    blob = [encode_record(r["step"], r["P"], {"theta": r["theta"], "rho": r["rho"]}) for r in recs]
    (tmp_path / STATES_PART).write_bytes(blob[0] + blob[1] + blob[2][:-3])  # a kill mid-write
    back, end = read_records(tmp_path / STATES_PART)
    assert [r["step"] for r in back] == [0, 3]
    assert end == len(blob[0]) + len(blob[1])


def test_written_folder_reads_back_as_the_states_written(tmp_path, results):
    # through the writer: every state saved, then read back by read_folder: the same rows
    # (columns in order, values as written) and the same fields, exactly
    scene, by_name = results
    result = by_name["shooting"]
    with PathWriter(tmp_path / "run", scene, save="all", solver="shooting", sync=False) as w:
        for s in result.states:
            w.add_state(s)
    back = read_folder(tmp_path / "run")
    assert back.rows() == result.rows()
    assert [list(r) for r in back.rows()] == [list(r) for r in result.rows()]
    for rec, state in zip(back.states, result.states, strict=True):
        assert rec.P == state.P and rec.requested == state.requested and rec.saved
        assert list(rec.fields()) == list(state.fields())
        for key, value in state.fields().items():
            np.testing.assert_array_equal(rec.fields()[key], value)
