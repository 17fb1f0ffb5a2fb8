"""The "greedy" and "minimal" methods: guarantees on adversarial and real inputs."""

import itertools

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed import data

METHODS = ["paper", "greedy", "minimal"]


def adversarial_masks():
    rng = np.random.default_rng(3)
    z, y, x = np.indices((9, 10, 11))
    yield "checkerboard3d", (x + y + z) % 2 == 0
    yield "checkerboard2d", ((x + y) % 2 == 0)
    yield "columns", (x % 2 == 0) ^ (y % 2 == 0)
    for density in (0.05, 0.2, 0.35, 0.5, 0.65, 0.8, 0.95):
        yield f"noise{density}", rng.random((10, 9, 8)) < density
    # all 256 2x2x2 patterns tiled with a one-voxel gap, and packed without one
    patterns = np.array([[(c >> t) & 1 for t in range(8)] for c in range(256)], bool)
    cubes = patterns.reshape(256, 2, 2, 2)
    tiled = np.zeros((4 * 3, 4 * 3, 16 * 3), bool)
    packed = np.zeros((2 * 4, 2 * 4, 2 * 16), bool)
    for n, (a, b, c) in enumerate(itertools.product(range(4), range(4), range(16))):
        tiled[3 * a:3 * a + 2, 3 * b:3 * b + 2, 3 * c:3 * c + 2] = cubes[n]
        packed[2 * a:2 * a + 2, 2 * b:2 * b + 2, 2 * c:2 * c + 2] = cubes[n]
    yield "patterns_tiled", tiled
    yield "patterns_packed", packed


CASES = list(adversarial_masks())


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name, mask", CASES, ids=[c[0] for c in CASES])
def test_binary_methods_on_adversarial_inputs(method, name, mask):
    result = wc.repair(mask, seed=7, method=method)  # terminates
    assert wc.count_critical(result.image) == (0, 0)
    np.testing.assert_array_equal(result.changed, result.image != mask)
    s = result.stats
    assert s.method == method
    assert s.found == wc.count_critical(mask).total
    assert s.found + s.created == s.eliminated
    if method in ("paper", "greedy"):
        assert (result.image >= mask).all(), "grow-only"
        assert s.moves == 0 or method == "greedy"
    assert s.moves <= s.found, "every descent move removes at least one configuration"
    again = wc.repair(mask, seed=7, method=method)
    np.testing.assert_array_equal(again.image, result.image)


@pytest.mark.parametrize("method", METHODS)
def test_label_methods(method):
    rng = np.random.default_rng(11)
    for density_seed in range(4):
        labels = rng.integers(0, 2 + density_seed, (9, 10, 8)).astype(np.int16)
        order = list(range(1, labels.max() + 1)) + [0]
        result = wc.repair_labels(labels, order=order, seed=2, method=method)
        assert wc.is_well_composed(result.image)
        np.testing.assert_array_equal(result.changed, result.image != labels)
        s = result.stats
        assert s.found + s.created == s.eliminated
        if method != "minimal":
            first, last = order[0], order[-1]
            assert ((result.image == first) >= (labels == first)).all()
            assert ((result.image == last) <= (labels == last)).all()
        again = wc.repair_labels(labels, order=order, seed=2, method=method)
        np.testing.assert_array_equal(again.image, result.image)


@pytest.mark.parametrize("method", ["greedy", "minimal"])
def test_methods_respect_locks(method):
    rng = np.random.default_rng(5)
    labels = rng.integers(0, 3, (12, 12, 12)).astype(np.uint8)
    labels[labels == 3] = 2
    labels[2:7, 3:8, 1:6] = 3
    result = wc.repair_labels(labels, locked=[3], seed=1, method=method)
    assert wc.is_well_composed(result.image)
    np.testing.assert_array_equal(result.image == 3, labels == 3)


@pytest.mark.parametrize("method", ["greedy", "minimal"])
def test_well_composed_input_unchanged(method):
    z, y, x = np.ogrid[:16, :16, :16]
    ball = (z - 8) ** 2 + (y - 8) ** 2 + (x - 8) ** 2 <= 30
    assert wc.is_well_composed(ball)
    result = wc.repair(ball, seed=0, method=method)
    np.testing.assert_array_equal(result.image, ball)
    assert result.stats.moves == 0 and result.stats.pops == 0


@pytest.mark.slow
def test_minimal_changes_fewer_voxels_on_real_masks():
    """The two-sided descent changes clearly fewer voxels than the paper on real tissue."""
    tissue = data.load_tissue()[40:150, 40:190, 40:150]
    for value in (1, 2):
        mask = tissue == value
        paper = np.mean([wc.repair(mask, seed=s).stats.changed for s in range(3)])
        minimal = np.mean([wc.repair(mask, seed=s, method="minimal").stats.changed
                           for s in range(3)])
        greedy = np.mean([wc.repair(mask, seed=s, method="greedy").stats.changed
                          for s in range(3)])
        assert minimal < 0.85 * paper
        assert greedy <= 1.02 * paper


# --- direction="shrink" and min_component ----------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("method", ["paper", "greedy"])
def test_shrink_only_removes_foreground(method):
    mask = data.load_tissue()[50:110, 60:120, 50:110] == 1
    result = wc.repair(mask, seed=3, method=method, direction="shrink")
    assert wc.count_critical(result.image) == (0, 0)
    assert (result.image <= mask).all()
    # §5's remark: the same algorithm on the complement
    complement = wc.repair(~mask, seed=3, method=method)
    np.testing.assert_array_equal(result.image, ~complement.image)
    with pytest.raises(ValueError, match="method 'minimal' must be one of 'both'"):
        wc.repair(mask, method="minimal", direction="shrink")
    with pytest.raises(ValueError, match="must be one of 'grow', 'shrink'; received 'up'"):
        wc.repair(mask, direction="up")


def test_undo_small_components_binary_and_labels():
    from wellcomposed._postpass import undo_small_components

    original = np.zeros((12, 12, 12), bool)
    original[2:6, 2:6, 2:6] = True
    image = original.copy()
    image[9, 9, 9] = image[9, 9, 10] = True  # an isolated piece the "repair" added
    image[6, 3, 3] = True  # an added voxel touching the input foreground: kept
    changed = image != original
    undone, restored = undo_small_components(image, original, changed, min_size=3)
    assert (undone, restored) == (1, 2)
    assert not image[9, 9, 9] and image[6, 3, 3]
    np.testing.assert_array_equal(changed, image != original)
    # labels: undoing would recreate a C1 of label 2, so the piece stays
    labels = np.zeros((6, 6, 6), np.uint8)
    labels[2, 2, 2] = labels[2, 3, 3] = 2
    labels[2, 2, 3] = labels[2, 3, 2] = 1
    repaired = labels.copy()
    repaired[2, 3, 3] = 3  # label 3 created from nothing; giving it back re-creates the C1
    changed = repaired != labels
    assert undo_small_components(repaired, labels, changed, min_size=5) == (0, 0)
    assert repaired[2, 3, 3] == 3


@pytest.mark.parametrize("method", METHODS)
def test_min_component_keeps_guarantees(method):
    rng = np.random.default_rng(8)
    labels = rng.integers(0, 4, (14, 14, 14))
    result = wc.repair_labels(labels, seed=1, method=method, min_component=4)
    assert wc.is_well_composed(result.image)
    np.testing.assert_array_equal(result.changed, result.image != labels)
    assert result.stats.changed == int(result.changed.sum())
    mask = rng.random((14, 14, 14)) < 0.4
    r = wc.repair(mask, seed=1, method=method, min_component=4)
    assert wc.count_critical(r.image) == (0, 0)
    with pytest.raises(ValueError, match="min_component must be a positive"):
        wc.repair(mask, min_component=0)


# --- "exact" through the public API -----------------------------------------------------------


def test_exact_is_never_worse_than_the_heuristics():
    rng = np.random.default_rng(21)
    for density in (0.2, 0.5):
        mask = rng.random((8, 8, 8)) < density
        exact = wc.repair(mask, method="exact")
        assert exact.stats.solver["optimal"]
        assert wc.count_critical(exact.image) == (0, 0)
        np.testing.assert_array_equal(exact.changed, exact.image != mask)
        grow = wc.repair(mask, method="exact", direction="grow")
        assert (grow.image >= mask).all()
        shrink = wc.repair(mask, method="exact", direction="shrink")
        assert (shrink.image <= mask).all()
        assert exact.stats.changed <= min(grow.stats.changed, shrink.stats.changed)
        for seed in range(3):
            for method in ("paper", "greedy"):
                one_sided = wc.repair(mask, seed=seed, method=method).stats.changed
                assert grow.stats.changed <= one_sided
            assert exact.stats.changed <= wc.repair(mask, seed=seed, method="minimal").stats.changed
    labels = rng.integers(0, 3, (6, 6, 6))
    exact = wc.repair_labels(labels, method="exact")
    assert wc.is_well_composed(exact.image) and exact.image.dtype == labels.dtype
    for method in ("paper", "greedy", "minimal"):
        assert exact.stats.changed <= wc.repair_labels(labels, seed=0, method=method).stats.changed


def test_exact_options_and_limits():
    mask = np.random.default_rng(2).random((8, 8, 8)) < 0.4
    with pytest.raises(ValueError, match="time_limit applies to method='exact'"):
        wc.repair(mask, time_limit=1)
    with pytest.raises(ValueError, match="positive number of seconds"):
        wc.repair(mask, method="exact", time_limit=0)
    with pytest.raises(ValueError, match="48"):
        wc.repair(np.zeros((50, 50, 50), bool), method="exact")
    with pytest.raises(ValueError, match="'grow', 'shrink'.*Use method='minimal' or 'exact'"):
        wc.repair(mask, direction="both")
    with pytest.raises(ValueError, match="does not support locked"):
        wc.repair_labels(mask.astype(np.uint8) + 1, method="exact", locked=[0])
    r = wc.repair(mask, method="exact", time_limit=30)
    assert set(r.stats.solver) >= {"status", "optimal", "objective", "bound", "gap", "seconds"}
    assert r.stats.found == r.stats.eliminated == wc.count_critical(mask).total


def test_topology_before_and_after_when_asked():
    labels = data.load_tissue()[60:100, 80:120, 60:100]
    plain = wc.repair_labels(labels, seed=0)
    assert plain.stats.topology is None
    result = wc.repair_labels(labels, seed=0, topology=True)
    np.testing.assert_array_equal(result.image, plain.image)
    before, after = result.stats.topology["before"], result.stats.topology["after"]
    assert set(before) == set(after) == {1, 2, 3}
    assert all(t["well_composed"] and t["closed_manifold"] for t in after.values())
    assert not all(t["well_composed"] for t in before.values())
    binary = wc.repair(labels == 2, seed=0, topology=True).stats.topology
    assert set(binary["after"]) == {1} and binary["after"][1]["closed_manifold"]


# --- preserve_topology ------------------------------------------------------------------------


def _is_simple_by_definition(block):
    """Bertrand's characterisation from the definitions: the 26 neighbours of the centre that
    are in the set form one 26-component, and the 18 neighbours that are not form exactly one
    6-component holding a face neighbour of the centre."""
    from scipy import ndimage

    x = block.copy()
    x[1, 1, 1] = False
    if ndimage.label(x, np.ones((3, 3, 3)))[1] != 1:
        return False
    offsets = np.abs(np.indices((3, 3, 3)) - 1).sum(0)
    y = ~block & (offsets >= 1) & (offsets <= 2)
    comps, _ = ndimage.label(y, ndimage.generate_binary_structure(3, 1))
    return len(set(comps[offsets == 1]) - {0}) == 1


def test_simple_point_test_matches_the_definition():
    from wellcomposed._descent_nb import _is_simple

    rng = np.random.default_rng(5)
    blocks = [rng.random((3, 3, 3)) < rng.random() for _ in range(4000)]
    blocks += [np.zeros((3, 3, 3), bool), np.ones((3, 3, 3), bool)]
    for b in range(27):  # one voxel, and everything but one voxel
        one = np.zeros(27, bool)
        one[b] = True
        blocks += [one.reshape(3, 3, 3), ~one.reshape(3, 3, 3)]
    seen = set()
    for block in blocks:
        mask = int(sum(1 << b for b in range(27) if block.reshape(-1)[b]))
        for centre in (False, True):  # the centre's own bit is ignored
            mask = mask | (1 << 13) if centre else mask & ~(1 << 13)
            expected = _is_simple_by_definition(block)
            assert _is_simple(mask) == expected, block.astype(int)
            seen.add(expected)
    assert seen == {False, True}


def _betti(mask):
    t = next(iter(wc.topology(mask, mesh=False).values()))
    return t.b0, t.b1, t.b2


@pytest.mark.parametrize("method", ["greedy", "minimal"])
@pytest.mark.parametrize("density", [0.2, 0.5, 0.8])
def test_topology_preserving_descent_keeps_every_betti_number(method, density):
    """Every descent move (and every undo of the prune pass) is a simple voxel, so the
    foreground's b0, b1, b2 (closed-cube topology) are those of the input after both."""
    from wellcomposed import _descent_nb

    mask = np.random.default_rng(int(density * 10)).random((12, 11, 10)) < density
    ranks = (~mask).view(np.uint8).copy()  # foreground = rank 0
    orig = ranks.copy()
    frozen = np.zeros(2, np.uint8)
    cand = np.arange(ranks.size, dtype=np.int64)
    mode = _descent_nb.GREEDY if method == "greedy" else _descent_nb.MINIMAL
    stats = np.zeros(3, np.int64)
    _descent_nb.descent(ranks, orig, 1, mode, frozen, 1, cand, np.uint64(1),
                        np.empty(16, np.int64), stats)
    assert stats[_descent_nb.MOVES] > 0
    after = ranks == 0
    assert wc.count_critical(after).total < wc.count_critical(mask).total
    assert _betti(after) == _betti(mask)
    # the unrestricted descent does change the topology of such noise
    free = orig.copy()
    _descent_nb.descent(free, orig, 1, mode, frozen, 0, cand, np.uint64(1),
                        np.empty(16, np.int64), np.zeros(3, np.int64))
    assert method == "greedy" or _betti(free == 0) != _betti(mask)
    # the prune pass under the same rule: undo the descent on a copy, keep the Betti numbers
    pruned = ranks.copy()
    _descent_nb.prune(pruned, orig, 1, frozen, 1, np.flatnonzero(pruned != orig))
    assert _betti(pruned == 0) == _betti(mask)


@pytest.mark.parametrize("density", [0.3, 0.6])
def test_topology_preserving_shrink_keeps_the_foreground(density):
    """direction="shrink": the growing rank 0 is the background; simple=2 keeps the topology
    of the foreground (rank 1), with the grid's outside in neither set."""
    from wellcomposed import _descent_nb

    mask = np.random.default_rng(7).random((9, 10, 8)) < density
    ranks = mask.view(np.uint8).copy()  # background = rank 0, foreground = rank 1
    orig = ranks.copy()
    stats = np.zeros(3, np.int64)
    _descent_nb.descent(ranks, orig, 1, _descent_nb.GREEDY, np.zeros(2, np.uint8), 2,
                        np.arange(ranks.size, dtype=np.int64), np.uint64(3),
                        np.empty(16, np.int64), stats)
    assert stats[_descent_nb.MOVES] > 0
    after = ranks == 1
    assert (after <= mask).all() and _betti(after) == _betti(mask)
    out = wc.repair(mask, seed=3, method="greedy", direction="shrink", preserve_topology=True)
    assert wc.is_well_composed(out.image) and (out.image <= mask).all()


def test_topology_preserving_label_descent_keeps_every_label():
    from wellcomposed import _descent_nb

    labels = np.random.default_rng(2).integers(0, 3, (10, 11, 9)).astype(np.uint8)
    ranks = labels.copy()  # rank = label here; 3 ranks, all counted
    orig = ranks.copy()
    stats = np.zeros(3, np.int64)
    _descent_nb.descent(ranks, orig, 3, _descent_nb.MINIMAL, np.zeros(3, np.uint8), 1,
                        np.arange(ranks.size, dtype=np.int64), np.uint64(0),
                        np.empty(16, np.int64), stats)
    assert stats[_descent_nb.MOVES] > 0
    for r in range(3):
        assert _betti(ranks == r) == _betti(labels == r)


@pytest.mark.slow
def test_preserve_topology_on_real_tissue():
    """Thin CSF: "minimal" alone splits it into new components; with preserve_topology the
    repair keeps its components and cavities, changes fewer voxels than "paper", and the
    option keeps every other guarantee."""
    mask = data.load_tissue()[30:170, 30:200, 30:160] == 1
    before = _betti(mask)
    free = wc.repair(mask, seed=0, method="minimal")
    kept = wc.repair(mask, seed=0, method="minimal", preserve_topology=True)
    paper = wc.repair(mask, seed=0)
    assert _betti(free.image)[0] > before[0]
    assert _betti(kept.image)[0] == before[0] and _betti(kept.image)[2] == before[2]
    assert wc.count_critical(kept.image) == (0, 0)
    assert kept.stats.changed < paper.stats.changed
    assert wc.hausdorff(mask, kept.image) <= 3 ** 0.5 + 1e-9
    assert kept.stats.found + kept.stats.created == kept.stats.eliminated
    again = wc.repair(mask, seed=0, method="minimal", preserve_topology=True)
    np.testing.assert_array_equal(again.image, kept.image)
    grow = wc.repair(mask, seed=0, method="greedy", preserve_topology=True)
    assert (grow.image >= mask).all() and wc.is_well_composed(grow.image)
    shrink = wc.repair(mask, seed=0, method="greedy", direction="shrink",
                       preserve_topology=True)
    assert (shrink.image <= mask).all() and wc.is_well_composed(shrink.image)
    labels = data.load_tissue()[30:170, 30:200, 30:160]
    # labels: §6's fall-back removals (the paper phase) may split a label; the descent adds
    # no split of its own, so no label gains more components than with "paper"
    lab = wc.repair_labels(labels, seed=0, method="minimal", preserve_topology=True)
    ref = wc.repair_labels(labels, seed=0)
    assert wc.is_well_composed(lab.image)
    assert lab.stats.changed < ref.stats.changed
    for value in (1, 2, 3):
        b0 = _betti(labels == value)[0]
        assert _betti(lab.image == value)[0] - b0 <= _betti(ref.image == value)[0] - b0
    assert _betti(lab.image == 1)[0] == _betti(labels == 1)[0]


@pytest.mark.parametrize("method", ["greedy", "minimal"])
def test_preserve_topology_does_not_peel_thin_strands(method):
    """Simple voxels alone would let the descent peel a diagonal strand from its ends down to
    one voxel; the locality rule keeps every change within one voxel of both images."""
    strand = np.zeros((14, 14, 14), bool)
    for s in range(1, 13):
        strand[s, s, s] = True  # a chain of C2 configurations
    strand[3:6, 9:12, 2] = True
    for preserve in (False, True):
        out = wc.repair(strand, seed=0, method=method, preserve_topology=preserve).image
        assert wc.is_well_composed(out)
        if preserve:
            assert _betti(out) == _betti(strand) == (2, 0, 0)
            assert wc.hausdorff(strand, out) <= 3 ** 0.5 + 1e-9
            assert out[np.nonzero(strand)].sum() >= 6  # the strand is still there


def test_preserve_topology_errors():
    mask = np.eye(4, dtype=bool)
    with pytest.raises(ValueError, match="preserve_topology applies to method='greedy' or "
                       "'minimal'.*received method='paper'"):
        wc.repair(mask, preserve_topology=True)
    with pytest.raises(ValueError, match="received method='exact'"):
        wc.repair_labels(mask.astype(np.uint8), method="exact", preserve_topology=True)
    with pytest.raises(TypeError, match="must be True or False; received 'yes'"):
        wc.repair(mask, method="minimal", preserve_topology="yes")
    out = wc.repair(mask, method="minimal", preserve_topology=True, seed=0)
    assert wc.is_well_composed(out.image)


@pytest.mark.parametrize("bad", ["3", b"3", 3, 2.5, [[1, 2]], ["1"], [None], [float("nan")]])
def test_locked_rejects_non_label_values(bad):
    # issue 12 (minor): locked="3" used to lock nothing, silently
    labels = np.array([[[0, 1], [1, 0]], [[3, 3], [3, 3]]], np.uint8)
    with pytest.raises(TypeError, match="locked must"):
        wc.repair_labels(labels, locked=bad, seed=0)


def test_locked_accepts_label_sequences():
    labels = np.array([[[0, 1], [1, 0]], [[3, 3], [3, 3]]], np.uint8)
    a = wc.repair_labels(labels, locked=[3], seed=0)
    b = wc.repair_labels(labels, locked=np.array([3.0]), seed=0)
    c = wc.repair_labels(labels, locked=(np.uint8(3), 99), seed=0)  # 99: absent, ignored
    for r in (a, b, c):
        assert (r.image[labels == 3] == 3).all() and ((r.image == 3) == (labels == 3)).all()
    assert wc.repair_labels(labels, locked=None, seed=0).stats.changed >= 1


def _tissue_crops(n, size, seed):
    """Crops of the bundled tissue masks centred on drawn critical configurations."""
    lab = data.load_tissue()
    rng = np.random.default_rng(seed)
    out = []
    for t in (1, 2, 3):
        m = lab == t
        s = wc.find_critical(m)
        pts = np.vstack([s.c1, s.c2])
        for p in pts[rng.choice(len(pts), n, replace=False)]:
            o = np.clip(np.floor(p).astype(int) - size // 2, 0, np.array(m.shape) - size)
            out.append(np.ascontiguousarray(m[o[0]:o[0] + size, o[1]:o[1] + size,
                                              o[2]:o[2] + size]))
    return out


@pytest.mark.slow
def test_greedy_is_near_the_grow_only_optimum_on_tissue_crops():
    # issue 14: within 3% of the grow-only optimum; method="exact" (HiGHS) gives the optimum
    greedy = exact = 0
    for crop in _tissue_crops(3, 16, seed=14):
        g = wc.repair(crop, seed=0, method="greedy")
        x = wc.repair(crop, seed=0, method="exact", direction="grow", time_limit=60)
        assert x.stats.solver["optimal"]
        assert (g.image >= crop).all() and wc.count_critical(g.image).total == 0
        assert g.stats.changed >= x.stats.changed  # nothing grow-only beats the optimum
        greedy += g.stats.changed
        exact += x.stats.changed
    assert greedy <= 1.03 * exact, (greedy, exact)


@pytest.mark.parametrize("density", [0.2, 0.4, 0.6])
def test_greedy_polish_keeps_every_guarantee(density):
    # the window pass keeps the image well-composed and grow-only, is seeded-deterministic,
    # and never loses against the repair without it (the same run with the pass switched off)
    from wellcomposed import _descent_nb

    rng = np.random.default_rng(int(density * 10))
    mask = rng.random((14, 15, 16)) < density
    a = wc.repair(mask, seed=5, method="greedy")
    b = wc.repair(mask, seed=5, method="greedy")
    assert np.array_equal(a.image, b.image)
    assert (a.stats.changed, a.stats.polished) == (b.stats.changed, b.stats.polished)
    assert (a.image >= mask).all() and wc.count_critical(a.image).total == 0
    assert a.stats.changed == int((a.image != mask).sum())
    assert np.array_equal(a.changed, a.image != mask)
    shrunk = wc.repair(mask, seed=5, method="greedy", direction="shrink")
    assert (shrunk.image <= mask).all() and wc.count_critical(shrunk.image).total == 0
    passes = _descent_nb.POLISH_PASSES
    try:
        _descent_nb.POLISH_PASSES = 0
        plain = wc.repair(mask, seed=5, method="greedy")
    finally:
        _descent_nb.POLISH_PASSES = passes
    assert plain.stats.polished == 0
    assert a.stats.changed == plain.stats.changed - a.stats.polished - (
        a.stats.pruned - plain.stats.pruned)
    assert a.stats.changed <= plain.stats.changed


def test_greedy_is_the_optimum_on_tiny_images():
    # random 3x3x4 objects with a 2-voxel background margin (the polish leaves the grid's
    # border alone; nothing critical can touch it here): greedy's 15-voxel windows then cover
    # nearly every free voxel, and it matches the grow-only optimum of method="exact" on
    # these 20 images (and is never below it)
    rng = np.random.default_rng(7)
    for _ in range(20):
        mask = np.zeros((7, 7, 8), bool)
        mask[2:5, 2:5, 2:6] = rng.random((3, 3, 4)) < 0.5
        g = wc.repair(mask, seed=0, method="greedy")
        x = wc.repair(mask, seed=0, method="exact", direction="grow")
        assert (g.image >= mask).all() and wc.count_critical(g.image).total == 0
        assert g.stats.changed == x.stats.changed


def test_prune_test_table_is_through_centre():
    # the prune's revert test by two KEEPS18 look-ups is _through_centre(m, False) == 0, on
    # random 27-bit block masks of every density and on every mask of the two planes that one
    # look-up reads with the third plane empty or full
    from wellcomposed import _descent_nb

    rng = np.random.default_rng(7)
    masks = [int(m) for m in rng.integers(0, 1 << 27, 6000)]
    for p in (0.1, 0.3, 0.7, 0.9):
        bits = rng.random((3000, 27)) < p
        masks += [int(m) for m in (bits * (1 << np.arange(27))).sum(axis=1)]
    low = np.arange(1 << 18)
    for third in (0, 511):
        masks += [int(m) for m in rng.choice(low, 3000) | (third << 18)]
        masks += [int(m) for m in (rng.choice(low, 3000) << 9) | third]
    got = [_descent_nb._revert_ok(m) for m in masks]
    want = [_descent_nb._through_centre(m, False) == 0 for m in masks]
    assert got == want
    assert 0.05 < np.mean(want) < 0.95  # both outcomes are exercised


@pytest.mark.parametrize("density", [0.1, 0.3, 0.5, 0.7])
def test_prune_grown_is_the_prune_of_a_grown_image(density):
    # prune_grown (no copy of the input; later passes re-test only the voxels next to an undo)
    # makes exactly the undos of the full-pass prune with the input at hand
    from wellcomposed import _descent_nb

    rng = np.random.default_rng(int(100 * density))
    mask = rng.random((9, 11, 10)) < density
    grown = wc.repair(mask, seed=3, method="paper").image  # grow-only, well-composed
    ranks = (~grown).view(np.uint8).copy()  # foreground = rank 0
    orig = (~mask).view(np.uint8).copy()
    cand = np.flatnonzero(ranks != orig)
    a, b = ranks.copy(), ranks.copy()
    mark = np.zeros(a.size, np.uint8)
    na = _descent_nb.prune_grown(a, cand, mark)
    nb = _descent_nb.prune(b, orig, 1, np.zeros(2, np.uint8), 0, cand)
    assert na == nb and np.array_equal(a, b)
    assert not mark.any()  # the scratch is zero again for the next user
    assert wc.count_critical(a == 0).total == 0 and ((a == 0) >= mask).all()


@pytest.mark.parametrize("density", [0.2, 0.5])
def test_critical_voxels_are_the_background_of_the_critical_elements(density):
    # the polish pool's input part: every background voxel of a critical square or cube, each
    # once, sorted; checked against a direct enumeration of the squares and cubes
    from wellcomposed import _descent_nb, detection

    rng = np.random.default_rng(int(10 * density))
    mask = rng.random((7, 8, 9)) < density
    ranks = (~mask).view(np.uint8).copy()
    origins, _ = detection._repair_queue_binary(ranks)
    got = _descent_nb.critical_voxels(ranks, origins)
    want = set()
    n0, n1, n2 = mask.shape
    for i, j, k in itertools.product(range(n0 - 1), range(n1 - 1), range(n2 - 1)):
        cube = mask[i:i + 2, j:j + 2, k:k + 2]
        c = cube.reshape(-1)
        crit_cube = any((c[t] and c[7 - t] and c.sum() == 2) or
                        (not c[t] and not c[7 - t] and c.sum() == 6) for t in range(4))
        voxels = set()
        if crit_cube:
            voxels |= {(i + a, j + b, k + d) for a, b, d in itertools.product((0, 1), repeat=3)}
        for axis in range(3):  # the three squares of J(p) through its origin corner
            sq = np.take(cube, 0, axis=axis)
            if (sq[0, 0] == sq[1, 1]) and (sq[0, 1] == sq[1, 0]) and sq[0, 0] != sq[0, 1]:
                for a, b in itertools.product((0, 1), repeat=2):
                    off = [a, b]
                    off.insert(axis, 0)
                    voxels.add((i + off[0], j + off[1], k + off[2]))
        want |= {v for v in voxels if not mask[v]}
    # squares on the far faces of the grid belong to no interior J(p): enumerate them too
    for axis in range(3):
        for idx in itertools.product(*[range(s - 1) if d != axis else range(s)
                                       for d, s in enumerate(mask.shape)]):
            if idx[axis] != mask.shape[axis] - 1:
                continue
            ax = [d for d in range(3) if d != axis]
            corners = []
            for a, b in itertools.product((0, 1), repeat=2):
                v = list(idx)
                v[ax[0]] += a
                v[ax[1]] += b
                corners.append(tuple(v))
            s = [mask[v] for v in corners]
            if s[0] == s[3] and s[1] == s[2] and s[0] != s[1]:
                want |= {v for v in corners if not mask[v]}
    flat = sorted(np.ravel_multi_index(tuple(np.array(sorted(want)).T), mask.shape).tolist())
    assert got.tolist() == flat


@pytest.mark.parametrize("notch", [False, True])
def test_binary_greedy_starts_from_paper_and_only_saves(monkeypatch, notch):
    # binary greedy = its paper phase (repair._paper_slabs) + undo + exact windows: no descent
    # moves, never more voxels than that phase, grow-only, well-composed. With random ties
    # (PAPER_NOTCH off) an image of one slab (12 planes) gets "paper" itself, same seed.
    import importlib

    repair_mod = importlib.import_module("wellcomposed.repair")
    monkeypatch.setattr(repair_mod, "PAPER_NOTCH", notch)
    rng = np.random.default_rng(21)
    for trial in range(6):
        mask = np.zeros((12, 13, 14), bool)
        mask[2:-2, 2:-2, 2:-2] = rng.random((8, 9, 10)) < 0.3 + 0.1 * trial
        ranks = np.where(mask, 0, 1).astype(np.uint8)
        st = repair_mod._new_stats()
        queue = repair_mod._initial_queues(ranks, 2, 1, st)[0]
        phase = len(repair_mod._paper_slabs(ranks, queue, trial, st, None))
        p = wc.repair(mask, seed=trial, method="paper")
        g = wc.repair(mask, seed=trial, method="greedy")
        assert g.stats.moves == 0
        assert (g.image >= mask).all() and wc.count_critical(g.image).total == 0
        assert g.stats.changed == phase - g.stats.pruned - g.stats.polished
        if not notch:
            assert phase == p.stats.changed


def test_polish_tables_are_the_elements_critical_patterns():
    # the window build of _descent_nb.polish reads an element's forbidden assignments from
    # tables: the cube codes (Q9 over 3x3 slabs), the squares' codes (EXT of a cube's), and
    # FORBID_CUBE / FORBID_SQUARE. Check each against the elements' corners and critical
    # patterns (ELEMENTS20 / CORNERS20 / CRITICAL20), for random window / rank-0 masks.
    from wellcomposed import _descent_nb as D

    rng = np.random.default_rng(14)
    for _ in range(300):
        wm = int(rng.integers(0, 1 << 27)) & int(rng.integers(0, 1 << 27))
        z0 = int(rng.integers(0, 1 << 27)) & ~wm
        for e in range(20):
            corners = [int(b) for b in D.CORNERS20[e] if b >= 0]
            inw = sum(((wm >> b) & 1) << i for i, b in enumerate(corners))
            base = sum(((z0 >> b) & 1) << i for i, b in enumerate(corners))
            c = e if e < 8 else int(D.SQC[e - 8])
            lo, sq = 9 * (c >> 2), c & 3
            ci = int(D.Q9[(wm >> lo) & 511, sq]) | (int(D.Q9[(wm >> (lo + 9)) & 511, sq]) << 4)
            cb = int(D.Q9[(z0 >> lo) & 511, sq]) | (int(D.Q9[(z0 >> (lo + 9)) & 511, sq]) << 4)
            if e < 8:
                assert (ci, cb) == (inw, base)
                forbid = int(D.FORBID_CUBE[D.TERNARY8[ci] + 2 * D.TERNARY8[cb]])
            else:
                assert (int(D.EXT[e - 8, ci]), int(D.EXT[e - 8, cb])) == (inw, base)
                forbid = int(D.FORBID_SQUARE[(inw << 4) | base])
            window = [b for b in corners if (wm >> b) & 1]
            if len(window) > 6:
                continue  # polish leaves such windows alone
            want = 0
            for a in range(1 << len(window)):  # a: the window corners set to rank 0
                pat = (z0 & int(D.ELEMENTS20[e])) | sum(
                    1 << b for r, b in enumerate(window) if (a >> r) & 1)
                if pat in set(int(p) for p in D.CRITICAL20[e] if p >= 0):
                    want |= 1 << a
            assert forbid & ((1 << (1 << len(window))) - 1) == want, (e, wm, z0)


@pytest.mark.parametrize("n", [0, 5, 400, 3000])
def test_bits_union_and_polish_flags(n):
    # the polish's index sets from one scratch bit per voxel (_descent_nb.bits_union, the
    # border left out by _descent_nb.interior; bits_with): np.union1d, the scratch zero again
    from wellcomposed import _descent_nb

    shape = (6, 7, 70)
    size = int(np.prod(shape))
    rng = np.random.default_rng(n)
    a = rng.integers(0, size, n)  # repeats, unsorted
    b = np.sort(rng.choice(size, min(n, size), replace=False))
    bits = np.zeros((size + 63) // 64, np.uint64)
    got = _descent_nb.bits_union(a, b, bits)
    assert np.array_equal(got, np.union1d(a, b)) and got.dtype == np.int64
    assert not bits.any()
    # polish_flags: the pool's voxels on the grid's border (only those) flagged EDGE
    i, j, k = np.unravel_index(got, shape)
    off = (i > 0) & (i < 5) & (j > 0) & (j < 6) & (k > 0) & (k < 69)
    flags = (rng.random(shape) < 0.5).astype(np.uint8)
    want = flags.reshape(-1)[got] == 0
    _descent_nb.polish_flags(flags, got, 0, len(got), 0)
    f = flags.reshape(-1)[got]
    assert np.array_equal((f & _descent_nb.EDGE) != 0, ~off)
    assert (f & 2).all() and np.array_equal((f & 4) != 0, want)
    _descent_nb.polish_flags(flags, got, 0, len(got), 2)
    assert flags.max() <= 1
    np.bitwise_or.at(bits, b >> 6, np.left_shift(np.uint64(1), (b & 63).astype(np.uint64)))
    got = _descent_nb.bits_with(bits, a, len(b))
    assert np.array_equal(got, np.union1d(a, b)) and got.dtype == np.int64
    assert not bits.any()
    # bits_sets: bits_with, and from the same pass rank0_at
    ranks = (rng.random(shape) < 0.5).astype(np.uint8)
    np.bitwise_or.at(bits, b >> 6, np.left_shift(np.uint64(1), (b & 63).astype(np.uint64)))
    every, moved = _descent_nb.bits_sets(bits, a, len(b), ranks)
    assert np.array_equal(every, got) and not bits.any()
    assert np.array_equal(moved, got[ranks.reshape(-1)[got] == 0])


@pytest.mark.parametrize("slab", [2, 3, 15])
@pytest.mark.parametrize("case", [0, 1, 2, 3])
def test_prune_grown_near_is_the_full_prune(case, slab, monkeypatch):
    # a second prune over the same candidates after some voxels changed (the polish's windows)
    # testing first only the candidates next to a change (repair._prune_grown(near=...)):
    # the same reverts, in the same order, as a full second prune, with 1 and 3 threads (no
    # size cut-off: these images are small)
    import importlib

    repair_mod = importlib.import_module("wellcomposed.repair")
    monkeypatch.setattr(repair_mod, "_PRUNE_INLINE", 0)
    rng = np.random.default_rng(case)
    shape = (int(rng.integers(5, 40)), int(rng.integers(3, 12)), int(rng.integers(3, 12)))
    mask = rng.random(shape) < rng.choice([0.2, 0.4, 0.6])
    grown = wc.repair(mask, seed=case, method="paper").image  # grow-only, well-composed
    cand = np.flatnonzero(grown != mask)
    first = np.where(grown, 0, 1).astype(np.uint8)
    mark = np.zeros(first.size, np.uint8)
    repair_mod._prune_grown(first, cand, mark, slab=slab)
    # some voxels change (either way), some candidates among them
    flat = first.reshape(-1)
    changed = np.unique(np.concatenate([rng.choice(first.size, 1 + first.size // 50),
                                        rng.choice(cand, 1 + len(cand) // 10)]))
    flat[changed] ^= 1
    still = np.union1d(cand, changed)
    still = still[flat[still] == 0]
    want = first.copy()
    n_want = repair_mod._prune_grown(want, still, mark, slab=slab, threads=1)
    assert n_want > 0  # the changes made some candidates revertible
    for threads in (1, 3):
        got = first.copy()
        n_got = repair_mod._prune_grown(got, still, mark, slab=slab, threads=threads,
                                        near=changed)
        assert n_got == n_want and np.array_equal(got, want), (case, slab, threads)
        assert not mark.any()


def test_critical_voxels_raw_holds_the_critical_voxels():
    from wellcomposed import _descent_nb, detection

    rng = np.random.default_rng(4)
    mask = rng.random((8, 9, 7)) < 0.4
    ranks = (~mask).view(np.uint8).copy()
    origins, _ = detection._repair_queue_binary(ranks)
    raw = _descent_nb.critical_voxels_raw(ranks, origins)
    assert np.array_equal(np.unique(raw), _descent_nb.critical_voxels(ranks, origins))


@pytest.mark.parametrize("at", [2, 0])
def test_greedy_polish_without_jit_is_the_same(at):
    # make coverage runs the kernels as plain Python (NUMBA_DISABLE_JIT=1): there the flags
    # are numpy uint8, so the polish must neither overflow nor wrap; same result as compiled
    # (at 0 the noise touches the grid's border: windows with EDGE voxels)
    import os
    import subprocess
    import sys

    rng = np.random.default_rng(11)
    mask = np.zeros((7, 7, 8), bool)
    mask[at:at + 3, at:at + 3, at:at + 4] = rng.random((3, 3, 4)) < 0.5
    want = wc.repair(mask, seed=0, method="greedy")
    code = ("import sys, numpy as np, wellcomposed as wc; "
            "m = np.frombuffer(bytes.fromhex(sys.argv[1]), bool).reshape(7, 7, 8); "
            "r = wc.repair(m, seed=0, method='greedy'); "
            "print(r.image.tobytes().hex(), r.stats.polished)")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code, mask.tobytes().hex()], env=env,
                         check=True, capture_output=True, text=True, timeout=300).stdout.split()
    assert out[0] == want.image.tobytes().hex() and int(out[1]) == want.stats.polished


def _noisy_brainlike(shape, seed):
    """A blob with a noisy boundary (the polish then has work in every slab)."""
    rng = np.random.default_rng(seed)
    z, y, x = np.indices(shape)
    c = [(s - 1) / 2 for s in shape]
    r = np.sqrt(((z - c[0]) / shape[0]) ** 2 + ((y - c[1]) / shape[1]) ** 2
                + ((x - c[2]) / shape[2]) ** 2)
    return r + 0.12 * rng.standard_normal(shape) < 0.4


@pytest.mark.parametrize("seed", [0, pytest.param(3, marks=pytest.mark.slow)])
@pytest.mark.parametrize("to_border", [False, True])
def test_greedy_polish_is_the_same_with_any_threads(monkeypatch, seed, to_border):
    # the polish runs slabs of 15 planes in 3 phases on the scan threads: the result is that
    # of one thread (every phase's slabs are apart enough), for every thread count and seed
    import importlib

    from wellcomposed import _descent_nb

    repair_mod = importlib.import_module("wellcomposed.repair")
    mask = _noisy_brainlike((75, 24, 22), seed)  # 5 slabs
    if to_border:  # cut through the blob: critical configurations on the grid's border
        mask = np.ascontiguousarray(mask[4:-4, 3:, :-3])
    runs = []
    for threads in ("1", "2", "4", "2"):
        monkeypatch.setenv("WELLCOMPOSED_THREADS", threads)
        r = wc.repair(mask, seed=seed, method="greedy")
        runs.append((r.image.tobytes(), r.stats.changed, r.stats.polished, r.stats.pruned))
    assert len(set(runs)) == 1
    assert r.stats.polished > 0
    assert (r.image >= mask).all() and wc.count_critical(r.image).total == 0
    assert np.array_equal(r.changed, r.image != mask)
    # the kernel driver itself on the paper's output: windows in several slabs of each phase
    out = wc.repair(mask, seed=seed, method="paper").image
    pool = np.flatnonzero(((out != mask) | ~mask).reshape(-1))
    n0, n1, n2 = mask.shape
    i, j, k = pool // (n1 * n2), pool // n2 % n1, pool % n2
    pool = pool[(0 < i) & (i < n0 - 1) & (0 < j) & (j < n1 - 1) & (0 < k) & (k < n2 - 1)]
    got = []
    for threads in (1, 2, 3, 8):
        ranks = np.where(out, 0, 1).astype(np.uint8)
        stats = np.zeros(4, np.int64)
        saved = repair_mod._polish_windows(ranks, pool, _descent_nb.WINDOW,
                                           _descent_nb.POLISH_PASSES, stats, threads=threads)
        assert ranks.max() <= 1 and saved == stats[2]
        got.append((ranks.tobytes(), saved, tuple(stats)))
    assert len(set(got)) == 1 and got[0][1] > 0
    # the tasks wait only for the earlier ones they touch: taking the latest ready task first
    # (the slabs of a phase backwards, the phases and passes overlapping as far as the tasks'
    # predecessors allow), one after another, gives the same
    monkeypatch.setattr(repair_mod, "_TASKS_LATEST_FIRST", True)
    for threads in (1, 2):
        ranks = np.where(out, 0, 1).astype(np.uint8)
        stats = np.zeros(4, np.int64)
        saved = repair_mod._polish_windows(ranks, pool, _descent_nb.WINDOW,
                                           _descent_nb.POLISH_PASSES, stats, threads=threads)
        assert (ranks.tobytes(), saved, tuple(stats)) == got[0]


@pytest.mark.parametrize("shape", [(1, 9, 12), (2, 8, 9), (3, 9, 8), (15, 8, 7), (16, 8, 7),
                                   (31, 7, 6), (9, 12)])
def test_greedy_on_thin_images(monkeypatch, shape):
    # thinner than a slab, one plane past a slab, 2D: grow-only, well-composed, the same
    # with one and with two threads
    rng = np.random.default_rng(sum(shape))
    mask = rng.random(shape) < 0.4
    res = []
    for threads in ("1", "2"):
        monkeypatch.setenv("WELLCOMPOSED_THREADS", threads)
        r = wc.repair(mask, seed=1, method="greedy")
        assert r.image.shape == mask.shape
        assert (r.image >= mask).all() and wc.count_critical(r.image).total == 0
        assert r.stats.changed == int((r.image != mask).sum())
        res.append((r.image.tobytes(), r.stats.changed, r.stats.polished))
    assert res[0] == res[1]


def test_critical_voxels_in_chunks_are_the_one_call(monkeypatch):
    # repair._critical_voxels splits the origins into chunks on the scan threads: the same
    # array as one call, for any chunk size and thread count
    import importlib

    from wellcomposed import _descent_nb, detection

    repair_mod = importlib.import_module("wellcomposed.repair")
    rng = np.random.default_rng(8)
    ranks = (rng.random((20, 21, 22)) < 0.6).view(np.uint8).copy()
    origins, _ = detection._repair_queue_binary(ranks)
    want = _descent_nb.critical_voxels_raw(ranks, origins)
    assert len(origins) > 1000
    for chunk in (1000, 777, len(origins)):
        monkeypatch.setattr(repair_mod, "_CRIT_CHUNK", chunk)
        for threads in (1, 2, 3):
            got = repair_mod._critical_voxels(ranks, origins, threads=threads)
            assert np.array_equal(got, want)


@pytest.mark.parametrize("shape", [(40, 21, 22), (47, 3, 5), (47, 2, 2)])
def test_critical_voxels_bits_by_slabs_are_the_voxels(shape, monkeypatch):
    # repair._critical_voxels(bits=...): the same voxels set in the bits as the one call's
    # output holds (by slabs of even then odd parity on the threads when many origins, in
    # one call for few or for thin planes), the count of bits set returned
    import importlib

    from wellcomposed import _descent_nb, detection

    repair_mod = importlib.import_module("wellcomposed.repair")
    rng = np.random.default_rng(9)
    ranks = (rng.random(shape) < 0.6).view(np.uint8).copy()
    origins, _ = detection._repair_queue_binary(ranks)
    want = np.unique(_descent_nb.critical_voxels_raw(ranks, origins))
    bits = np.zeros((ranks.size + 63) // 64, np.uint64)
    for chunk in (100, len(origins)):
        monkeypatch.setattr(repair_mod, "_CRIT_CHUNK", chunk)
        for threads in (1, 2, 3):
            n = repair_mod._critical_voxels(ranks, origins, threads=threads, bits=bits)
            got = _descent_nb.bits_take(bits, 0, len(bits) - 1, n)
            assert n == len(want) and np.array_equal(got, want)
            assert not bits.any()
