"""Synthesis against textbook values and the physics of the synthesised matrices."""

import math

import numpy as np
import pytest
import torch

from tunekit.filters.response import response
from tunekit.filters.synthesis import (
    chebyshev_chain_matrix,
    chebyshev_g_values,
    fold,
    generalised_chebyshev_matrix,
    matrix_problems,
    ripple_db,
    rotate,
    transversal_matrix,
)

IN_BAND = torch.linspace(-1.0, 1.0, 4001, dtype=torch.float64)


def db(x):
    return 20 * torch.log10(x.abs())


def sparams(matrix, lam):
    return response(torch.as_tensor(matrix, dtype=torch.float64), lam)


def test_domain_check_values_order_4_return_loss_22():
    m = chebyshev_chain_matrix(4, 22.0)
    assert m[0, 1] == pytest.approx(1.0822, abs=5e-5) and m[4, 5] == pytest.approx(1.0822, abs=5e-5)
    assert m[1, 2] == pytest.approx(0.9600, abs=5e-5) and m[3, 4] == pytest.approx(0.9600, abs=5e-5)
    assert m[2, 3] == pytest.approx(0.7268, abs=5e-5)
    assert db(sparams(m, IN_BAND).s11).max().item() == pytest.approx(-22.00, abs=1e-3)
    assert db(sparams(m, torch.tensor([2.0], dtype=torch.float64)).s21).item() == pytest.approx(-17.835, abs=1e-3)


def test_g_values_match_the_tables_for_0_1_db_ripple():
    # Matthaei, Young & Jones, Table 4.05-2(a): 0.1 dB ripple
    return_loss = -10 * math.log10(1 - 10 ** (-0.1 / 10))
    assert ripple_db(return_loss) == pytest.approx(0.1, abs=1e-12)
    assert chebyshev_g_values(3, return_loss) == pytest.approx([1, 1.0316, 1.1474, 1.0316, 1.0], abs=1e-4)
    assert chebyshev_g_values(4, return_loss) == pytest.approx([1, 1.1088, 1.3061, 1.7703, 0.8180, 1.3554], abs=1e-4)


@pytest.mark.parametrize("order", [2, 3, 4, 5, 6, 7, 8])
def test_all_pole_chain_is_equiripple_at_the_return_loss(order):
    s = sparams(chebyshev_chain_matrix(order, 20.0), IN_BAND)
    assert db(s.s11).max().item() == pytest.approx(-20.0, abs=1e-3)
    # the band edges sit on the ripple
    assert db(s.s11[[0, -1]]).numpy() == pytest.approx([-20.0, -20.0], abs=1e-6)


CASES = [
    (4, [-1.8, 1.8]),
    (4, [2.0]),
    (5, [-1.5]),
    (6, [-1.5, 2.0]),
    (6, [1.3, 1.6]),
    (7, [-1.4, 1.7]),
    (8, [1.3, -1.6]),
    (8, [-1.2, 1.2]),
]


@pytest.mark.parametrize("order,zeros", CASES)
def test_transmission_zeros_sit_at_the_synthesised_frequencies(order, zeros):
    m = generalised_chebyshev_matrix(order, 22.0, zeros)
    s21 = sparams(m, torch.tensor(zeros, dtype=torch.float64)).s21
    assert db(s21).max().item() < -150
    s = sparams(m, IN_BAND)
    assert db(s.s11).max().item() == pytest.approx(-22.0, abs=1e-3)
    assert (s.s11.abs() ** 2 + s.s21.abs() ** 2 - 1).abs().max() < 1e-12


@pytest.mark.parametrize("order,zeros", CASES)
def test_folding_is_a_rotation_so_the_response_does_not_change(order, zeros):
    transversal = transversal_matrix(order, 22.0, zeros)
    folded = fold(transversal)
    lam = torch.linspace(-4, 4, 801, dtype=torch.float64)
    a, b = sparams(transversal, lam), sparams(folded, lam)
    assert (a.s11 - b.s11).abs().max() < 1e-9
    assert (a.s21.abs() - b.s21.abs()).abs().max() < 1e-9
    # folded form: only the main line, the diagonal and the two cross anti-diagonals remain
    size = order + 2
    for i in range(size):
        for j in range(i + 2, size):
            if i + j not in (size - 1, size):
                assert folded[i, j] == 0.0, (i, j)


def test_an_all_pole_transversal_matrix_folds_to_the_g_value_chain():
    for order in (3, 4, 6, 8):
        assert np.allclose(fold(transversal_matrix(order, 25.0)), chebyshev_chain_matrix(order, 25.0), atol=1e-9)


def test_symmetric_zeros_give_a_synchronous_folded_quartet_with_negative_cross_coupling():
    m = generalised_chebyshev_matrix(4, 22.0, [-1.8, 1.8])
    assert np.allclose(np.diag(m), 0.0, atol=1e-9)
    assert m[1, 4] < 0 and m[1, 3] == 0 and m[2, 4] == 0


def test_any_rotation_keeps_the_response():
    m = generalised_chebyshev_matrix(6, 22.0, [-1.5, 2.0])
    r = rotate(rotate(m, 2, 4, 0.3), 1, 5, -1.1)
    lam = torch.linspace(-3, 3, 301, dtype=torch.float64)
    assert (sparams(m, lam).s21 - sparams(r, lam).s21).abs().max() < 1e-12


def test_zeros_inside_the_band_or_too_many_are_refused():
    with pytest.raises(ValueError, match="outside the passband"):
        transversal_matrix(4, 20.0, [0.5])
    with pytest.raises(ValueError, match="at most"):
        transversal_matrix(3, 20.0, [1.5, -1.5, 2.0])


def test_matrix_problems_name_what_is_wrong():
    good = chebyshev_chain_matrix(3, 20.0)
    assert matrix_problems(good.tolist(), order=3) == []
    bad = good.copy()
    bad[1, 2] += 0.1
    assert "symmetric" in matrix_problems(bad.tolist())[0] and "[1][2]" in matrix_problems(bad.tolist())[0]
    assert "order + 2 = 6" in matrix_problems(good.tolist(), order=4)[0]
    assert "square" in matrix_problems([[0, 1], [1, 0, 2]])[0]
    assert "NaN" in matrix_problems([[0, 1, 0], [1, float("nan"), 1], [0, 1, 0]])[0]
