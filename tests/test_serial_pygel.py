"""MSLS made reproducible: same mesh → same curve skeleton; the patched PLT slot is restored; clean fallback."""

import ctypes
import logging

import numpy as np
import pytest

from transfer4d.skeleton import serial_pygel as sp
from transfer4d.skeleton.curve_skeleton import curve_skeleton
from transfer4d.skeleton.fixtures import star_mesh


@pytest.fixture(scope="module")
def noisy_star():
    V, F, _ = star_mesh(directions=np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]))
    V = V + np.random.default_rng(3).normal(scale=0.004, size=V.shape)  # ties broken differently per node
    return V, F


def _signature(cs):
    return cs.node_positions.round(9).tobytes() + cs.edges.tobytes() + cs.vertex_node.tobytes()


def test_seeded_msls_gives_the_same_skeleton_every_call(noisy_star):
    V, F = noisy_star
    runs = [curve_skeleton(V, F, seed=1) for _ in range(4)]
    assert all(r.reproducible for r in runs)
    assert len({_signature(r) for r in runs}) == 1


def test_slot_is_restored_after_the_call():
    import pygel3d.graph  # noqa: F401

    lib = str(sp._library_path())
    slot = ctypes.c_void_p.from_address(sp._load_base(lib) + sp._plt_slot_offset(lib, sp._HARDWARE_CONCURRENCY))
    before = slot.value
    with sp.serial_pygel(1) as applied:
        assert applied
        assert slot.value != before
    assert slot.value == before


def test_falls_back_with_one_warning_when_the_library_cannot_be_patched(monkeypatch, caplog, noisy_star):
    def no_map(_library):
        raise LookupError("not mapped")

    monkeypatch.setattr(sp, "_load_base", no_map)
    monkeypatch.setattr(sp, "_warned", False)
    V, F = noisy_star
    with caplog.at_level(logging.WARNING, logger=sp.__name__):
        a = curve_skeleton(V, F, seed=1)
        b = curve_skeleton(V, F, seed=1)
    assert not a.reproducible and not b.reproducible
    assert a.num_nodes > 0 and b.num_nodes > 0
    assert sum("not be reproducible" in r.message for r in caplog.records) == 1
