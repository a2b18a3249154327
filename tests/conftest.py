"""Every test runs in a fresh temporary working folder.

A command given no ``--out`` writes into the working folder (a folder named after the scene),
and a scene name is looked up beside it too: running each test in its own empty folder keeps
the repository root (and the output a user's own run left there) out of the tests.
"""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _in_a_temporary_folder(tmp_path_factory, monkeypatch):
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))
