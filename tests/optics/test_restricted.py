"""Restricted convolution (eq. 17, 63-68): the paper's noise-free example."""

import numpy as np

from restricted import restricted_convolve, restricted_matrix, solve_noise_free


def test_paper_noise_free_example_eq65_to_68():
    """Step scene i1 = (0, 0, 1, 1, 1), h2 = (1, 1, 1): [i1_T] is eq. (65), i2 = (1, 2, 3)
    (eq. 66), and eq. (64) recovers h3 = (1, 1, 1) exactly (eq. 68)."""
    i1 = np.array([0, 0, 1, 1, 1.0])
    np.testing.assert_array_equal(restricted_matrix(i1, 3), [[1, 0, 0], [1, 1, 0], [1, 1, 1]])
    i2 = restricted_convolve(i1, [1, 1, 1])
    np.testing.assert_array_equal(i2, [1, 2, 3])
    np.testing.assert_allclose(solve_noise_free(i1, i2, 3), [1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(np.linalg.inv(restricted_matrix(i1, 3)),
                               [[1, 0, 0], [-1, 1, 0], [0, -1, 1]], atol=1e-12)  # eq. (67)
