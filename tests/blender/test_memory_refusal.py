"""A Blender bake that cannot fit is refused up front with one line (the core's estimate).

The estimate lives in the core job (``ChunkedJob.estimate_bytes``, checked before any work, see
``core/memory.py``), so the operator meets the same refusal as ``core.cli`` and ``prt-bake``.
``PRT_BAKER_MEMORY_BYTES`` stands in for a machine with little memory.
"""
import bpy
import pytest

import scenes as S


def test_transfer_bake_that_cannot_fit_is_refused(clean_scene, addon, monkeypatch):
    plane = S.add_grid(subdivisions=3)
    S.select(plane)
    clean_scene.prt.samples = 64
    monkeypatch.setenv("PRT_BAKER_MEMORY_BYTES", "2000")
    with pytest.raises(RuntimeError) as ex:
        bpy.ops.prt.bake_transfer()
    msg = str(ex.value)
    assert "needs about" in msg and "of memory, but this machine has" in msg and "lower the samples" in msg, msg
    assert len([ln for ln in msg.strip().splitlines() if "needs about" in ln]) == 1
    assert "prt_bake" not in plane  # nothing stored
    monkeypatch.delenv("PRT_BAKER_MEMORY_BYTES")
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}  # the same bake fits a real machine
