"""The one label-table parser/writer (wellcomposed.labeltable), round trips and refusals."""

import pytest

from wellcomposed.data import load_parcellation
from wellcomposed.labeltable import find_label_table, read_label_table, write_label_table


@pytest.mark.parametrize("fmt", ["tsv", "freesurfer"])
def test_round_trip_of_a_parcellation_table(tmp_path, fmt):
    _, _, table = load_parcellation(84)
    path = tmp_path / ("atlas.tsv" if fmt == "tsv" else "atlas_LUT.txt")
    write_label_table(table, path, format=fmt)
    back = read_label_table(path)
    assert back.names == table.names
    assert back.format == fmt
    for v, c in table.colors.items():  # 8 bits per channel
        if v != 0 or fmt == "tsv":
            assert max(abs(a - b) for a, b in zip(back.colors[v][:3], c[:3])) <= 0.5 / 255
    img = tmp_path / "atlas.nii.gz"
    img.write_bytes(b"")
    assert find_label_table(img) == str(path)


def test_write_refuses_to_overwrite_and_leaves_no_temp(tmp_path):
    _, _, table = load_parcellation(4)
    path = tmp_path / "t.tsv"
    path.write_text("keep me")
    with pytest.raises(FileExistsError, match="force=True"):
        write_label_table(table, path)
    assert path.read_text() == "keep me"
    write_label_table(table, path, force=True)
    assert read_label_table(path).names == table.names
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.tsv"]


def test_bad_tables_give_one_clear_error(tmp_path):
    p = tmp_path / "x.tsv"
    p.write_text("value\tlabel\n1\ta\n")
    with pytest.raises(ValueError, match="'index' and 'name' columns"):
        read_label_table(p)
    p.write_text("1 name 1 2\n")
    with pytest.raises(ValueError, match="FreeSurfer LUT line"):
        read_label_table(p)
    p = tmp_path / "y.txt"
    p.write_text('# ITK-SNAP\n0 0 0 0 0 0 0 "Clear Label"\n1 255 0 x 1 1 1 "bad colour"\n')
    with pytest.raises(ValueError, match=r"y\.txt, line 3: expected an ITK-SNAP label line "
                                         r"'IDX R G B A VIS MSH \"LABEL\"', got '1 255 0 x"):
        read_label_table(p)
    p.write_text('0 Unknown 0 0 0 0\n17 Left-Hippocampus 220 216 20 0\nx y 1 2 3 0\n')
    with pytest.raises(ValueError, match=r"line 3: expected a FreeSurfer LUT line 'index name "
                                         r"R G B A', got 'x y 1 2 3 0'"):
        read_label_table(p)
    p.write_text('0 Unknown 0 0 0 0\n17 Left-Hippocampus 220 216 20 0\n1 0 0 255 1 1 1 "a b"\n')
    t = read_label_table(p)  # line kinds may mix; the first decides the format's name
    assert t.format == "freesurfer" and t.names == {0: "Unknown", 17: "Left-Hippocampus",
                                                    1: "a b"}
    assert t.colors[1] == (0.0, 0.0, 1.0, 1.0)
