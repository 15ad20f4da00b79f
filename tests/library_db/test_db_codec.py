"""Array codec: exact round trip, little-endian bytes, validation on read."""

import numpy as np
import pytest

from library_db.codec import CodecError, decode, decode_many, encode, encode_many, float_or_none, none_to_nan


@pytest.mark.parametrize("shape", [(), (0,), (3,), (4, 2), (5, 1, 2), (2, 3, 1, 2)])
def test_round_trip_is_exact(shape):
    rng = np.random.default_rng(0)
    a = rng.standard_normal(shape)
    data, s = encode(a)
    assert s == list(shape)
    b = decode(data, s)
    assert b.shape == a.shape and b.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    b[...] = 1.0  # writeable copy, not a view of the blob


def test_bytes_are_little_endian_float64():
    data, shape = encode(np.array([1.0, -2.5]))
    assert data == np.array([1.0, -2.5], dtype="<f8").tobytes()
    # a big-endian input is converted, not stored raw
    data_be, _ = encode(np.array([1.0, -2.5], dtype=">f8"))
    assert data_be == data


def test_special_values_and_ints_survive():
    a = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-308])
    np.testing.assert_array_equal(decode(*encode(a)), a)
    np.testing.assert_array_equal(decode(*encode(np.arange(4))), np.arange(4.0))


def test_non_contiguous_input():
    a = np.arange(12.0).reshape(3, 4).T  # Fortran-ordered view
    np.testing.assert_array_equal(decode(*encode(a)), a)


def test_wrong_length_is_rejected():
    data, shape = encode(np.zeros((3, 2)))
    with pytest.raises(CodecError, match=r"traj\.u: stored 40 bytes but shape \[3, 2\] needs 48"):
        decode(data[:-8], shape, "traj.u")
    with pytest.raises(CodecError, match="needs 64"):
        decode(data, [4, 2])


@pytest.mark.parametrize("bad", [None, "3", [3.0], [-1], [True], {"a": 1}])
def test_malformed_shape_is_rejected(bad):
    with pytest.raises(CodecError, match="shape"):
        decode(b"", bad)


def test_missing_data_and_bad_dtype():
    with pytest.raises(CodecError, match="no data"):
        decode(None, [1], "x0")
    with pytest.raises(CodecError, match="real numeric"):
        encode(np.array(["a"]))
    with pytest.raises(CodecError, match="real numeric"):
        encode(np.array([1 + 2j]))


def test_many_round_trip_with_different_widths():
    parts = [np.random.default_rng(1).standard_normal((7, n)) for n in (2, 4, 6)]
    data, shapes = encode_many(parts)
    assert shapes == [[7, 2], [7, 4], [7, 6]]
    out = decode_many(data, shapes)
    for a, b in zip(parts, out):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(CodecError, match="need"):
        decode_many(data + b"\0" * 8, shapes)
    with pytest.raises(CodecError, match="list of shapes"):
        decode_many(data, "[[7,2]]")


def test_scalar_helpers():
    assert float_or_none(float("nan")) is None and float_or_none(float("inf")) is None
    assert float_or_none(2) == 2.0 and float_or_none(None) is None
    assert np.isnan(none_to_nan(None)) and none_to_nan(1) == 1.0
