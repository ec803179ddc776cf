"""No nanobind leak report at exit: procedural meshes hold no manifold3d object.

manifold3d (nanobind) prints "nanobind: leaked N instances!" at interpreter exit for
every one of its objects still alive. A procedural built-in's arrays used to be views
of a ``Mesh64``'s buffers, so a mesh alive at exit (a cache, a test's fixture) kept
one alive and ``make test`` ended with these warnings. The mesh here is kept alive on
purpose (an extra reference that is never released), as a cache would.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from placeit.engine.library import load_builtin

_KEEP_ALIVE = """
import ctypes
from placeit.engine.library import load_builtin
mesh = load_builtin({name!r}).mesh
ctypes.pythonapi.Py_IncRef(ctypes.py_object(mesh))  # alive at exit, as a cache can be
print(len(mesh.faces))
"""


@pytest.mark.parametrize("name", ["mug_tree", "hole_block"])
def test_a_procedural_mesh_alive_at_exit_leaks_no_manifold3d_object(name: str) -> None:
    done = subprocess.run(
        [sys.executable, "-c", _KEEP_ALIVE.format(name=name)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert int(done.stdout) == len(load_builtin(name).mesh.faces)
    assert "nanobind" not in done.stderr, done.stderr
