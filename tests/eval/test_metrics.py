from __future__ import annotations

import pytest

from services.eval.metrics import mcnemar, percentile, wilson


def test_wilson_interval() -> None:
    lo, hi = wilson(5, 50)
    assert lo == pytest.approx(0.0435, abs=1e-3) and hi == pytest.approx(0.2136, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)
    assert wilson(0, 0) == (0.0, 1.0)


def test_mcnemar_exact() -> None:
    off = [True] * 8 + [False] * 42
    on = [False] * 8 + [False] * 42
    b, c, p = mcnemar(off, on)
    assert (b, c) == (8, 0) and p == pytest.approx(2 * 0.5**8)
    assert mcnemar([True, False], [True, False]) == (0, 0, 1.0)
    with pytest.raises(ValueError):
        mcnemar([True], [True, False])


def test_percentile() -> None:
    assert percentile([1.0, 2.0, 3.0, 4.0], 0.5) == 2.5
    assert percentile([], 0.9) == 0.0
