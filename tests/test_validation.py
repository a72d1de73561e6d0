"""The value checks of ``_validation.check_values``: the quick path (the least and the largest
element) against an element-by-element reference, on arrays with NaN, infinities and values
at and beyond the bounds."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from backlash_mpc._validation import check_values
from backlash_mpc.errors import ValidationError


def reference(arr, *, finite=True, allow_nan=False, minimum=None, maximum=None, strict_minimum=False):
    """The first element-wise failure as ``(flat index, kind)``, or None: NaN over the whole
    array first, then infinities, then the lower bound, then the upper (the documented order)."""
    flat = [float(x) for x in np.asarray(arr).reshape(-1)]
    for test, kind in (
        (lambda x: math.isnan(x) and not allow_nan, "nan"),
        (lambda x: finite and math.isinf(x), "inf"),
        (
            lambda x: (
                minimum is not None
                and not math.isnan(x)
                and (x <= minimum if strict_minimum else x < minimum)
            ),
            "low",
        ),
        (lambda x: maximum is not None and not math.isnan(x) and x > maximum, "high"),
    ):
        for i, x in enumerate(flat):
            if test(x):
                return i, kind
    return None


KIND_WORDS = {"nan": "not NaN", "inf": "a finite number", "low": "a value >", "high": "a value <="}


def test_check_values_agrees_with_the_element_wise_reference() -> None:
    rng = np.random.default_rng(7)
    pool = np.array([0.0, -1.0, 1.0, 0.5, -0.5, 2.0, np.nan, np.inf, -np.inf, 1e-300])
    options = list(
        itertools.product((True, False), (True, False), (None, -1.0, 0.0), (None, 1.0, 0.5), (True, False))
    )
    checked = failures = 0
    for _ in range(400):
        shape = [(), (1,), (3,), (2, 3)][rng.integers(4)]
        arr = rng.choice(pool, size=shape) if shape else np.array(rng.choice(pool))
        for finite, allow_nan, minimum, maximum, strict in options:
            kw = dict(
                finite=finite, allow_nan=allow_nan, minimum=minimum, maximum=maximum, strict_minimum=strict
            )
            want = reference(arr, **kw)
            checked += 1
            if want is None:
                check_values("x", arr, **kw)
                continue
            failures += 1
            i, kind = want
            with pytest.raises(ValidationError) as err:
                check_values("x", arr, **kw)
            where = "x" + "".join(f"[{int(j)}]" for j in np.unravel_index(i, arr.shape)) if arr.shape else "x"
            text = str(err.value)
            assert where in text and KIND_WORDS[kind] in text, (arr, kw, text)
    assert checked == 400 * len(options) and 0 < failures < checked  # (both outcomes exercised)


def test_an_empty_array_passes_every_check() -> None:
    check_values("x", np.empty(0), minimum=1.0, maximum=0.0)
