"""Observations: the s11-db window options and the paper's PCA features."""

import pydantic
import pytest
import torch

from tunekit.errors import TunekitError
from tunekit.filters.base import Spec, Sweep
from tunekit.filters.coupling_matrix import CouplingMatrixFilter
from tunekit.observations import PCA, S11Db, S11TimeDomain
from tunekit.plugins import registry

FREQ = torch.linspace(100.0, 200.0, 101)  # 1 MHz grid
SPEC = Spec(passband_mhz=(140.0, 160.0), return_loss_db=20.0)


class FlatModel:
    """Just what ``setup`` reads of a filter model."""

    frequencies_mhz = FREQ
    spec = SPEC
    num_screws = 3


def sweep(n: int = 2, with_s21: bool = True) -> Sweep:
    g = torch.Generator().manual_seed(0)
    s11 = torch.complex(torch.rand(n, 101, generator=g) - 0.5, torch.rand(n, 101, generator=g) - 0.5)
    s21 = torch.complex(torch.rand(n, 101, generator=g) - 0.5, torch.rand(n, 101, generator=g) - 0.5)
    return Sweep(FREQ, s11, s21 if with_s21 else None)


def set_up(obs):
    obs.setup(FlatModel(), None, torch.Generator())
    return obs


# -- s11-db ----------------------------------------------------------------------------------------

def test_s11_db_full_sweep_is_the_scaled_db_curve():
    obs, s = set_up(S11Db()), sweep()
    assert obs.dim == 101
    assert torch.allclose(obs(s, torch.zeros(2, 3)), s.s11_db() * 0.05)


@pytest.mark.parametrize(
    ("kwargs", "first", "last"),
    [({"window": "passband"}, 140.0, 160.0), ({"window_mhz": (120.0, 130.0)}, 120.0, 130.0),
     ({"window_fraction": (0.25, 0.75)}, 125.0, 175.0)],
)
def test_s11_db_windows_pick_the_points_inside(kwargs, first, last):
    obs, s = set_up(S11Db(db_scale=1.0, **kwargs)), sweep()
    index = obs.window.index
    assert float(FREQ[index[0]]) == first and float(FREQ[index[-1]]) == last
    assert obs.dim == index.numel()
    assert torch.equal(obs(s, torch.zeros(2, 3)), s.s11_db()[:, index])


def test_s11_db_options_add_complex_s21_and_screw_moves_in_order():
    obs = set_up(S11Db(window_mhz=(140.0, 149.0), complex_s11=True, s21=True, screw_moves=True))
    s, moves = sweep(), torch.tensor([[0.25, -0.5, 0.0], [1.0, 0.0, 0.0]])
    x = obs(s, moves)
    assert obs.dim == x.shape[1] == 10 * 6 + 3
    index = obs.window.index
    assert torch.equal(x[:, 10:20], s.s11.real[:, index]) and torch.equal(x[:, 20:30], s.s11.imag[:, index])
    assert torch.allclose(x[:, 30:40], s.s21_db()[:, index] * 0.05)
    assert torch.equal(x[:, -3:], moves)


def test_s11_db_asking_for_s21_of_a_model_without_it_is_a_clear_error():
    obs = set_up(S11Db(s21=True))
    with pytest.raises(TunekitError, match=r"observation\.s21 = true, but the filter model gives no S21"):
        obs(sweep(with_s21=False), torch.zeros(2, 3))


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [({"window_mhz": (90.0, 150.0)}, r"observation\.window_mhz = \[90\.0, 150\.0\] lies outside the sweep: the sweep runs 100-200 MHz"),
     ({"window_mhz": (150.0, 140.0)}, r"observation\.window_mhz .* upper edge must exceed the lower"),
     ({"window_fraction": (0.5, 1.2)}, r"observation\.window_fraction .* 0 <= start < stop <= 1"),
     ({"window_mhz": (150.2, 150.8)}, r"holds 0 sweep points"),
     ({"window_mhz": (140.0, 150.0), "window_fraction": (0.0, 1.0)}, r"both set")],
)
def test_windows_outside_the_sweep_are_clear_errors(kwargs, key):
    with pytest.raises(TunekitError, match=key):
        set_up(S11Db(**kwargs))


# -- pca ---------------------------------------------------------------------------------------------

def low_rank_curves(n: int = 300) -> torch.Tensor:
    """``(n, 101)`` curves: a mean plus two fixed shapes with random weights (rank 2 around the mean)."""
    g = torch.Generator().manual_seed(1)
    f = (FREQ - 150.0) / 50.0
    mean, b1, b2 = -10.0 + 5.0 * f**2, torch.sin(3.0 * f), torch.exp(-(f**2) * 8.0)
    w = torch.randn(n, 2, generator=g, dtype=torch.float64)
    return (mean + w[:, :1] * 4.0 * b1 + w[:, 1:] * 2.0 * b2).to(torch.float64)


def test_pca_finds_a_rank_two_structure_and_reconstructs_it():
    curves = low_rank_curves()
    pca = PCA(n_components=3)
    pca.fit(curves, FREQ)
    assert float(pca.explained_variance_ratio[:2].sum()) == pytest.approx(1.0, abs=1e-9)
    s = Sweep(FREQ, (10.0 ** (curves[:5] / 20.0)).to(torch.complex128))
    features = pca(s, torch.zeros(5, 3))
    assert features.shape == (5, 3)
    assert torch.allclose(pca.inverse(features), curves[:5], atol=1e-6)
    whitened = pca(Sweep(FREQ, (10.0 ** (curves / 20.0)).to(torch.complex128)), torch.zeros(300, 3))
    assert whitened[:, :2].std(dim=0).tolist() == pytest.approx([1.0, 1.0], rel=1e-6)


def test_pca_state_dict_round_trips_through_a_file(tmp_path):
    curves = low_rank_curves()
    pca = PCA(n_components=4, whiten=False)
    pca.fit(curves, FREQ)
    torch.save(pca.state_dict(), tmp_path / "observation.pt")
    again = PCA(n_components=4, whiten=False)
    again.load_state_dict(torch.load(tmp_path / "observation.pt"))
    s = Sweep(FREQ, (10.0 ** (curves[:7] / 20.0)).to(torch.complex128))
    assert torch.equal(pca(s, torch.zeros(7, 3)), again(s, torch.zeros(7, 3)))
    set_up(again)  # a loaded basis is checked against the filter's window, not refitted
    assert torch.equal(again.components, pca.components)


def test_pca_loaded_on_another_sweep_is_a_clear_error():
    pca = PCA(n_components=2)
    pca.fit(low_rank_curves(), FREQ)
    other = PCA(n_components=2)
    other.load_state_dict(pca.state_dict())

    class Wider(FlatModel):
        frequencies_mhz = torch.linspace(100.0, 200.0, 201)

    with pytest.raises(TunekitError, match="stored PCA basis was fitted on 101 points"):
        other.setup(Wider(), None, torch.Generator())


def test_pca_more_components_than_points_or_samples_is_a_clear_error():
    with pytest.raises(TunekitError, match=r"observation\.n_components = 30 is more than the 21 sweep points"):
        set_up(PCA(n_components=30, window="passband"))
    with pytest.raises(TunekitError, match=r"observation\.n_components = 20 is more than observation\.num_samples = 10"):
        set_up(PCA(n_components=20, num_samples=10))


def test_pca_on_a_filter_model_is_deterministic_per_seed_and_fixes_component_signs():
    model = CouplingMatrixFilter(preset="easy-2")
    units = model.units(torch.tensor([0]))
    fits = []
    for seed in (3, 3, 4):
        pca = PCA(n_components=5, num_samples=60)
        pca.setup(model, units, torch.Generator().manual_seed(seed))
        fits.append(pca.components)
    assert torch.equal(fits[0], fits[1]) and not torch.equal(fits[0], fits[2])
    pivot = fits[0].abs().argmax(dim=1)
    assert (fits[0].gather(1, pivot[:, None]) > 0).all()


def test_observations_are_registered_and_unknown_parameters_are_rejected(fresh_plugins):
    observations = registry("observation")
    assert {"s11-db", "pca"} <= set(observations.names())
    with pytest.raises(pydantic.ValidationError, match="extra"):
        observations.get("pca").params(components=20)


# -- s11-time (Dishal's time domain) ----------------------------------------------------------------

def reflection_at(delays_us: list[float]) -> Sweep:
    """S11 of one reflection per row, each at its own delay: exp(-j 2 pi (f - f0) tau)."""
    tau = torch.tensor(delays_us, dtype=torch.float64)[:, None]
    phase = -2 * torch.pi * (FREQ.double() - 150.0)[None, :] * tau
    return Sweep(FREQ, 0.5 * torch.polar(torch.ones_like(phase), phase).to(torch.complex64))


def test_a_reflection_shows_at_its_own_delay():
    obs = set_up(S11TimeDomain(band_bandwidths=4.0, num_delays=61, max_delay_bandwidths=6.0))
    assert obs.index.numel() == 81 and float(obs.delays_us[-1]) == pytest.approx(6.0 / 20.0)  # 20 MHz passband
    h = obs.response(reflection_at([0.05, 0.15, 0.25])).abs()
    peaks = obs.delays_us[h.argmax(dim=1)]
    assert torch.allclose(peaks, torch.tensor([0.05, 0.15, 0.25], dtype=torch.float64), atol=0.006)
    assert float(h.amax(dim=1).min()) == pytest.approx(0.5, rel=0.02)  # the taper is normalised: level preserved


def test_time_domain_features_have_the_documented_layout():
    s = sweep(3)
    plain = set_up(S11TimeDomain(num_delays=16, complex_response=False))
    assert plain.dim == 16 and plain(s, torch.zeros(3, 3)).shape == (3, 16)
    full = set_up(S11TimeDomain(num_delays=16, sweep="complex", screw_moves=True))
    out = full(s, torch.ones(3, 3))
    assert full.dim == out.shape[1] == 16 * 3 + 6 * 101 + 3
    assert torch.equal(out[:, -3:], torch.ones(3, 3))
    level = plain(s, torch.zeros(3, 3))
    assert float(level.min()) >= -80.0 * 0.05  # floored at floor_db


def test_time_domain_refuses_a_band_too_narrow_and_runs_in_an_env():
    with pytest.raises(TunekitError, match="band_bandwidths = 0.1: the band .* holds 3 sweep points"):
        set_up(S11TimeDomain(band_bandwidths=0.1))
    from tunekit.env import TuningEnv
    from tunekit.rewards import Goal

    env = TuningEnv(CouplingMatrixFilter(preset="paper-4"), S11TimeDomain(sweep="complex"), {"goal": (1.0, Goal())},
                    {"num_envs": 4})
    obs, *_ = env.step(torch.zeros(4, 4))
    assert obs["policy"].shape == (4, env.observation.dim) and torch.isfinite(obs["policy"]).all()
    assert "s11-time" in registry("observation")
