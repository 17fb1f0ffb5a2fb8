"""The exact integer program (wellcomposed._exact): brute force, feasibility, limits."""

import itertools

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed._exact import MAX_VOXELS, exact_binary, exact_labels
from wellcomposed.data import noisy_phantom


def _all_images(n):
    return ((np.arange(2**n)[:, None] >> np.arange(n)) & 1).astype(bool)


def brute_binary(mask, grow_only=False):
    """Minimum flips over all 2^n images (n <= 12)."""
    flat = mask.reshape(-1)
    best = None
    for x in _all_images(flat.size):
        if grow_only and (flat & ~x).any():
            continue
        d = int(np.count_nonzero(x != flat))
        if best is not None and d >= best:
            continue
        if wc.is_well_composed(x.reshape(mask.shape)):
            best = d
    return best


def brute_labels(labels, values):
    flat = labels.reshape(-1)
    best = None
    for x in itertools.product(values, repeat=flat.size):
        x = np.array(x, labels.dtype)
        d = int(np.count_nonzero(x != flat))
        if best is not None and d >= best:
            continue
        if wc.is_well_composed(x.reshape(labels.shape)):
            best = d
    return best


@pytest.mark.parametrize("shape", [(2, 2, 3), (3, 2, 2), (2, 3, 2), (3, 4), (2, 2, 2)])
@pytest.mark.parametrize("grow_only", [False, True])
def test_equals_brute_force(shape, grow_only):
    rng = np.random.default_rng(hash((shape, grow_only)) % 2**32)
    for density in (0.3, 0.5, 0.7):
        for _ in range(3):
            mask = rng.random(shape) < density
            image, info = exact_binary(mask, grow_only=grow_only)
            assert image.shape == mask.shape and image.dtype == np.bool_
            assert wc.is_well_composed(image)
            assert info["optimal"] and info["status"] == "optimal"
            assert info["objective"] == int(np.count_nonzero(image != mask))
            assert info["objective"] == brute_binary(mask, grow_only)
            assert info["bound"] == info["objective"] and info["gap"] == 0.0
            if grow_only:
                assert (image >= mask).all()


def test_all_2x2x2_patterns():
    for code in range(256):
        mask = ((code >> np.arange(8)) & 1).astype(bool).reshape(2, 2, 2)
        for grow_only in (False, True):
            image, info = exact_binary(mask, grow_only=grow_only)
            assert wc.is_well_composed(image)
            crit = wc.count_critical(mask).total > 0
            assert (info["objective"] > 0) == crit
            if crit:
                assert info["objective"] == brute_binary(mask, grow_only)


def test_checkerboard_2d_known_values():
    # a 2D checkerboard: every square is C1 (the worst case); compare with brute force on 3x4
    board = (np.add.outer(np.arange(3), np.arange(4)) % 2).astype(bool)
    _, info = exact_binary(board)
    assert info["objective"] == brute_binary(board)
    _, info = exact_binary(board, grow_only=True)
    assert info["objective"] == brute_binary(board, True)


def test_well_composed_input_is_unchanged():
    mask = np.zeros((5, 5, 5), bool)
    mask[1:4, 1:4, 1:4] = True
    image, info = exact_binary(mask)
    assert (image == mask).all() and info["objective"] == 0 and info["optimal"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_never_worse_than_paper(seed):
    rng = np.random.default_rng(100 + seed)
    mask = rng.random((8, 8, 8)) < 0.5
    grow, ginfo = exact_binary(mask, grow_only=True)
    two, tinfo = exact_binary(mask)
    assert ginfo["optimal"] and tinfo["optimal"]
    assert wc.count_critical(grow) == (0, 0) and wc.count_critical(two) == (0, 0)
    assert (grow >= mask).all()
    assert tinfo["objective"] <= ginfo["objective"]
    for s in range(4):
        paper = wc.repair(mask, seed=s).stats.changed
        assert ginfo["objective"] <= paper
        assert tinfo["objective"] <= paper


def test_volume_limit():
    with pytest.raises(ValueError, match=r"48\^3.*(crop|Crop).*heuristic"):
        exact_binary(np.zeros((49, 48, 48), bool))
    with pytest.raises(ValueError, match=r"48\^3"):
        exact_labels(np.zeros((49, 48, 48), np.uint8))
    assert MAX_VOXELS == 48**3


@pytest.mark.parametrize("direction", ["grow", "both"])
def test_time_limit_without_incumbent_returns_the_paper_start(direction):
    # issue 12.9: a limit too short for any incumbent returns a feasible image (the paper's
    # repair), not an exception, with the bound and gap docs/api.md promises
    mask = noisy_phantom((24, 24, 24), sigma=0.5, seed=3)
    res = wc.repair(mask, method="exact", direction=direction, time_limit=1e-3)
    info = res.stats.solver
    assert wc.is_well_composed(res.image)
    assert (res.image >= mask).all()  # the start is grow-only in both cases
    assert info["optimal"] is False and info["status"] != "optimal" and info["polished"]
    assert info["objective"] == int(res.changed.sum()) == int((res.image != mask).sum())
    assert info["bound"] is not None and 0 <= info["bound"] <= info["objective"]
    assert 0.0 <= info["gap"] <= 1.0


def test_labels_time_limit_without_incumbent_returns_the_paper_start():
    rng = np.random.default_rng(5)
    labels = rng.integers(0, 3, (14, 14, 14)).astype(np.int16) * 7 - 3
    res = wc.repair_labels(labels, method="exact", time_limit=1e-3)
    info = res.stats.solver
    assert wc.is_well_composed(res.image)
    assert set(np.unique(res.image)) <= set(np.unique(labels))
    assert info["optimal"] is False and info["polished"]
    assert info["objective"] == int(res.changed.sum()) == int((res.image != labels).sum())
    assert info["bound"] is not None and 0 <= info["bound"] <= info["objective"]
    assert 0.0 <= info["gap"] <= 1.0


def test_time_limit_path():
    mask = noisy_phantom((24, 24, 24), sigma=0.5, seed=3)
    image, info = exact_binary(mask, grow_only=True, time_limit=4.0)
    assert wc.is_well_composed(image) and (image >= mask).all()
    assert info["objective"] == int(np.count_nonzero(image != mask))
    if info["optimal"]:
        assert info["gap"] == 0.0 and info["bound"] == info["objective"]
    else:
        assert info["status"] == "time limit"
        assert info["bound"] is not None and info["bound"] <= info["objective"]
        assert 0.0 <= info["gap"] <= 1.0
    assert info["seconds"] < 30


def test_2d_input():
    mask = np.array([[1, 0, 1], [0, 1, 0], [1, 0, 1]], bool)
    image, info = exact_binary(mask)
    assert image.shape == (3, 3) and wc.is_well_composed(image)
    assert info["objective"] == brute_binary(mask)


@pytest.mark.parametrize("shape", [(2, 2, 2), (2, 3), (3, 3), (2, 2, 3)])
def test_labels_equal_brute_force(shape):
    rng = np.random.default_rng(len(shape) * 10 + shape[-1])
    for _ in range(3):
        labels = rng.integers(0, 3, shape).astype(np.int16)
        values = np.unique(labels)
        if len(values) ** labels.size > 30000:
            continue
        image, info = exact_labels(labels)
        assert image.dtype == labels.dtype and image.shape == labels.shape
        assert wc.is_well_composed(image)
        assert set(np.unique(image)) <= set(values)
        assert info["optimal"]
        assert info["objective"] == int(np.count_nonzero(image != labels))
        assert info["objective"] == brute_labels(labels, values)


def test_labels_never_worse_than_repair_labels():
    rng = np.random.default_rng(7)
    labels = rng.integers(0, 3, (4, 4, 4)).astype(np.uint8)
    image, info = exact_labels(labels)
    assert info["optimal"] and wc.is_well_composed(image)
    for s in range(3):
        assert info["objective"] <= wc.repair_labels(labels, seed=s).stats.changed
