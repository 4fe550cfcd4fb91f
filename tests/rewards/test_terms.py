"""Reward terms on hand-made curves give what their formulas say."""

import math

import pydantic
import pytest
import torch

from tests.rewards.curves import FREQUENCIES, SPEC, chebyshev, db, flat, sweep
from tunekit.errors import TunekitError
from tunekit.plugins import registry
from tunekit.rewards import Direction, Distance, Goal, Limit, ReturnLossShaping, Transition


def move(before: list[torch.Tensor], after: list[torch.Tensor], **kwargs) -> Transition:
    return Transition.from_sweeps(sweep(*before), sweep(*after), SPEC, **kwargs)


# -- goal, limit ---------------------------------------------------------------------------------

def test_goal_pays_target_on_reaching_the_spec_and_penalty_otherwise():
    t = move([flat(-10), flat(-10)], [flat(-25), flat(-15)])
    assert Goal()(t).tolist() == pytest.approx([10.0, -0.01])
    assert Goal(target=5.0, penalty=0.0)(t).tolist() == [5.0, 0.0]


def test_limit_charges_penalty_over_m_per_refused_screw():
    hits = torch.tensor([[True, False, True, False], [False, False, False, False]])
    t = move([flat(-10), flat(-10)], [flat(-10), flat(-10)], screws_before=torch.zeros(2, 4), limit_hits=hits)
    assert Limit()(t).tolist() == pytest.approx([-0.05, 0.0])
    assert Limit(penalty=-1.0)(t).tolist() == pytest.approx([-0.5, 0.0])


# -- distance (the paper's Euclidean baseline) ---------------------------------------------------

def test_distance_delta_is_the_root_sum_of_squares_above_the_line():
    passband = SPEC.passband_mask(FREQUENCIES).nonzero().squeeze(1)
    assert passband.numel() == 81  # 731..747 MHz on a 0.2 MHz grid
    delta = Distance.delta(db(torch.stack([flat(-10), flat(-25)])), passband, 20.0)
    assert delta.tolist() == pytest.approx([math.sqrt(81 * 10.0**2), 0.0])


def test_distance_pays_one_only_when_delta_decreased():
    t = move([flat(-10), flat(-10), flat(-25)], [flat(-15), flat(-5), flat(-30)])
    assert Distance()(t).tolist() == [1.0, 0.0, 0.0]  # a tuned curve staying tuned is no improvement
    assert Distance(improved=2.0, otherwise=-1.0)(t).tolist() == [2.0, -1.0, -1.0]


# -- potential-based return-loss shaping ----------------------------------------------------------

def test_return_loss_shaping_is_gamma_phi_next_minus_phi():
    # phi = -(20 - worst RL) / 20: -0.5 at -10 dB, -0.25 at -15 dB, 0 once the spec holds.
    t = move([flat(-10), flat(-10)], [flat(-15), flat(-25)])
    assert ReturnLossShaping(gamma=0.9)(t).tolist() == pytest.approx([0.9 * -0.25 + 0.5, 0.5])
    assert ReturnLossShaping(gamma=1.0, scale_db=10.0)(t).tolist() == pytest.approx([0.5, 1.0])


def test_return_loss_shaping_discounted_sum_depends_only_on_the_start():
    """sum_t gamma^t F_t = gamma^T phi(s_T) - phi(s_0) = -phi(s_0) at the goal: the path does not matter,
    which is why the optimal policy is unchanged."""
    gamma, term = 0.9, ReturnLossShaping(gamma=0.9)
    for path in ([-5, -10, -15, -25], [-5, -3, -12, -8, -18, -21]):
        total = sum(
            gamma**t * float(term(move([flat(a)], [flat(b)]))[0]) for t, (a, b) in enumerate(zip(path, path[1:]))
        )
        assert total == pytest.approx(0.75)  # -phi(-5 dB) = 15 / 20


def test_return_loss_shaping_rejects_a_gamma_outside_zero_one():
    with pytest.raises(TunekitError, match="gamma"):
        ReturnLossShaping(gamma=1.5)


# -- direction (the paper's human-inspired term) ---------------------------------------------------

WINDOW = {"core": "window"}  # points correspond by frequency over the passband: exact values


@pytest.mark.parametrize(
    ("variant", "deeper", "shallower"),
    [("weighted", 0.5, -0.5), ("share", 0.5, -0.5), ("cosine", 1.0, -1.0), ("projection", 5.0, -5.0)],
)
def test_direction_on_a_flat_curve_moving_vertically(variant, deeper, shallower):
    # -10 dB -> -15 dB: v = (0, -5), t = (0, -10) at every point.
    t = move([flat(-10), flat(-10)], [flat(-15), flat(-5)])
    assert Direction(variant=variant, **WINDOW)(t).tolist() == pytest.approx([deeper, shallower])


def test_direction_weighted_counts_overshooting_the_line_as_reaching_it():
    t = move([flat(-10)], [flat(-25)])  # 15 dB down, 10 dB to go: share 1.5
    assert float(Direction(**WINDOW)(t)[0]) == pytest.approx(1.0)
    assert float(Direction(clip=False, **WINDOW)(t)[0]) == pytest.approx(1.5)
    assert float(Direction(variant="share", **WINDOW)(t)[0]) == pytest.approx(1.0)


@pytest.mark.parametrize("variant", ["weighted", "share", "cosine"])
def test_direction_points_under_the_line_score_nothing_while_they_stay_and_minus_one_when_they_leave(variant):
    t = move([flat(-25), flat(-25)], [flat(-30), flat(-15)])
    assert Direction(variant=variant, **WINDOW)(t).tolist() == pytest.approx([0.0, -1.0])


def test_direction_projection_charges_the_whole_move_of_a_point_that_leaves():
    t = move([flat(-25)], [flat(-15)])
    assert float(Direction(variant="projection", **WINDOW)(t)[0]) == pytest.approx(-10.0)


def test_direction_is_zero_when_nothing_moves():
    t = move([chebyshev(745.0)], [chebyshev(745.0)])
    for variant in ("weighted", "share", "cosine", "projection"):
        assert float(Direction(variant=variant)(t)[0]) == 0.0


def test_direction_rewards_a_curve_deepening_in_place_and_punishes_one_getting_shallower():
    t = move([chebyshev(return_loss_db=10), chebyshev(return_loss_db=10)],
             [chebyshev(return_loss_db=14), chebyshev(return_loss_db=7)])
    toward, away = Direction()(t).tolist()
    assert toward > 0.05 and away < -0.05


def test_dip_core_sees_a_pure_horizontal_shift_as_horizontal_vectors():
    term = Direction(num_points=20)
    t = move([chebyshev(745.0)], [chebyshev(743.0)])
    term(t)  # resolves the window
    f_a, y_a = term.points(t.before.s11_db())
    f_b, y_b = term.points(t.after.s11_db())
    assert (f_b - f_a).flatten().tolist() == pytest.approx([-2.0] * 20, abs=0.05)
    assert (y_b - y_a).abs().max() < 1.0  # dB: only grid interpolation, the curve kept its shape


def test_direction_rewards_a_horizontal_shift_toward_the_passband_and_punishes_one_away():
    """The case of the paper's Fig. 9: the curve has the right shape, it sits 6 MHz to the right."""
    t = move([chebyshev(745.0), chebyshev(745.0), chebyshev(733.0)],
             [chebyshev(743.0), chebyshev(747.0), chebyshev(735.0)])
    for variant in ("weighted", "share", "cosine", "projection"):
        back, further, back_from_left = Direction(variant=variant)(t).tolist()
        assert back > 0 and back_from_left > 0 and further < 0, variant


def test_direction_cosine_flips_sign_when_the_move_is_reversed():
    a, b = chebyshev(745.0, return_loss_db=12), chebyshev(742.0, return_loss_db=15)
    term = Direction(variant="cosine", core="window")
    forward, backward = float(term(move([a], [b]))[0]), float(term(move([b], [a]))[0])
    assert forward > 0 > backward


def test_direction_share_never_pays_for_going_back_and_forth():
    """A move and its reverse: the share variant's two rewards sum to <= 0 (AM-GM), so wiggling earns nothing."""
    curves = [chebyshev(c, return_loss_db=r) for c, r in ((745, 12), (742, 15), (736, 9), (739, 18), (750, 6))]
    term = Direction(variant="share")
    for a in curves:
        for b in curves:
            cycle = float(term(move([a], [b]))[0]) + float(term(move([b], [a]))[0])
            assert cycle <= 1e-9


def test_direction_axis_scaling_changes_how_much_horizontal_moves_count():
    t = move([chebyshev(745.0)], [chebyshev(743.0)])
    small, large = float(Direction(db_per_mhz=0.1)(t)[0]), float(Direction(db_per_mhz=5.0)(t)[0])
    assert 0 < small < large


def test_direction_window_outside_the_sweep_is_a_clear_error():
    term = Direction(window_mhz=(690.0, 760.0))
    term.key = "reward.direction"
    with pytest.raises(TunekitError, match=r"reward\.direction\.window_mhz .* outside the sweep: the sweep runs 700-780 MHz"):
        term(move([flat(-10)], [flat(-12)]))


# -- registry ---------------------------------------------------------------------------------------

def test_all_terms_are_registered_and_unknown_parameters_are_rejected(fresh_plugins):
    rewards = registry("reward")
    assert {"goal", "limit", "direction", "distance", "return-loss-shaping"} <= set(rewards.names())
    with pytest.raises(pydantic.ValidationError, match="extra"):
        rewards.get("direction").params(variant="weighted", n_points=50)
    with pytest.raises(pydantic.ValidationError):
        rewards.get("direction").params(variant="sideways")
    built = rewards.get("goal").build({"target": 3.0})
    assert isinstance(built, Goal) and built.target == 3.0
