"""One-sided Jacobi singular values (`vsexp.geometry.jacobi`) against LAPACK's SVD.

Tolerance: the singular values agree to 1e-13 of the largest one (LAPACK's own accuracy), the
condition numbers to rtol 1e-13 + 1e-15 cond (the error of the smallest value). For a matrix
made ill-conditioned, its exactly known condition number is met to what the matrix itself
carries (its entries are rounded products: cond known to about eps cond), as well as LAPACK.
"""

import numpy as np

from vsexp.geometry import jacobi, linalg
from vsexp.geometry.camera import point_jacobian


def _lapack_cond(J: np.ndarray) -> np.ndarray:
    sv = np.linalg.svd(J, compute_uv=False)
    return sv[:, 0] / sv[:, -1]


def _close_conds(ours: np.ndarray, lapack: np.ndarray) -> None:
    """Equal to what either can know: rtol 1e-13, plus eps · cond (the smallest value's error)."""
    assert np.all(np.abs(ours / lapack - 1) <= 1e-13 + 1e-15 * lapack)


def test_singular_values_are_lapacks_for_tall_square_and_wide_matrices():
    rng = np.random.default_rng(0)
    for shape in ((300, 8, 6), (200, 6, 6), (100, 24, 6), (100, 4, 6), (50, 2, 6), (20, 576, 6)):
        J = rng.normal(size=shape) * rng.uniform(0.1, 100.0, size=(shape[0], 1, shape[2]))
        rows = np.ascontiguousarray((J if shape[1] >= shape[2] else J.transpose(0, 2, 1))
                                    .transpose(2, 1, 0))
        sv = np.empty((shape[0], rows.shape[0]))
        jacobi.singular_values(rows, sv)
        ref = np.linalg.svd(J, compute_uv=False)  # accurate relative to the largest value
        assert np.all(np.abs(sv - ref) <= 1e-13 * ref[:, :1]), shape
        _close_conds(linalg.condition_number(J), _lapack_cond(J))


def test_condition_number_of_point_interaction_matrices_matches_lapack():
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 1024, size=(2000, 4, 2))
    J = point_jacobian(uv, 1 / rng.uniform(0.3, 5.0, size=(2000, 4)), 800.0, 512.0, 512.0)
    _close_conds(linalg.condition_number(J), _lapack_cond(J))


def test_ill_conditioned_matrices_are_as_accurate_as_lapack():
    rng = np.random.default_rng(2)
    U = np.linalg.qr(rng.normal(size=(400, 8, 8)))[0][:, :, :6]
    V = np.linalg.qr(rng.normal(size=(400, 6, 6)))[0]
    for cond in (1e4, 1e8, 1e12):
        J = U * np.logspace(0, -np.log10(cond), 6) @ V
        ours = np.abs(linalg.condition_number(J) / cond - 1)
        lapack = np.abs(_lapack_cond(J) / cond - 1)
        assert np.median(ours) <= 2 * np.median(lapack) + 1e-15, cond
        assert ours.max() < 100 * np.finfo(float).eps * cond, cond


def test_values_are_the_same_bits_in_any_batch_and_degenerate_matrices_are_marked():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(150, 8, 6))
    J[7, 2, 3] = np.nan
    J[8] = 0.0
    J[9, :, 5] = J[9, :, 0]  # rank 5
    whole = linalg.condition_number(J)
    for rows in (slice(0, 1), slice(5, 70), slice(64, 150), [9, 7, 8, 100]):
        assert np.array_equal(linalg.condition_number(J[rows]), whole[rows], equal_nan=True)
    assert whole[7] == np.inf and np.isnan(whole[8])
    assert whole[9] > 1e14
    assert np.all(np.isfinite(np.delete(whole, [7, 8])))
