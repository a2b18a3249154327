"""No lost work: a path killed with SIGKILL keeps every converged state; --resume finishes it."""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fem_torus.cli import main

SCENE = "paper-free-C0.3"
# a shorter path than the bundled one keeps the test quick; the kill still lands mid-path
SETS = ["--set", "path.rho0_max=3.0", "--set", "output.at_rho0=[2.5]"]


def _rows(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _numeric(rows, header):
    # text columns (the shooting search, the FE's list of wrinkled regions) are left out
    cols = [i for i, c in enumerate(header) if c not in ("wrinkle_theta", "method", "wrinkled_bands")]
    return np.array([[float(r[i]) if r[i] != "" else np.nan for i in cols] for r in rows])


@pytest.mark.slow
@pytest.mark.parametrize("command", ["shoot", "solve"])
def test_sigkill_keeps_states_and_resume_finishes(command, tmp_path):
    full = tmp_path / "full"
    assert main([command, SCENE, "--out", str(full), *SETS]) == 0
    header, full_rows = _rows(full / "path.csv")
    assert len(full_rows) >= 12  # long enough to be killed in the middle

    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fem_torus.cli", command, SCENE, "--out", str(killed), *SETS],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    target = len(full_rows) // 2
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        csv_file = killed / "path.csv"
        if csv_file.exists() and csv_file.read_text().count("\n") > target:
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL

    # every row on disk is a complete converged state, the same as the uninterrupted run's
    # (to 1e-12: a separate process may round differently, e.g. in multi-threaded BLAS, but
    # a lost, truncated or out-of-order row would differ at O(1))
    kh, kept = _rows(killed / "path.csv")
    assert kh == header
    assert 0 < len(kept) < len(full_rows), "the kill must land mid-path"
    assert [int(r[0]) for r in kept] == list(range(len(kept)))
    np.testing.assert_allclose(_numeric(kept, header), _numeric(full_rows[: len(kept)], header),
                               rtol=1e-12, atol=1e-13)

    # resume: the finished path equals the uninterrupted one (same algorithm from the same
    # converged state; 1e-9 relative allows the restart's re-converged first step)
    assert main([command, SCENE, "--out", str(killed), "--resume", *SETS]) == 0
    rh, resumed = _rows(killed / "path.csv")
    assert rh == header and len(resumed) == len(full_rows)
    np.testing.assert_allclose(_numeric(resumed, header), _numeric(full_rows, header),
                               rtol=1e-9, atol=1e-12)
    with np.load(killed / "states.npz") as a, np.load(full / "states.npz") as b:
        np.testing.assert_array_equal(a["step"], b["step"])
        np.testing.assert_allclose(a["rho"], b["rho"], rtol=1e-9, atol=1e-12)


def test_resume_without_checkpoint_is_bad_input(tmp_path, capsys):
    assert main(["shoot", SCENE, "--out", str(tmp_path / "empty"), "--resume"]) == 2
    assert "--resume" in capsys.readouterr().err


def test_shooting_checkpoints_are_the_accepted_points_and_a_resume_recomputes_what_follows():
    from fem_torus import load_scene
    from shooting_ref import trace_path

    scene = load_scene(SCENE, ["path.rho0_max=2.0", "output.at_rho0=[]", "output.at_P=[1.0]"])
    full = trace_path(scene)
    assert full.completed
    landed = next(s for s in full.states if s.requested and s.P == 1.0)

    def has_checkpoint(state):
        return state.checkpoint is not None  # None for every other state, as in the FE

    # a landed state lies inside a step: no checkpoint of its own, nor the undeformed step 0
    assert not has_checkpoint(landed) and not has_checkpoint(full.states[0])
    before = max(s.step for s in full.states[: landed.step] if has_checkpoint(s))
    resumed = trace_path(scene, resume=full.states[before].checkpoint)
    # the landed state is found again, with every state after it, numbered as before
    assert [s.step for s in resumed.states] == list(range(before + 1, len(full.states)))
    for a, b in zip(full.states[before + 1:], resumed.states, strict=True):
        assert a.requested == b.requested
        np.testing.assert_allclose([b.row()[k] for k in ("P", "rho0", "l1_pi", "T2_min")],
                                   [a.row()[k] for k in ("P", "rho0", "l1_pi", "T2_min")],
                                   rtol=1e-12, atol=1e-14)
