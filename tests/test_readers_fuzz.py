"""Property-based fuzzing of every file reader of ``pointfusion.data`` (issue 14): for random bytes, and for valid
files with bytes flipped, inserted or cut off, a reader returns a clean result or raises ``DataFormatError``,
never another exception, and never hangs (every example has a deadline; sizes are bounded, so each test takes a
few seconds)."""
from __future__ import annotations

import io
import json
import tempfile
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from pointfusion import data as pd  # noqa: E402
from pointfusion.data import DataFormatError  # noqa: E402

FUZZ = settings(max_examples=200, deadline=timedelta(seconds=5), derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@st.composite
def mutated(draw, valid: bytes):
    """``valid`` with up to 8 random edits (flip a byte, insert bytes, delete a range) and maybe truncated."""
    b = bytearray(valid)
    for _ in range(draw(st.integers(0, 8))):
        if not b:
            break
        op, at = draw(st.sampled_from(["flip", "insert", "delete"])), draw(st.integers(0, len(b) - 1))
        if op == "flip":
            b[at] = draw(st.integers(0, 255))
        elif op == "insert":
            b[at:at] = draw(st.binary(min_size=1, max_size=8))
        else:
            del b[at:at + draw(st.integers(1, 16))]
    if draw(st.booleans()):
        b = b[:draw(st.integers(0, len(b)))]
    return bytes(b)


def inputs(valid: bytes):
    return st.one_of(st.binary(max_size=512), mutated(valid))


def _write(name: str, content: bytes) -> Path:
    d = Path(tempfile.mkdtemp(prefix="pf_fuzz_"))
    (d / name).write_bytes(content)
    return d / name


def _clean_or_format_error(fn, *args, **kw):
    try:
        return fn(*args, **kw)
    except DataFormatError:
        return None


# ---- valid seeds ------------------------------------------------------------------------------------------------
def _png16() -> bytes:
    from PIL import Image

    bio = io.BytesIO()
    a = (np.arange(48, dtype=np.uint16).reshape(6, 8) * 1000)
    a[0, 0] = 65535
    Image.fromarray(a).save(bio, format="PNG")
    return bio.getvalue()


def _ply(binary: bool) -> bytes:
    p = Path(tempfile.mkdtemp(prefix="pf_fuzz_")) / "p.ply"
    pd.write_ply(p, np.array([[0.1, 0.2, 1.0], [0.5, -0.2, 2.0], [0.0, 0.0, 3.0]], np.float32),
                 colors=np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8), binary=binary)
    return p.read_bytes()


CALIB = ("P0: 7.0e+02 0 6.0e+02 0 0 7.0e+02 1.8e+02 0 0 0 1 0\n"
         "P2: 7.0e+02 0 6.0e+02 4.5e+01 0 7.0e+02 1.8e+02 -0.3 0 0 1 4.9e-03\n"
         "R0_rect: 1 0 0 0 1 0 0 0 1\n"
         "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n").encode()


# ---- the readers --------------------------------------------------------------------------------------------------
@FUZZ
@given(content=inputs(_png16()))
def test_fuzz_read_depth_png(content):
    p = _write("d.png", content)
    d = _clean_or_format_error(pd.read_depth, p, 1000.0, max_depth=50.0)
    if d is not None:
        assert d.dtype == np.float32 and d.ndim == 2 and np.isfinite(d).all() and (d >= 0).all()
        assert d.max() <= 50.0


@FUZZ
@given(content=inputs(_png16()))
def test_fuzz_read_rgb(content):
    rgb = _clean_or_format_error(pd.read_rgb, _write("c.png", content))
    if rgb is not None:
        assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3


def _npy() -> bytes:
    bio = io.BytesIO()
    np.save(bio, np.linspace(0, 5, 24, dtype=np.float32).reshape(4, 6))
    return bio.getvalue()


@FUZZ
@given(content=inputs(_npy()))
def test_fuzz_read_depth_npy(content):
    d = _clean_or_format_error(pd.read_depth, _write("d.npy", content), 1.0)
    if d is not None:
        assert d.dtype == np.float32 and d.ndim == 2 and np.isfinite(d).all() and (d >= 0).all()


@FUZZ
@given(content=st.one_of(inputs(_ply(True)), inputs(_ply(False))))
def test_fuzz_read_ply(content):
    cloud = _clean_or_format_error(pd.read_ply, _write("p.ply", content))
    if cloud is not None:
        assert cloud.points.dtype == np.float32 and cloud.points.ndim == 2 and cloud.points.shape[1] == 3


@FUZZ
@given(content=inputs(np.arange(32, dtype="<f4").tobytes()))
def test_fuzz_read_velodyne_bin(content):
    pts = _clean_or_format_error(pd.read_velodyne_bin, _write("s.bin", content))
    if pts is not None:
        assert pts.dtype == np.float32 and pts.shape[1] == 4


@FUZZ
@given(content=st.one_of(inputs(CALIB), st.text(max_size=300).map(str.encode)))
def test_fuzz_read_kitti_calib_and_use_it(content):
    calib = _clean_or_format_error(pd.read_kitti_calib, _write("c.txt", content))
    if calib is not None:
        assert all(isinstance(v, np.ndarray) for v in calib.values())
        pts = _clean_or_format_error(pd.velodyne_to_camera, np.ones((3, 4), np.float32), calib)
        assert pts is None or pts.shape == (3, 3)


def _colmap_files(binary: bool) -> dict:
    from data_cases import colmap_model

    d = Path(tempfile.mkdtemp(prefix="pf_fuzz_"))
    pd.write_colmap_model(d, colmap_model()[0], binary=binary)
    return {p.name: p.read_bytes() for p in d.iterdir()}


@pytest.mark.parametrize("binary", [False, True], ids=["txt", "bin"])
def test_fuzz_read_colmap_model(binary):
    import sys
    sys.path.insert(0, str(Path(__file__).parent))
    files = _colmap_files(binary)

    @FUZZ
    @given(which=st.sampled_from(sorted(files)), data=st.data())
    def run(which, data):
        content = data.draw(inputs(files[which]))
        d = Path(tempfile.mkdtemp(prefix="pf_fuzz_"))
        for name, b in files.items():
            (d / name).write_bytes(content if name == which else b)
        model = _clean_or_format_error(pd.read_colmap_model, d)
        if model is not None:
            for iid in model.images:
                view = _clean_or_format_error(pd.colmap_image_points, model, iid)
                assert view is None or (view.points.ndim == 2 and view.points.shape[1] == 3)

    run()


def _h5() -> bytes:
    pytest.importorskip("h5py")
    p = Path(tempfile.mkdtemp(prefix="pf_fuzz_")) / "f.h5"
    pd.write_nyu_h5(p, np.zeros((4, 6, 3), np.uint8), np.ones((4, 6), np.float32))
    return p.read_bytes()


def test_fuzz_read_nyu_h5():
    valid = _h5()

    @FUZZ
    @given(content=inputs(valid))
    def run(content):
        out = _clean_or_format_error(pd.read_nyu_h5, _write("f.h5", content))
        if out is not None:
            rgb, depth = out
            assert rgb.dtype == np.uint8 and rgb.shape[:2] == depth.shape and np.isfinite(depth).all()

    run()


_JSON = st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
                     lambda c: st.lists(c, max_size=10) | st.dictionaries(
                         st.sampled_from(["fx", "fy", "cx", "cy", "K", "ppx", "intrinsics", "x"]), c, max_size=6),
                     max_leaves=20)


@FUZZ
@given(content=st.one_of(inputs(b"525 525 319.5 239.5"), inputs(json.dumps({"fx": 1, "fy": 2, "cx": 3, "cy": 4}).encode()),  # noqa: E501 (one message or literal, kept greppable)
                         _JSON.map(lambda v: json.dumps(v).encode()), st.text(max_size=200).map(str.encode)),
       suffix=st.sampled_from([".txt", ".json"]))
def test_fuzz_read_intrinsics(content, suffix):
    K = _clean_or_format_error(pd.read_intrinsics, _write("K" + suffix, content))
    if K is not None:
        assert K.shape == (3, 3) and np.isfinite(K).all() and K[0, 0] > 0


ASSOC = b"# comment\n1.0 rgb/1.png 1.01 depth/1.png\n2.0 rgb/2.png 2.02 depth/2.png\n"


@FUZZ
@given(content=st.one_of(inputs(ASSOC), st.text(max_size=200).map(str.encode)))
def test_fuzz_read_tum_lists(content):
    rows = _clean_or_format_error(pd.read_associations, _write("associations.txt", content))
    assert rows is None or all(len(r) == 4 for r in rows)
    rows = _clean_or_format_error(pd.read_tum_list, _write("rgb.txt", content))
    assert rows is None or all(len(r) == 2 for r in rows)
