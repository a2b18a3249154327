"""Checks shared by the FE path tests: a resume from a checkpoint against the whole run."""

from __future__ import annotations

import pytest

from fem_torus.fe import trace_path

#: the path quantities a resumed run must give again
RESUMED = ("P", "rho0", "l1_pi", "contact_angle", "contact_length")


def assert_resumes_equal(scene, full, marks) -> None:
    """Resume ``scene`` from the checkpoints a third and two thirds along ``marks`` (indices of
    checkpointed states of the uninterrupted run ``full``): the same rows follow, to 1e-12
    (the same discrete problem from the same point; only rounding of the restart differs)."""
    for i in (marks[len(marks) // 3], marks[2 * len(marks) // 3]):
        res = trace_path(scene, resume=full.states[i].checkpoint)
        assert res.completed
        rest = [s.row() for s in full.states[i + 1:]]
        got = [s.row() for s in res.states]
        assert len(got) == len(rest)
        for a, b in zip(got, rest, strict=True):
            for q in RESUMED:
                assert a[q] == pytest.approx(b[q], rel=1e-12, abs=1e-14), (q, a["step"])
