"""wellcomposed.io: format round trips keep data, dtype and geometry; errors are clear; writes
are atomic and never overwrite without force."""

import os

import numpy as np
import pytest

from wellcomposed.io import Volume, VolumeError, detect_format, read_volume, write_volume

nib = pytest.importorskip("nibabel")
nrrd = pytest.importorskip("nrrd")
tifffile = pytest.importorskip("tifffile")
zarr = pytest.importorskip("zarr")

RNG = np.random.default_rng(7)
LABELS = RNG.integers(0, 4, (12, 13, 14))
AFFINE = np.array([[0.0, -2.0, 0.0, 10.0], [1.5, 0.0, 0.0, -3.0], [0.0, 0.0, 3.0, 4.0],
                   [0.0, 0.0, 0.0, 1.0]])
EXTS = [".nii", ".nii.gz", ".nrrd", ".tif", ".tiff", ".npy", ".zarr"]


def no_temporaries(directory):
    return [n for n in os.listdir(directory) if ".tmp-" in n or ".old-" in n] == []


@pytest.mark.parametrize("ext", EXTS)
@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.uint16, np.int32, np.float32])
def test_round_trip_keeps_data_and_dtype(tmp_path, ext, dtype):
    data = LABELS.astype(dtype)
    path = tmp_path / f"vol{ext}"
    write_volume(path, data)
    vol = read_volume(path)
    assert vol.data.dtype == np.dtype(dtype)
    assert vol.data.shape == data.shape
    np.testing.assert_array_equal(vol.data, data)
    # and back through ``like``
    write_volume(tmp_path / f"copy{ext}", vol.data, like=vol)
    again = read_volume(tmp_path / f"copy{ext}")
    assert again.data.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(again.data, data)
    np.testing.assert_allclose(again.spacing, vol.spacing)
    assert no_temporaries(tmp_path)


@pytest.mark.parametrize("ext", [".npy", ".zarr"])
def test_bool_round_trip(tmp_path, ext):
    data = LABELS > 1
    write_volume(tmp_path / f"m{ext}", data)
    vol = read_volume(tmp_path / f"m{ext}")
    assert vol.data.dtype == bool
    np.testing.assert_array_equal(vol.data, data)


@pytest.mark.parametrize("ext", [".nii.gz", ".nrrd", ".tif"])
def test_bool_becomes_uint8_where_unsupported(tmp_path, ext):
    write_volume(tmp_path / f"m{ext}", LABELS > 1)
    vol = read_volume(tmp_path / f"m{ext}")
    assert vol.data.dtype == np.uint8
    np.testing.assert_array_equal(vol.data, LABELS > 1)


@pytest.mark.parametrize("cls", ["Nifti1Image", "Nifti2Image"])
def test_nifti_keeps_affine_and_header(tmp_path, cls):
    img = getattr(nib, cls)(LABELS.astype(np.int16), AFFINE)
    img.header["descrip"] = b"tissue labels"
    img.header.set_xyzt_units("mm", "sec")
    img.set_qform(AFFINE, code=1)
    img.set_sform(AFFINE, code=4)
    nib.save(img, tmp_path / "in.nii.gz")
    vol = read_volume(tmp_path / "in.nii.gz")
    assert vol.spacing == (1.5, 2.0, 3.0)
    write_volume(tmp_path / "out.nii.gz", vol.data.astype(np.uint8), like=vol)
    out = nib.load(tmp_path / "out.nii.gz")
    assert type(out) is type(img)
    np.testing.assert_allclose(out.affine, AFFINE)
    assert out.header["descrip"].tobytes().rstrip(b"\0") == b"tissue labels"
    assert out.header.get_xyzt_units() == ("mm", "sec")
    assert int(out.header["qform_code"]) == 1 and int(out.header["sform_code"]) == 4
    assert out.get_data_dtype() == np.uint8
    np.testing.assert_array_equal(np.asarray(out.dataobj), LABELS)


def test_nifti_integral_float_labels_come_back_as_float(tmp_path):
    nib.save(nib.Nifti1Image(LABELS.astype(np.float32), AFFINE), tmp_path / "f.nii")
    vol = read_volume(tmp_path / "f.nii")
    assert vol.data.dtype == np.float32
    write_volume(tmp_path / "g.nii", vol.data, like=vol)
    assert nib.load(tmp_path / "g.nii").get_data_dtype() == np.float32


def test_nrrd_keeps_space_directions_origin_and_fields(tmp_path):
    header = {"space": "left-posterior-superior", "space directions": AFFINE[:3, :3].T,
              "space origin": AFFINE[:3, 3], "kinds": ["domain"] * 3,
              "my custom field": "kept"}
    nrrd.write(str(tmp_path / "in.nrrd"), LABELS.astype(np.int16), header,
               custom_field_map={"my custom field": "string"})
    vol = read_volume(tmp_path / "in.nrrd")
    np.testing.assert_allclose(vol.spacing, (1.5, 2.0, 3.0))
    write_volume(tmp_path / "out.nrrd", vol.data.astype(np.uint8), like=vol)
    data, out = nrrd.read(str(tmp_path / "out.nrrd"))
    assert data.dtype == np.uint8
    np.testing.assert_array_equal(data, LABELS)
    assert out["space"] == "left-posterior-superior"
    np.testing.assert_allclose(out["space directions"], AFFINE[:3, :3].T)
    np.testing.assert_allclose(out["space origin"], AFFINE[:3, 3])
    assert out["my custom field"] == "kept"


def test_tiff_keeps_spacing(tmp_path):
    like = Volume(LABELS, spacing=(3.0, 0.5, 0.25))
    write_volume(tmp_path / "a.tif", LABELS.astype(np.uint16), like=like)
    vol = read_volume(tmp_path / "a.tif")
    assert vol.spacing == (3.0, 0.5, 0.25)
    assert vol.data.dtype == np.uint16


def test_zarr_keeps_attrs_chunks_and_format(tmp_path):
    arr = zarr.create_array(store=str(tmp_path / "in.zarr"), shape=LABELS.shape,
                            dtype=np.int16, chunks=(4, 5, 6), zarr_format=2,
                            attributes={"spacing": [1, 2, 3], "note": {"a": 1}})
    arr[...] = LABELS
    vol = read_volume(tmp_path / "in.zarr")
    assert vol.spacing == (1.0, 2.0, 3.0)
    write_volume(tmp_path / "out.zarr", vol.data, like=vol)
    out = zarr.open_array(str(tmp_path / "out.zarr"), mode="r")
    assert dict(out.attrs) == {"spacing": [1, 2, 3], "note": {"a": 1}}
    assert out.chunks == (4, 5, 6) and out.metadata.zarr_format == 2
    assert out.dtype == np.int16
    np.testing.assert_array_equal(out[...], LABELS)


def test_zarr_group_with_array_0(tmp_path):
    group = zarr.open_group(str(tmp_path / "g.zarr"), mode="w")
    group.attrs["multiscales"] = [{"version": "0.4"}]
    group.create_array("0", shape=LABELS.shape, dtype=np.uint8)[...] = LABELS
    vol = read_volume(tmp_path / "g.zarr")
    write_volume(tmp_path / "h.zarr", vol.data, like=vol)
    out = zarr.open_group(str(tmp_path / "h.zarr"), mode="r")
    assert out.attrs["multiscales"] == [{"version": "0.4"}]
    np.testing.assert_array_equal(out["0"][...], LABELS)


def test_cross_format_keeps_spacing(tmp_path):
    nib.save(nib.Nifti1Image(LABELS.astype(np.uint8), np.diag([1.5, 2.0, 3.0, 1.0])),
             tmp_path / "a.nii.gz")
    vol = read_volume(tmp_path / "a.nii.gz")
    for ext in (".nrrd", ".tif", ".zarr"):
        write_volume(tmp_path / f"b{ext}", vol.data, like=vol)
        assert read_volume(tmp_path / f"b{ext}").spacing == (1.5, 2.0, 3.0), ext


def test_select_4d(tmp_path):
    data4 = RNG.integers(0, 3, (6, 7, 8, 2)).astype(np.uint8)
    nib.save(nib.Nifti1Image(data4, AFFINE), tmp_path / "t.nii.gz")
    vol = read_volume(tmp_path / "t.nii.gz").select(1)
    np.testing.assert_array_equal(vol.data, data4[..., 1])
    write_volume(tmp_path / "v.nii.gz", vol.data, like=vol)
    assert nib.load(tmp_path / "v.nii.gz").shape == (6, 7, 8)
    # NRRD: the non-spatial axis is found from "kinds"
    nrrd.write(str(tmp_path / "t.nrrd"), np.moveaxis(data4, 3, 0),
               {"kinds": ["list", "domain", "domain", "domain"]})
    vol = read_volume(tmp_path / "t.nrrd").select(0)
    np.testing.assert_array_equal(vol.data, data4[..., 0])
    write_volume(tmp_path / "v.nrrd", vol.data, like=vol)
    assert read_volume(tmp_path / "v.nrrd").data.shape == (6, 7, 8)
    with pytest.raises(VolumeError, match="out of range"):
        read_volume(tmp_path / "t.nrrd").select(5)


def test_detect_format():
    assert detect_format("a/b.NII.GZ") == "nifti"
    assert detect_format("x.zarr/") == "zarr"
    with pytest.raises(VolumeError, match="unknown file extension"):
        detect_format("a.mha")


@pytest.mark.parametrize("name,content", [
    ("c.nii.gz", b"garbage" * 20), ("c.nii", b"\0" * 400), ("c.nrrd", b"NRRD0004\nnonsense"),
    ("c.tif", b"garbage"), ("c.npy", b"garbage"), ("c.zarr", None),
])
def test_corrupt_files(tmp_path, name, content):
    path = tmp_path / name
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(VolumeError, match=r"cannot read|not a \.npy"):
        read_volume(path)


def test_truncated_nifti(tmp_path):
    nib.save(nib.Nifti1Image(LABELS.astype(np.uint8), AFFINE), tmp_path / "a.nii")
    raw = (tmp_path / "a.nii").read_bytes()
    (tmp_path / "b.nii").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(VolumeError, match="cannot read"):
        read_volume(tmp_path / "b.nii")


def test_missing_and_pickled(tmp_path):
    with pytest.raises(VolumeError, match="no such file"):
        read_volume(tmp_path / "missing.nii.gz")
    np.save(tmp_path / "o.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(VolumeError, match="pickled"):
        read_volume(tmp_path / "o.npy")


@pytest.mark.parametrize("ext", [".nii.gz", ".npy", ".zarr"])
def test_refuses_existing_output_unless_force(tmp_path, ext):
    path = tmp_path / f"a{ext}"
    write_volume(path, LABELS.astype(np.uint8))
    with pytest.raises(VolumeError, match="--force"):
        write_volume(path, LABELS.astype(np.uint8) + 1)
    np.testing.assert_array_equal(read_volume(path).data, LABELS)
    write_volume(path, LABELS.astype(np.uint8) + 1, force=True)
    np.testing.assert_array_equal(read_volume(path).data, LABELS + 1)
    assert no_temporaries(tmp_path)


def test_values_that_do_not_fit(tmp_path):
    with pytest.raises(VolumeError, match="do not fit"):
        write_volume(tmp_path / "a.nii.gz", LABELS * 100, dtype=np.uint8)
    assert os.listdir(tmp_path) == []
    write_volume(tmp_path / "a.nii.gz", LABELS, dtype=np.uint8)
    assert read_volume(tmp_path / "a.nii.gz").data.dtype == np.uint8


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    from wellcomposed import io

    def boom(tmp, data, like):
        with open(tmp, "wb") as f:
            f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setitem(io._WRITERS, "npy", boom)
    with pytest.raises(KeyboardInterrupt):
        write_volume(tmp_path / "a.npy", LABELS)
    assert os.listdir(tmp_path) == []


def test_written_files_have_normal_permissions(tmp_path):
    write_volume(tmp_path / "a.npy", LABELS)
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(tmp_path / "a.npy").st_mode & 0o777 == 0o666 & ~umask


# --- one volume of 4D data, streamed volumes, NIfTI scaling, durability ----------------------

DATA4 = RNG.integers(0, 5, (6, 7, 8, 4)).astype(np.int16)


def _write4(path, ext):
    if ext in (".nii", ".nii.gz"):
        nib.save(nib.Nifti1Image(DATA4, AFFINE), path)
        return DATA4, 3
    if ext.endswith(".nrrd"):  # four.nrrd: gzip; four.raw.nrrd, four.bzip2.nrrd
        encoding = ext.split(".")[1] if ext.count(".") > 1 else "gzip"
        nrrd.write(str(path), DATA4, {"encoding": encoding, "spacings": [1.0, 2.0, 3.0, np.nan],
                                      "kinds": ["domain", "domain", "domain", "list"]})
        return DATA4, 3
    moved = np.moveaxis(DATA4, 3, 0)
    if ext == ".npy":
        np.save(path, moved)
    elif ext == ".zarr":
        zarr.create_array(store=str(path), data=moved, chunks=(1, 6, 7, 8),
                          attributes={"spacing": [1.0, 2.0, 3.0, 4.0]})
    else:
        tifffile.imwrite(path, moved)
    return moved, 0


@pytest.mark.parametrize("ext", [".nii", ".nii.gz", ".npy", ".zarr", ".tif", ".nrrd", ".raw.nrrd",
                                 ".bzip2.nrrd"])
def test_read_one_volume_and_stream_volumes(tmp_path, ext):
    from wellcomposed.io import open_volume

    path = tmp_path / f"four{ext}"
    data, axis = _write4(path, ext)
    for index in (0, 2, -1):
        vol = read_volume(path, volume=index)
        expected = np.take(data, index, axis=axis)
        assert vol.data.ndim == 3 and vol.format == detect_format(path)
        np.testing.assert_array_equal(vol.data, expected)
        assert vol.data.dtype == data.dtype
        assert vol.path == str(path)
    whole = read_volume(path)
    assert len(vol.spacing) == 3
    assert vol.spacing == tuple(s for i, s in enumerate(whole.spacing) if i != axis % 4)
    if ext.startswith(".nii"):
        np.testing.assert_allclose(vol.affine, AFFINE)
    lazy = open_volume(path)
    assert lazy.shape == data.shape and lazy.dtype == data.dtype and lazy.n_volumes == 4
    got = list(lazy.volumes())
    assert len(got) == 4
    for i, v in enumerate(got):
        np.testing.assert_array_equal(v, np.take(data, i, axis=axis))
    with pytest.raises(VolumeError, match=r"--volume 4 is out of range: .* holds 4 volumes"):
        read_volume(path, volume=4)
    three = tmp_path / f"three{ext}"
    write_volume(three, LABELS.astype(np.int16))
    with pytest.raises(VolumeError, match="--volume applies to 4D data"):
        read_volume(three, volume=0)


def test_nifti_scaling_is_applied(tmp_path):
    """nibabel moves scl_slope/scl_inter into the array proxy: the reader must still see them."""
    from wellcomposed.io import open_volume

    img = nib.Nifti1Image(DATA4, AFFINE)
    img.header.set_slope_inter(0.5, 1.0)
    path = tmp_path / "scaled.nii.gz"
    nib.save(img, path)
    expected = np.asarray(nib.load(path).dataobj)  # nibabel's scaled values
    assert not np.array_equal(expected, DATA4)
    np.testing.assert_array_equal(read_volume(path).data, expected)
    np.testing.assert_array_equal(read_volume(path, volume=1).data, expected[..., 1])
    for i, v in enumerate(open_volume(path).volumes()):
        np.testing.assert_array_equal(v, expected[..., i])


def test_truncated_4d_nifti_stream_is_an_error(tmp_path):
    from wellcomposed.io import open_volume

    path = tmp_path / "cut.nii"
    nib.save(nib.Nifti1Image(DATA4, AFFINE), path)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) - DATA4[..., 0].nbytes // 2])
    with pytest.raises(VolumeError, match="truncated"):
        list(open_volume(path).volumes())


@pytest.mark.parametrize("ext", [".nii.gz", ".npy", ".zarr"])
def test_writes_are_flushed_before_the_rename(tmp_path, monkeypatch, ext):
    """fsync of the temporary (every file of a zarr tree), then rename, then its directory."""
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(a, b):
        events.append(("replace", os.fspath(b)))
        return real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    target = tmp_path / f"out{ext}"
    write_volume(target, LABELS.astype(np.uint8))
    k = events.index(("replace", str(target)))  # (zarr renames its own files too)
    before = [p for kind, p in events[:k] if kind == "fsync"]
    assert ("fsync", str(tmp_path)) not in events[:k]
    assert before and all(".tmp-" in p for p in before)
    if ext == ".zarr":
        assert any(p.endswith("zarr.json") for p in before)
    assert events[k + 1:] == [("fsync", str(tmp_path))]
    assert no_temporaries(tmp_path)


def test_write_errors_name_the_target_not_the_temporary(tmp_path, monkeypatch):
    import tempfile

    from wellcomposed import io as wio

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".out.tmp-abc.npy"))

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(VolumeError) as exc:
        write_volume(tmp_path / "out.npy", LABELS)
    message = str(exc.value)
    assert "cannot write" in message and "out.npy" in message and "Permission denied" in message
    assert ".tmp-" not in message and "fix its permissions" in message
    monkeypatch.undo()

    def full(tmp, data, like):
        with open(tmp, "wb") as f:
            f.write(b"partial")
        raise OSError(28, "No space left on device", tmp)

    monkeypatch.setitem(wio._WRITERS, "npy", full)
    with pytest.raises(VolumeError) as exc:
        write_volume(tmp_path / "out.npy", LABELS)
    assert "No space left on device" in str(exc.value) and ".tmp-" not in str(exc.value)
    assert os.listdir(tmp_path) == []


def test_staging_commits_all_or_nothing(tmp_path):
    """io.Staging (the one stage/commit loop of cli, io_slicer and mesh): outputs appear only
    when the block ends; an error or an interrupt inside it leaves no output, no temporary."""
    from wellcomposed.io import Staging, stage_volume

    a, b = tmp_path / "a.npy", tmp_path / "b.nii.gz"
    with Staging() as out:
        out.add(stage_volume(a, np.zeros((2, 3, 4), np.uint8)))
        out.add(stage_volume(b, np.ones((2, 3, 4), np.uint8)))
        assert not a.exists() and not b.exists()  # staged only
        assert len(os.listdir(tmp_path)) == 2     # the two temporaries
    assert sorted(os.listdir(tmp_path)) == ["a.npy", "b.nii.gz"]
    np.testing.assert_array_equal(read_volume(b).data, 1)
    for exc in (ValueError("boom"), KeyboardInterrupt()):  # KeyboardInterrupt: SIGTERM too
        with pytest.raises(type(exc)):
            with Staging() as out:
                out.add(stage_volume(tmp_path / "c.npy", np.zeros((2, 2, 2), np.uint8)))
                raise exc
        assert sorted(os.listdir(tmp_path)) == ["a.npy", "b.nii.gz"]
    # a commit that fails (b exists, no force) writes nothing after it and removes the rest
    with pytest.raises(VolumeError, match="exists; pass --force"):
        with Staging() as out:
            out.add(stage_volume(tmp_path / "d.npy", np.zeros((2, 2, 2), np.uint8)))
            late = stage_volume(tmp_path / "e.npy", np.zeros((2, 2, 2), np.uint8))
            out.add(stage_volume(tmp_path / "f.npy", np.zeros((2, 2, 2), np.uint8)))
            np.save(tmp_path / "f.npy", np.ones(1))  # appears while staging
            out.add(late)
    assert sorted(os.listdir(tmp_path)) == ["a.npy", "b.nii.gz", "d.npy", "f.npy"]
    np.testing.assert_array_equal(np.load(tmp_path / "f.npy"), np.ones(1))


@pytest.mark.parametrize("encoding", ["raw", "gzip", "bzip2", "ascii"])
def test_nrrd_volume_along_any_axis(tmp_path, monkeypatch, encoding):
    """--volume N of a 4D NRRD, the volume axis anywhere (kinds), big-endian, any decompressed
    chunk size (both ways of picking a volume out of the stream): the same as reading whole."""
    import wellcomposed.io as wio
    from wellcomposed.io import open_volume

    data = RNG.integers(0, 1000, (5, 6, 7, 4)).astype(">u2")
    for axis in range(4):
        moved = np.moveaxis(data, 3, axis)
        kinds = ["domain"] * 4
        kinds[axis] = "list"
        path = tmp_path / f"a{axis}.nrrd"
        nrrd.write(str(path), moved, {"encoding": encoding, "kinds": kinds, "endian": "big"})
        whole = read_volume(path)
        assert whole.volume_axis == axis
        for chunk in (7, 64, 1 << 20):  # runs longer / shorter than a chunk
            monkeypatch.setattr(wio, "_STREAM_CHUNK", chunk)
            for i in range(4):
                vol = read_volume(path, volume=i)
                expected = whole.select(i)
                np.testing.assert_array_equal(vol.data, expected.data)
                assert vol.data.shape == expected.data.shape
                assert vol.data.dtype == expected.data.dtype
                assert vol.spacing == expected.spacing
                assert {k: str(v) for k, v in vol.header.items()} == \
                    {k: str(v) for k, v in expected.header.items()}
            lazy = open_volume(path)
            got = list(lazy.volumes())
            lazy.close()
            assert len(got) == 4
            for i, v in enumerate(got):
                np.testing.assert_array_equal(v, np.take(moved, i, axis=axis))


def test_truncated_4d_nrrd_is_an_error(tmp_path):
    from wellcomposed.io import open_volume

    for encoding in ("gzip", "raw"):
        path = tmp_path / f"cut-{encoding}.nrrd"
        nrrd.write(str(path), DATA4, {"encoding": encoding,
                                      "kinds": ["domain", "domain", "domain", "list"]})
        raw = path.read_bytes()
        path.write_bytes(raw[: len(raw) * 2 // 3])
        with pytest.raises(VolumeError, match="truncated|cannot read"):
            read_volume(path, volume=3)
    with pytest.raises(VolumeError, match="truncated"):
        list(open_volume(tmp_path / "cut-gzip.nrrd").volumes())


@pytest.mark.parametrize("name, write", [
    ("raw.nrrd", lambda p, d: nrrd.write(p, d, {"encoding": "raw"})),
    ("gzip.nrrd", lambda p, d: nrrd.write(p, d, {"encoding": "gzip"})),
    ("plain.tif", lambda p, d: tifffile.imwrite(p, np.moveaxis(d, 3, 0))),
    ("zlib.tif", lambda p, d: tifffile.imwrite(p, np.moveaxis(d, 3, 0), compression="zlib")),
])
def test_one_volume_is_read_without_the_others(tmp_path, monkeypatch, name, write):
    """Peak allocations (tracemalloc, numpy's buffers included) of reading one volume of a 4D
    file stay near one volume; reading it whole, then slicing, needs the whole file."""
    import tracemalloc

    import wellcomposed.io as wio

    monkeypatch.setattr(wio, "_STREAM_CHUNK", 1 << 16)
    data = np.zeros((64, 64, 64, 16), np.uint16)
    data[8:56, 8:56, 8:56] = RNG.integers(0, 3, (48, 48, 48, 16))
    path = str(tmp_path / name)
    write(path, data)
    volume = data[..., 0].nbytes  # 512 KiB of 8 MiB

    def peak(read):
        tracemalloc.start()
        try:
            read()
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    read_volume(path, volume=0)  # imports (tifffile's zarr store) before measuring
    one = peak(lambda: read_volume(path, volume=9))
    whole = peak(lambda: read_volume(path).select(9))
    np.testing.assert_array_equal(read_volume(path, volume=9).data, data[..., 9])
    assert whole > data.nbytes
    assert one < 4 * volume, (one, volume)
