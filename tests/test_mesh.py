"""wc.surface / wc.surfaces / wc.write_surface: the guarantees of issue 13, checked independently.

Every check below is computed here from the triangles alone (not with topology._mesh_stats):

* watertight and edge-manifold: every undirected edge lies in exactly two triangles;
* consistently oriented: every directed edge appears once and its reverse once;
* vertex-manifold: the triangles around every vertex form one fan (one cycle of corners);
* Euler characteristic ``V - E + F`` equals ``2 * wc.topology(...)[label].euler``, and the
  number of closed surfaces equals ``b0 + b2``;
* bounding box: mapped back through the affine, the vertices span the label's voxel bounding
  box widened by half a voxel;
* outward: the winding number of the surface is 1 at the label's voxel centres and 0 at the
  others (a slow solid-angle sum), and the signed volume is positive.
"""

import os

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.data import load_tissue_with_geometry, noisy_phantom

pytest.importorskip("skimage")


# --- independent checks --------------------------------------------------------------------------


def edge_counts_slow(faces):
    """{(a, b) with a < b: number of triangles} with a Python dict (obviously correct)."""
    counts = {}
    for t in np.asarray(faces).tolist():
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            key = (min(a, b), max(a, b))
            counts[key] = counts.get(key, 0) + 1
    return counts


def edge_counts(faces):
    """Number of triangles of every undirected edge (numpy; checked against the slow one)."""
    f = np.asarray(faces, np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    keys = np.sort(e[:, 0] * (int(f.max()) + 1) + e[:, 1])
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    return np.diff(np.r_[starts, len(keys)])


def distinct(x):
    s = np.sort(np.asarray(x).reshape(-1))
    return s[np.r_[True, s[1:] != s[:-1]]] if len(s) else s


def directed_ok(faces):
    """Every directed edge once, and its reverse once (closed, consistently oriented)."""
    f = np.asarray(faces, np.int64)
    d = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = int(f.max()) + 1
    fwd = d[:, 0] * n + d[:, 1]
    rev = d[:, 1] * n + d[:, 0]
    fs = np.sort(fwd)
    return bool((fs[1:] != fs[:-1]).all() and np.array_equal(fs, np.sort(rev)))


def fan_count(faces):
    """Total number of corner cycles (fans) over all vertices of a closed oriented mesh.

    Corner (t, c) at vertex v = f[t, c] goes to the corner at v of the triangle holding the
    reverse of the edge (f[t, c - 1], v); the cycles of this permutation are the fans.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, np.int64)
    m = len(f)
    n = int(f.max()) + 1
    # directed edge (f[t, c], f[t, c + 1]) -> corner (t, c) of its start
    keys = np.concatenate([f[:, c] * n + f[:, (c + 1) % 3] for c in range(3)])
    corners = np.arange(3 * m)  # corner id = c * m + t
    order = np.argsort(keys)
    sk = keys[order]
    nxt = []
    for c in range(3):
        prev = f[:, (c - 1) % 3]
        v = f[:, c]
        want = v * n + prev  # the reverse of (prev, v), starting at v
        pos = np.searchsorted(sk, want)
        assert (sk[pos] == want).all()
        nxt.append(corners[order[pos]])
    nxt = np.concatenate(nxt)
    g = coo_matrix((np.ones(3 * m, np.int8), (corners, nxt)), shape=(3 * m, 3 * m))
    return connected_components(g, directed=True, connection="weak")[0]


def shells(faces):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, np.int64)
    n = int(f.max()) + 1
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    g = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
    k, comp = connected_components(g, directed=False)
    used = distinct(f)
    return len(distinct(comp[used])), comp


def winding(verts, faces, points):
    """Generalized winding number at each point (solid angles, Van Oosterom-Strackee)."""
    out = []
    tri = verts[faces]
    for p in np.atleast_2d(points):
        a, b, c = (tri[:, i] - p for i in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
               + np.einsum("ij,ij->i", a, c) * lb + np.einsum("ij,ij->i", b, c) * la)
        out.append(2 * np.arctan2(num, den).sum() / (4 * np.pi))
    return np.array(out)


def signed_volume(verts, faces):
    a, b, c = (verts[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->", a, np.cross(b, c))) / 6


def check_surface(s, mask, affine, *, winding_points=40, seed=0, topo=None):
    """All guarantees of one surface of ``mask`` under ``affine`` (asserts)."""
    v, f = s.vertices, s.faces
    assert v.dtype == np.float64 and v.shape[1] == 3 and f.shape[1] == 3
    assert len(f) > 0
    # watertight and edge-manifold, counted here
    counts = edge_counts(f)
    assert (counts == 2).all(), np.bincount(counts)
    assert directed_ok(f)
    n_vertices = len(distinct(f))
    assert n_vertices == len(v)  # no unused vertex
    assert fan_count(f) == n_vertices  # one fan per vertex
    assert not ((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])).any()
    # Euler characteristic and number of closed surfaces against wc.topology
    t = topo if topo is not None else wc.topology(mask, mesh=False)[True]
    chi = n_vertices - len(counts) + len(f)
    assert chi == 2 * t.euler
    assert s.euler == chi
    assert shells(f)[0] == t.b0 + t.b2
    # bounding box: back in index coordinates, the voxel box widened by half a voxel
    idx = np.argwhere(mask)
    lo, hi = idx.min(axis=0) - 0.5, idx.max(axis=0) + 0.5
    back = (v - affine[:3, 3]) @ np.linalg.inv(affine[:3, :3]).T
    np.testing.assert_allclose(back.min(axis=0), lo, atol=1e-9)
    np.testing.assert_allclose(back.max(axis=0), hi, atol=1e-9)
    # world bounding box = that of the box's corners under the affine (exact for axis-aligned
    # affines, a superset otherwise)
    corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1).T
    wc_ = corners @ affine[:3, :3].T + affine[:3, 3]
    if np.count_nonzero(np.abs(affine[:3, :3]) > 1e-12) == 3:
        np.testing.assert_allclose(v.min(axis=0), wc_.min(axis=0), atol=1e-9)
        np.testing.assert_allclose(v.max(axis=0), wc_.max(axis=0), atol=1e-9)
    else:
        assert (v.min(axis=0) >= wc_.min(axis=0) - 1e-9).all()
        assert (v.max(axis=0) <= wc_.max(axis=0) + 1e-9).all()
    # outward: positive enclosed volume, winding 1 inside the label, 0 outside
    assert signed_volume(v, f) > 0
    rng = np.random.default_rng(seed)
    box = tuple(slice(max(a - 1, 0), b + 2) for a, b in zip(idx.min(0), idx.max(0)))
    inside = np.argwhere(mask)
    outside = np.argwhere(~mask[box]) + [s_.start for s_ in box]
    for pts, want in ((inside, 1.0), (outside, 0.0)):
        if len(pts) == 0:
            continue
        pick = pts[rng.choice(len(pts), min(winding_points, len(pts)), replace=False)]
        world = pick @ affine[:3, :3].T + affine[:3, 3]
        np.testing.assert_allclose(winding(v, f, world), want, atol=1e-6)


def _as_affine(spacing=None, affine=None):
    if affine is not None:
        return np.asarray(affine, float)
    a = np.eye(4)
    if spacing is not None:
        a[[0, 1, 2], [0, 1, 2]] = spacing
    return a


# --- the checks themselves -----------------------------------------------------------------------


def test_edge_counts_agree_with_slow_reference():
    mask = wc.repair(noisy_phantom((16, 16, 16), sigma=0.3, seed=4), seed=0).image
    s = wc.surface(mask)
    slow = sorted(edge_counts_slow(s.faces).values())
    assert sorted(edge_counts(s.faces).tolist()) == slow


def test_checks_catch_broken_meshes():
    cube = np.zeros((4, 4, 4), bool)
    cube[1:3, 1:3, 1:3] = True
    s = wc.surface(cube)
    # a hole: one triangle less -> edges in one triangle
    assert not (edge_counts(s.faces[1:]) == 2).all()
    # one flipped triangle -> inconsistent orientation
    bad = s.faces.copy()
    bad[0] = bad[0, ::-1]
    assert not directed_ok(bad)
    # all flipped -> negative volume, winding -1 inside
    assert signed_volume(s.vertices, s.faces[:, ::-1]) < 0
    assert winding(s.vertices, s.faces[:, ::-1], [[1.5, 1.5, 1.5]])[0] == pytest.approx(-1)
    # two cubes glued at a vertex: edge-manifold but a vertex with two fans
    two = np.concatenate([s.faces, s.faces + len(s.vertices)])
    assert fan_count(two) == 2 * len(s.vertices)
    glued = two.copy()
    glued[glued == len(s.vertices)] = 0  # vertex 0 of the second cube becomes the first's
    assert fan_count(glued) == len(distinct(glued)) + 1


# --- shapes with known topology ------------------------------------------------------------------


def _ball(n=11, hollow=False):
    g = np.indices((n, n, n)) - (n - 1) / 2
    r = np.sqrt((g ** 2).sum(0))
    m = r <= n / 2 - 1.5
    if hollow:
        m &= r > 1.6
    return m


def _torus():
    m = np.zeros((5, 9, 9), bool)
    m[1:4, 1:8, 1:8] = True
    m[:, 3:6, 3:6] = False
    return m


@pytest.mark.parametrize("shape, chi, n_shells", [
    ("cube", 2, 1), ("hollow", 4, 2), ("torus", 0, 1), ("two", 4, 2)])
def test_known_shapes(shape, chi, n_shells):
    if shape == "cube":
        m = np.zeros((5, 5, 5), bool)
        m[1:4, 1:4, 1:4] = True
    elif shape == "hollow":
        m = np.zeros((7, 7, 7), bool)
        m[1:6, 1:6, 1:6] = True
        m[3, 3, 3] = False
    elif shape == "torus":
        m = _torus()
    else:
        m = np.zeros((5, 5, 10), bool)
        m[1:4, 1:4, 1:4] = m[1:4, 1:4, 6:9] = True
    assert wc.is_well_composed(m)
    s = wc.surface(m)
    assert s.euler == chi
    assert shells(s.faces)[0] == n_shells
    check_surface(s, m, np.eye(4))


def test_cavity_surface_faces_into_the_cavity():
    """A hollow ball: the outer shell has positive signed volume, the cavity's negative."""
    m = _ball(13, hollow=True)
    assert wc.is_well_composed(m)
    s = wc.surface(m)
    k, comp = shells(s.faces)
    assert k == 2
    vols = sorted(signed_volume(s.vertices, s.faces[comp[s.faces[:, 0]] == c])
                  for c in distinct(comp[s.faces[:, 0]]))
    assert vols[0] < 0 < vols[1] and abs(vols[0]) < vols[1]
    check_surface(s, m, np.eye(4))


# --- geometry ------------------------------------------------------------------------------------

_OBLIQUE = np.eye(4)
_OBLIQUE[:3, :3] = np.array([[0.9, 0.3, 0.0], [-0.2, 1.1, 0.1], [0.05, 0.0, 1.3]])
_OBLIQUE[:3, 3] = [10.0, -5.0, 2.5]
_MIRROR = np.diag([-1.0, 0.8, 2.0, 1.0])
_MIRROR[:3, 3] = [90.0, -126.0, -72.0]
_PERM = np.eye(4)
_PERM[:3, :3] = [[0.0, 2.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 1.0]]  # swapped axes: det < 0


@pytest.mark.parametrize("geom", ["index", "spacing", "mirror", "oblique", "oblique-mirror",
                                  "permutation", "3x4"])
def test_geometry_and_orientation(geom):
    m = wc.repair(noisy_phantom((20, 20, 20), sigma=0.3, seed=1), seed=0).image
    if geom == "index":
        kw, aff = {}, np.eye(4)
    elif geom == "spacing":
        kw = {"spacing": (0.5, 1.0, 2.5)}
        aff = _as_affine(spacing=kw["spacing"])
    elif geom == "mirror":
        kw, aff = {"affine": _MIRROR}, _MIRROR
    elif geom == "oblique":
        kw, aff = {"affine": _OBLIQUE}, _OBLIQUE
    elif geom == "oblique-mirror":
        aff = _OBLIQUE @ np.diag([1.0, -1.0, 1.0, 1.0])
        kw = {"affine": aff}
    elif geom == "permutation":
        kw, aff = {"affine": _PERM}, _PERM
    else:
        kw, aff = {"affine": _OBLIQUE[:3]}, _OBLIQUE
    s = wc.surface(m, **kw)
    check_surface(s, m, aff)
    base = wc.surface(m)
    # the same triangles, only the vertices moved (and flipped for a mirror)
    np.testing.assert_allclose(s.vertices, base.vertices @ aff[:3, :3].T + aff[:3, 3],
                               atol=1e-9)
    det = np.linalg.det(aff[:3, :3])
    if geom == "permutation":
        assert det < 0
    expect = base.faces if det > 0 else base.faces[:, ::-1]
    assert np.array_equal(s.faces, expect)


def test_2d_image_is_a_one_slice_volume():
    img = np.zeros((6, 6), np.uint8)
    img[1:5, 2:4] = 3
    s = wc.surface(img, 3, spacing=(2.0, 0.5))
    check_surface(s, img[None] == 3, _as_affine(spacing=(1.0, 2.0, 0.5)))


# --- every repaired output of the test data ------------------------------------------------------


@pytest.mark.parametrize("method", wc.METHODS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_repaired_phantoms_every_method(method, seed):
    x = noisy_phantom((14, 14, 14), sigma=0.35, seed=seed)
    assert not wc.is_well_composed(x)
    with pytest.raises(wc.NotWellComposedError):
        wc.surface(x)
    kwargs = {"direction": "both"} if method == "exact" else {}
    y = wc.repair(x, seed=seed, method=method, **kwargs).image
    assert x is not y
    check_surface(wc.surface(y, affine=_MIRROR), y, _MIRROR, seed=seed)


@pytest.mark.parametrize("seed", [0, 1])
def test_repaired_label_phantom(seed):
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    field = ndimage.gaussian_filter(rng.normal(size=(3, 18, 18, 18)), 2.0, axes=(1, 2, 3))
    labels = (np.argmax(field, axis=0) + 1).astype(np.uint8)
    labels[:, :2] = 0
    y = wc.repair_labels(labels, seed=seed).image
    topo = wc.topology(y, mesh=False)
    got = wc.surfaces(y, affine=_OBLIQUE)
    assert list(got) == [v for v in np.unique(y).tolist() if v != 0]
    for v, s in got.items():
        assert s.label == v
        check_surface(s, y == v, _OBLIQUE, topo=topo[v])


@pytest.fixture(scope="module")
def tissue():
    return load_tissue_with_geometry()


@pytest.mark.slow
def test_tissue_unrepaired_is_refused(tissue):
    labels, affine, _ = tissue
    with pytest.raises(wc.NotWellComposedError, match=r"label 1 is not well-composed: \d+ "
                       r"critical configurations \(C1 \d+, C2 \d+\).*repair"):
        wc.surfaces(labels, affine=affine)
    before = labels.copy()
    with pytest.raises(wc.NotWellComposedError, match="label 2 is not"):
        wc.surface(labels, 2, affine=affine)
    assert np.array_equal(labels, before)


@pytest.mark.slow
def test_tissue_repaired_labels(tissue):
    labels, affine, _ = tissue
    y = wc.repair_labels(labels, seed=0).image
    topo = wc.topology(y, mesh=False)
    got = wc.surfaces(y, affine=affine)
    assert sorted(got) == [1, 2, 3]
    for v, s in got.items():
        check_surface(s, y == v, affine, winding_points=2, topo=topo[v])


@pytest.mark.slow
@pytest.mark.parametrize("tissue_name", ["csf", "gm", "wm"])
def test_tissue_repaired_masks(tissue, tissue_name):
    labels, affine, _ = tissue
    from wellcomposed.data import TISSUE_LABELS

    mask = labels == TISSUE_LABELS[tissue_name]
    y = wc.repair(mask, seed=0).image
    check_surface(wc.surface(y, affine=affine), y, affine, winding_points=2)


@pytest.mark.slow
def test_parcellation_repaired_every_label():
    """The 84-label atlas-like parcellation of the sample: all 84 surfaces after repair."""
    from wellcomposed.data import load_parcellation

    labels, affine, _ = load_parcellation(84)
    with pytest.raises(wc.NotWellComposedError, match="more label"):
        wc.surfaces(labels, affine=affine)
    y = wc.repair_labels(labels, seed=0).image
    topo = wc.topology(y, mesh=False)
    got = wc.surfaces(y, affine=affine)
    assert len(got) == 84
    for v, s in got.items():
        check_surface(s, y == v, affine, winding_points=1, topo=topo[v])


# --- errors --------------------------------------------------------------------------------------


def test_critical_configuration_gives_clear_error():
    x = np.zeros((4, 4, 4), np.uint8)
    x[1, 1, 1] = x[2, 2, 2] = 5  # a C2 (two voxels sharing only a corner)
    with pytest.raises(wc.NotWellComposedError) as err:
        wc.surface(x, 5)
    msg = str(err.value)
    assert "label 5 is not well-composed: 1 critical configurations (C1 0, C2 1)" in msg
    assert "(1.5, 1.5, 1.5)" in msg  # the shared corner, in the input's index coordinates
    assert isinstance(err.value, ValueError)
    x = np.pad(x, ((0, 4), (0, 0), (0, 0)))
    x[5:7, 1:3, 1:3] = 7
    # label 7 alone is fine; both together: the error names label 5
    check_surface(wc.surface(x, 7), x == 7, np.eye(4))
    with pytest.raises(wc.NotWellComposedError, match="label 5"):
        wc.surfaces(x)


@pytest.mark.parametrize("kwargs, match", [
    ({"label": 9}, "label 9 is not in the volume; labels present"),
    ({"label": 2.5}, "label 2.5 is not in the volume"),
    ({"label": 0}, "label 0 is not in the volume"),
    ({"spacing": (1, 1)}, "one value per axis"),
    ({"spacing": (1, 0, 1)}, "positive"),
    ({"affine": np.zeros((4, 4))}, "last row"),
    ({"affine": np.diag([1, 1, 0, 1])}, "singular"),
    ({"affine": np.eye(3)}, "4x4"),
    ({"affine": np.eye(4), "spacing": (1, 1, 1)}, "either spacing or affine"),
])
def test_bad_arguments(kwargs, match):
    x = np.zeros((4, 4, 4), np.uint8)
    x[1:3, 1:3, 1:3] = 2
    with pytest.raises((ValueError, TypeError), match=match):
        wc.surface(x, **({"label": 2} | kwargs))


def test_label_needed_for_several_labels_and_empty():
    x = np.zeros((4, 4, 4), np.uint8)
    x[1, 1, 1], x[2, 2, 2] = 1, 2
    with pytest.raises(ValueError, match="2 non-zero labels"):
        wc.surface(x)
    with pytest.raises(ValueError, match="none"):
        wc.surface(np.zeros((3, 3, 3), bool))
    with pytest.raises(TypeError, match="sequence"):
        wc.surfaces(x, labels=1)


def test_input_not_modified_and_views_ok():
    m = wc.repair(noisy_phantom((16, 16, 16), seed=3), seed=0).image.astype(np.int16) * 4
    before = m.copy()
    a = wc.surface(m, 4)
    assert np.array_equal(m, before)
    b = wc.surface(np.asfortranarray(m), 4)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    # a strided view: the surface of the view, in the view's index coordinates
    v = m[::1, ::-1]
    check_surface(wc.surface(v, 4), v == 4, np.eye(4))


# --- writing -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_surface():
    m = wc.repair(noisy_phantom((16, 16, 16), seed=5), seed=0).image
    return wc.surface(m, affine=_MIRROR)


@pytest.mark.parametrize("ext", sorted(wc.mesh.SURFACE_FORMATS))
def test_write_round_trip(tmp_path, small_surface, ext):
    meshio = pytest.importorskip("meshio")
    path = tmp_path / f"s{ext}"
    wc.write_surface(path, small_surface)
    assert os.listdir(tmp_path) == [path.name]  # no temporary left
    back = meshio.read(path)
    tris = np.concatenate([c.data for c in back.cells if c.type == "triangle"])
    assert len(tris) == len(small_surface.faces)
    # the same triangles, as coordinates in the same winding (STL stores float32)
    def canon(v, f):
        """Sorted triangles as rounded coordinates, each starting at its smallest vertex."""
        out = []
        for tri in v[f].round(3).tolist():
            k = min(range(3), key=lambda i: tri[i])
            out.append(tuple(map(tuple, tri[k:] + tri[:k])))
        return sorted(out)

    got = canon(np.asarray(back.points, float), tris)
    want = canon(small_surface.vertices, small_surface.faces)
    assert len(got) == len(want)
    np.testing.assert_allclose(np.array(got), np.array(want), atol=1e-3)
    if ext == ".stl":
        assert path.read_bytes()[:5] != b"solid"  # binary, not ASCII
        assert path.stat().st_size == 84 + 50 * len(small_surface.faces)


def test_write_refuses_existing_unless_force(tmp_path, small_surface):
    path = tmp_path / "s.ply"
    path.write_bytes(b"old")
    with pytest.raises(ValueError, match="exists; pass --force"):
        wc.write_surface(path, small_surface)
    assert path.read_bytes() == b"old"
    wc.write_surface(path, small_surface, force=True)
    assert path.read_bytes()[:3] == b"ply"
    assert sorted(os.listdir(tmp_path)) == ["s.ply"]


def test_write_errors(tmp_path, small_surface):
    with pytest.raises(ValueError, match=r"unknown surface file extension.*\.stl"):
        wc.write_surface(tmp_path / "s.nii.gz", small_surface)
    with pytest.raises(ValueError, match="does not exist"):
        wc.write_surface(tmp_path / "nope" / "s.stl", small_surface)
    with pytest.raises(ValueError, match="no triangles"):
        wc.write_surface(tmp_path / "e.stl", (np.zeros((0, 3)), np.zeros((0, 3), int)))
    assert os.listdir(tmp_path) == []


def test_write_pair(tmp_path, small_surface):
    wc.write_surface(tmp_path / "p.obj", (small_surface.vertices, small_surface.faces))
    assert (tmp_path / "p.obj").stat().st_size > 0


# --- property: random small images, repaired -----------------------------------------------------


def test_random_repaired_images_property():
    hypothesis = pytest.importorskip("hypothesis")
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    @settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 4),
           p=st.sampled_from([0.2, 0.5, 0.8]))
    def prop(seed, k, p):
        rng = np.random.default_rng(seed)
        shape = tuple(int(n) for n in rng.integers(1, 8, size=3))
        if k == 1:
            x = rng.random(shape) < p
            y = wc.repair(x, seed=seed).image
        else:
            x = rng.integers(0, k + 1, size=shape).astype(np.uint8)
            y = wc.repair_labels(x, seed=seed).image
        topo = wc.topology(y, mesh=False)
        for v, s in wc.surfaces(y, affine=_MIRROR).items():
            check_surface(s, y == v if y.dtype != np.bool_ else y, _MIRROR, topo=topo[v],
                          winding_points=8)

    del hypothesis
    prop()


def test_import_wellcomposed_stays_light():
    """The surface functions are exported, but skimage and meshio load only when used."""
    import subprocess
    import sys

    code = ("import sys, wellcomposed as wc\nassert callable(wc.surface)\n"
            "print(' '.join(sorted(m for m in ('skimage', 'meshio', 'trimesh', 'matplotlib') "
            "if m in sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == []
