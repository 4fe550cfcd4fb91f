"""The book-form response: physics invariants, closed forms, and the fast path against the direct one."""

import math

import pytest
import torch

from tunekit.filters.response import normalised_frequency, resonator_loss, response
from tunekit.filters.synthesis import chebyshev_chain_matrix, chebyshev_g_values

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def random_matrices(n, order, seed=0, dtype=torch.float64, full=True):
    """Random symmetric (N+2) matrices, with source-load coupling and S/L self terms when ``full``."""
    g = torch.Generator().manual_seed(seed)
    m = torch.randn(n, order + 2, order + 2, generator=g, dtype=torch.float64)
    m = 0.5 * (m + m.mT)
    if not full:
        m[:, 0, 0] = m[:, -1, -1] = m[:, 0, -1] = m[:, -1, 0] = 0.0
    return m.to(dtype)


LAM = torch.linspace(-3.0, 3.0, 201, dtype=torch.float64)


@pytest.mark.parametrize("method", ["fast", "direct"])
@pytest.mark.parametrize("order", [1, 3, 4, 8])
def test_a_lossless_filter_conserves_power(method, order):
    s = response(random_matrices(16, order, seed=order), LAM, method=method)
    assert torch.allclose(s.s11.abs() ** 2 + s.s21.abs() ** 2, torch.ones((), dtype=torch.float64), atol=1e-12, rtol=0)
    assert torch.allclose(s.s22.abs() ** 2 + s.s21.abs() ** 2, torch.ones((), dtype=torch.float64), atol=1e-12, rtol=0)
    # unitary S: S11 conj(S21) + S21 conj(S22) = 0 (reciprocal, S12 = S21)
    assert (s.s11 * s.s21.conj() + s.s21 * s.s22.conj()).abs().max() < 1e-12


def test_loss_absorbs_power_and_costs_the_textbook_insertion_loss():
    # Cohn: dissipation adds 4.343 * sum(g_k) / (FBW Qu) dB at band centre (small loss)
    order, fbw, q = 4, 0.02, 5000.0
    m = torch.as_tensor(chebyshev_chain_matrix(order, 20.0))
    s = response(m, LAM, loss=resonator_loss(q, fbw))
    assert (1 - s.s11.abs() ** 2 - s.s21.abs() ** 2).min() > 0
    centre = torch.tensor([0.0], dtype=torch.float64)
    lossy = -20 * math.log10(response(m, centre, loss=resonator_loss(q, fbw)).s21.abs().item())
    lossless = -20 * math.log10(response(m, centre).s21.abs().item())
    g_sum = chebyshev_g_values(order, 20.0)[1 : order + 1].sum()
    assert lossy - lossless == pytest.approx(4.343 * g_sum / (fbw * q), rel=0.03)


def test_single_resonator_is_a_lorentzian():
    # S - 1 - L with couplings m: |S21|^2 = 1 / (1 + (lam / 2m^2)^2)
    m = 0.7
    matrix = torch.tensor([[0, m, 0], [m, 0, m], [0, m, 0]], dtype=torch.float64)
    for method in ("fast", "direct"):
        s = response(matrix, LAM, method=method)
        expected = 1 / (1 + (LAM / (2 * m * m)) ** 2)
        assert torch.allclose(s.s21.abs() ** 2, expected, atol=1e-14, rtol=0)


def test_a_resonator_resonates_at_minus_its_self_coupling():
    m = 0.3
    matrix = torch.tensor([[0, m, 0], [m, 0.4, m], [0, m, 0]], dtype=torch.float64)
    s = response(matrix, torch.tensor([-0.4], dtype=torch.float64))
    assert abs(s.s21.abs().item() - 1.0) < 1e-14


@pytest.mark.parametrize("loss", [0.0, 0.013])
@pytest.mark.parametrize("full", [True, False])
def test_fast_path_equals_direct_path_batched(loss, full):
    for order in (2, 4, 6, 8):
        m = random_matrices(12, order, seed=10 + order, full=full)
        fast, direct = response(m, LAM, loss, method="fast"), response(m, LAM, loss, method="direct")
        for a, b in zip(fast, direct):
            assert (a - b).abs().max() < 1e-9


def test_fast_path_equals_direct_path_unbatched_and_with_leading_dims():
    m = random_matrices(6, 5, seed=3)
    one = response(m[0], LAM, 0.01)
    assert one.s11.shape == (201,)
    direct = response(m[0], LAM, 0.01, method="direct")
    assert (one.s21 - direct.s21).abs().max() < 1e-9
    grid = response(m.reshape(2, 3, 7, 7), LAM, 0.01)
    assert grid.s11.shape == (2, 3, 201)
    assert torch.equal(grid.s11.reshape(6, 201)[4], response(m[4:5], LAM, 0.01).s11[0])


def test_per_state_loss_and_per_resonator_loss():
    m = random_matrices(4, 4, seed=5)
    loss = torch.tensor([0.0, 0.01, 0.02, 0.05], dtype=torch.float64)
    batched = response(m, LAM, loss)
    for i in range(4):
        assert (batched.s11[i] - response(m[i], LAM, float(loss[i])).s11).abs().max() < 1e-12
    # a loss per resonator takes the direct path; a uniform one given that way agrees with the fast path
    uniform = response(m, LAM, torch.full((4, 4), 0.02, dtype=torch.float64))
    assert (uniform.s21 - response(m, LAM, 0.02, method="fast").s21).abs().max() < 1e-9
    with pytest.raises(ValueError, match="same loss on every resonator"):
        response(m, LAM, torch.rand(4, 4, dtype=torch.float64), method="fast")


def test_response_is_invariant_under_rotations_of_the_resonators():
    m = random_matrices(8, 6, seed=7)
    q, _ = torch.linalg.qr(torch.randn(6, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(1)))
    r = torch.eye(8, dtype=torch.float64)
    r[1:-1, 1:-1] = q
    rotated = r @ m @ r.T
    a, b = response(m, LAM, 0.01), response(rotated, LAM, 0.01)
    for x, y in zip(a, b):
        assert (x - y).abs().max() < 1e-12


@pytest.mark.parametrize("device", DEVICES)
def test_float32_follows_float64(device):
    m = random_matrices(64, 4, seed=2)
    ref = response(m, LAM, 0.01)
    s = response(m.float().to(device), LAM.float(), 0.01)
    assert s.s11.dtype == torch.complex64 and s.s11.device.type == device
    for a, b in zip(s, ref):
        # random matrices put poles right on the grid; 1e-3 bounds float32 rounding there
        assert (a.cpu().to(torch.complex128) - b).abs().max() < 1e-3
    d = response(m.float().to(device), LAM.float(), 0.01, method="direct")
    assert (d.s11.cpu().to(torch.complex128) - ref.s11).abs().max() < 1e-3


def test_gradients_flow_through_the_fast_path():
    m = torch.as_tensor(chebyshev_chain_matrix(4, 20.0)).requires_grad_()
    s = response(m, LAM, 0.01)
    s.s11.abs().pow(2).sum().backward()
    assert torch.isfinite(m.grad).all() and m.grad.abs().sum() > 0


def test_band_edges_map_to_plus_minus_one():
    f1, f2 = 731.0, 747.0
    f = torch.tensor([f1, math.sqrt(f1 * f2), f2], dtype=torch.float64)
    lam = normalised_frequency(f, f1, f2)
    assert torch.allclose(lam, torch.tensor([-1.0, 0.0, 1.0], dtype=torch.float64), atol=1e-12)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="N\\+2"):
        response(torch.zeros(4, 5, dtype=torch.float64), LAM)
    with pytest.raises(ValueError, match="real"):
        response(torch.zeros(4, 4, dtype=torch.complex128), LAM)


def test_repeated_eigenvalues_and_exact_lossless_poles_stay_exact():
    # two identical resonators in parallel between S and L: a doubly degenerate inner block
    m = torch.zeros(1, 4, 4, dtype=torch.float64)
    m[0, 0, 1:3] = m[0, 1:3, 0] = torch.tensor([0.6, 0.4], dtype=torch.float64)
    m[0, 3, 1:3] = m[0, 1:3, 3] = torch.tensor([0.5, -0.3], dtype=torch.float64)
    m[0, 1, 1] = m[0, 2, 2] = 0.25
    lam = torch.tensor([-0.25, 0.0, 0.5], dtype=torch.float64)  # -0.25 sits exactly on the pole
    for loss in (0.0, 0.02):
        fast, direct = response(m, lam, loss, method="fast"), response(m, lam, loss, method="direct")
        for a, b in zip(fast, direct):
            assert (a - b).abs().max() < 1e-12
    # odd-order chains have an eigenvalue at 0; lam = 0 exactly must not lose the ripple
    odd = torch.as_tensor(chebyshev_chain_matrix(7, 20.0))
    s = response(odd, torch.tensor([0.0], dtype=torch.float64))
    assert s.s11.abs().item() < 1e-6 and abs(s.s21.abs().item() - 1) < 1e-12


@pytest.mark.parametrize("dtype, tolerance", [(torch.float64, 1e-10), (torch.float32, 2e-4)])
@pytest.mark.parametrize("loss", [0.0, 0.013, "per-state"])
def test_the_small_batch_path_equals_the_batched_path(dtype, tolerance, loss, monkeypatch):
    # a few CPU states take the numpy twin of the fast path; more take the torch blocks: same numbers
    from tunekit.filters import response as module

    calls = []
    twin = module._fast_block_numpy
    monkeypatch.setattr(module, "_fast_block_numpy", lambda *args: calls.append(len(args[0])) or twin(*args))

    n = module.SMALL_BATCH_STATES + 8
    for order in (1, 2, 4, 8):
        m = random_matrices(n, order, seed=20 + order, dtype=dtype)
        g = torch.linspace(0.0, 0.05, n, dtype=dtype) if loss == "per-state" else loss
        lam = LAM.to(dtype)
        batched = response(m, lam, g)
        with module.small_batches():
            small = [response(m[i:i + 5], lam, g[i:i + 5] if loss == "per-state" else g) for i in range(0, n, 5)]
            assert torch.equal(response(m, lam, g).s11, batched.s11)  # above SMALL_BATCH_STATES: the torch blocks
        assert calls[-8:] == [5] * 8  # each chunk of 5 took the numpy twin, the whole batch did not
        for name, whole in zip(("s11", "s21", "s22"), batched):
            parts = torch.cat([getattr(s, name) for s in small])
            assert (parts - whole).abs().max() < tolerance, (name, order)
        flat_loss = torch.as_tensor(g, dtype=dtype).expand(n)
        for a, b in zip(module._fast_block_numpy(m[:3], lam, flat_loss[:3]), module._fast_block(m[:3], lam, flat_loss[:3])):
            assert a.dtype == b.dtype and (a - b).abs().max() < tolerance


def test_the_small_batch_path_hands_repeated_eigenvalues_to_the_direct_solve():
    m = torch.zeros(2, 4, 4, dtype=torch.float64)
    m[:, 0, 1:3] = m[:, 1:3, 0] = torch.tensor([0.6, 0.4], dtype=torch.float64)
    m[:, 3, 1:3] = m[:, 1:3, 3] = torch.tensor([0.5, -0.3], dtype=torch.float64)
    m[:, 1, 1] = m[:, 2, 2] = 0.25
    m[1, 2, 2] = 0.7  # the second state has distinct eigenvalues
    from tunekit.filters.response import small_batches

    with small_batches():
        fast = response(m, LAM, 0.01, method="fast")
    direct = response(m, LAM, 0.01, method="direct")
    for a, b in zip(fast, direct):
        assert (a - b).abs().max() < 1e-12


def test_float32_states_with_nearly_repeated_resonances_agree_with_the_float64_direct_solve(monkeypatch):
    # two resonators 1e-3 apart: below float32's safe gap (eps^(1/3) = 5e-3) the fast path hands the
    # state on, to the float64 fast path (its safe gap is 6e-6), not to the per-point direct solve
    import tunekit.filters.response as physics

    m = torch.zeros(1, 6, 6, dtype=torch.float64)
    m[0, 0, 1] = m[0, 1, 0] = m[0, 4, 5] = m[0, 5, 4] = 1.0
    m[0, 1, 2] = m[0, 2, 1] = m[0, 3, 4] = m[0, 4, 3] = 0.9
    m[0, 2, 3] = m[0, 3, 2] = 0.7
    near = m.clone()
    near[0, 2, 3] = near[0, 3, 2] = 5e-4  # nearly decoupled middle: two modes ~1e-3 apart
    assert float(torch.diff(torch.linalg.eigvalsh(near[0, 1:-1, 1:-1])).abs().min()) < 5e-3
    monkeypatch.setattr(physics, "_direct", lambda *a: pytest.fail("the per-point direct solve ran"))
    fast = response(near.float(), LAM.float(), 0.01, method="fast")
    monkeypatch.undo()
    direct = response(near, LAM, 0.01, method="direct")
    for a, b in zip(fast, direct):
        assert a.dtype == torch.complex64 and (a.to(torch.complex128) - b).abs().max() < 1e-5
