"""The Python boundary (issue 29): every array layout and dtype either registers exactly as the
C-contiguous float64 array of the same values does, or raises a typed error that names the array and
the problem. Never a crash or a Rust panic."""

from __future__ import annotations

import re

import numpy as np
import pytest

import biequi
from conftest import assert_same_result


def unaligned(x: np.ndarray) -> np.ndarray:
    buf = bytearray(x.nbytes + 1)
    buf[1:] = x.tobytes()
    a = np.frombuffer(buf, dtype=x.dtype, offset=1).reshape(x.shape)
    assert not a.flags.aligned
    return a


def read_only(x: np.ndarray) -> np.ndarray:
    a = x.copy()
    a.setflags(write=False)
    return a


# name: (the input as a caller might hold it, the float64 values it stands for)
VARIANTS = {
    "fortran order": lambda x: (np.asfortranarray(x), x),
    "strided columns": lambda x: (np.repeat(x, 2, axis=1)[:, ::2], x),
    "strided rows": lambda x: (np.repeat(x, 2, axis=0)[::2], x),
    "negative strides": lambda x: (x[::-1], np.ascontiguousarray(x[::-1])),
    "read-only": lambda x: (read_only(x), x),
    "unaligned": lambda x: (unaligned(x), x),
    "big-endian float64": lambda x: (x.astype(">f8"), x),
    "big-endian float32": lambda x: (x.astype(">f4"), x.astype(np.float32).astype(np.float64)),
    "float32": lambda x: (x.astype(np.float32), x.astype(np.float32).astype(np.float64)),
    "fortran float32": lambda x: (np.asfortranarray(x, dtype=np.float32), x.astype(np.float32).astype(np.float64)),
    "float16": lambda x: (x.astype(np.float16), x.astype(np.float16).astype(np.float64)),
    "longdouble": lambda x: (x.astype(np.longdouble), x),
    "nested lists": lambda x: (x.tolist(), x),
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_layouts_and_dtypes_register_like_float64(registrar, golden, variant):
    x, y = golden["ref.points"], golden["src.points"]
    held, values = VARIANTS[variant](x)
    assert_same_result(registrar.register(held, y), registrar.register(values, y))
    assert_same_result(registrar.register(y, held), registrar.register(y, values))


@pytest.mark.parametrize("dtype", [np.int16, np.int32, np.int64, np.uint16, np.uint32])
def test_integer_coordinates_register_like_float64(tiny_path, golden, dtype):
    # Millimetres as integers (positive, so unsigned types hold them too); the voxel size in the same units.
    reg = biequi.Registrar(tiny_path, threads=2, max_points=0, refine_iterations=0, voxel_size=25.0)
    x, y = (np.round(golden[k] * 1000) + 5000 for k in ("ref.points", "src.points"))
    assert_same_result(reg.register(x.astype(dtype), y.astype(dtype)), reg.register(x, y))


SIDES = ["reference", "source"]


def call(registrar, good, bad, side):
    return registrar.register(bad, good) if side == "reference" else registrar.register(good, bad)


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize(
    "bad, error, needle",
    [
        (np.zeros((5, 2)), biequi.InputError, "must be an (N, 3) array of coordinates, got shape (5, 2) dtype float64"),
        (np.zeros(6), biequi.InputError, "got shape (6,) dtype float64"),
        (np.zeros(0), biequi.InputError, "got shape (0,) dtype float64"),
        (np.zeros((2, 3, 3)), biequi.InputError, "got shape (2, 3, 3)"),
        (np.zeros((100, 4)), biequi.InputError, "got shape (100, 4) dtype float64; if the first three columns are x, y, z, pass {side}[:, :3]"),
        (np.zeros((3, 100), dtype=np.float32), biequi.InputError, "got shape (3, 100) dtype float32; it looks transposed: pass {side}.T"),
        ([[1.0, 2.0, 3.0], [4.0, 5.0]], biequi.InputError, "must be an (N, 3) array of coordinates, got list"),
        (np.zeros((0, 3)), biequi.InputError, "the {side} cloud is empty"),
        (np.zeros((10, 3), dtype=bool), biequi.InputTypeError, "must hold real numbers (float or integer), got shape (10, 3) dtype bool"),
        (np.zeros((10, 3), dtype=np.complex128), biequi.InputTypeError, "dtype complex128"),
        (np.full((10, 3), "1.0"), biequi.InputTypeError, "dtype <U3"),
        (np.empty((10, 3), dtype=object), biequi.InputTypeError, "dtype object"),
        ({"x": 1.0}, biequi.InputTypeError, "dtype object"),
        ("ref.ply", biequi.InputTypeError, "got str (read files with biequi.read_point_cloud"),
        (b"\x00" * 24, biequi.InputTypeError, "got bytes"),
        (None, biequi.InputTypeError, "must be an (N, 3) array of coordinates, got NoneType"),
    ],
)
def test_wrong_shapes_and_types_name_the_array(registrar, golden, side, bad, error, needle):
    with pytest.raises(error) as e:
        call(registrar, golden["ref.points"], bad, side)
    msg = str(e.value)
    assert needle.format(side=side) in msg and side in msg, msg
    assert isinstance(e.value, ValueError)
    assert isinstance(e.value, TypeError) == (error is biequi.InputTypeError)


@pytest.mark.parametrize("variant", ["float32", "big-endian float32", "fortran order", "nested lists"])
def test_nan_is_found_through_any_layout(registrar, golden, variant):
    x = golden["ref.points"].copy()
    x[1234, 2] = np.nan
    held, _ = VARIANTS[variant](x)
    with pytest.raises(biequi.InputError, match="the source cloud has a non-finite coordinate at point 1234"):
        registrar.register(golden["ref.points"], held)


def test_huge_cloud_registers(tiny_path, golden):
    # A million points (the golden cloud 500 times, jittered): thinned to the training density, then a
    # proper rigid transform.
    reg = biequi.Registrar(tiny_path, threads=2)
    rng = np.random.default_rng(0)
    x = np.tile(golden["ref.points"], (500, 1))
    x += rng.normal(scale=1e-3, size=x.shape)
    r = reg.register(x, golden["src.points"])
    rot = r.transform[:3, :3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    assert r.correspondences[:, 0].max() < len(x)


@pytest.mark.parametrize("side", SIDES)
def test_huge_broadcast_view_is_a_memory_error(registrar, golden, side):
    # 2**40 rows that are one point in memory: the copy the engine needs cannot be made.
    huge = np.broadcast_to(golden["ref.points"][:1], (2**40, 3))
    with pytest.raises(MemoryError, match=f"{side}: no memory for a contiguous float64 copy of the shape \\(1099511627776, 3\\)"):
        call(registrar, golden["ref.points"], huge, side)


@pytest.mark.parametrize("scale", [1e-300, 1e150, 1e300])
def test_extreme_coordinates_are_typed_errors_or_results(registrar, golden, scale):
    x, y = golden["ref.points"] * scale, golden["src.points"] * scale
    try:
        r = registrar.register(x, y)
    except (biequi.InputError, biequi.RegistrationError) as e:
        assert "internal error" not in str(e)
    else:
        assert np.isfinite(r.transform).all()


def test_the_native_module_refuses_what_it_cannot_read_in_place(tiny_path, golden):
    # The facade copies every other layout; the native half itself never slices strided, unaligned or
    # byte-swapped memory.
    native = biequi._biequi.Registrar(str(tiny_path), max_points=0, refine_iterations=0)
    x = golden["ref.points"]
    for bad, needle in [
        (np.asfortranarray(x), "C-contiguous and aligned"),
        (unaligned(x), "C-contiguous and aligned"),
        (x.astype(">f8"), "native-endian float32 or float64"),
        (x.astype(np.float16), "native-endian float32 or float64"),
        (x.tolist(), "an (N, 3) numpy array, got an object of type list"),
    ]:
        with pytest.raises(biequi.InputError, match=re.escape(f"source must be {needle}")):
            native.register(x, bad)
