"""Speed-ups inside the vision chain give the values of the code they replace, to the bit."""

from __future__ import annotations

import numpy as np
from numba import njit

from dockpose.vision.lines import _window_alpha_kernel, window_response_kernel


@njit(cache=False)
def _n_differ(Ls, Ss, sigmas):
    n = 0
    for i in range(Ls.shape[0]):
        a = window_response_kernel(Ls[i], Ss[i], sigmas[i], 0.0)[1]
        b = _window_alpha_kernel(Ls[i], Ss[i], sigmas[i])
        if not (a == b or (a != a and b != b)):
            n += 1
    return n


def test_truncation_factor_from_four_samples_equals_the_full_profile_model():
    rng = np.random.default_rng(12)
    n = 20000
    Ls = rng.uniform(0.5, 20.0, n)  # profile half lengths, px
    Ss = rng.integers(1, 60, n)  # samples per half profile
    sigmas = np.exp(rng.uniform(np.log(0.05), np.log(100.0), n))  # the bisection's range
    assert _n_differ(Ls, Ss, sigmas) == 0
