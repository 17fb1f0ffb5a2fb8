"""Command line: every command through ``main([...])``, bad inputs, safety, jobs, report."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.cli import main
from wellcomposed.io import read_volume, write_volume

from cli_helpers import one_error_line

nib = pytest.importorskip("nibabel")
pytest.importorskip("nrrd")
pytest.importorskip("tifffile")
pytest.importorskip("zarr")

AFFINE = np.array([[0.0, -2.0, 0.0, 10.0], [1.5, 0.0, 0.0, -3.0], [0.0, 0.0, 3.0, 4.0],
                   [0.0, 0.0, 0.0, 1.0]])


def labels(seed=0, n=3, shape=(12, 12, 12), dtype=np.uint8):
    return np.random.default_rng(seed).integers(0, n, shape).astype(dtype)


def t1_like(shape=(24, 24, 24), seed=0):
    """An int16 'intensity image': a smooth ramp plus noise (hundreds of distinct values)."""
    rng = np.random.default_rng(seed)
    ramp = np.indices(shape).sum(axis=0) * 10.0
    return np.round(ramp + rng.normal(0, 20, shape) + 300).astype(np.int16)


def save_nifti(path, data, affine=AFFINE):
    nib.save(nib.Nifti1Image(data, affine), path)
    return str(path)


def distinct_count(x):
    """Slow, obviously correct: 2x2 squares / 2x2x2 cubes critical for at least one label."""
    x = np.asarray(x)
    x = x[None] if x.ndim == 2 else x
    c1 = c2 = 0
    for axis in range(3):  # C1: squares normal to ``axis``
        a = np.moveaxis(x, axis, 0)
        for i in range(a.shape[0]):
            for j in range(a.shape[1] - 1):
                for k in range(a.shape[2] - 1):
                    q = a[i, j:j + 2, k:k + 2]
                    if any(((q == v) == np.array([[1, 0], [0, 1]], bool)).all()
                           or ((q == v) == np.array([[0, 1], [1, 0]], bool)).all()
                           for v in np.unique(q)):
                        c1 += 1
    for i in range(x.shape[0] - 1):  # C2: cubes where one label has exactly two voxels at
        for j in range(x.shape[1] - 1):  # opposite corners and the 6 others are not it, or the
            for k in range(x.shape[2] - 1):  # complement: 6 voxels with the 2 opposite missing
                cube = x[i:i + 2, j:j + 2, k:k + 2]
                crit = False
                for v in np.unique(cube):
                    m = cube == v
                    for pair in (((0, 0, 0), (1, 1, 1)), ((0, 0, 1), (1, 1, 0)),
                                 ((0, 1, 0), (1, 0, 1)), ((1, 0, 0), (0, 1, 1))):
                        two = np.zeros((2, 2, 2), bool)
                        two[pair[0]] = two[pair[1]] = True
                        if (m == two).all() or (m == ~two).all():
                            crit = True
                if crit:
                    c2 += 1
    return wc.CriticalCounts(c1, c2)


def files(directory):
    return sorted(os.listdir(directory))


# --- check ------------------------------------------------------------------------------------


def test_check_exit_status_and_per_label_output(tmp_path, capsys):
    bad = save_nifti(tmp_path / "bad.nii.gz", labels())
    good = np.zeros((12, 12, 12), np.uint8)
    good[2:6, 2:6, 2:6] = 1
    good_path = save_nifti(tmp_path / "good.nii.gz", good)
    assert main(["check", good_path]) == 0
    out = capsys.readouterr().out
    assert out == f"{good_path}: well-composed (2 labels)\n"
    assert main(["check", "-v", good_path]) == 0
    assert "label 1: C1 0, C2 0, voxels 64" in capsys.readouterr().out
    assert main(["check", good_path, bad]) == 1
    out = capsys.readouterr().out
    assert len(out.splitlines()) == 2  # compact: one line per file
    total = distinct_count(labels())
    assert f"bad.nii.gz: NOT well-composed: {total.c1 + total.c2} critical configurations " \
           f"(C1 {total.c1}, C2 {total.c2})" in out
    assert main(["check", "--verbose", bad]) == 1
    out = capsys.readouterr().out
    counts = wc.count_critical_labels(labels())
    assert "per label" in out
    assert f"label 2: C1 {counts[2].c1}, C2 {counts[2].c2}" in out
    assert main(["check", "-q", bad]) == 1
    assert capsys.readouterr().out == ""


def test_check_json(tmp_path, capsys):
    data = labels()
    np.save(tmp_path / "a.npy", data)
    assert main(["check", "--json", str(tmp_path / "a.npy")]) == 1
    doc = json.loads(capsys.readouterr().out)
    (entry,) = doc["files"]
    assert entry["well_composed"] is False
    assert set(entry["labels"]) == {"0", "1", "2"}
    total = distinct_count(data)
    assert entry["critical"] == {"c1": total.c1, "c2": total.c2, "total": total.c1 + total.c2}
    counts = wc.count_critical_labels(data)
    for k, c in counts.items():
        got = entry["labels"][str(k)]
        assert (got["c1"], got["c2"]) == (c.c1, c.c2)
        assert got["voxels"] == int((data == k).sum())


def test_check_error_gives_2_and_others_still_checked(tmp_path, capsys):
    np.save(tmp_path / "a.npy", labels())
    assert main(["check", str(tmp_path / "missing.nii"), str(tmp_path / "a.npy")]) == 2
    captured = capsys.readouterr()
    assert "no such file" in one_error_line(captured.err)
    assert "a.npy: NOT well-composed" in captured.out


# --- info -------------------------------------------------------------------------------------


def test_info(tmp_path, capsys):
    data = labels()
    path = save_nifti(tmp_path / "a.nii.gz", data)
    assert main(["info", path]) == 0
    out = capsys.readouterr().out
    assert "(12, 12, 12)" in out and "uint8" in out and "(1.5, 2.0, 3.0)" in out
    assert f"1: {int((data == 1).sum())} voxels" in out
    assert main(["info", "--json", path]) == 0
    (entry,) = json.loads(capsys.readouterr().out)["files"]
    assert entry["shape"] == [12, 12, 12] and entry["dtype"] == "uint8"
    assert entry["spacing"] == [1.5, 2.0, 3.0]
    np.testing.assert_allclose(entry["affine"], AFFINE)
    assert entry["labels"] == {str(k): int((data == k).sum()) for k in range(3)}


def test_info_probabilities_and_4d(tmp_path, capsys):
    np.save(tmp_path / "p.npy", np.random.default_rng(0).random((5, 6, 7)))
    np.save(tmp_path / "t.npy", labels(shape=(2, 5, 6, 7)))
    assert main(["info", str(tmp_path / "p.npy"), str(tmp_path / "t.npy")]) == 0
    out = capsys.readouterr().out
    assert "non-integral values" in out and "--threshold T" in out
    assert "2 volumes along axis 0 (pick one with --volume N); each looks like: label map" in out


# --- repair -----------------------------------------------------------------------------------


def test_repair_labels_keeps_geometry_and_dtype(tmp_path, capsys):
    data = labels(dtype=np.int16)
    src = save_nifti(tmp_path / "in.nii.gz", data)
    dst = str(tmp_path / "out.nii.gz")
    assert main(["repair", src, dst, "--seed", "3"]) == 0
    line = capsys.readouterr().out.strip()
    total = distinct_count(data)
    assert line.startswith(f"{src} -> {dst}: labels (3), {total.c1 + total.c2} critical -> 0, ")
    assert len(line.splitlines()) == 1
    img = nib.load(dst)
    np.testing.assert_allclose(img.affine, AFFINE)
    assert img.get_data_dtype() == np.int16
    out = np.asarray(img.dataobj)
    assert wc.is_well_composed(out)
    np.testing.assert_array_equal(out, wc.repair_labels(data, seed=3).image)
    assert files(tmp_path) == ["in.nii.gz", "out.nii.gz"]


@pytest.mark.parametrize("ext", [".nii.gz", ".nrrd", ".tif", ".npy", ".zarr"])
def test_repair_each_format(tmp_path, ext):
    data = labels(seed=1)
    write_volume(tmp_path / f"in{ext}", data)
    assert main(["repair", "-q", str(tmp_path / f"in{ext}"), str(tmp_path / f"out{ext}"),
                 "--seed", "1"]) == 0
    out = read_volume(tmp_path / f"out{ext}").data
    assert out.dtype == data.dtype and wc.is_well_composed(out)
    assert main(["check", "-q", str(tmp_path / f"out{ext}")]) == 0


def test_binary_detection_keeps_value(tmp_path):
    mask = (labels(n=2) * 255).astype(np.uint8)
    np.save(tmp_path / "m.npy", mask)
    assert main(["repair", "-q", str(tmp_path / "m.npy"), str(tmp_path / "o.npy"),
                 "--seed", "0", "--report", str(tmp_path / "r.json")]) == 0
    out = np.load(tmp_path / "o.npy")
    assert set(np.unique(out)) == {0, 255}
    np.testing.assert_array_equal(out, wc.repair(mask, seed=0).image)
    assert json.loads((tmp_path / "r.json").read_text())["files"][0]["mode"] == "binary"
    # bool input stays bool
    np.save(tmp_path / "b.npy", mask > 0)
    assert main(["repair", "-q", str(tmp_path / "b.npy"), str(tmp_path / "bo.npy")]) == 0
    assert np.load(tmp_path / "bo.npy").dtype == bool


def test_labels_and_binary_flags(tmp_path):
    mask = labels(n=2)
    np.save(tmp_path / "m.npy", mask)
    for flag in ("--labels", "--binary"):
        assert main(["repair", "-q", str(tmp_path / "m.npy"), str(tmp_path / f"o{flag}.npy"),
                     flag, "--seed", "2", "--report", str(tmp_path / f"r{flag}.json")]) == 0
        entry = json.loads((tmp_path / f"r{flag}.json").read_text())["files"][0]
        assert entry["mode"] == flag[2:]
    np.testing.assert_array_equal(np.load(tmp_path / "o--binary.npy"),
                                  wc.repair(mask, seed=2).image)
    np.testing.assert_array_equal(np.load(tmp_path / "o--labels.npy"),
                                  wc.repair_labels(mask, seed=2).image)


def test_order_seed_changed_and_report(tmp_path, capsys):
    data = labels(n=4)
    src = save_nifti(tmp_path / "in.nii.gz", data)
    dst, changed, report = (str(tmp_path / n) for n in ("o.nii.gz", "c.nii.gz", "r.json"))
    assert main(["repair", src, dst, "--order", "3,2,1,0", "--seed", "5", "--changed", changed,
                 "--report", report]) == 0
    expected = wc.repair_labels(data, order=[3, 2, 1, 0], seed=5)
    out = np.asarray(nib.load(dst).dataobj)
    np.testing.assert_array_equal(out, expected.image)
    mask_img = nib.load(changed)
    assert mask_img.get_data_dtype() == np.uint8
    np.testing.assert_allclose(mask_img.affine, AFFINE)
    np.testing.assert_array_equal(np.asarray(mask_img.dataobj), (out != data).astype(np.uint8))
    doc = json.loads(open(report).read())
    assert set(doc["versions"]) >= {"wellcomposed", "numpy", "numba"}
    assert doc["versions"]["wellcomposed"] == wc.__version__
    (entry,) = doc["files"]
    assert entry["status"] == "ok" and entry["seed"] == 5 and entry["method"] == "paper"
    assert entry["order"] == [3, 2, 1, 0]
    assert entry["cases"] == expected.stats.cases
    assert entry["changed"] == int((out != data).sum())
    assert isinstance(entry["seconds"], float)
    counts = wc.count_critical_labels(data)
    assert entry["input_counts"]["2"] == {"c1": counts[2].c1, "c2": counts[2].c2,
                                          "voxels": int((data == 2).sum())}
    assert all(c["c1"] == c["c2"] == 0 for c in entry["output_counts"].values())
    per_label = entry["changed_per_label"]
    for k in range(4):
        got = per_label.get(str(k), {"gained": 0, "lost": 0})
        diff = out != data
        assert got == {"gained": int((out[diff] == k).sum()), "lost": int((data[diff] == k).sum())}
    assert per_label.get("3", {"lost": 0})["lost"] == 0  # most important label only grows


def test_seed_is_reproducible(tmp_path):
    np.save(tmp_path / "a.npy", labels())
    for name in ("x", "y"):
        assert main(["repair", "-q", str(tmp_path / "a.npy"), str(tmp_path / f"{name}.npy"),
                     "--seed", "11"]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "x.npy"), np.load(tmp_path / "y.npy"))


def test_integral_float_labels_written_back_as_float(tmp_path):
    data = labels().astype(np.float32)
    src = save_nifti(tmp_path / "f.nii.gz", data)
    assert main(["repair", "-q", src, str(tmp_path / "o.nii.gz")]) == 0
    img = nib.load(tmp_path / "o.nii.gz")
    assert img.get_data_dtype() == np.float32
    assert wc.is_well_composed(np.asarray(img.dataobj))


def test_threshold(tmp_path):
    prob = np.random.default_rng(0).random((12, 12, 12)).astype(np.float32)
    src = save_nifti(tmp_path / "p.nii.gz", prob)
    assert main(["repair", "-q", src, str(tmp_path / "m.nii.gz"), "--threshold", "0.6",
                 "--seed", "0"]) == 0
    out = np.asarray(nib.load(tmp_path / "m.nii.gz").dataobj)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, wc.repair(prob > 0.6, seed=0).image.astype(np.float32))


def test_volume(tmp_path):
    data4 = labels(shape=(12, 12, 12, 3))
    src = save_nifti(tmp_path / "t.nii.gz", data4)
    assert main(["repair", "-q", src, str(tmp_path / "v.nii.gz"), "--volume", "2",
                 "--seed", "0"]) == 0
    img = nib.load(tmp_path / "v.nii.gz")
    assert img.shape == (12, 12, 12)
    np.testing.assert_allclose(img.affine, AFFINE)
    np.testing.assert_array_equal(np.asarray(img.dataobj),
                                  wc.repair_labels(data4[..., 2], seed=0).image)


# --- bad input: one line on stderr, exit 2, nothing written -------------------------------------


def _bad_cases(tmp_path):
    np.save(tmp_path / "ok.npy", labels())
    np.save(tmp_path / "prob.npy", np.random.default_rng(0).random((6, 6, 6)))
    np.save(tmp_path / "four.npy", labels(shape=(2, 6, 6, 6)))
    np.save(tmp_path / "big.npy", labels().astype(np.int32) * 200)
    (tmp_path / "corrupt.nii.gz").write_bytes(b"not a nifti file at all")
    np.save(tmp_path / "t1.npy", t1_like())
    (tmp_path / "odd.mha").write_bytes(b"whatever")
    return {
        "missing": (["missing.nii.gz", "o.npy"], "no such file"),
        "corrupt": (["corrupt.nii.gz", "o.npy"], "cannot read"),
        "4d": (["four.npy", "o.npy"], "--volume N"),
        "bad volume": (["four.npy", "o.npy", "--volume", "7"], "out of range"),
        "volume of 3d": (["ok.npy", "o.npy", "--volume", "0"], "4D"),
        "non-integral": (["prob.npy", "o.npy"], "--threshold T"),
        "unknown out ext": (["ok.npy", "o.mha"], "unknown file extension"),
        "unknown in ext": (["odd.mha", "o.npy"], "unknown file extension"),
        "does not fit": (["big.npy", "o.npy", "--dtype", "uint8"], "do not fit"),
        "unknown order label": (["ok.npy", "o.npy", "--order", "1,2,999,0"],
                                "--order lists label 999, not in ok.npy (its labels: 0, 1, 2); "
                                "drop it: the order may be partial"),
        "intensities": (["t1.npy", "o.npy"], "looks like an intensity image"),
        "unknown lock label": (["ok.npy", "o.npy", "--lock", "7"], "--lock lists label 7, not"),
        "exact with lock": (["ok.npy", "o.npy", "--lock", "1", "--method", "exact"],
                            "--method exact does not support --lock"),
        "only one path": (["ok.npy"], "needs an input and an output"),
        "out is input": (["ok.npy", "ok.npy", "--force"], "never overwritten"),
        "changed is input": (["ok.npy", "o.npy", "--changed", "ok.npy", "--force"],
                             "never overwritten"),
    }


@pytest.mark.parametrize("case", ["missing", "corrupt", "4d", "bad volume", "volume of 3d",
                                  "non-integral", "unknown out ext", "unknown in ext",
                                  "does not fit", "unknown order label", "intensities",
                                  "unknown lock label", "exact with lock",
                                  "only one path", "out is input",
                                  "changed is input"])
def test_bad_input(tmp_path, capsys, monkeypatch, case):
    argv, expected = _bad_cases(tmp_path)[case]
    before = {n: (tmp_path / n).read_bytes() for n in files(tmp_path)}
    monkeypatch.chdir(tmp_path)
    assert main(["repair", *argv, "--report", "r.json"]) == 2
    captured = capsys.readouterr()
    assert expected in one_error_line(captured.err)
    assert captured.out == ""
    assert files(tmp_path) == sorted(before)  # nothing written, no temporary left
    assert all((tmp_path / n).read_bytes() == b for n, b in before.items())


@pytest.mark.parametrize("argv, expected", [
    (["--seed", "-1"], "argument --seed: expected a non-negative integer (0, 1, 2, ...), got '-1'"),
    (["--method", "bogus"], "argument --method: invalid choice: 'bogus'"),
    (["--jobs", "-1"], "argument --jobs/-j: expected a non-negative integer"),
    (["--dtype", "wibble"], "argument --dtype: unknown dtype 'wibble'; use e.g. uint8"),
    (["--order", "a,b"], "invalid order 'a,b': expected comma-separated integer labels"),
    (["--order", "3,1,3"], "label 3 is listed twice in '3,1,3'; give each label once"),
    (["--max-memory", "lots"], "argument --max-memory: invalid size 'lots'"),
    (["--min-component", "0"], "expected a positive integer (1, 2, ...), got '0'"),
    (["--threshold", "nan"], "argument --threshold: expected a finite number, e.g. 0.5"),
    (["--threshold", "inf"], "argument --threshold: expected a finite number"),
    (["--chunks", "1"], "argument --chunks: invalid chunks '1'"),
    (["--bogus-flag"], "unrecognized arguments: --bogus-flag"),
])
def test_usage_errors_are_one_line_exit_2(tmp_path, capsys, argv, expected):
    np.save(tmp_path / "a.npy", labels())
    assert main(["repair", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), *argv]) == 2
    captured = capsys.readouterr()
    line = one_error_line(captured.err)
    assert expected in line, line
    assert (line.endswith("see `wellcomposed repair --help`.") or "unrecognized" in line
            or ".seg.nrrd inputs only" in line)
    assert len(line.replace(str(tmp_path) + os.sep, "")) <= 200, line
    assert captured.out == "" and files(tmp_path) == ["a.npy"]


def test_usage_errors_without_command(capsys):
    assert main([]) == 2
    assert "required: COMMAND" in one_error_line(capsys.readouterr().err)
    assert main(["frobnicate"]) == 2
    assert "invalid choice: 'frobnicate'" in one_error_line(capsys.readouterr().err)
    assert main(["check", "--threshold", "nan", "a.npy"]) == 2
    assert "finite number" in one_error_line(capsys.readouterr().err)


def test_refuses_existing_output_then_force(tmp_path, capsys):
    np.save(tmp_path / "a.npy", labels())
    np.save(tmp_path / "o.npy", np.zeros(3))
    assert main(["repair", str(tmp_path / "a.npy"), str(tmp_path / "o.npy")]) == 2
    assert "--force" in one_error_line(capsys.readouterr().err)
    assert np.load(tmp_path / "o.npy").shape == (3,)
    assert main(["repair", "-q", str(tmp_path / "a.npy"), str(tmp_path / "o.npy"),
                 "--force"]) == 0
    assert np.load(tmp_path / "o.npy").shape == (12, 12, 12)
    # an existing zarr directory is replaced as a whole
    write_volume(tmp_path / "z.zarr", np.zeros((2, 2, 2), np.uint8))
    assert main(["repair", "-q", str(tmp_path / "a.npy"), str(tmp_path / "z.zarr")]) == 2
    assert main(["repair", "-q", str(tmp_path / "a.npy"), str(tmp_path / "z.zarr"),
                 "--force"]) == 0
    assert read_volume(tmp_path / "z.zarr").data.shape == (12, 12, 12)
    assert not [n for n in files(tmp_path) if ".tmp-" in n or ".old-" in n]


# --- several files, --jobs --------------------------------------------------------------------


def test_several_inputs_jobs_2_with_one_failure(tmp_path, capsys):
    a, b = labels(seed=1), labels(seed=2, n=2)
    save_nifti(tmp_path / "a.nii.gz", a)
    np.save(tmp_path / "b.npy", b)
    (tmp_path / "c.nrrd").write_bytes(b"NRRD0004\ncorrupt")
    outdir, chdir = tmp_path / "out", tmp_path / "changed"
    argv = ["repair", str(tmp_path / "a.nii.gz"), str(tmp_path / "b.npy"),
            str(tmp_path / "c.nrrd"), str(outdir), "--jobs", "2", "--seed", "4",
            "--changed", str(chdir), "--report", str(tmp_path / "r.json")]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert "c.nrrd" in captured.err and "1 of 3 files failed" in captured.err
    assert len(captured.out.strip().splitlines()) == 2
    assert files(outdir) == ["a.nii.gz", "b.npy"]
    assert files(chdir) == ["a.nii.gz", "b.npy"]
    np.testing.assert_array_equal(np.asarray(nib.load(outdir / "a.nii.gz").dataobj),
                                  wc.repair_labels(a, seed=4).image)
    np.testing.assert_array_equal(np.load(outdir / "b.npy"), wc.repair(b, seed=4).image)
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["failed"] == 1
    assert [f["status"] for f in doc["files"]] == ["ok", "ok", "error"]
    assert "c.nrrd" in doc["files"][2]["error"]


def test_several_inputs_need_a_directory(tmp_path, capsys):
    np.save(tmp_path / "a.npy", labels())
    np.save(tmp_path / "b.npy", labels())
    assert main(["repair", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"),
                 str(tmp_path / "o.npy")]) == 2
    assert "must be a directory" in one_error_line(capsys.readouterr().err)
    # output directory = input directory would overwrite the inputs
    assert main(["repair", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), str(tmp_path),
                 "--force"]) == 2
    assert "never overwritten" in one_error_line(capsys.readouterr().err)


# --- end to end, entry points -----------------------------------------------------------------


@pytest.mark.slow
def test_end_to_end_bundled_tissue(tmp_path, capsys):
    from wellcomposed.data import load_tissue_with_geometry

    tissue, affine, spacing = load_tissue_with_geometry()
    src = save_nifti(tmp_path / "tissue.nii.gz", tissue, affine)
    dst = str(tmp_path / "fixed.nii.gz")
    assert main(["check", "-q", src]) == 1
    assert main(["repair", src, dst, "--order", "3,2,1,0", "--seed", "0",
                 "--report", str(tmp_path / "r.json")]) == 0
    assert main(["check", dst]) == 0
    img = nib.load(dst)
    np.testing.assert_allclose(img.affine, affine)
    np.testing.assert_allclose(img.header.get_zooms(), spacing)
    out = np.asarray(img.dataobj)
    assert out.dtype == np.uint8 and set(np.unique(out)) <= {0, 1, 2, 3}
    entry = json.loads((tmp_path / "r.json").read_text())["files"][0]
    assert entry["changed"] == int((out != tissue).sum()) > 0
    assert entry["changed_per_label"].get("3", {"lost": 0})["lost"] == 0


def test_help(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "examples:" in out and "exit status" in out
    assert main(["repair", "--help"]) == 0
    assert "--order" in capsys.readouterr().out
    assert main(["check", "--help"]) == 0  # the one count, and where the per-label table is
    out = " ".join(capsys.readouterr().out.split())
    assert "critical for at least one label, each counted once" in out
    assert "--verbose adds the per-label table" in out


def test_python_m_wellcomposed_help():
    proc = subprocess.run([sys.executable, "-m", "wellcomposed", "--help"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert "check" in proc.stdout and "repair" in proc.stdout and "info" in proc.stdout


def test_lock_keeps_labels_and_reports_impossible(tmp_path, capsys):
    data = labels(n=3, seed=4)
    data[data == 3] = 2
    data[2:7, 2:7, 2:7] = 3  # a well-composed block
    src = save_nifti(tmp_path / "in.nii.gz", data)
    dst, report = str(tmp_path / "o.nii.gz"), str(tmp_path / "r.json")
    assert main(["repair", src, dst, "--lock", "3", "--seed", "1", "--report", report]) == 0
    out = np.asarray(nib.load(dst).dataobj)
    np.testing.assert_array_equal(out == 3, data == 3)
    assert wc.is_well_composed(out)
    assert json.loads(open(report).read())["files"][0]["locked"] == [3]
    capsys.readouterr()
    # a locked label with configurations of its own cannot hold: one line, exit 2, no file
    bad = str(tmp_path / "bad.nii.gz")
    assert main(["repair", src, bad, "--lock", "1"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "label 1 is locked" in line and "unlock it" in line
    assert not os.path.exists(bad)


def test_big_volume_progress_bar(monkeypatch, capsys):
    from wellcomposed import cli

    monkeypatch.setattr(cli, "_BIG_VOLUME", 10)
    data = labels()
    progress, bar = cli._volume_progress({"progress": True}, data, "x.nii")
    wc.repair_labels(data, seed=0, progress=progress)
    assert bar.total == bar.n > 0
    bar.close()
    assert cli._volume_progress({"progress": False}, data, "x.nii") == (None, None)


def test_topology_in_report(tmp_path):
    data = labels(n=3, seed=2)
    src = save_nifti(tmp_path / "in.nii.gz", data)
    dst, report = str(tmp_path / "o.nii.gz"), str(tmp_path / "r.json")
    assert main(["repair", src, dst, "--topology", "--report", report, "--seed", "0"]) == 0
    (entry,) = json.loads(open(report).read())["files"]
    after = entry["topology"]["after"]
    assert set(after) == {"1", "2"}
    assert all(t["well_composed"] and t["closed_manifold"] for t in after.values())
    expected = wc.topology(wc.repair_labels(data, seed=0).image)
    assert after["1"]["b0"] == expected[1].b0 and after["2"]["b1"] == expected[2].b1


def test_direction_preserve_topology_and_min_component(tmp_path):
    from wellcomposed.data import load_tissue

    tissue = load_tissue()[60:110, 70:120, 60:100]
    mask = (tissue == 1).astype(np.uint8)
    src = save_nifti(tmp_path / "csf.nii.gz", mask)
    report = str(tmp_path / "r.json")
    runs = {
        "shrink": ["--direction", "shrink"],
        "topo": ["--method", "minimal", "--preserve-topology"],
        "small": ["--method", "minimal", "--min-component", "5"],
    }
    for name, extra in runs.items():
        dst = str(tmp_path / f"{name}.nii.gz")
        assert main(["repair", "-q", src, dst, "--seed", "4", "--report", report, "--force",
                     *extra]) == 0
        out = read_volume(dst).data
        (entry,) = json.loads(open(report).read())["files"]
        expected = wc.repair(mask, seed=4, **{
            "shrink": dict(direction="shrink"),
            "topo": dict(method="minimal", preserve_topology=True),
            "small": dict(method="minimal", min_component=5)}[name])
        np.testing.assert_array_equal(out, expected.image)
        assert entry["changed"] == expected.stats.changed
        assert entry["moves"] == expected.stats.moves
        assert entry["undone_components"] == expected.stats.undone_components
    assert entry["min_component"] == 5 and entry["preserve_topology"] is False
    assert (read_volume(str(tmp_path / "shrink.nii.gz")).data <= mask).all()
    assert json.loads(open(report).read())["min_component"] == 5


@pytest.mark.parametrize("argv, expected", [
    (["--preserve-topology"], "--preserve-topology applies to --method greedy or minimal; "
                              "received --method paper"),
    (["--direction", "both"], "use --method minimal or exact"),
    (["--method", "minimal", "--direction", "grow"], "drop --direction"),
    (["--labels", "--direction", "grow"], "--direction applies to the binary repair"),
])
def test_method_option_errors(tmp_path, capsys, argv, expected):
    src = save_nifti(tmp_path / "in.nii.gz", labels(n=3))
    assert main(["repair", src, str(tmp_path / "o.nii.gz"), *argv]) == 2
    assert expected in one_error_line(capsys.readouterr().err)
    assert files(tmp_path) == ["in.nii.gz"]


# --- chunked (dask) path: zarr in, zarr out ---------------------------------------------------


def _zarr_in(path, data, chunks=(8, 8, 8), attrs=None):
    import zarr

    z = zarr.create_array(store=str(path), shape=data.shape, dtype=data.dtype, chunks=chunks,
                          attributes=attrs or {})
    z[...] = data
    return str(path)


@pytest.mark.slow
def test_chunked_binary_and_labels(tmp_path, capsys):
    pytest.importorskip("dask")
    import zarr

    from wellcomposed import chunked

    mask = ((np.random.default_rng(0).random((16, 15, 14)) < 0.4) * 255).astype(np.uint8)
    src = _zarr_in(tmp_path / "in.zarr", mask, attrs={"spacing": [1, 2, 3], "note": "x"})
    dst, report = str(tmp_path / "out.zarr"), str(tmp_path / "r.json")
    assert main(["repair", src, dst, "--chunks", "5", "--seed", "1", "--report", report,
                 "--changed", str(tmp_path / "c.zarr")]) == 0
    assert "chunked 5x5x5 (36 blocks)" in capsys.readouterr().out
    z = zarr.open_array(dst, mode="r")
    out = z[...]
    assert z.dtype == np.uint8 and z.chunks == (5, 5, 5)
    assert dict(z.attrs) == {"spacing": [1, 2, 3], "note": "x"}
    assert set(np.unique(out)) <= {0, 255} and ((out != 0) >= (mask != 0)).all()
    assert wc.is_well_composed(out)
    ref = chunked.repair_chunked(zarr.open_array(src, mode="r"), chunks=5, seed=1).compute()
    np.testing.assert_array_equal(out, ref)  # the same as the API, same seed and chunks
    np.testing.assert_array_equal(zarr.open_array(str(tmp_path / "c.zarr"))[...],
                                  (out != mask).astype(np.uint8))
    entry = json.loads(open(report).read())["files"][0]
    info = entry["chunked"]
    assert info["chunks"] == [5, 5, 5] and info["blocks"] == 36
    assert info["found_seams"] > 0 and info["rounds"] >= 1
    assert entry["changed"] == int((out != mask).sum()) == (info["changed_phase1"]
                                                            + info["changed_seams"])
    assert not [n for n in files(tmp_path) if ".tmp-" in n]
    # labels, order, and the automatic switch above --max-memory
    lab = labels(seed=3, shape=(14, 13, 12))
    src2 = _zarr_in(tmp_path / "lab.zarr", lab, chunks=(5, 5, 5))
    assert main(["repair", "-q", src2, str(tmp_path / "lab_out.zarr"), "--max-memory", "1K",
                 "--order", "2,1,0", "--seed", "2", "--report", str(tmp_path / "r2.json")]) == 0
    out2 = zarr.open_array(str(tmp_path / "lab_out.zarr"), mode="r")[...]
    assert wc.is_well_composed(out2)
    entry2 = json.loads((tmp_path / "r2.json").read_text())["files"][0]
    # input chunks under 64: blocks of 256 (clipped), here the whole volume
    assert entry2["mode"] == "labels" and entry2["chunked"]["chunks"] == [14, 13, 12]
    # --verbose labels a label image's seam count as the per-label sum it is
    assert main(["repair", "-v", src2, str(tmp_path / "lab_v.zarr"), "--chunks", "5",
                 "--seed", "2", "--report", str(tmp_path / "r4.json")]) == 0
    seams = json.loads((tmp_path / "r4.json").read_text())["files"][0]["chunked"]["found_seams"]
    assert f" {seams} seam configurations (summed over labels) -> 0 in " in \
        capsys.readouterr().out
    # below the threshold: the in-memory path, as before
    assert main(["repair", "-q", src2, str(tmp_path / "mem.zarr"), "--seed", "2",
                 "--report", str(tmp_path / "r3.json")]) == 0
    assert "chunked" not in json.loads((tmp_path / "r3.json").read_text())["files"][0]


@pytest.mark.parametrize("argv, expected", [
    (["in.zarr", "o.npy", "--chunks", "5"], "needs zarr input and output"),
    (["in.npy", "o.zarr", "--chunks", "5"], "needs zarr input and output"),
    (["in.zarr", "o.zarr", "--chunks", "5", "--method", "minimal"], "not supported by the chunked"),
    (["in.zarr", "o.zarr", "--chunks", "5", "--topology"], "--topology"),
    (["in.zarr", "o.zarr", "--chunks", "5", "--method", "greedy", "--preserve-topology"],
     "--preserve-topology needs the whole volume"),
    (["in.zarr", "o.zarr", "--chunks", "5", "--min-component", "3"], "--min-component needs"),
    (["in.zarr", "o.zarr", "--chunks", "5", "--direction", "shrink"], "--direction needs"),
])
def test_chunked_refusals(tmp_path, capsys, monkeypatch, argv, expected):
    pytest.importorskip("dask")
    data = labels(n=2)
    _zarr_in(tmp_path / "in.zarr", data)
    np.save(tmp_path / "in.npy", data)
    monkeypatch.chdir(tmp_path)
    before = files(tmp_path)
    assert main(["repair", *argv]) == 2
    assert expected in one_error_line(capsys.readouterr().err)
    assert files(tmp_path) == before


def test_chunked_keep_topology(tmp_path, capsys):
    """--keep-topology reaches the chunked repair (topo): its report and the library's agree."""
    pytest.importorskip("dask")
    import zarr

    from wellcomposed import chunked

    data = labels(n=4, shape=(14, 13, 12))
    src = _zarr_in(tmp_path / "in.zarr", data)
    dst, report = str(tmp_path / "out.zarr"), str(tmp_path / "r.json")
    assert main(["repair", src, dst, "--chunks", "6", "--seed", "1", "--keep-topology",
                 "--report", report]) == 0
    assert "unchecked" in capsys.readouterr().out
    entry = json.loads(open(report).read())["files"][0]
    ref, info = chunked.repair_labels_chunked(zarr.open_array(src, mode="r"), chunks=(6, 6, 6),
                                              order=tuple(entry["order"]), seed=1,
                                              keep_topology=True, return_info=True)
    np.testing.assert_array_equal(zarr.open_array(dst, mode="r")[...], np.asarray(ref))
    assert entry["keep_topology"] is True and entry["unsafe"] == info.unsafe
    assert {int(k) for k in entry["inner_face_changes"]} == set(info.inner_face_changes)
    assert "topology_unchecked" not in entry  # (the in-memory report's key: labels too big to check)


def test_chunks_and_size_arguments(capsys):
    from wellcomposed import cli

    assert cli._chunks_arg("5") == (5,) and cli._chunks_arg("4,5,6") == (4, 5, 6)
    assert cli._size_arg("4G") == 4 << 30 and cli._size_arg("500MB") == 500 * 10 ** 6
    assert main(["repair", "a.zarr", "b.zarr", "--chunks", "1"]) == 2
    assert "invalid chunks" in capsys.readouterr().err
    assert main(["repair", "a.zarr", "b.zarr", "--max-memory", "lots"]) == 2
    assert "invalid size" in capsys.readouterr().err
    assert cli._default_max_memory() > 0


# --- issue 11: one count, partial orders, intensities, 4D, compact output ---------------------


def test_one_count_everywhere(tmp_path, capsys):
    """check, repair, info-free JSON and the report give the distinct count of the API."""
    data = labels(seed=4, n=4)
    src = save_nifti(tmp_path / "in.nii.gz", data)
    total = distinct_count(data)
    api = wc.count_critical_labels(data)
    assert (api.distinct.c1, api.distinct.c2) == (total.c1, total.c2)
    n = total.c1 + total.c2
    per_label_sum = sum(c.c1 + c.c2 for c in api.values())
    assert per_label_sum > n  # the sum over labels counts shared configurations repeatedly
    assert main(["check", src]) == 1
    assert f"{n} critical configurations (C1 {total.c1}, C2 {total.c2})" in capsys.readouterr().out
    rep = str(tmp_path / "r.json")
    assert main(["repair", src, str(tmp_path / "o.nii.gz"), "--seed", "0", "--report", rep]) == 0
    assert f", {n} critical -> 0, " in capsys.readouterr().out
    entry = json.loads(open(rep).read())["files"][0]
    assert entry["critical"] == {"input": {"c1": total.c1, "c2": total.c2, "total": n},
                                 "output": {"c1": 0, "c2": 0, "total": 0}}
    assert {k: (v["c1"], v["c2"]) for k, v in entry["input_counts"].items()} == {
        str(k): (c.c1, c.c2) for k, c in api.items()}
    # a binary mask: foreground and background share every configuration, counted once
    mask = (labels(seed=5, n=2) == 1).astype(np.uint8)
    msrc = save_nifti(tmp_path / "m.nii.gz", mask)
    mc = wc.count_critical(mask.astype(bool))
    assert main(["check", msrc]) == 1
    assert f"{mc.c1 + mc.c2} critical configurations (C1 {mc.c1}, C2 {mc.c2})" in \
        capsys.readouterr().out
    assert main(["repair", msrc, str(tmp_path / "mo.nii.gz"), "--seed", "0"]) == 0
    assert f"binary, {mc.c1 + mc.c2} critical -> 0" in capsys.readouterr().out


def _atlas(n_labels=84):
    """A crop of the bundled many-label parcellation (atlas-like, FreeSurfer-style values)."""
    from wellcomposed import data

    lab, affine, _ = data.load_parcellation(n_labels)
    return np.ascontiguousarray(lab[::2, ::2, ::2]), affine @ np.diag([2.0, 2.0, 2.0, 1.0])


def test_compact_output_on_an_atlas_and_verbose_detail(tmp_path, capsys):
    lab, affine = _atlas()
    src = save_nifti(tmp_path / "atlas.nii.gz", lab, affine)
    counts = wc.count_critical_labels(lab)
    n_labels = len(counts)
    assert n_labels > 20
    assert main(["check", src]) == 1
    out = capsys.readouterr().out
    assert len(out.splitlines()) == 1 and len(out) < 300
    worst = sorted(counts.items(), key=lambda kv: (-(kv[1].c1 + kv[1].c2), str(kv[0])))[:3]
    shown = ", ".join(f"{k}: {c.c1 + c.c2}" for k, c in worst)
    assert f"most affected labels (per-label C1+C2): {shown} (of {n_labels} labels)" in out
    assert main(["check", "-v", src]) == 1
    out = capsys.readouterr().out
    assert len(out.splitlines()) == 2 + n_labels
    # a label table beside the input: the most affected labels are shown with their names
    from wellcomposed.labeltable import LabelTable, write_label_table
    table = {int(k): f"name{int(k)}" for k, _ in worst}
    write_label_table(LabelTable(names=table), str(tmp_path / "atlas.tsv"))
    assert main(["check", src]) == 1
    named = ", ".join(f"{k} (name{k}): {c.c1 + c.c2}" for k, c in worst)
    assert f"most affected labels (per-label C1+C2): {named} (of {n_labels}" in \
        capsys.readouterr().out
    assert main(["repair", src, str(tmp_path / "named.nii.gz"), "--seed", "1"]) == 0
    assert f"most affected labels (per-label C1+C2): {named}" in capsys.readouterr().out
    os.remove(tmp_path / "atlas.tsv")
    dst = str(tmp_path / "o.nii.gz")
    assert main(["repair", src, dst, "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert len(out.splitlines()) == 1 and f"labels ({n_labels})" in out
    assert main(["repair", src, dst, "--seed", "1", "--force", "--verbose"]) == 0
    out = capsys.readouterr().out
    assert "per label (a configuration can be critical for several labels)" in out
    # the queue's found is the per-label sum, shown as such next to the count (issue 11.1)
    found = wc.repair_labels(lab, seed=1).stats.found
    per_label = sum(c.c1 + c.c2 for c in counts.values())
    assert found == per_label > counts.total
    assert f"{counts.total} critical -> 0" in out
    assert f"\n  queue (summed over labels): found {found}, created " in out
    assert sum(1 for line in out.splitlines() if line.startswith("  label ")) == n_labels


def test_partial_order(tmp_path, capsys):
    data = labels(seed=6, n=4)  # labels 0..3
    src = save_nifti(tmp_path / "in.nii.gz", data)
    rep = str(tmp_path / "r.json")
    assert main(["repair", src, str(tmp_path / "o.nii.gz"), "--order", "2,0", "--seed", "3",
                 "--report", rep]) == 0
    assert "labels (4, order 2,0,...)" in capsys.readouterr().out
    entry = json.loads(open(rep).read())["files"][0]
    assert entry["order"] == [2, 0, 1, 3]  # listed first, then the default order
    expected = wc.repair_labels(data, order=[2, 0, 1, 3], seed=3).image
    np.testing.assert_array_equal(np.asarray(nib.load(tmp_path / "o.nii.gz").dataobj), expected)
    # the same rule in the API
    np.testing.assert_array_equal(wc.repair_labels(data, order=[2, 0], seed=3).image, expected)
    assert wc.repair_labels(data, order=[2, 0], seed=3).stats.order == (2, 0, 1, 3)
    assert wc.repair_labels(data, order=[3], seed=3).stats.order == (3, 1, 2, 0)


def test_unknown_order_labels_are_named(tmp_path, capsys):
    lab, affine = _atlas()
    src = save_nifti(tmp_path / "atlas.nii.gz", lab, affine)
    assert main(["repair", src, str(tmp_path / "o.nii.gz"), "--order", "41,2,999,0,7"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "--order lists labels 999, 7, not in" in line
    assert line.endswith("drop them: the order may be partial.")
    assert len(line) - len(src) <= 200
    assert files(tmp_path) == ["atlas.nii.gz"]


def test_intensity_images_stop_unless_labels_or_threshold(tmp_path, capsys):
    src = save_nifti(tmp_path / "t1.nii.gz", t1_like())
    for cmd in (["check", src], ["repair", src, str(tmp_path / "o.nii.gz")]):
        assert main(cmd) == 2
        line = one_error_line(capsys.readouterr().err)
        assert "looks like an intensity image" in line and "--threshold T" in line
        assert "--labels" in line and len(line) - len(src) <= 200
    assert files(tmp_path) == ["t1.nii.gz"]
    assert main(["check", "--labels", src]) == 1          # treated as labels on request
    assert "NOT well-composed" in capsys.readouterr().out
    assert main(["check", "--threshold", "500", src]) in (0, 1)
    assert main(["repair", "-q", "--labels", src, str(tmp_path / "o.nii.gz"), "--seed", "0"]) == 0
    assert main(["info", src]) == 0
    assert "intensity image, " in capsys.readouterr().out
    # a many-label atlas is not mistaken for intensities
    lab, affine = _atlas(193)
    assert main(["check", save_nifti(tmp_path / "a.nii.gz", lab, affine)]) == 1
    assert main(["info", str(tmp_path / "a.nii.gz")]) == 0
    assert "label map, " in capsys.readouterr().out


def _forbid_whole_reads(monkeypatch):
    """Make any read of a whole NIfTI array fail: only per-volume slices may be read."""
    import nibabel.arrayproxy as ap

    real = ap.ArrayProxy.__getitem__

    def getitem(self, slicer):
        if len(self.shape) == 4 and not (isinstance(slicer, tuple) and len(slicer) == 4
                                         and isinstance(slicer[3], (int, np.integer))):
            raise AssertionError(f"whole 4D read {slicer!r}")
        return real(self, slicer)

    def unscaled(self, slicer):
        if len(self.shape) == 4 and not (isinstance(slicer, tuple) and len(slicer) == 4
                                         and isinstance(slicer[3], (int, np.integer))):
            raise AssertionError(f"whole 4D read {slicer!r}")
        return real_unscaled(self, slicer)

    real_unscaled = ap.ArrayProxy._get_unscaled
    monkeypatch.setattr(ap.ArrayProxy, "__getitem__", getitem)
    monkeypatch.setattr(ap.ArrayProxy, "_get_unscaled", unscaled)
    monkeypatch.setattr(ap.ArrayProxy, "__array__", lambda self, *a, **k: (_ for _ in ()).throw(
        AssertionError("whole 4D read")))
    monkeypatch.setattr(ap.ArrayProxy, "get_unscaled", lambda self: (_ for _ in ()).throw(
        AssertionError("whole 4D read")))


def test_4d_reads_one_volume_at_a_time(tmp_path, capsys, monkeypatch):
    prob = np.zeros((10, 11, 12, 6), np.uint8)
    rng = np.random.default_rng(0)
    for i in range(6):
        prob[..., i] = rng.integers(0, 101, (10, 11, 12))
    lab4 = labels(seed=2, shape=(10, 11, 12, 5))
    src = save_nifti(tmp_path / "p.nii.gz", prob)
    lsrc = save_nifti(tmp_path / "l.nii", lab4)
    _forbid_whole_reads(monkeypatch)
    assert main(["repair", src, str(tmp_path / "v.nii.gz"), "--volume", "4", "--threshold",
                 "50", "--seed", "0"]) == 0
    capsys.readouterr()
    out = np.asarray(nib.load(tmp_path / "v.nii.gz").dataobj[...])
    np.testing.assert_array_equal(out, wc.repair(prob[..., 4] > 50, seed=0).image)
    assert main(["repair", lsrc, str(tmp_path / "w.nii"), "--volume", "-1", "--seed", "0"]) == 0
    capsys.readouterr()
    np.testing.assert_array_equal(np.asarray(nib.load(tmp_path / "w.nii").dataobj[...]),
                                  wc.repair_labels(lab4[..., 4], seed=0).image)
    # info: per-volume facts, streamed
    assert main(["info", "--json", src]) == 0
    (entry,) = json.loads(capsys.readouterr().out)["files"]
    assert entry["shape"] == [10, 11, 12, 6] and len(entry["volumes"]) == 6
    for i, v in enumerate(entry["volumes"]):
        assert v["volume"] == i and v["nonzero"] == int(np.count_nonzero(prob[..., i]))
        assert v["max"] == int(prob[..., i].max()) and v["looks_like"] == "intensity image"
    assert main(["info", lsrc]) == 0
    out = capsys.readouterr().out
    assert "5 volumes along axis 3" in out and out.count("label map, 3 labels") == 5
    # a 4D file without --volume is refused before it is read
    assert main(["check", src]) == 2
    assert "pick one with --volume N (0..5)" in one_error_line(capsys.readouterr().err)
    assert main(["check", src, "--volume", "6"]) == 2
    assert "out of range" in one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize("name", ["l.nrrd", "l.raw.nrrd", "l.tif"])
def test_4d_nrrd_and_tiff_read_one_volume_at_a_time(tmp_path, capsys, monkeypatch, name):
    """NRRD (gzip: one pass through the stream; raw: memory-mapped) and TIFF (tifffile's zarr
    store): --volume, info and the 4D refusal never read the whole file."""
    nrrd = pytest.importorskip("nrrd")
    tifffile = pytest.importorskip("tifffile")
    lab4 = labels(seed=3, shape=(10, 11, 12, 5))
    src = str(tmp_path / name)
    if name.endswith(".nrrd"):
        nrrd.write(src, lab4, {"encoding": "raw" if ".raw." in name else "gzip",
                               "kinds": ["domain", "domain", "domain", "list"]})
        volume = lab4[..., 3]
    else:
        tifffile.imwrite(src, np.moveaxis(lab4, 3, 0))
        volume = lab4[..., 3]

    def whole(*a, **k):
        raise AssertionError("the whole 4D file was read")

    monkeypatch.setattr(nrrd, "read", whole)
    monkeypatch.setattr(tifffile.TiffFile, "asarray", whole)
    out = str(tmp_path / "v.npy")
    assert main(["repair", "-q", src, out, "--volume", "3", "--seed", "0"]) == 0
    np.testing.assert_array_equal(np.load(out), wc.repair_labels(volume, seed=0).image)
    assert main(["info", "--json", src]) == 0
    (entry,) = json.loads(capsys.readouterr().out)["files"]
    assert len(entry["volumes"]) == 5
    for i, v in enumerate(entry["volumes"]):
        assert v["nonzero"] == int(np.count_nonzero(lab4[..., i]))
    assert main(["check", src]) == 2
    assert "pick one with --volume N (0..4)" in one_error_line(capsys.readouterr().err)
    assert main(["check", "-q", src, "--volume", "4"]) in (0, 1)


def test_chunked_report_has_per_label_counts(tmp_path):
    pytest.importorskip("dask")
    lab = labels(seed=8, n=4, shape=(14, 13, 12))
    src = _zarr_in(tmp_path / "lab.zarr", lab, chunks=(5, 5, 5))
    rep = tmp_path / "r.json"
    assert main(["repair", "-q", src, str(tmp_path / "o.zarr"), "--chunks", "5", "--seed", "1",
                 "--order", "3", "--report", str(rep)]) == 0
    entry = json.loads(rep.read_text())["files"][0]
    api = wc.count_critical_labels(lab)
    assert entry["critical"]["input"] == {"c1": api.distinct.c1, "c2": api.distinct.c2,
                                          "total": api.total}
    assert entry["critical"]["output"]["total"] == 0
    assert entry["order"] == [3, 1, 2, 0]
    assert entry["input_counts"] == {
        str(k): {"c1": c.c1, "c2": c.c2, "voxels": int((lab == k).sum())}
        for k, c in api.items()}
    assert all(v["c1"] == v["c2"] == 0 for v in entry["output_counts"].values())


# --- issue 12: exit paths ---------------------------------------------------------------------


@pytest.mark.parametrize("case", ["report dir missing", "report is a dir", "out dir missing",
                                  "changed dir missing"])
def test_every_output_path_checked_before_work(tmp_path, capsys, monkeypatch, case):
    np.save(tmp_path / "in.npy", labels())
    (tmp_path / "adir").mkdir()
    argv = {
        "report dir missing": ["in.npy", "o.npy", "--report", "nowhere/r.json"],
        "report is a dir": ["in.npy", "o.npy", "--report", "adir"],
        "out dir missing": ["in.npy", "nowhere/o.npy"],
        "changed dir missing": ["in.npy", "o.npy", "--changed", "nowhere/c.npy"],
    }[case]
    monkeypatch.chdir(tmp_path)
    called = []
    monkeypatch.setattr(wc, "repair_labels", lambda *a, **k: called.append(1))
    assert main(["repair", *argv]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert ("does not exist; create it first" in line) or ("is a directory" in line)
    assert not called  # refused before any work
    assert files(tmp_path) == ["adir", "in.npy"] and files(tmp_path / "adir") == []


def test_unwritable_targets_name_out_not_the_temporary(tmp_path, capsys, monkeypatch):
    import tempfile

    from wellcomposed import io as wio

    np.save(tmp_path / "in.npy", labels())
    monkeypatch.chdir(tmp_path)
    real = tempfile.mkstemp

    def mkstemp(*args, dir=None, prefix="", **kwargs):  # a read-only directory, even for root
        if dir is not None and os.path.abspath(dir) == str(tmp_path / "ro"):
            raise PermissionError(13, "Permission denied",
                                  os.path.join(dir, prefix + "XXXX" + kwargs.get("suffix", "")))
        return real(*args, dir=dir, prefix=prefix, **kwargs)

    (tmp_path / "ro").mkdir()
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    assert main(["repair", "in.npy", "ro/o.npy"]) == 2  # found by the check before work
    line = one_error_line(capsys.readouterr().err)
    assert "OUT ro/o.npy: cannot write in" in line and "Permission denied" in line
    assert ".tmp-" not in line and "probe" not in line
    # failures at the write itself (the check passed) name OUT too
    monkeypatch.setattr(tempfile, "mkstemp", real)

    def failing_replace(tmp, path):
        raise PermissionError(13, "Permission denied", tmp, None, path)

    monkeypatch.setattr(wio, "_atomic_replace", failing_replace)
    assert main(["repair", "in.npy", "o.npy", "--seed", "0"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "cannot write 'o.npy'" in line and ".tmp-" not in line
    assert files(tmp_path) == ["in.npy", "ro"]

    def disk_full(tmp, data, like):
        raise OSError(28, "No space left on device", tmp)

    monkeypatch.setitem(wio._WRITERS, "npy", disk_full)
    assert main(["repair", "in.npy", "o.npy", "--seed", "0"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "cannot write 'o.npy'" in line and "No space left on device" in line
    assert ".tmp-" not in line and files(tmp_path) == ["in.npy", "ro"]


def test_truncated_tiff_gives_only_our_line(tmp_path):
    import tifffile

    tifffile.imwrite(tmp_path / "a.tif", labels(shape=(8, 64, 64)))
    raw = (tmp_path / "a.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(raw[: len(raw) // 2])
    proc = subprocess.run([sys.executable, "-m", "wellcomposed", "repair", "cut.tif", "o.tif"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    line = one_error_line(proc.stderr)
    assert "cut.tif" in line and proc.stdout == ""
    assert files(tmp_path) == ["a.tif", "cut.tif"]


_SLOW_WRITE = """
import os, sys, time
import numpy as np
from wellcomposed import cli, io
real = io._WRITERS["npy"]
def slow(tmp, data, like):
    real(tmp, data, like)
    open(sys.argv[1], "w").write(tmp)  # tell the test where the temporary is
    time.sleep(120)
io._WRITERS["npy"] = slow
sys.exit(cli.main(["repair", "in.npy", "o.npy", "--seed", "0"]))
"""


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_signal_during_write_leaves_no_temporary(tmp_path, sig):
    import signal
    import time

    np.save(tmp_path / "in.npy", labels())
    flag = tmp_path / "flag"
    # the child gets SIGINT's default action back: a run started in the background by a
    # non-interactive shell (e.g. `nohup make test &`) inherits SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler (as a user's `nohup wellcomposed ... &` wants)
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_WRITE, str(flag)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        for _ in range(3000):  # wait for the temporary (no time limit on the compile)
            if flag.exists() and flag.read_text():
                break
            if proc.poll() is not None:
                break
            time.sleep(0.1)
        tmp = flag.read_text()
        assert os.path.exists(tmp)
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == (143 if sig == "SIGTERM" else 130), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not os.path.exists(tmp)
    assert files(tmp_path) == ["flag", "in.npy"]


def test_read_only_install_caches_in_the_user_cache_dir(tmp_path, monkeypatch):
    from wellcomposed import _cache

    pkg = tmp_path / "pkg"
    pkg.mkdir()
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert _cache.configure(str(pkg), env) is None  # writable: numba caches next to the code
    assert "NUMBA_CACHE_DIR" not in env
    real = _cache._writable
    monkeypatch.setattr(_cache, "_writable", lambda d: False if str(d).startswith(str(pkg))
                        else real(d))
    got = _cache.configure(str(pkg), env)
    assert got == env["NUMBA_CACHE_DIR"] == str(tmp_path / "cache" / "wellcomposed" / "numba")
    assert os.path.isdir(got)
    env = {"NUMBA_CACHE_DIR": "/somewhere"}  # an explicit choice is kept
    assert _cache.configure(str(pkg), env) is None and env["NUMBA_CACHE_DIR"] == "/somewhere"


def test_cache_check_writes_nothing(tmp_path, monkeypatch):
    """_cache.configure runs at every `import wellcomposed`: an access(2) check, no probe file
    (nothing created, even briefly); a package dir access() calls read-only is still detected."""
    import tempfile

    from wellcomposed import _cache

    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    monkeypatch.setattr(sys, "platform", "linux")

    def no_file(*a, **k):
        raise AssertionError("configure() created a file")

    monkeypatch.setattr(tempfile, "mkstemp", no_file)
    monkeypatch.setattr(tempfile, "TemporaryFile", no_file)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    assert _cache.configure(str(pkg), env) is None and "NUMBA_CACHE_DIR" not in env
    assert sorted(os.listdir(pkg)) == ["__pycache__"] and not os.listdir(pkg / "__pycache__")
    real = os.access
    asked = []

    def access(path, mode, **kw):  # a read-only mount / no permission: what access(2) says
        asked.append(str(path))
        return False if str(path).startswith(str(pkg)) else real(path, mode, **kw)

    monkeypatch.setattr(os, "access", access)
    got = _cache.configure(str(pkg), env)
    assert got == env["NUMBA_CACHE_DIR"] == str(tmp_path / "cache" / "wellcomposed" / "numba")
    assert asked[0] == str(pkg / "__pycache__")


def test_uint64_labels_above_2_63_survive(tmp_path, capsys):
    base = labels(seed=9, n=3, shape=(8, 8, 8)).astype(np.uint64)
    data = np.uint64(2**63) + base * np.uint64(2**61 + 12345)  # 3 labels, all >= 2**63
    np.save(tmp_path / "u.npy", data)
    assert main(["check", str(tmp_path / "u.npy")]) == 1
    total = wc.count_critical_labels(data).distinct
    assert f"({total.c1 + total.c2} critical configurations" in capsys.readouterr().out.replace(
        ": NOT well-composed: ", " (")
    assert main(["repair", "-q", str(tmp_path / "u.npy"), str(tmp_path / "o.npy"), "--seed", "0",
                 "--order", str(int(data.max()))]) == 0
    out = np.load(tmp_path / "o.npy")
    assert out.dtype == np.uint64 and set(np.unique(out).tolist()) <= set(np.unique(data).tolist())
    assert wc.is_well_composed(out)
    assert main(["info", "--json", str(tmp_path / "u.npy")]) == 0
    entry = json.loads(capsys.readouterr().out)["files"][0]
    assert entry["labels"] == {str(v): int((data == v).sum()) for v in np.unique(data).tolist()}


def test_closed_stdout_is_quiet(tmp_path):
    """`wellcomposed check -v x | head -1`: the reader goes away; no traceback, status 141."""
    np.save(tmp_path / "a.npy", labels())
    proc = subprocess.Popen([sys.executable, "-m", "wellcomposed", "check", "-v", "a.npy"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # before the process writes anything (it is still importing)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 141, err
    assert err == ""


# --- issue 14: --keep-topology ------------------------------------------------------------------


def _strand():
    """Label 2 (a thick block) holding a one-voxel diagonal strand of label 3 (order 1,2,3,0):
    the paper's repair of label 2 cuts the strand, --keep-topology keeps it in one piece."""
    from test_keep_topology import chain

    return chain()


def _components(x, label):
    from scipy import ndimage

    return ndimage.label(x == label, np.ones((3, 3, 3), bool))[1]


def test_keep_topology_keeps_the_strand_the_paper_cuts(tmp_path, capsys):
    a = _strand()
    src = save_nifti(tmp_path / "s.nii.gz", a)
    assert _components(a, 3) == 1
    paper, kept = str(tmp_path / "paper.nii.gz"), str(tmp_path / "kept.nii.gz")
    assert main(["repair", src, paper, "--order", "1,2,3,0", "--seed", "0"]) == 0
    assert "split" not in capsys.readouterr().out  # without the option: no claim either way
    assert _components(read_volume(paper).data, 3) > 1  # the case fails without the option
    rep = tmp_path / "r.json"
    assert main(["repair", src, kept, "--order", "1,2,3,0", "--seed", "0", "--keep-topology",
                 "--report", str(rep)]) == 0
    out = capsys.readouterr().out
    assert "no label split" in out and len(out.strip().splitlines()) == 1
    y = read_volume(kept).data
    assert wc.is_well_composed(y)
    for label in (0, 1, 2, 3):
        assert _components(y, label) == _components(a, label)
    report = json.loads(rep.read_text())
    entry = report["files"][0]
    assert report["keep_topology"] is True and entry["keep_topology"] is True
    assert entry["topology_breaks"] == {} and entry["unsafe"] == 0
    assert isinstance(entry["demotions"], int)
    ref = wc.repair_labels(a, order=[1, 2, 3, 0], seed=0, keep_topology=True)
    np.testing.assert_array_equal(y, ref.image)
    assert entry["demotions"] == ref.stats.demotions


def _blocky(seed=100, shape=(14, 13, 12), k=4):
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, k, size=tuple((x + 2) // 3 for x in shape))
    idx = coarse[np.ix_(*[np.arange(x) // 3 for x in shape])]
    return np.where(rng.random(shape) < 0.15, rng.integers(0, k, size=shape),
                    idx).astype(np.uint8)


def _edge_cuts():
    """Labels 2 and 3: each two 6x6x6 blocks touching along one edge only, inside label 1 (the
    first label, which only grows): every repair of the squares across an edge cuts the label
    in two, and no other label is near to join the pieces (keep_topology reports both; see
    tests/test_keep_topology_paths.py, which proves it for one such edge)."""
    a = np.zeros((16, 30, 16), np.uint8)
    a[1:15, 1:29, 1:15] = 1
    for lab, y in ((2, 2), (3, 16)):
        a[2:8, y:y + 6, 2:8] = lab
        a[8:14, y + 6:y + 12, 2:8] = lab
    return a


def test_keep_topology_reports_where_labels_split(tmp_path, capsys):
    a = _edge_cuts()
    ref = wc.repair_labels(a, seed=0, keep_topology=True)
    breaks = ref.stats.topology_breaks
    assert sorted(breaks) == [2, 3]
    src = save_nifti(tmp_path / "b.nii.gz", a)
    (tmp_path / "b.tsv").write_text("index\tname\tcolor\n0\tbackground\t#000000\n"
                                    "2\tCSF\t#3c3cff\n3\tctx-lh-parcel003\t#dcd814\n")
    rep = tmp_path / "r.json"
    assert main(["repair", src, str(tmp_path / "o.nii.gz"), "--seed", "0", "--keep-topology",
                 "--report", str(rep)]) == 0
    out = capsys.readouterr().out
    labels_split = sorted(breaks)
    named = {0: "0 background", 1: "1", 2: "2 CSF", 3: "3 ctx-lh-parcel003"}
    assert not ref.stats.topology_unchecked  # small labels: every one checked
    expected = (f"{len(labels_split)} labels split (not fixed): "
                + ", ".join(named[k] for k in labels_split))
    assert expected in out, out
    entry = json.loads(rep.read_text())["files"][0]
    assert entry["unsafe"] == ref.stats.unsafe > 0
    assert entry["demotions"] == ref.stats.demotions
    assert sorted(entry["topology_breaks"]) == [str(k) for k in labels_split]
    for k, voxels in breaks.items():
        e = entry["topology_breaks"][str(k)]
        assert e["count"] == len(voxels)
        assert e["voxels"] == [list(v) for v in voxels]
        world = np.array(voxels, float) @ AFFINE[:3, :3].T + AFFINE[:3, 3]
        np.testing.assert_allclose(e["world_mm"], world, atol=1e-3)
        assert e.get("name") == {0: "background", 2: "CSF", 3: "ctx-lh-parcel003"}.get(k)


def test_keep_topology_errors_and_mesh(tmp_path, capsys):
    src = save_nifti(tmp_path / "s.nii.gz", _strand())
    before = files(tmp_path)
    assert main(["repair", src, str(tmp_path / "o.nii.gz"), "--method", "exact",
                 "--keep-topology"]) == 2
    assert "--keep-topology applies to --method paper, greedy or minimal" in one_error_line(
        capsys.readouterr().err)
    assert main(["mesh", src, str(tmp_path / "m.stl"), "-l", "3", "--keep-topology"]) == 2
    assert "--keep-topology applies with --repair" in one_error_line(capsys.readouterr().err)
    assert files(tmp_path) == before
    assert main(["mesh", src, str(tmp_path / "m.stl"), "-l", "3", "--repair", "--order",
                 "1,2,3,0", "--seed", "0", "--keep-topology"]) == 0
    assert "no label split" in capsys.readouterr().out


def test_label_names_in_check_json_and_repair_report(tmp_path, capsys):
    """A label table beside the input (issue 10.5): its names appear in the JSON outputs."""
    data = labels()
    src = tmp_path / "atlas.npy"
    np.save(src, data)
    (tmp_path / "atlas.tsv").write_text("index\tname\n1\tLeft-Thing\n2\tRight-Thing\n")
    assert main(["check", "--json", str(src)]) == 1
    (entry,) = json.loads(capsys.readouterr().out)["files"]
    assert entry["labels"]["1"]["name"] == "Left-Thing"
    assert entry["labels"]["2"]["name"] == "Right-Thing"
    assert "name" not in entry["labels"]["0"]  # not in the table
    report = tmp_path / "r.json"
    assert main(["repair", str(src), str(tmp_path / "out.npy"), "--report", str(report)]) == 0
    capsys.readouterr()
    doc = json.loads(report.read_text())
    rep = doc["files"][0] if "files" in doc else doc
    assert rep["input_counts"]["2"]["name"] == "Right-Thing"
    assert rep["output_counts"]["1"]["name"] == "Left-Thing"
    changed = rep["changed_per_label"]
    assert changed and all(v.get("name") == {"1": "Left-Thing", "2": "Right-Thing"}.get(k)
                           for k, v in changed.items())
    # no table: no names (and the same keys as before)
    (tmp_path / "atlas.tsv").unlink()
    assert main(["check", "--json", str(src)]) == 1
    (entry,) = json.loads(capsys.readouterr().out)["files"]
    assert all("name" not in c for c in entry["labels"].values())
