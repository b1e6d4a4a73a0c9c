"""The C formatter of the results CSVs (``cosim/csv_format.c``, Ryu's digits in Python's
layout) against Python's own ``repr(float)``: every cell the same bytes, on millions of
doubles chosen where a formatter goes wrong, and on the real CSVs of every variant."""

import csv
import io
import math
import struct

import numpy as np
import pytest

import cosim.system
from cosim import csv_format
from cosim.csv_format import format_repr, format_rows
from cosim.results import CsvWriter, Results
from experiments.runs import stream_system

pytestmark = pytest.mark.skipif(csv_format.library() is None,
                                reason=f"no C formatter here: {csv_format.unavailable()}")


def assert_repr(values):
    """Each double of ``values`` as the C formatter writes it is ``repr`` of it."""
    x = np.ascontiguousarray(values, dtype=np.float64).ravel()
    got = format_repr(x)
    want = [repr(v) for v in x.tolist()]
    assert len(got) == len(want)
    if got != want:
        bad = [(struct.pack("<d", v).hex(), g, w) for v, g, w in zip(x.tolist(), got, want) if g != w]
        pytest.fail(f"{len(bad)} of {len(want)} differ, e.g. (bits, C, repr): {bad[:5]}")


def bits(u):
    return np.asarray(u, dtype=np.uint64).view(np.float64)


def test_random_bit_patterns():
    """Two million doubles of uniformly random bits: every exponent and sign, NaNs with
    payloads, infinities and subnormals among them."""
    rng = np.random.default_rng(2828)
    assert_repr(bits(rng.integers(0, 2 ** 64, size=2_000_000, dtype=np.uint64)))


def test_every_exponent_and_the_subnormals():
    """Random mantissas under each of the 2048 exponent fields, both signs; the extreme
    mantissas of each field; and subnormals of every bit length."""
    rng = np.random.default_rng(31)
    e = np.repeat(np.arange(2048, dtype=np.uint64), 300)
    m = rng.integers(0, 2 ** 52, size=e.size, dtype=np.uint64)
    m[::300] = 0
    m[1::300] = 2 ** 52 - 1
    m[2::300] = 1
    s = rng.integers(0, 2, size=e.size, dtype=np.uint64)
    assert_repr(bits((s << np.uint64(63)) | (e << np.uint64(52)) | m))
    sub = np.array([1 << k for k in range(52)] + [(1 << k) - 1 for k in range(1, 53)], dtype=np.uint64)
    assert_repr(bits(np.concatenate([sub, sub + rng.integers(0, 2 ** 20, size=sub.size, dtype=np.uint64)])))


def test_powers_of_ten_and_their_neighbours():
    """10^k for every k a double reaches, the doubles on either side and a few more."""
    p = np.array([float(f"1e{k}") for k in range(-323, 309)])
    near, up, down = [p], p, p
    for _ in range(3):
        up, down = np.nextafter(up, np.inf), np.nextafter(down, -np.inf)
        near += [up, down]
    x = np.concatenate(near)
    with np.errstate(over="ignore"):
        assert_repr(np.concatenate([x, -x, 2 * x, 5 * x, 3 * x]))


def test_the_fixed_and_exponential_boundaries():
    """Python writes fixed notation for 1e-4 <= |x| < 1e16: the doubles around both ends,
    and around 2^53 and the integers above it."""
    xs = []
    for edge in (1e16, 1e-4, 2.0 ** 53, 1e15, 1e17, 1e-5, 1e-3):
        x = np.full(2001, edge)
        for i in range(1, 1001):
            x[1000 + i] = np.nextafter(x[1000 + i - 1], np.inf)
            x[1000 - i] = np.nextafter(x[1000 - i + 1], -np.inf)
        xs.append(x)
    x = np.concatenate(xs)
    assert_repr(np.concatenate([x, -x]))


def test_integers_and_halves():
    """Integers (of every size up to 2^64 and their multiples of powers of ten), and the
    numbers halfway between two integers, which print exactly."""
    rng = np.random.default_rng(5)
    k = rng.integers(0, 64, size=200_000)
    n = (rng.integers(0, 2 ** 62, size=k.size, dtype=np.uint64) >> (62 - np.minimum(k, 62)).astype(np.uint64))
    x = n.astype(np.float64)
    tens = x[:50_000] * 10.0 ** rng.integers(0, 290, size=50_000)
    halves = (rng.integers(0, 2 ** 52, size=50_000).astype(np.float64) + 0.5)
    assert_repr(np.concatenate([x, tens, halves, np.arange(-5000.0, 5000.0)]))


def test_ties_and_short_decimals():
    """Exact ties: an odd mantissa times 2^-2 between 2^50 and 2^51 ends in .25 or .75, one
    digit more than the shortest needs, at exactly half of its last unit, so repr
    rounds it to the even digit (1125899906842624.25 -> ...624.2); the test counts them
    with exact decimals. Odd mantissas under every negative power of two (exact
    expansions ending in 5). Decimals of few digits at every scale (0.3, 1.7e-200: the
    shortest digits must be exactly those)."""
    from decimal import Decimal
    rng = np.random.default_rng(7)
    m = rng.integers(2 ** 52, 2 ** 53, size=200_000, dtype=np.int64) | 1
    quarter = m.astype(np.float64) * 0.25
    ties = 0
    for v in quarter[:5000].tolist():
        d = Decimal(repr(v))
        ties += abs(d - Decimal(v)) * 2 == Decimal((0, (1,), d.as_tuple().exponent))
    assert ties == 5000
    k = rng.integers(1, 1075, size=200_000)
    odd = np.ldexp((m | 1).astype(np.float64), -k)
    digits = rng.integers(1, 10 ** 6, size=100_000)
    scale = rng.integers(-320, 300, size=digits.size)
    short = [float(f"{d}e{s}") for d, s in zip(digits.tolist(), scale.tolist())]
    assert_repr(np.concatenate([quarter, odd, short, [0.1, 0.2, 0.3, 2.0 / 3.0, math.pi, math.e]]))


def test_the_special_values():
    nan_neg = struct.unpack("<d", struct.pack("<Q", 0xFFF8000000000001))[0]
    specials = [0.0, -0.0, math.nan, -math.nan, nan_neg, math.inf, -math.inf, 5e-324, -5e-324,
                2.2250738585072014e-308, 2.225073858507201e-308, 1.7976931348623157e308,
                -1.7976931348623157e308, 1.0, -1.0, 0.5, 100.0, 1e16, 9999999999999998.0,
                1e-4, 9.999999999999999e-05, 1e22, 1e23, 123456789012345680.0]
    assert_repr(specials)
    assert format_repr([1e16, 1e-5, 5e-324, -0.0, 100.0]) == ["1e+16", "1e-05", "5e-324", "-0.0", "100.0"]


def csv_writer_bytes(rows):
    out = io.StringIO(newline="")
    csv.writer(out).writerows([repr(v) for v in row] for row in rows.tolist())
    return out.getvalue().encode()


def test_format_rows_is_csv_writer_of_repr():
    """A table (any stride) as ``csv.writer`` over ``repr`` writes it, and the same through
    the fallback path (``native=False``)."""
    rng = np.random.default_rng(3)
    table = rng.standard_normal((300, 20)) * 10.0 ** rng.integers(-30, 30, (300, 20))
    table[5, 3], table[7, 0], table[9, 9] = math.nan, -math.inf, -0.0
    for rows in (table, table[::3, 1:7], table[:0], np.asfortranarray(table)):
        want = csv_writer_bytes(rows)
        assert format_rows(rows) == want
        assert format_rows(rows, native=False) == want
    with pytest.raises(ValueError, match="2-d"):
        format_rows(np.zeros(3))


def test_the_longest_cells_stay_inside_the_capacity():
    """A cell's fixed-size copies write up to 33 bytes from its start (``NNHFC_SLACK`` covers
    the last): a block of the longest cells, the last of them the one that writes furthest
    (17 digits, 16 before the point), in a buffer of exactly ``nnhfc_csv_capacity`` bytes,
    writes the CSV of ``repr`` and not one byte after the capacity."""
    import ctypes

    lib = csv_format.library()
    lib.nnhfc_csv_capacity.restype = ctypes.c_int64
    lib.nnhfc_csv_capacity.argtypes = [ctypes.c_int64, ctypes.c_int64]
    rows = np.full((3, 4), -2.2250738585072014e-308)            # 24 bytes, the longest
    rows[-1, -1] = 1234567890123456.7
    cap = lib.nnhfc_csv_capacity(*rows.shape)
    assert cap == rows.shape[0] * (rows.shape[1] * (csv_format.CELL_MAX + 1) + 2) + csv_format.SLACK
    guard = 64
    buf = ctypes.create_string_buffer(b"\xaa" * (cap + guard), cap + guard)
    written = lib.nnhfc_csv_rows(rows.ctypes.data, 3, 4, 4, buf, cap)
    assert buf.raw[:written] == csv_writer_bytes(rows)
    assert buf.raw[cap:] == b"\xaa" * guard
    assert lib.nnhfc_csv_rows(rows.ctypes.data, 3, 4, 4, buf, cap - 1) == -1


@pytest.mark.parametrize("variant", ["SystemStructure", "IdealSensing", "CompliantWall", "ThreeLinkWall",
                                     "TwoLinkCircle"])
def test_the_csv_of_every_variant_is_the_repr_one(dist, tmp_path, monkeypatch, variant):
    """One run of each variant (2 s, a window of 300 points) into two writers, one in C
    and one with ``repr``: the same bytes; and a whole run's :meth:`Results.to_csv` too."""
    monkeypatch.setattr(cosim.system, "WINDOW", 300)
    fast, slow = CsvWriter(tmp_path / "c.csv"), CsvWriter(tmp_path / "repr.csv", native=False)
    sparse = CsvWriter(tmp_path / "every7.csv", every=7)
    stream_system(dist / f"HybridForceControl.ssp:{variant}", stop=2.0, sinks=[fast, slow, sparse])
    for w in (fast, slow, sparse):
        w.close()
    data = (tmp_path / "repr.csv").read_bytes()
    assert (tmp_path / "c.csv").read_bytes() == data
    assert data.count(b"\r\n") == 2002
    table = Results.from_csv(tmp_path / "repr.csv")
    k = np.arange(len(table.data))
    every7 = csv_writer_bytes(table.data[(k % 7 == 0) | (k == len(k) - 1)])
    assert (tmp_path / "every7.csv").read_bytes() == data.split(b"\r\n", 1)[0] + b"\r\n" + every7
    table.to_csv(tmp_path / "whole.csv")
    assert (tmp_path / "whole.csv").read_bytes() == data


def test_without_a_c_compiler_the_writer_formats_with_repr(tmp_path, monkeypatch):
    """No compiler (``CC`` names none): the formatter says why, and a CsvWriter writes the
    bytes of the C formatter with ``repr``."""
    rng = np.random.default_rng(11)
    rows = rng.standard_normal((50, 6)) * 1e-5
    want = format_rows(rows)
    monkeypatch.setattr(csv_format, "_lib", None)
    monkeypatch.setattr(csv_format, "_why", None)
    monkeypatch.setenv("CC", "no-such-compiler-nnhfc")
    assert csv_format.library() is None
    assert csv_format.unavailable() == "NativeBuildError: CC = 'no-such-compiler-nnhfc': no such compiler"
    w = CsvWriter(tmp_path / "r.csv")
    w.begin(["time", "a", "b", "c", "d", "e"])
    w.write(rows, 0)
    w.close()
    assert (tmp_path / "r.csv").read_bytes() == b"time,a,b,c,d,e\r\n" + want == \
        b"time,a,b,c,d,e\r\n" + csv_writer_bytes(rows)
    with pytest.raises(RuntimeError, match="not available: NativeBuildError"):
        format_repr([1.0])
