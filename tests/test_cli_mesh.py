"""``wellcomposed mesh``: outputs, label names, --repair, refusals, atomic writes; label tables."""

import os

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.cli import main
from wellcomposed.data import noisy_phantom
from wellcomposed._cli_mesh import safe_name

from cli_helpers import one_error_line

nib = pytest.importorskip("nibabel")
meshio = pytest.importorskip("meshio")
pytest.importorskip("skimage")

MIRROR = np.array([[-1.5, 0.0, 0.0, 20.0], [0.0, 0.0, 2.0, -3.0], [0.0, 1.0, 0.0, 4.0],
                   [0.0, 0.0, 0.0, 1.0]])  # det > 0 but flips x and swaps y/z: det = 3
FLIP = np.diag([-1.0, 1.0, 1.0, 1.0])  # det < 0


def label_image(seed=0, shape=(16, 16, 16)):
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    field = ndimage.gaussian_filter(rng.normal(size=(3,) + shape), 1.5, axes=(1, 2, 3))
    x = (np.argmax(field, axis=0) + 1).astype(np.uint8)
    x[:2] = 0
    return x


def save_nifti(path, data, affine=MIRROR):
    nib.save(nib.Nifti1Image(data, affine), str(path))
    return str(path)


def read_mesh(path):
    m = meshio.read(str(path))
    faces = np.concatenate([c.data for c in m.cells if c.type == "triangle"])
    return np.asarray(m.points, float), faces


def same_surface(path, surf, atol=1e-9):
    v, f = read_mesh(path)
    assert len(f) == len(surf.faces)
    np.testing.assert_allclose(v, surf.vertices, atol=atol)
    assert np.array_equal(f, surf.faces)


LUT = "# FreeSurfer\n0 Unknown 0 0 0 0\n1 Left-Thing 10 20 30 0\n2 Right_Thing? 1 2 3 0\n" \
      "3 Third 4 5 6 0\n"


def test_refuses_not_well_composed_without_repair(tmp_path, capsys):
    src = save_nifti(tmp_path / "seg.nii.gz", label_image())
    assert main(["mesh", src, str(tmp_path / "s_{label}.stl")]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "is not well-composed (per label: label 1: C1" in line and "pass --repair" in line
    assert sorted(os.listdir(tmp_path)) == ["seg.nii.gz"]


def test_refuses_binary_with_the_one_count(tmp_path, capsys):
    mask = np.zeros((6, 6, 6), np.uint8)
    mask[2, 2, 2] = mask[3, 3, 2] = 1  # one C1 square, shared by foreground and background
    src = save_nifti(tmp_path / "mask.nii.gz", mask.astype(np.float32))
    assert main(["mesh", src, str(tmp_path / "m.stl"), "--threshold", "0.5"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert wc.count_critical(mask.astype(bool)) == (1, 0)
    assert "is not well-composed (1 critical configurations: C1 1, C2 0)" in line, line
    assert "label True" not in line
    assert sorted(os.listdir(tmp_path)) == ["mask.nii.gz"]


def test_repair_then_one_file_per_label(tmp_path, capsys):
    x = label_image()
    src = save_nifti(tmp_path / "seg.nii.gz", x)
    (tmp_path / "seg.txt").write_text(LUT)
    out = str(tmp_path / "s_{label}_{name}.vtk")
    assert main(["mesh", src, out, "--repair", "--seed", "3",
                 "--repaired", str(tmp_path / "fixed.nii.gz")]) == 0
    text = capsys.readouterr().out
    assert "label 1 (Left-Thing)" in text
    y = wc.repair_labels(x, seed=3).image
    fixed = np.asarray(nib.load(str(tmp_path / "fixed.nii.gz")).dataobj)
    assert np.array_equal(fixed, y)
    assert fixed.dtype == x.dtype
    want = wc.surfaces(y, affine=MIRROR)
    names = {1: "Left-Thing", 2: "Right_Thing", 3: "Third"}
    for v in (1, 2, 3):
        same_surface(tmp_path / f"s_{v}_{names[v]}.vtk", want[v])
    assert sorted(os.listdir(tmp_path)) == sorted(
        ["seg.nii.gz", "seg.txt", "fixed.nii.gz"] + [f"s_{v}_{names[v]}.vtk" for v in names])


def test_well_composed_input_mirror_affine_and_label_names(tmp_path, capsys):
    y = wc.repair_labels(label_image(1), seed=0).image
    src = save_nifti(tmp_path / "fixed.nii.gz", y, affine=FLIP)
    table = tmp_path / "names.tsv"
    table.write_text("index\tname\tcolor\n1\tcsf\t#ff0000\n2\tgm\t#00ff00\n3\twm\t#0000ff\n")
    out = tmp_path / "{name}.ply"
    assert main(["mesh", src, str(out), "--label", "WM,1", "--label-table", str(table)]) == 0
    assert sorted(os.listdir(tmp_path)) == ["csf.ply", "fixed.nii.gz", "names.tsv", "wm.ply"]
    s = wc.surface(y, 3, affine=FLIP)
    same_surface(tmp_path / "wm.ply", s)
    # outward under a mirror: positive enclosed volume
    v, f = read_mesh(tmp_path / "wm.ply")
    a, b, c = (v[f[:, i]] for i in range(3))
    assert np.einsum("ij,ij->", a, np.cross(b, c)) > 0


def test_binary_threshold_and_stl(tmp_path, capsys):
    prob = noisy_phantom((20, 20, 20), sigma=0.2, seed=2).astype(np.float32) * 0.8 + 0.1
    src = save_nifti(tmp_path / "prob.nii.gz", prob, affine=np.diag([2.0, 2.0, 2.0, 1.0]))
    out = tmp_path / "mask_{label}.stl"
    assert main(["mesh", src, str(out), "--threshold", "0.5", "--repair", "--seed", "1"]) == 0
    y = wc.repair(prob > 0.5, seed=1).image
    s = wc.surface(y, spacing=(2.0, 2.0, 2.0))
    path = tmp_path / "mask_1.stl"
    assert path.stat().st_size == 84 + 50 * len(s.faces)
    v, f = read_mesh(path)
    np.testing.assert_allclose(np.sort(v[f].reshape(-1, 3), axis=0),
                               np.sort(s.vertices[s.faces].reshape(-1, 3), axis=0), atol=1e-4)


def test_nrrd_geometry(tmp_path):
    nrrd = pytest.importorskip("nrrd")
    y = wc.repair(noisy_phantom((16, 16, 16), seed=1), seed=0).image.astype(np.uint8)
    dirs = np.array([[0.0, 1.5, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    header = {"space": "left-posterior-superior", "space directions": dirs,
              "space origin": np.array([5.0, -4.0, 3.0])}
    src = str(tmp_path / "m.nrrd")
    nrrd.write(src, y, header)
    assert main(["mesh", src, str(tmp_path / "m.obj")]) == 0
    affine = np.eye(4)
    affine[:3, :3] = dirs.T
    affine[:3, 3] = [5.0, -4.0, 3.0]
    ras = np.diag([-1.0, -1.0, 1.0, 1.0]) @ affine  # LPS world -> RAS, as every other input
    same_surface(tmp_path / "m.obj", wc.surface(y, 1, affine=ras), atol=1e-6)


@pytest.mark.parametrize("space", ["left-posterior-superior", "LPS", "right-anterior-superior"])
def test_nrrd_and_nifti_with_the_same_geometry_give_the_same_mesh(tmp_path, space):
    """World coordinates are RAS for every input: an LPS .nrrd (space directions 2*I, origin
    (10, 20, 30)) and the NIfTI with the equivalent RAS affine give the same vertices."""
    nrrd = pytest.importorskip("nrrd")
    y = wc.repair(noisy_phantom((16, 16, 16), seed=2), seed=0).image.astype(np.uint8)
    origin = np.array([10.0, 20.0, 30.0])
    nrrd.write(str(tmp_path / "p.nrrd"), y, {"space": space, "space directions": 2 * np.eye(3),
                                              "space origin": origin})
    lps = space.lower() in ("lps", "left-posterior-superior")
    flip = np.diag([-1.0, -1.0, 1.0, 1.0]) if lps else np.eye(4)
    ras = flip @ np.array([[2.0, 0, 0, 10], [0, 2, 0, 20], [0, 0, 2, 30], [0, 0, 0, 1]])
    save_nifti(tmp_path / "p.nii.gz", y, ras)
    for name in ("p.nrrd", "p.nii.gz"):
        assert main(["mesh", str(tmp_path / name), str(tmp_path / (name + ".obj"))]) == 0
    va, fa = read_mesh(tmp_path / "p.nrrd.obj")
    vb, fb = read_mesh(tmp_path / "p.nii.gz.obj")
    np.testing.assert_allclose(va, vb, atol=1e-9)
    assert np.array_equal(fa, fb)
    if lps:  # RAS x = -(LPS x): the mesh lies at negative x, y (LPS as is: positive)
        assert va[:, 0].max() < 0 and va[:, 1].max() < 0


def test_refusals_before_any_work(tmp_path, capsys):
    y = wc.repair_labels(label_image(2), seed=0).image
    src = save_nifti(tmp_path / "f.nii.gz", y)
    cases = [
        (["mesh", src, str(tmp_path / "one.stl")], "3 labels to mesh (1, 2, 3) but OUT"),
        (["mesh", src, str(tmp_path / "a.xyz"), "-l", "1"], "unknown surface file extension"),
        (["mesh", src, str(tmp_path / "a.stl"), "-l", "9"], "--label 9 is not in"),
        (["mesh", src, str(tmp_path / "a.stl"), "-l", "wm"], "names need a label table"),
        (["mesh", src, str(tmp_path / "a.stl"), "-l", "1", "--seed", "1"],
         "--seed applies with --repair"),
        (["mesh", src, str(tmp_path / "a.stl"), "-l", "1", "--method", "greedy"],
         "--method applies with --repair"),
        (["mesh", src, str(tmp_path / "no" / "a.stl"), "-l", "1"], "does not exist"),
        (["mesh", str(tmp_path / "missing.nii.gz"), str(tmp_path / "a.stl")], "no such file"),
        (["mesh", src, str(tmp_path / "{name}.stl"), "-l", "1", "-l", "2",
          "--label-table", str(tmp_path / "same.txt")], "several labels"),
    ]
    (tmp_path / "same.txt").write_text("1 x 0 0 0 0\n2 x 0 0 0 0\n")
    for argv, expect in cases:
        assert main(argv) == 2, argv
        line = one_error_line(capsys.readouterr().err)
        assert expect in line, (argv, line)
    assert sorted(os.listdir(tmp_path)) == ["f.nii.gz", "same.txt"]


def test_existing_outputs_refused_unless_force(tmp_path, capsys):
    y = wc.repair_labels(label_image(3), seed=0).image
    src = save_nifti(tmp_path / "f.nii.gz", y)
    old = tmp_path / "s_2.stl"
    old.write_bytes(b"old")
    argv = ["mesh", src, str(tmp_path / "s_{label}.stl")]
    assert main(argv) == 2
    assert "s_2.stl exists; pass --force" in one_error_line(capsys.readouterr().err)
    assert old.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["f.nii.gz", "s_2.stl"]  # nothing else written
    assert main(argv + ["--force", "-q"]) == 0
    assert capsys.readouterr().out == ""
    assert old.stat().st_size == 84 + 50 * len(wc.surface(y, 2).faces)
    assert sorted(os.listdir(tmp_path)) == ["f.nii.gz", "s_1.stl", "s_2.stl", "s_3.stl"]


def test_repair_options_are_passed(tmp_path, capsys):
    x = noisy_phantom((14, 14, 14), sigma=0.35, seed=4).astype(np.uint8)
    src = save_nifti(tmp_path / "b.nii.gz", x)
    fixed = tmp_path / "fixed.nii.gz"
    assert main(["mesh", src, str(tmp_path / "b.off"), "--repair", "--method", "greedy",
                 "--direction", "shrink", "--seed", "2", "--repaired", str(fixed)]) == 0
    y = wc.repair(x, method="greedy", direction="shrink", seed=2).image
    assert np.array_equal(np.asarray(nib.load(str(fixed)).dataobj), y)
    assert "repaired (binary, greedy)" in capsys.readouterr().out
    assert main(["mesh", src, str(tmp_path / "c.off"), "--repair", "--direction", "both"]) == 2
    assert "--direction" in one_error_line(capsys.readouterr().err)


def test_help_lists_mesh(capsys):
    assert main(["mesh", "--help"]) == 0
    assert "placeholder" in capsys.readouterr().out


def test_safe_name():
    assert safe_name("Right_Thing?") == "Right_Thing"
    assert safe_name("a/b c") == "a_b_c"
    assert safe_name("..") == "unnamed"


def test_only_the_labels_asked_must_be_well_composed(tmp_path, capsys):
    x = np.zeros((8, 8, 12), np.uint8)
    x[2:6, 2:6, 2:5] = 1  # a box: well-composed
    x[2, 2, 7] = x[3, 3, 8] = 2  # two voxels sharing one corner: a C2 of label 2
    src = save_nifti(tmp_path / "x.nii.gz", x, affine=np.eye(4))
    assert main(["mesh", src, str(tmp_path / "one.obj"), "-l", "1"]) == 0
    same_surface(tmp_path / "one.obj", wc.surface(x, 1), atol=1e-6)
    assert main(["mesh", src, str(tmp_path / "two.obj"), "-l", "2"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "(per label: label 2: C1 0, C2 1)" in line and "label 1" not in line
    assert not (tmp_path / "two.obj").exists()


def test_2d_image_uses_spacing(tmp_path):
    img = np.zeros((6, 7), np.uint8)
    img[1:5, 2:6] = 4
    src = str(tmp_path / "a.npy")
    np.save(src, img)
    assert main(["mesh", src, str(tmp_path / "a.stl"), "-q"]) == 0
    s = wc.surface(img, 4)
    assert (tmp_path / "a.stl").stat().st_size == 84 + 50 * len(s.faces)


def test_parcellation_names_from_the_table_beside_the_image(tmp_path, capsys):
    from wellcomposed.data import load_parcellation
    from wellcomposed.labeltable import write_label_table

    labels, affine, table = load_parcellation(84)
    crop = np.ascontiguousarray(labels[60:90, 100:130, 80:110])
    src = save_nifti(tmp_path / "atlas.nii.gz", crop, affine=affine)
    write_label_table(table, tmp_path / "atlas.tsv")
    present = [int(v) for v in np.unique(crop) if v != 0]
    assert len(present) >= 3
    out = tmp_path / "surf" / "{label}-{name}.stl"
    out.parent.mkdir()
    assert main(["mesh", src, str(out), "--repair", "--seed", "0", "-q"]) == 0
    got = sorted(os.listdir(out.parent))
    assert got == sorted(f"{v}-{table.names[v]}.stl" for v in present)
    y = wc.repair_labels(crop, seed=0).image
    v = present[0]
    s = wc.surface(y, v, affine=affine)
    assert (out.parent / f"{v}-{table.names[v]}.stl").stat().st_size == 84 + 50 * len(s.faces)
    # a name selects a label
    assert main(["mesh", src, str(tmp_path / "one.ply"), "--repair", "--seed", "0", "-q",
                 "--label", table.names[v].upper()]) == 0
    same_surface(tmp_path / "one.ply", s)


def test_repair_refuses_order_and_lock_labels_the_input_lacks(tmp_path, capsys):
    """As `repair` does: one line naming the label, exit 2, nothing written."""
    x = np.zeros((8, 8, 8), np.uint8)
    x[1:4, 1:4, 1:4] = 1
    x[4:7, 4:7, 4:7] = 2
    src = save_nifti(tmp_path / "x.nii.gz", x)
    for flag in ("--lock", "--order"):
        out = tmp_path / f"s{flag}_{{label}}.off"
        assert main(["mesh", src, str(out), "--label", "1", "--label", "2", "--repair",
                     flag, "9"]) == 2
        line = one_error_line(capsys.readouterr().err)
        assert f"{flag} lists label 9" in line and "drop it" in line
        assert not list(tmp_path.glob("s*"))
    assert main(["mesh", src, str(tmp_path / "ok_{label}.off"), "--label", "1", "--label", "2",
                 "--repair", "--lock", "2"]) == 0
