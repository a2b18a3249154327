"""FE against the shooting reference on the same scene: ``compare.csv`` and a summary.

Both solvers land exactly on the scene's requested states (``output.at_P``, ``output.at_rho0``),
so the states are matched by their target, not by position, and every ``path.csv`` quantity of
the pair is compared.

Notes
-----
For a quantity q with FE value q_h and shooting value q_s,

    abs_diff = |q_h - q_s|,    rel_diff = abs_diff / max(|q_s|, q_floor)

with q_floor = 1e-12 for radii and stretches (never near zero here) and, for stress resultants
and contact quantities, a floor of ``1e-8`` so that a quantity that vanishes in both solutions
(no contact, T2 at the onset) does not produce a meaningless ratio.

Past the wrinkling onset both solvers give relaxed states (``material.wrinkling =
"relaxed"``) and their wrinkled region is compared too (``wrinkled_from``; a region found by
one solver only is listed with the note "wrinkled in one solver only"). A state with a
negative stress resultant in either solver -- the taut-membrane energy past the onset
(``material.wrinkling = "none"``) -- is compared but every row of it carries the note
"unrelaxed: ...", and a warning is logged: such a state is not a membrane state.

A requested state that the FE path reached and the shooting path did not (the reference
stopped first: it says where and why in its ``events.csv``) is still listed, with an empty
``shooting`` value, ``verified = 0`` and the reason in ``note``: an FE result that nothing
checked is never passed off as a compared one. A state the FE path did not reach is listed the
same way (empty ``fe``), and a state neither reached is one row with an empty ``quantity``:
``compare.csv`` names every requested state, and says why each one it could not compare was
not compared. The columns are described in ``docs/outputs.md``.
"""

from __future__ import annotations

import csv
import io
import logging
import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from .app import path_end, trace_or_resume
from .output import atomic_write
from .results import COMPARED, EMPTY_WHEN_TAUT

log = logging.getLogger(__name__)

__all__ = ["COMPARED", "CompareRow", "compare_results", "requested_rows", "value_of",
           "run_compare", "write_compare_csv"]

_FLOOR = {"contact_angle": 1e-8, "contact_length": 1e-8, "T1_0": 1e-8, "T2_0": 1e-8,
          "T1_pi": 1e-8, "T2_pi": 1e-8}


@dataclass(frozen=True)
class CompareRow:
    """One requested state and quantity: the two values and their differences."""

    state: str
    quantity: str
    fe: float
    shooting: float
    note: str = ""

    @property
    def verified(self) -> bool:
        """True if both solvers reached the state (the row is a comparison)."""
        return not (math.isnan(self.shooting) or math.isnan(self.fe))

    @property
    def abs_diff(self) -> float:
        return abs(self.fe - self.shooting)

    @property
    def rel_diff(self) -> float:
        return self.abs_diff / max(abs(self.shooting), _FLOOR.get(self.quantity, 1e-12))


def _targets(scene) -> list[tuple[str, str, float]]:
    out = [(f"P={P:g}", "P", P) for P in scene.output.at_P]
    out += [(f"rho0={r:g}", "rho0", r) for r in scene.output.at_rho0]
    return out


def _find(states, column: str, value: float):
    """The first requested state whose ``column`` equals ``value`` (to 1e-9), or None."""
    for state in states:
        row = state.row()
        if row["requested"] and abs(row[column] - value) <= 1e-9 * max(1.0, abs(value)):
            return row
    return None


def requested_rows(result, scene) -> dict[str, dict]:
    """The path.csv row of each requested state a result reached, keyed by its label."""
    out = {}
    for label, column, value in _targets(scene):
        row = _find(result.states, column, value)
        if row is not None:
            out[label] = row
    return out


def compare_results(fe_result, shooting_result, scene) -> list[CompareRow]:
    """Compare the requested states of two path results of the same scene.

    A requested state that one solver did not reach (its path ended before) gives rows with the
    other solver's values, ``verified = 0`` and why in ``note``; a state neither reached, one
    row with an empty ``quantity``. Each is logged as a warning.
    """
    rows: list[CompareRow] = []
    for label, column, value in _targets(scene):
        fe_row = _find(fe_result.states, column, value)
        sh_row = _find(shooting_result.states, column, value)
        if fe_row is not None and sh_row is None:
            note = ("unverified: the shooting reference did not reach this state "
                    f"({path_end(shooting_result, scene)})")
            log.warning("state %s: FE result %s", label, note)
            rows += [CompareRow(label, q, float(fe_row[q]), math.nan, note) for q in COMPARED if q in fe_row]
            continue
        if fe_row is None and sh_row is not None:
            note = f"not compared: the FE path did not reach this state ({path_end(fe_result, scene)})"
            log.warning("state %s: %s", label, note)
            rows += [CompareRow(label, q, math.nan, float(sh_row[q]), note) for q in COMPARED if q in sh_row]
            continue
        if fe_row is None or sh_row is None:
            note = (f"not compared: neither path reached this state (FE: {path_end(fe_result, scene)};"
                    f" shooting: {path_end(shooting_result, scene)})")
            log.warning("state %s: %s", label, note)
            rows.append(CompareRow(label, "", math.nan, math.nan, note))
            continue
        flag = _unrelaxed(fe_row, sh_row)
        if flag:
            log.warning("state %s: %s", label, flag)
        for q in COMPARED:
            if q in fe_row and q in sh_row:
                a, b = value_of(fe_row[q]), value_of(sh_row[q])
                if q in EMPTY_WHEN_TAUT and (math.isnan(a) or math.isnan(b)):
                    if not (math.isnan(a) and math.isnan(b)):  # a region in one solver only
                        rows.append(CompareRow(label, q, a, b, "wrinkled in one solver only"))
                    continue
                rows.append(CompareRow(label, q, a, b, flag))
    return rows


def value_of(value) -> float:
    """A row value as a float to compare; an empty field (None: no wrinkled region) is NaN."""
    return math.nan if value is None else float(value)


def _unrelaxed(*rows) -> str:
    """The note for a state that either solver's result stage marked ``unrelaxed``, or ''."""
    if not any(r.get("unrelaxed") for r in rows):
        return ""
    lowest = min(float(r[q]) for r in rows for q in ("T1_min", "T2_min"))
    return (f"unrelaxed: a stress resultant is negative ({lowest:.3g}): the taut-membrane "
            "energy past the wrinkling onset (material.wrinkling = none), not a membrane state")


def write_compare_csv(rows: list[CompareRow], path: Path) -> None:
    """Write ``compare.csv``: state, quantity, fe, shooting, abs_diff, rel_diff, verified, note.

    Unverified rows (see the module notes) leave the missing value, ``abs_diff`` and
    ``rel_diff`` empty. The file is replaced whole (a temporary file and a rename): a reader
    never sees a part of it.
    """
    fh = io.StringIO(newline="")
    w = csv.writer(fh, lineterminator="\n")
    w.writerow(["state", "quantity", "fe", "shooting", "abs_diff", "rel_diff", "verified", "note"])
    for r in rows:
        if r.verified:
            w.writerow([r.state, r.quantity, repr(r.fe), repr(r.shooting),
                        repr(r.abs_diff), repr(r.rel_diff), 1, r.note])
        else:
            fe = "" if math.isnan(r.fe) else repr(r.fe)
            sh = "" if math.isnan(r.shooting) else repr(r.shooting)
            w.writerow([r.state, r.quantity, fe, sh, "", "", 0, r.note])
    atomic_write(path, fh.getvalue())


def worst_by_state(rows: list[CompareRow]) -> dict[str, CompareRow]:
    """For each state, the row with the largest relative difference."""
    worst: dict[str, CompareRow] = {}
    for r in rows:
        if not r.verified:
            continue
        if r.state not in worst or r.rel_diff > worst[r.state].rel_diff:
            worst[r.state] = r
    return worst


def run_compare(scene, out_dir: Path, *, resume: bool = False, progress=None, on_note=None):
    """Trace the scene with both solvers into ``out_dir/fe`` and ``out_dir/shooting``.

    Parameters
    ----------
    scene : Scene
    out_dir : Path
    resume : bool
        Continue each solver's folder from its checkpoint (a folder never begun is begun);
        the comparison is then made from every row on disk.
    progress : callable, optional
        ``progress(solver_name, state)`` after each converged state.
    on_note : callable, optional
        Remarks for the user (see :func:`fem_torus.app.trace_to_folder`).

    Returns
    -------
    rows, fe_result, shooting_result
    """
    out_dir = Path(out_dir)
    results = {}
    for name in ("fe", "shooting"):
        on_state = None if progress is None else partial(progress, name)
        results[name] = trace_or_resume(scene, name, out_dir / name, resume=resume,
                                        on_state=on_state, on_note=on_note)
    rows = compare_results(results["fe"], results["shooting"], scene)
    write_compare_csv(rows, out_dir / "compare.csv")
    return rows, results["fe"], results["shooting"]
