"""Face records (:func:`core.raytrace.face_records`): the barycentrics and front test a bake
takes from one 48-byte gather per hit, against Embree's own hit records."""
import numpy as np
import trimesh

from core import raytrace
from core.raytrace import RayEngine
from tests.testdata import data_path


def _hits(n=20000, seed=3):
    m = trimesh.load(str(data_path("stanford-bunny.obj")), process=False, maintain_order=True)
    eng = RayEngine(m.vertices, m.faces)
    rng = np.random.default_rng(seed)
    o = eng.to_local(m.vertices[rng.integers(len(m.vertices), size=n)] + rng.normal(scale=0.02, size=(n, 3)))
    d = rng.normal(size=(n, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    h = eng.intersect(o, d, local=True)
    k = h.prim >= 0
    return eng, np.asarray(m.faces), o[k], d[k], h.prim[k], h.u[k], h.v[k]


def test_record_barycentrics_match_embree_and_moller_trumbore():
    eng, faces, o, d, prim, u, v = _hits()
    assert len(prim) > 5000
    rec = raytrace.face_records(eng.local_triangles(np.arange(len(faces))))
    dn, bu, bv = raytrace.hit_barycentrics(rec[prim], o, d)
    # Embree's own barycentrics (its float32 hit records) and the Möller–Trumbore helper
    assert np.percentile(np.abs(bu - u), 99) < 1e-4 and np.percentile(np.abs(bv - v), 99) < 1e-4
    mu, mv = raytrace.barycentrics(eng.local_triangles(prim), o, d)
    assert np.abs(bu - mu).max() < 1e-3 and np.abs(bv - mv).max() < 1e-3
    assert bu.min() >= 0 and bv.min() >= 0 and (bu + bv).max() <= 1 + 1e-6
    # the front test: the sign of d·n is the sign of d against the mesh's own face normal
    fn = np.cross(*(np.diff(np.asarray(eng.local_triangles(prim), dtype=np.float64), axis=1).transpose(1, 0, 2)))
    ref = np.einsum("ij,ij->i", d.astype(np.float64), fn)
    clear = np.abs(ref) > 1e-6 * np.linalg.norm(fn, axis=1)
    assert np.array_equal(dn[clear] < 0, ref[clear] < 0)
    assert 0.05 < (dn < 0).mean() < 0.95  # both sides are hit: the test can tell them apart


def test_zeroed_normal_fails_the_front_test():
    """A blocker's record has n = 0: never a front hit, and no NaN comes out."""
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], dtype=np.float32)
    rec = raytrace.face_records(tri)
    o = np.array([[0.2, 0.2, 1.0]], np.float32)
    d = np.array([[0, 0, -1.0]], np.float32)
    dn, u, v = raytrace.hit_barycentrics(rec, o, d)
    assert dn[0] < 0 and np.allclose([u[0], v[0]], [0.2, 0.2], atol=1e-6)
    rec[:, raytrace.RECORD_NORMAL] = 0.0
    dn, u, v = raytrace.hit_barycentrics(rec, o, d)
    assert not dn[0] < 0 and np.isfinite(u).all() and np.isfinite(v).all()
