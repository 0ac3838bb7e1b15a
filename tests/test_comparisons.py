"""Every implementation in the COMPARISONS table agrees with the plain-numpy reference."""

from __future__ import annotations

import numpy as np
import pytest
from comparisons import COMPARISONS

CASES = [(stage, impl) for stage, c in COMPARISONS.items() for impl in c.impls]


@pytest.mark.parametrize("stage, impl", CASES, ids=[f"{s}-{i}" for s, i in CASES])
def test_matches_naive(stage, impl):
    c = COMPARISONS[stage]
    args = c.inputs()
    want = np.asarray(c.naive(*args))
    got = np.asarray(c.impls[impl](*args))
    assert got.shape == want.shape, (got.shape, want.shape)
    if c.tol == "exact":
        np.testing.assert_array_equal(got.astype(np.int64) if got.dtype.kind in "iub" else got,
                                      want.astype(np.int64) if want.dtype.kind in "iub" else want)
    else:
        rtol, atol = c.tol
        np.testing.assert_allclose(got, want, rtol=rtol, atol=atol)
    # the reference itself must not be trivial
    assert np.any(want != 0)


def test_every_cuda_twin_is_importable_by_name():
    import importlib.util

    for stage, c in COMPARISONS.items():
        for backend, target in c.elsewhere.items():
            module, func = target.split(":")
            assert importlib.util.find_spec(module) is not None, (stage, backend, module)
            src = importlib.util.find_spec(module).origin
            assert f"def {func}" in open(src).read(), (stage, backend, target)
