"""The native sensor's random numbers are NumPy's: PCG64(SeedSequence(seed, spawn_key=(stream,))) to the same
128-bit state, and Generator.standard_normal's ziggurat to the same draws, bit for bit."""
import ctypes

import numpy as np
import pytest

from cdl_fmu.native import compile_core_library
from cdl_fmu.native.ziggurat import strip_widths


class Pcg64(ctypes.Structure):
    _fields_ = [(k, ctypes.c_uint64) for k in ("state_hi", "state_lo", "inc_hi", "inc_lo")]


class Ziggurat(ctypes.Structure):
    _fields_ = [("ki", ctypes.c_uint64 * 256), ("wi", ctypes.c_double * 256), ("fi", ctypes.c_double * 256)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    L = ctypes.CDLL(str(compile_core_library(tmp_path_factory.mktemp("rng") / "cdl_core.so")))
    L.cdl_pcg64_next.restype = ctypes.c_uint64
    return L


def _numpy(seed, stream):
    return np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(stream,)))


@pytest.mark.parametrize("seed,stream", [(0, 0), (0, 1), (3, 1), (12345, 7), (2**31 - 1, 1000), (2**32 - 1, 2**32 - 1)])
def test_seed_sequence_gives_numpys_pcg64_state_and_words(lib, seed, stream):
    g = Pcg64()
    lib.cdl_pcg64_seed_sequence(ctypes.c_uint32(seed), ctypes.c_uint32(stream), ctypes.byref(g))
    st = _numpy(seed, stream).state["state"]
    assert (g.state_hi << 64 | g.state_lo, g.inc_hi << 64 | g.inc_lo) == (st["state"], st["inc"])
    words = [lib.cdl_pcg64_next(ctypes.byref(g)) for _ in range(1000)]
    assert words == _numpy(seed, stream).random_raw(1000).tolist()


@pytest.mark.parametrize("seed,stream", [(0, 0), (7, 3), (2**31 - 1, 12)])
def test_standard_normal_draws_are_numpys_bit_for_bit(lib, seed, stream):
    """10^6 draws per stream: every one of them equal, so the strip, wedge and tail paths are all NumPy's."""
    g, z = Pcg64(), Ziggurat()
    lib.cdl_pcg64_seed_sequence(ctypes.c_uint32(seed), ctypes.c_uint32(stream), ctypes.byref(g))
    lib.cdl_ziggurat_init(ctypes.byref(z))
    n = 1_000_000
    out = np.zeros(n)
    lib.cdl_standard_normal_fill(ctypes.byref(g), ctypes.byref(z), ctypes.c_size_t(n),
                             out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
    ref = np.random.Generator(_numpy(seed, stream)).standard_normal(n)
    assert np.array_equal(out, ref)
    assert np.abs(ref).max() > 4.0  # the tail beyond r = 3.654 was exercised


def test_strip_widths_come_from_numpy_and_fit_the_ziggurat(lib):
    w = strip_widths()
    z = Ziggurat()
    lib.cdl_ziggurat_init(ctypes.byref(z))
    assert list(z.wi) == w and z.ki[1] == 0 and z.fi[0] == 1.0
    assert all(w[i] < w[i + 1] for i in range(1, 255)) and w[0] > w[255]  # strip 0 is the base with the tail
