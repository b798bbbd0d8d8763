import numpy as np
import pyarrow as pa
import pytest

from drops_core.errors import InputError
from drops_core.io import read_exr, read_image, read_mask, read_table, write_exr, write_png, write_table
from drops_core.io.exr import read_exr_channels


def test_exr_float32_roundtrip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    a = (rng.standard_normal((17, 23, 5)) * 1e3).astype(np.float32)
    a[0, 0, 0] = 1e-30
    write_exr(tmp_path / "a.exr", a, channels=("a", "b", "c", "d", "e"))
    b, names = read_exr_channels(tmp_path / "a.exr")
    assert b.dtype == np.float32 and b.shape == a.shape
    assert np.array_equal(a, b)
    assert names == ("a", "b", "c", "d", "e")


def test_exr_single_channel_and_half(tmp_path):
    d = np.linspace(0, 3, 12, dtype=np.float32).reshape(3, 4)
    write_exr(tmp_path / "d.exr", d)
    assert np.array_equal(read_exr(tmp_path / "d.exr"), d)
    write_exr(tmp_path / "h.exr", d, half=True)
    assert np.array_equal(read_exr(tmp_path / "h.exr"), d.astype(np.float16).astype(np.float32))


def test_parquet_roundtrip_is_exact(tmp_path):
    schema = pa.schema(
        [
            ("i", pa.int32()),
            ("x", pa.float64()),
            ("f", pa.float32()),
            ("s", pa.string()),
            ("l", pa.list_(pa.float64())),
            ("b", pa.bool_()),
        ]
    )
    cols = {
        "i": [1, -2],
        "x": [np.pi, 1e-300],
        "f": [np.float32(0.1), np.float32(-3)],
        "s": ["a", None],
        "l": [[1.0, 2.0], [3.0]],
        "b": [True, False],
    }
    write_table(tmp_path / "t.parquet", cols, schema)
    t = read_table(tmp_path / "t.parquet")
    assert t.schema == schema
    assert t.to_pydict() == pa.table(cols, schema=schema).to_pydict()


def test_png_roundtrip_and_mask(tmp_path):
    img = np.random.default_rng(0).integers(0, 255, (8, 9, 3), dtype=np.uint8)
    write_png(tmp_path / "i.png", img)
    assert np.array_equal(read_image(tmp_path / "i.png"), img)
    m = np.zeros((8, 9), bool)
    m[2:5, 3:7] = True
    write_png(tmp_path / "m.png", m)
    assert np.array_equal(read_mask(tmp_path / "m.png"), m)


def test_readers_name_the_bad_file(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(InputError, match="bad.png"):
        read_image(bad)
    with pytest.raises(InputError, match="missing.exr"):
        read_exr(tmp_path / "missing.exr")
    (tmp_path / "t.parquet").write_bytes(b"garbage")
    with pytest.raises(InputError, match="t.parquet"):
        read_table(tmp_path / "t.parquet")


def test_exr_many_unnamed_channels_keep_order(tmp_path):
    a = np.random.default_rng(2).standard_normal((4, 5, 40)).astype(np.float32)
    write_exr(tmp_path / "g.exr", a)
    assert np.array_equal(read_exr(tmp_path / "g.exr"), a)
