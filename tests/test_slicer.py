"""3D Slicer segmentations (.seg.nrrd): files made with slicerio's own writer, read back through
io, the CLI and the napari reader / writer; segments, geometry and voxels round-trip exactly;
bad headers give one clear error."""

import json
import os

import numpy as np
import pytest

import wellcomposed as wc
from wellcomposed.cli import main
from wellcomposed.io import Volume, VolumeError, detect_format, read_volume, write_volume

slicerio = pytest.importorskip("slicerio")
nrrd = pytest.importorskip("nrrd")

from wellcomposed.io_slicer import (  # noqa: E402
    Segment, label_table, read_segmentation, resolve_order, segments_json, write_segmentation)
from cli_helpers import one_error_line  # noqa: E402

# an oblique grid: axes permuted, anisotropic spacing, an origin off zero (LPS)
IJK_TO_LPS = np.array([[0.0, -0.75, 0.0, 12.5],
                       [1.25, 0.0, 0.0, -30.125],
                       [0.0, 0.0, 2.5, 41.0],
                       [0.0, 0.0, 0.0, 1.0]])
SHAPE = (10, 11, 12)


def noisy_ball(centre, radius, seed, shape=SHAPE):
    """A ball with a few voxels flipped next to its surface: critical configurations."""
    grid = np.indices(shape).astype(float)
    d = np.sqrt(sum((g - c) ** 2 for g, c in zip(grid, centre)))
    rng = np.random.default_rng(seed)
    return d + rng.uniform(-0.9, 0.9, shape) < radius


def make_seg(path, segments, ijk_to_lps=IJK_TO_LPS, shape=SHAPE):
    """Write ``segments`` [(mask, fields)] with slicerio's writer; return its segmentation."""
    seg = slicerio.create_segmentation(shape, ijk_to_lps)
    for mask, fields in segments:
        slicerio.add_segment(seg, mask, fields)
    slicerio.write_segmentation(str(path), seg)
    return seg


def one_layer(path):
    a = noisy_ball((3, 4, 5), 3.0, 1)
    b = noisy_ball((7, 6, 6), 2.6, 2) & ~a
    return make_seg(path, [
        (a, {"id": "Segment_1", "name": "left kidney", "color": [0.8, 0.25, 0.125],
             "terminology": {"contextName": "Segmentation category and type - 3D Slicer "
                             "General Anatomy list", "category": ["SCT", "123037004",
                                                                  "Anatomical Structure"],
                             "type": ["SCT", "64033007", "Kidney"]}, "status": "inprogress"}),
        (b, {"id": "Segment_2", "name": "renal cell carcinoma", "color": [0.5, 0.75, 1.0]}),
    ])


def two_layers(path):
    a = noisy_ball((4, 5, 5), 3.2, 3)
    b = noisy_ball((6, 5, 7), 2.8, 4)  # overlaps a: slicerio puts it in a second layer
    c = noisy_ball((2, 2, 9), 1.6, 5) & ~a
    return make_seg(path, [
        (a, {"id": "liver", "name": "liver", "color": [0.866667, 0.509804, 0.396078]}),
        (b, {"id": "tumour", "name": "liver tumour", "color": [0.9, 0.9, 0.1]}),
        (c, {"id": "gb", "name": "gall bladder", "color": [0.545098, 0.807843, 0.313725]}),
    ])


def layers_of(data):
    return data if data.ndim == 4 else data[None]


def header_geometry(path):
    h = nrrd.read_header(str(path))
    return h["space"], np.asarray(h["space directions"], float), np.asarray(h["space origin"])


def same_geometry(a, b):
    sa, da, oa = header_geometry(a)
    sb, db, ob = header_geometry(b)
    assert sa == sb
    np.testing.assert_array_equal(da, db)  # nan rows (the layer axis) compare equal
    np.testing.assert_array_equal(oa, ob)


def slicer_segments(path):
    """(id, name, colour, labelValue, layer) of every segment, as slicerio reads the file."""
    seg = slicerio.read_segmentation(str(path))
    return [(s["id"], s["name"], tuple(s["color"]), s["labelValue"], s.get("layer", 0))
            for s in seg["segments"]], seg


# --- io ---------------------------------------------------------------------------------------


def test_format_detection():
    assert detect_format("a/b.seg.nrrd") == "seg.nrrd"
    assert detect_format("a/B.SEG.NRRD") == "seg.nrrd"
    assert detect_format("a/b.nrrd") == "nrrd"


@pytest.mark.parametrize("make", [one_layer, two_layers])
def test_read_keeps_segments_geometry_and_voxels(tmp_path, make):
    path = tmp_path / "in.seg.nrrd"
    seg = make(path)
    vol = read_volume(path)
    assert vol.format == "seg.nrrd"
    np.testing.assert_array_equal(vol.data, seg["voxels"])
    assert vol.data.dtype == seg["voxels"].dtype
    assert [(s.id, s.name, s.color, s.label_value, s.layer) for s in vol.segments] == [
        (s["id"], s["name"], tuple(s["color"]), s["labelValue"], s["layer"])
        for s in seg["segments"]]
    np.testing.assert_array_equal(vol.header["ijkToLPS"], IJK_TO_LPS)
    np.testing.assert_array_equal(vol.affine, np.diag([-1, -1, 1, 1]) @ IJK_TO_LPS)
    np.testing.assert_allclose(vol.spacing[-3:], [1.25, 0.75, 2.5])
    if make is two_layers:
        assert vol.data.ndim == 4 and vol.data.shape[0] == 2 and vol.volume_axis == 0
        assert {s.name: s.layer for s in vol.segments} == {
            "liver": 0, "liver tumour": 1, "gall bladder": 0}


@pytest.mark.parametrize("make", [one_layer, two_layers])
def test_write_round_trip_is_exact(tmp_path, make):
    src, dst = tmp_path / "in.seg.nrrd", tmp_path / "out.seg.nrrd"
    make(src)
    vol = read_volume(src)
    write_volume(dst, vol.data, like=vol)
    before, seg_in = slicer_segments(src)
    after, seg_out = slicer_segments(dst)
    assert after == before
    np.testing.assert_array_equal(seg_out["voxels"], seg_in["voxels"])
    assert seg_out["voxels"].dtype == seg_in["voxels"].dtype
    same_geometry(src, dst)
    # terminology and status ride along unchanged
    for a, b in zip(seg_in["segments"], seg_out["segments"]):
        assert a.get("terminology") == b.get("terminology")
        assert a.get("status") == b.get("status")
    again = read_volume(dst)
    assert again.segments == vol.segments
    assert [s.fields for s in again.segments] == [s.fields for s in vol.segments]


def ras_copy(tmp_path):
    """``one_layer`` written as LPS, and the same file in RAS (an older Slicer's): both paths."""
    lps = tmp_path / "lps.seg.nrrd"
    one_layer(lps)
    data, header = nrrd.read(str(lps))
    header["space"] = "right-anterior-superior"
    header["space directions"] = header["space directions"] * [-1, -1, 1]
    header["space origin"] = header["space origin"] * [-1, -1, 1]
    ras = tmp_path / "ras.seg.nrrd"
    nrrd.write(str(ras), data, header)
    return lps, ras


def test_ras_file_stays_ras(tmp_path):
    """Older Slicer files are RAS: the output keeps 'space' and the numbers as they were."""
    _, ras = ras_copy(tmp_path)
    data = nrrd.read(str(ras))[0]
    vol = read_volume(ras)
    np.testing.assert_array_equal(vol.header["ijkToLPS"], IJK_TO_LPS)  # the same place
    assert vol.header["space"] == "right-anterior-superior"
    out = tmp_path / "out.seg.nrrd"
    write_volume(out, vol.data, like=vol)
    same_geometry(ras, out)
    assert slicer_segments(out)[0] == slicer_segments(ras)[0]
    np.testing.assert_array_equal(read_volume(out).data, data)


def test_label_table_and_json(tmp_path):
    two_layers(tmp_path / "a.seg.nrrd")
    vol = read_volume(tmp_path / "a.seg.nrrd")
    with pytest.raises(ValueError, match="2 layers"):
        label_table(vol)
    t0, t1 = label_table(vol, layer=0), label_table(vol, layer=1)
    assert t0.names == {1: "liver", 2: "gall bladder"} and t1.names == {1: "liver tumour"}
    assert t0.colors == {1: (0.866667, 0.509804, 0.396078, 1.0),
                         2: (0.545098, 0.807843, 0.313725, 1.0)}
    assert t0.format == "seg.nrrd" and t0.path == str(tmp_path / "a.seg.nrrd")
    assert t0.features() == {"index": [1, 2], "name": ["liver", "gall bladder"]}
    doc = json.loads(json.dumps(segments_json(vol)))
    assert doc[1] == {"id": "tumour", "name": "liver tumour", "color": [0.9, 0.9, 0.1],
                      "label_value": 1, "layer": 1}
    layer1 = vol.select(1)
    assert layer1.data.shape == SHAPE and label_table(layer1).names == t1.names


def test_labels_from_another_format_become_segments(tmp_path):
    data = np.zeros(SHAPE, np.int16)
    data[2:5, 2:5, 2:5] = 3
    data[6:8, 6:9, 6:9] = 7
    affine = np.diag([-1.0, -1.0, 1.0, 1.0]) @ IJK_TO_LPS  # voxel -> RAS
    write_volume(tmp_path / "a.seg.nrrd", data, like=Volume(data=data, affine=affine,
                                                            spacing=(1.25, 0.75, 2.5)))
    got, seg = slicer_segments(tmp_path / "a.seg.nrrd")
    assert [(name, value, layer) for _, name, _, value, layer in got] == [
        ("Segment_3", 3, 0), ("Segment_7", 7, 0)]
    np.testing.assert_array_equal(seg["voxels"], data)
    np.testing.assert_allclose(seg["ijkToLPS"], IJK_TO_LPS)


def test_non_ascii_name_is_a_clear_error(tmp_path):
    data = np.zeros(SHAPE, np.uint8)
    data[1:4, 1:4, 1:4] = 1
    path = tmp_path / "x.seg.nrrd"
    with pytest.raises(VolumeError) as info:
        write_volume(path, data, like=Volume(data=data, segments=(
            Segment("s1", "Leber (Läsion)", (1.0, 0.0, 0.0), 1),)))
    message = str(info.value)
    assert "non-ASCII" in message and "'ä'" in message and "ASCII letters" in message
    assert "Leber (Lasion)" in message  # a suggestion
    assert os.listdir(tmp_path) == []  # nothing left behind
    with pytest.raises(VolumeError, match="line break"):
        write_segmentation(path, data, [Segment("s1", "two\nlines", (1.0, 0.0, 0.0), 1)])


def test_inconsistent_segments_refused_on_write(tmp_path):
    data = np.zeros(SHAPE, np.uint8)
    path = tmp_path / "x.seg.nrrd"
    with pytest.raises(VolumeError, match="layer 1 but the data"):
        write_segmentation(path, data, [Segment("a", "a", (1, 0, 0), 1, layer=1)])
    with pytest.raises(VolumeError, match="both have label value 1"):
        write_segmentation(path, data, [Segment("a", "a", (1, 0, 0), 1),
                                        Segment("b", "b", (0, 1, 0), 1)])
    with pytest.raises(VolumeError, match="integer labels"):
        write_segmentation(path, data.astype(np.float32))
    assert not path.exists()


# --- bad or inconsistent headers: one line, exit 2 --------------------------------------------


def _edit_header(src, dst, edit):
    """Copy a .seg.nrrd, changing its (ASCII) header text with ``edit``."""
    raw = src.read_bytes()
    cut = raw.index(b"\n\n") + 2
    head = raw[:cut].decode("ascii")
    new = edit(head)
    assert new != head  # the edit took
    dst.write_bytes(new.encode("utf-8") + raw[cut:])


BAD_HEADERS = {
    "layer out of range": (lambda h: h.replace("Segment1_Layer:=0", "Segment1_Layer:=3"),
                           "layer 3 but the file holds 1 layer"),
    "same label twice": (lambda h: h.replace("Segment1_LabelValue:=2", "Segment1_LabelValue:=1"),
                         "both have label value 1 in layer 0"),
    "label value 0": (lambda h: h.replace("Segment1_LabelValue:=2", "Segment1_LabelValue:=0"),
                      "label value 0"),
    "bad label value": (lambda h: h.replace("Segment1_LabelValue:=2", "Segment1_LabelValue:=two"),
                        "wrong kind"),
    "unknown space": (lambda h: h.replace("space: left-posterior-superior",
                                          "space: scanner-xyz"), "cannot read"),
    "non-ASCII name": (lambda h: h.replace("renal cell carcinoma", "Nierenzellkarzinom (ä)"),
                       "not ASCII"),
    "bad colour": (lambda h: h.replace("Segment1_Color:=0.5 0.75 1.0", "Segment1_Color:=0.5"),
                   "colour"),
}


@pytest.mark.parametrize("case", sorted(BAD_HEADERS))
def test_bad_headers_one_line_exit_2(tmp_path, capsys, case):
    good = tmp_path / "good.seg.nrrd"
    one_layer(good)
    edit, expected = BAD_HEADERS[case]
    bad = tmp_path / "bad.seg.nrrd"
    _edit_header(good, bad, edit)
    with pytest.raises(VolumeError, match=expected):
        read_volume(bad)
    for argv in (["check", str(bad)], ["info", str(bad)],
                 ["repair", str(bad), str(tmp_path / "o.seg.nrrd")]):
        assert main(argv) == 2
        line = one_error_line(capsys.readouterr().err)
        assert "bad.seg.nrrd" in line and expected.split()[0] in line
    assert not (tmp_path / "o.seg.nrrd").exists()


def test_truncated_file_one_line_exit_2(tmp_path, capsys):
    good = tmp_path / "good.seg.nrrd"
    one_layer(good)
    bad = tmp_path / "cut.seg.nrrd"
    bad.write_bytes(good.read_bytes()[:-40])
    assert main(["check", str(bad)]) == 2
    assert "cut.seg.nrrd" in one_error_line(capsys.readouterr().err)
    plain = tmp_path / "vol.seg.nrrd"
    nrrd.write(str(plain), np.zeros((2, 3), np.float32))
    assert main(["check", str(plain)]) == 2
    assert "2D array" in one_error_line(capsys.readouterr().err)


# --- command line -----------------------------------------------------------------------------


def expected_layers(vol, orders, seed):
    out = []
    for k, layer in enumerate(layers_of(vol.data)):
        out.append(wc.repair_labels(layer, order=orders[k], seed=seed))
    return out


def critical(data):
    counts = wc.count_critical_labels(data)
    total = getattr(counts, "total", None)
    return total if total is not None else sum(c.c1 + c.c2 for c in counts.values())


def test_check_lists_layers_and_names(tmp_path, capsys):
    src = tmp_path / "in.seg.nrrd"
    seg = two_layers(src)
    n = [critical(layer) for layer in seg["voxels"]]
    assert sum(n) > 0
    assert main(["check", str(src)]) == 1
    out = capsys.readouterr().out.splitlines()  # one line, as for any other input
    assert len(out) == 1 and out[0].startswith(f"{src}: NOT well-composed: {sum(n)} critical "
                                               f"configurations (C1 ")
    assert out[0].endswith(f" in 2 layers (layer 0: {n[0]}, layer 1: {n[1]})")
    assert main(["check", "--verbose", str(src)]) == 1  # --verbose: every layer's labels
    out = capsys.readouterr().out
    assert len(out.splitlines()) > 4 and "per label" in out
    assert "label 1 (liver):" in out and "label 1 (liver tumour):" in out
    assert "label 2 (gall bladder):" in out
    assert main(["check", "--json", str(src)]) == 1
    doc = json.loads(capsys.readouterr().out)["files"][0]
    assert [layer["critical"] for layer in doc["layers"]] == n
    assert doc["critical"]["total"] == sum(n) == doc["critical"]["c1"] + doc["critical"]["c2"]
    assert doc["layers"][1]["labels"]["1"]["name"] == "liver tumour"
    assert doc["segments"][0]["name"] == "liver"


def test_check_one_layer_one_line(tmp_path, capsys):
    src = tmp_path / "in.seg.nrrd"
    seg = one_layer(src)
    n = critical(seg["voxels"])
    assert n > 0
    assert main(["check", str(src)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 and out[0].startswith(f"{src}: NOT well-composed: {n} critical")
    assert "label" not in out[0].split("(C1", 1)[0]
    assert main(["check", "-v", str(src)]) == 1
    out = capsys.readouterr().out
    assert "label 1 (left kidney): C1" in out and "label 2 (renal cell carcinoma): C1" in out
    fixed = tmp_path / "fixed.seg.nrrd"
    assert main(["repair", "-q", str(src), str(fixed), "--seed", "0"]) == 0
    assert main(["check", str(fixed)]) == 0
    assert capsys.readouterr().out == f"{fixed}: well-composed (2 segments)\n"


def test_info_lists_segments(tmp_path, capsys):
    src = tmp_path / "in.seg.nrrd"
    two_layers(src)
    assert main(["info", str(src)]) == 0
    out = capsys.readouterr().out
    assert "format   seg.nrrd" in out and "segments 3 in 2 layers" in out
    assert "layer 1 label   1: 'liver tumour'" in out
    assert "space    left-posterior-superior" in out
    assert main(["info", "--json", str(src)]) == 0
    doc = json.loads(capsys.readouterr().out)["files"][0]
    assert [s["name"] for s in doc["segments"]] == ["liver", "liver tumour", "gall bladder"]
    assert len(doc["layers"]) == 2


@pytest.mark.parametrize("order", [None, "gall bladder,liver,liver tumour",
                                   "2, 1", "liver tumour, 2, liver, 0", "gall bladder",
                                   "0,liver tumour"])
def test_repair_every_layer_keeps_segments_and_geometry(tmp_path, capsys, order):
    src, dst = tmp_path / "in.seg.nrrd", tmp_path / "out.seg.nrrd"
    two_layers(src)
    vol = read_volume(src)
    argv = ["repair", str(src), str(dst), "--seed", "3", "--report", str(tmp_path / "r.json")]
    if order is not None:
        argv += ["--order", order]
    assert main(argv) == 0, capsys.readouterr().err
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"{src} -> {dst}: labels, 2 layer(s) (layer 0 order ")
    orders = {None: [None, None],
              "gall bladder,liver,liver tumour": [[2, 1, 0], [1, 0]],
              "2, 1": [[2, 1, 0], [1, 0]],
              "liver tumour, 2, liver, 0": [[2, 1, 0], [1, 0]],
              # partial orders: the listed labels first, then the rest (ascending, then 0)
              "gall bladder": [[2, 1, 0], [1, 0]],
              "0,liver tumour": [[0, 1, 2], [0, 1]]}[order]
    expected = expected_layers(vol, orders, 3)
    got = read_volume(dst)
    for k, res in enumerate(expected):
        np.testing.assert_array_equal(got.data[k], res.image)
        assert critical(got.data[k]) == 0
    assert got.data.dtype == vol.data.dtype
    assert slicer_segments(dst)[0] == slicer_segments(src)[0]
    same_geometry(src, dst)
    entry = json.loads((tmp_path / "r.json").read_text())["files"][0]
    assert entry["format"] == "seg.nrrd" and entry["seed"] == 3
    assert [layer["order"] for layer in entry["layers"]] == [list(r.stats.order)
                                                             for r in expected]
    assert entry["changed"] == sum(int(r.changed.sum()) for r in expected) > 0
    assert entry["critical_after"] == 0
    assert entry["critical_before"] == sum(critical(layer) for layer in vol.data)
    if order is None or "0" not in order:
        assert entry["layers"][0]["order_names"][-1] == "background"
    assert [s["name"] for s in entry["segments"]] == ["liver", "liver tumour", "gall bladder"]


def test_repair_one_layer_changed_mask_and_names_in_order(tmp_path, capsys):
    src, dst = tmp_path / "in.seg.nrrd", tmp_path / "out.seg.nrrd"
    one_layer(src)
    vol = read_volume(src)
    assert main(["repair", str(src), str(dst), "--seed", "9", "--order",
                 "renal cell carcinoma,left kidney", "--changed",
                 str(tmp_path / "changed.seg.nrrd")]) == 0
    assert "order renal cell carcinoma,left kidney,background" in capsys.readouterr().out
    assert main(["repair", str(src), str(tmp_path / "v.seg.nrrd"), "--seed", "9", "-v"]) == 0
    layer0 = capsys.readouterr().out.splitlines()[1]  # the count, then the per-label queue
    found = wc.repair_labels(vol.data, seed=9).stats.found
    assert layer0.startswith(f"  layer 0: {critical(vol.data)} critical; cases: ")
    assert f"; queue (summed over labels): found {found}, created " in layer0
    expected = wc.repair_labels(vol.data, order=[2, 1, 0], seed=9)
    np.testing.assert_array_equal(read_volume(dst).data, expected.image)
    changed, seg = slicer_segments(tmp_path / "changed.seg.nrrd")
    assert [(name, value) for _, name, _, value, _ in changed] == [("changed", 1)]
    np.testing.assert_array_equal(seg["voxels"], expected.changed.astype(np.uint8))
    same_geometry(src, tmp_path / "changed.seg.nrrd")
    # the mask as a plain NRRD too, and nothing is overwritten without --force
    assert main(["repair", str(src), str(dst), "--seed", "9"]) == 2
    assert "--force" in one_error_line(capsys.readouterr().err)
    assert main(["repair", str(src), str(tmp_path / "o2.seg.nrrd"), "--seed", "9", "--order",
                 "2,1", "--changed", str(tmp_path / "changed.nrrd")]) == 0
    np.testing.assert_array_equal(nrrd.read(str(tmp_path / "changed.nrrd"))[0],
                                  expected.changed.astype(np.uint8))


def test_repair_volume_picks_one_layer(tmp_path, capsys):
    src, dst = tmp_path / "in.seg.nrrd", tmp_path / "l1.seg.nrrd"
    two_layers(src)
    vol = read_volume(src)
    assert main(["repair", str(src), str(dst), "--volume", "1", "--seed", "0"]) == 0
    got, seg = slicer_segments(dst)
    assert [(i, n, v, layer) for i, n, _, v, layer in got] == [("tumour", "liver tumour", 1, 0)]
    np.testing.assert_array_equal(seg["voxels"],
                                  wc.repair_labels(vol.data[1], seed=0).image)


@pytest.mark.parametrize("argv, expected", [
    (["--order", "liver,7"], "--order lists label 7, not in {src} (its labels: 0, 1, 2); drop "
                             "it: the order may be partial"),
    (["--order", "9,liver,7"], "--order lists labels 9, 7, not in {src} (its labels"),
    (["--lock", "7"], "--lock lists label 7, not in {src} (its labels: 0, 1, 2); drop it."),
    (["--order", "spleen,liver"], "names segment 'spleen', which is not in the file"),
    (["--binary"], "--binary does not apply"),
    (["--threshold", "0.5"], "--threshold does not apply"),
    (["--volume", "5"], "out of range"),
])
def test_repair_refusals(tmp_path, capsys, argv, expected):
    src = tmp_path / "in.seg.nrrd"
    two_layers(src)
    assert main(["repair", str(src), str(tmp_path / "o.seg.nrrd")] + argv) == 2
    assert expected.format(src=src) in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "o.seg.nrrd").exists()


def test_absent_label_message_is_one_wording(tmp_path, capsys):
    """--order/--lock labels not in the input: the same sentence from the API, the CLI on a
    plain file and the CLI on a .seg.nrrd (one helper, _labels.absent_labels_message)."""
    seg = tmp_path / "in.seg.nrrd"
    one_layer(seg)
    data = read_volume(seg).data
    npy = tmp_path / "in.npy"
    np.save(npy, data)
    with pytest.raises(ValueError) as api:
        wc.repair_labels(data, order=[2, 7])
    lines = {}
    for src in (seg, npy):
        for flag in ("--order", "--lock"):
            out = tmp_path / ("o" + src.name)
            assert main(["repair", str(src), str(out), flag, "2,7"]) == 2
            lines[src, flag] = one_error_line(capsys.readouterr().err).split("error: ", 1)[1]
            assert not out.exists()
    for flag in ("--order", "--lock"):
        assert lines[seg, flag].replace(str(seg), "X") == lines[npy, flag].replace(str(npy), "X")
    assert lines[npy, "--order"] == "--" + str(api.value).replace("the image", str(npy))
    assert lines[npy, "--lock"] == f"--lock lists label 7, not in {npy} (its labels: 0, 1, 2); " \
                                   f"drop it."


def test_names_in_order_need_seg_nrrd(tmp_path, capsys):
    np.save(tmp_path / "a.npy", np.zeros(SHAPE, np.uint8))
    assert main(["repair", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), "--order",
                 "liver,0"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "invalid order" in line and ".seg.nrrd inputs only" in line


def test_lock_by_name(tmp_path):
    src = tmp_path / "in.seg.nrrd"
    ball = noisy_ball((3, 4, 4), 2.8, 6)
    block = np.zeros(SHAPE, bool)
    block[7:10, 8:11, 9:12] = True  # well-composed, away from the ball
    make_seg(src, [(ball, {"id": "b", "name": "noisy ball"}),
                   (block, {"id": "c", "name": "clean block"})])
    vol = read_volume(src)
    expected = wc.repair_labels(vol.data, seed=1, locked=[2])
    assert main(["repair", str(src), str(tmp_path / "o.seg.nrrd"), "--seed", "1", "--lock",
                 "clean block"]) == 0
    out = read_volume(tmp_path / "o.seg.nrrd").data
    np.testing.assert_array_equal(out, expected.image)
    np.testing.assert_array_equal(out == 2, vol.data == 2)
    assert expected.stats.changed > 0


def test_resolve_order():
    segs = [Segment("a", "a", (1, 0, 0), 1, 0), Segment("b", "b b", (0, 1, 0), 2, 0),
            Segment("c", "c", (0, 0, 1), 1, 1)]
    assert resolve_order(["b b", "a"], segs, 0, [0, 1, 2]) == [2, 1, 0]
    assert resolve_order(["b b", "a", "c"], segs, 1, [0, 1]) == [1, 0]
    assert resolve_order([0, "a", "b b"], segs, 0, [0, 1, 2]) == [0, 1, 2]
    # partial orders: the listed labels first, then the others in the default order
    assert resolve_order(["a"], segs, 0, [0, 1, 2]) == [1, 2, 0]
    assert resolve_order(["b b"], segs, 0, [0, 1, 2, 5]) == [2, 1, 5, 0]
    assert resolve_order([0], segs, 0, [0, 1, 2]) == [0, 1, 2]
    assert resolve_order(["c"], segs, 0, [0, 1, 2]) == [1, 2, 0]  # c is in layer 1
    assert resolve_order([1, "a"], segs, 0, [0, 1, 2]) == [1, 2, 0]  # a is label 1: once
    # the same rule as the API's (one function)
    from wellcomposed._labels import order_values
    for listed in ([2], [0, 2], [2, 0, 1], []):
        assert resolve_order(listed, segs, 0, [0, 1, 2]) == \
            [int(v) for v in order_values([0, 1, 2], listed, np.int64)]
    # an empty segment's value is known; a value no segment or voxel has is not
    assert resolve_order([2], segs, 0, [0, 1]) == [1, 0]
    with pytest.raises(ValueError, match=r"^--order lists label 7, not in the file \(its labels: "
                                         r"0, 1, 2\); drop it"):
        resolve_order([7, "a"], segs, 0, [0, 1, 2])
    with pytest.raises(ValueError, match="lists labels 7, 8,"):
        resolve_order([7, 8], segs, 0, [0, 1], known={0, 1, 2})
    assert resolve_order([2], segs, 1, [0, 1], known={0, 1, 2}) == [1, 0]
    with pytest.raises(ValueError, match="names segment 'z', which is not in the file"):
        resolve_order(["z"], segs, 0, [0, 1, 2])
    assert resolve_order(["b b", 5], segs, 0, [0, 1, 2], what="--lock", known={0, 1, 2, 5}) \
        == [2]


# --- napari reader / writer (functions; the viewer test is in tests/napari) -------------------


def test_napari_reader_layers_names_colours(tmp_path):  # the reader needs no napari
    from wellcomposed.napari._io import META, napari_get_reader

    src = tmp_path / "abdomen.seg.nrrd"
    seg = two_layers(src)
    reader = napari_get_reader(str(src))
    assert reader is not None
    got = reader(str(src))
    assert [kw["name"] for _, kw, _ in got] == ["abdomen layer 0", "abdomen layer 1"]
    for k, (data, kw, kind) in enumerate(got):
        assert kind == "labels"
        # IJK_TO_LPS swaps i and j: the layer holds the voxels in the order napari can slice
        # (layer axis d = file axis axes[d]; the writers put the file's order back)
        axes = kw["metadata"][META]["axes"]
        assert axes == [1, 0, 2]
        np.testing.assert_array_equal(data, np.transpose(seg["voxels"][k], axes))
        np.testing.assert_allclose(kw["scale"], [0.75, 1.25, 2.5])
        # voxel -> RAS, orientation included: affine @ diag(scale) is the file's ijk -> RAS
        lin = np.asarray(kw["affine"])[:3, :3] @ np.diag(kw["scale"])
        ras = np.diag([-1, -1, 1, 1]) @ IJK_TO_LPS
        np.testing.assert_allclose(lin, ras[:3, axes], atol=1e-12)
        np.testing.assert_allclose(np.asarray(kw["affine"])[:3, 3], ras[:3, 3])
        assert kw["metadata"][META]["format"] == "seg.nrrd"
    data, kw, _ = got[0]
    assert kw["features"]["index"] == [0, 1, 2]
    assert kw["features"]["name"] == ["background", "liver", "gall bladder"]
    assert kw["colormap"][1] == (0.866667, 0.509804, 0.396078, 1.0)
    assert kw["colormap"][0][3] == 0
    assert napari_get_reader([str(src), str(src)]) is not None
    assert napari_get_reader([str(src), "x.nii"]) is None


def test_napari_writer_keeps_names_colours_geometry(tmp_path):
    pytest.importorskip("napari.layers")  # (a bare "napari" may be the tests/napari folder)
    pd = pytest.importorskip("pandas")
    import napari

    from wellcomposed.napari._io import META, napari_get_reader, to_file_order, write_seg_nrrd

    src = tmp_path / "in.seg.nrrd"
    one_layer(src)
    [(data, kw, _)] = napari_get_reader(str(src))(str(src))
    layer = napari.layers.Labels(data, **kw)
    # the user renames segment 2, recolours it, and paints a new label 5
    feats = layer.features.copy()
    feats.loc[feats["index"] == 2, "name"] = "tumour (edited)"
    feats = pd.concat([feats, pd.DataFrame({"index": [5], "name": ["new cyst"],
                                            "color": [""], "id": [""]})], ignore_index=True)
    layer.features = feats
    colors = dict(layer.colormap.color_dict)
    colors[2] = np.array([0.0, 1.0, 0.0, 1.0])
    colors[5] = np.array([0.0, 0.0, 1.0, 1.0])
    layer.colormap = napari.utils.colormaps.DirectLabelColormap(color_dict=colors)
    painted = np.array(layer.data)
    painted[0, 0, :3] = 5
    layer.data = painted
    out = tmp_path / "saved.seg.nrrd"
    data_out, attrs, _ = layer.as_layer_data_tuple()
    assert write_seg_nrrd(str(out), np.asarray(data_out).astype(np.int64), attrs) == [str(out)]
    got, seg = slicer_segments(out)
    before, seg_in = slicer_segments(src)
    assert got[0] == before[0]  # untouched: id, name, exact colour, value, layer
    assert got[1][:2] == ("Segment_2", "tumour (edited)")
    np.testing.assert_allclose(got[1][2], (0.0, 1.0, 0.0))
    assert got[2][1:] == ("new cyst", (0.0, 0.0, 1.0), 5, 0)
    # the layer holds the voxels in napari's order (IJK_TO_LPS swaps i and j): the file, in its own
    np.testing.assert_array_equal(seg["voxels"], to_file_order(painted, kw["metadata"][META])[0])
    assert seg["voxels"].dtype == seg_in["voxels"].dtype
    same_geometry(src, out)
    assert seg_in["segments"][0]["terminology"] == seg["segments"][0]["terminology"]


def test_napari_writer_plain_layer_and_non_ascii(tmp_path):
    from wellcomposed.napari._io import write_seg_nrrd

    data = np.zeros(SHAPE, np.int32)
    data[1:3, 1:3, 1:3] = 4
    out = tmp_path / "plain.seg.nrrd"
    write_seg_nrrd(str(out), data, {"scale": [2.0, 3.0, 4.0], "translate": [1.0, 2.0, 3.0],
                                    "features": {"index": [0, 4], "name": ["bg", "bone"]}})
    got, seg = slicer_segments(out)
    assert [(n, v) for _, n, _, v, _ in got] == [("bone", 4)]
    np.testing.assert_allclose(seg["ijkToLPS"], [[-2, 0, 0, -1], [0, -3, 0, -2], [0, 0, 4, 3],
                                                 [0, 0, 0, 1]])
    with pytest.raises(VolumeError, match="non-ASCII"):
        write_seg_nrrd(str(tmp_path / "bad.seg.nrrd"), data,
                       {"features": {"index": [4], "name": ["Knöchel"]}})
    assert not (tmp_path / "bad.seg.nrrd").exists()


# --- 3D Slicer's own reader (slicer-core; skipped where it is not installed) -------------------
# `pip install slicer-core` (3D Slicer's MRML and module-logic libraries, ~800 MB with VTK) in a
# separate venv with wellcomposed[io,test], then `pytest tests/test_slicer.py -k slicer_itself`.


def _slicer_open(path):
    """Segments of ``path`` as 3D Slicer reads it: {id: (name, colour, value, layer, mask,
    ijk->RAS)}, masks on the file's full grid (i, j, k)."""
    pytest.importorskip("slicer_core")
    import slicer  # slicer-core's namespace of Slicer's MRML and module logic libraries
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonMath import vtkMatrix4x4

    scene = slicer.vtkMRMLScene()
    node = slicer.vtkMRMLSegmentationNode()
    scene.AddNode(node)
    storage = slicer.vtkMRMLSegmentationStorageNode()
    scene.AddNode(storage)
    node.SetAndObserveStorageNodeID(storage.GetID())
    storage.SetFileName(str(path))
    assert storage.ReadData(node) == 1
    seg = node.GetSegmentation()
    out = {}
    for i in range(seg.GetNumberOfSegments()):
        sid = seg.GetNthSegmentID(i)
        s = seg.GetNthSegment(i)
        image = s.GetRepresentation("Binary labelmap")
        e = image.GetExtent()
        values = vtk_to_numpy(image.GetPointData().GetScalars())
        values = values.reshape(e[5] - e[4] + 1, e[3] - e[2] + 1, e[1] - e[0] + 1).transpose()
        mask = np.zeros(SHAPE, bool)
        mask[e[0]:e[1] + 1, e[2]:e[3] + 1, e[4]:e[5] + 1] = values == s.GetLabelValue()
        m = vtkMatrix4x4()
        image.GetImageToWorldMatrix(m)
        ijk_to_ras = np.array([[m.GetElement(r, c) for c in range(4)] for r in range(4)])
        out[sid] = (s.GetName(), tuple(s.GetColor()), s.GetLabelValue(), seg.GetLayerIndex(sid),
                    mask, ijk_to_ras)
    return out


def test_slicer_itself_opens_the_repaired_file(tmp_path, capsys):
    pytest.importorskip("slicer_core")
    src, dst = tmp_path / "in.seg.nrrd", tmp_path / "out.seg.nrrd"
    two_layers(src)
    assert main(["repair", str(src), str(dst), "--seed", "2", "--order",
                 "liver,gall bladder,liver tumour"]) == 0
    before, after = _slicer_open(src), _slicer_open(dst)
    ours = read_volume(dst)
    assert sorted(after) == sorted(before) == ["gb", "liver", "tumour"]
    changed = 0
    for sid, (name, color, value, layer, mask, ijk_to_ras) in after.items():
        assert (name, value, layer) == before[sid][0:1] + before[sid][2:4]
        np.testing.assert_allclose(color, before[sid][1], atol=1e-6)
        np.testing.assert_allclose(ijk_to_ras, before[sid][5], atol=1e-9)
        np.testing.assert_allclose(ijk_to_ras, np.diag([-1, -1, 1, 1]) @ IJK_TO_LPS, atol=1e-9)
        np.testing.assert_array_equal(mask, ours.data[layer] == value)
        changed += int((mask != before[sid][4]).sum())
    assert changed > 0


def test_slicer_itself_reads_a_ras_file_written_back(tmp_path):
    pytest.importorskip("slicer_core")
    lps, ras = ras_copy(tmp_path)
    out = tmp_path / "out.seg.nrrd"
    vol = read_volume(ras)
    write_volume(out, vol.data, like=vol)
    assert nrrd.read_header(str(out))["space"] == "right-anterior-superior"
    a, b = _slicer_open(lps), _slicer_open(out)
    for sid in a:
        np.testing.assert_allclose(b[sid][5], a[sid][5], atol=1e-9)  # same place in the world
        np.testing.assert_array_equal(b[sid][4], a[sid][4])
        assert b[sid][:4] == a[sid][:4]


def test_repair_to_and_from_other_formats(tmp_path, capsys):
    nib = pytest.importorskip("nibabel")
    src = tmp_path / "in.seg.nrrd"
    two_layers(src)
    vol = read_volume(src)
    # to NIfTI: one layer (--volume), voxels as labels, the voxel -> RAS affine
    assert main(["repair", str(src), str(tmp_path / "l0.nii.gz"), "--seed", "4"]) == 2
    assert "--volume N" in one_error_line(capsys.readouterr().err)
    assert main(["repair", str(src), str(tmp_path / "l0.nii.gz"), "--seed", "4",
                 "--volume", "0"]) == 0
    img = nib.load(tmp_path / "l0.nii.gz")
    np.testing.assert_allclose(img.affine, vol.affine)
    np.testing.assert_array_equal(np.asarray(img.dataobj),
                                  wc.repair_labels(vol.data[0], seed=4).image)
    # from NIfTI: a segment per label, the affine as the geometry
    assert main(["repair", str(tmp_path / "l0.nii.gz"), str(tmp_path / "back.seg.nrrd"),
                 "--seed", "4"]) == 0
    got, seg = slicer_segments(tmp_path / "back.seg.nrrd")
    assert [(n, v, layer) for _, n, _, v, layer in got] == [("Segment_1", 1, 0),
                                                            ("Segment_2", 2, 0)]
    np.testing.assert_allclose(seg["ijkToLPS"], IJK_TO_LPS)


def test_plain_nrrd_to_seg_nrrd_keeps_the_geometry(tmp_path):
    """A plain .nrrd (LPS, space directions 2*I, origin (10, 20, 30)) written as .seg.nrrd keeps
    its geometry exactly: voxel -> RAS diag(-2, -2, 2), origin (-10, -20, 30)."""
    data = np.zeros(SHAPE, np.uint8)
    data[2:6, 2:6, 2:6] = 1
    src = tmp_path / "p.nrrd"
    nrrd.write(str(src), data, {"space": "left-posterior-superior",
                                "space directions": 2 * np.eye(3),
                                "space origin": np.array([10.0, 20.0, 30.0])})
    ras = np.array([[-2.0, 0, 0, -10], [0, -2, 0, -20], [0, 0, 2, 30], [0, 0, 0, 1]])
    assert main(["repair", str(src), str(tmp_path / "o.seg.nrrd")]) == 0
    back = read_volume(tmp_path / "o.seg.nrrd")
    np.testing.assert_array_equal(back.affine, ras)
    np.testing.assert_array_equal(back.data, data)
    space, dirs, origin = header_geometry(tmp_path / "o.seg.nrrd")
    assert space == "left-posterior-superior"
    np.testing.assert_array_equal(dirs, 2 * np.eye(3))
    np.testing.assert_array_equal(origin, [10.0, 20.0, 30.0])
    # the same through write_volume, and from a RAS file
    nrrd.write(str(tmp_path / "r.nrrd"), data, {"space": "right-anterior-superior",
                                                "space directions": np.diag([-2.0, -2, 2]),
                                                "space origin": np.array([-10.0, -20, 30])})
    write_volume(tmp_path / "r.seg.nrrd", data, like=read_volume(tmp_path / "r.nrrd"))
    np.testing.assert_array_equal(read_volume(tmp_path / "r.seg.nrrd").affine, ras)


def test_spacings_only_header(tmp_path):
    """A hand-made file with 'spacings' and no orientation: the spacing is kept."""
    data = np.zeros(SHAPE, np.uint8)
    data[2:6, 2:6, 2:6] = 1
    path = tmp_path / "s.seg.nrrd"
    nrrd.write(str(path), data, {"spacings": [0.5, 0.25, 3.0], "Segment0_ID": "s",
                                 "Segment0_Name": "cube", "Segment0_LabelValue": "1",
                                 "Segment0_Layer": "0", "Segment0_Color": "1 0 0"})
    vol = read_volume(path)
    assert vol.spacing == (0.5, 0.25, 3.0)
    assert [s.name for s in vol.segments] == ["cube"]
    write_volume(tmp_path / "o.seg.nrrd", vol.data, like=vol)
    back = read_volume(tmp_path / "o.seg.nrrd")
    assert back.spacing == (0.5, 0.25, 3.0)
    np.testing.assert_array_equal(back.data, data)


def test_repair_keep_topology_reports_per_layer(tmp_path, capsys):
    src, dst = tmp_path / "in.seg.nrrd", tmp_path / "out.seg.nrrd"
    two_layers(src)
    vol = read_volume(src)
    rep = tmp_path / "r.json"
    assert main(["repair", str(src), str(dst), "--seed", "3", "--keep-topology",
                 "--report", str(rep)]) == 0
    line = capsys.readouterr().out.strip()
    entry = json.loads(rep.read_text())["files"][0]
    for k, layer in enumerate(vol.data):
        ref = wc.repair_labels(layer, seed=3, keep_topology=True)
        np.testing.assert_array_equal(read_volume(dst).data[k], ref.image)
        got = entry["layers"][k]
        assert got["keep_topology"] is True and got["unsafe"] == ref.stats.unsafe
        assert got["demotions"] == ref.stats.demotions
        breaks = ref.stats.topology_breaks
        assert {int(v): e["count"] for v, e in got["topology_breaks"].items()} == {
            int(v): len(w) for v, w in breaks.items()}
        assert f"layer {k}: " + ("no label split" if not breaks else "") in line
