"""The single-env speed path (issue 24) changes no bit of what a gymnasium env returns.

``TuningGymEnv.step`` runs ``TuningEnv._step_lean`` (no log, no episode statistics, observation
groups on demand), and inside ``tunekit.filters.response.small_batches`` a few CPU envs keep their
books in numpy (``TuningEnv._advance_numpy``, the dB curve, the worst return loss) and the direction
reward resamples and scores in numpy (``Direction._points_numpy``, ``_score_numpy``). Each twin is
held here to the torch code it mirrors, bit for bit: the same physics (the small-batch response
path) with the twins switched off must give the same observations, rewards, flags and infos.
"""

import gymnasium
import numpy as np
import pytest
import torch

import tunekit.env  # noqa: F401  (registers the ids)
from tunekit.env import TuningEnv, TuningGymEnv
from tunekit.env import tuning_env as env_module
from tunekit.env.tuning_env import _MeasuredSweep
from tunekit.filters.coupling_matrix import CouplingMatrixFilter
from tunekit.filters.response import small_batches
from tunekit.rewards import Direction
from tunekit.rewards import Goal, Limit
from tunekit.rewards import direction as direction_module
from tunekit.rewards import terms as terms_module
from tunekit.rewards.base import Transition

PCA_SMALL = {"n_components": 8, "num_samples": 300}
CONFIGS = {
    "paper-4": dict(preset="paper-4", observation_params=PCA_SMALL),
    "s11-db": dict(preset="chebyshev-6", observation="s11-db",
                   observation_params={"screw_moves": True, "complex_s11": True}),
    "shaping": dict(preset="easy-2", step_size=0.5, observation_params=PCA_SMALL,
                    rewards={"goal": {}, "limit": {}, "distance": {}, "return-loss-shaping": {"weight": 2.0},
                             "direction": {"variant": "share", "weight": 3.0}}),
    "units": dict(preset="paper-4", randomize_units=True, max_steps=25, observation_params=PCA_SMALL,
                  rewards={"goal": {}, "direction": {"core": "window", "variant": "projection"}}),
    "float64": dict(preset="easy-2", filter_params={"dtype": "float64"}, max_steps=30, observation_params=PCA_SMALL),
    "rejection": dict(preset="folded-4-2", max_steps=40, observation_params=PCA_SMALL),
    "bench": dict(preset="easy-2", filter_params={"bench": {"noise_db": 0.3, "backlash": 0.02}}, max_steps=40,
                  observation_params=PCA_SMALL),
    "spreads": dict(preset="paper-4", filter_params={"q_spread": 0.1, "delay_spread_ns": 0.05}, randomize_units=True,
                    max_steps=40, observation_params=PCA_SMALL),
}


def _twins_off(monkeypatch):
    """Every numpy twin off except the physics': the torch bookkeeping and reward code on the same sweeps."""
    monkeypatch.setattr(env_module, "small_batch_numpy", lambda n, device: False)
    monkeypatch.setattr(direction_module, "small_batch_numpy", lambda n, device: False)
    monkeypatch.setattr(terms_module, "small_batch_numpy", lambda n, device: False)


def _copy(value):
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    return value


def _gym_rollout(kwargs, steps=200, seed=3):
    env = gymnasium.make("tunekit/CouplingMatrix-v0", max_episode_steps=kwargs.get("max_steps", 100), **kwargs)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    seen = [("reset", obs.copy(), _copy(info))]
    for t in range(steps):
        action = rng.uniform(-1.3, 1.3, size=env.action_space.shape).astype(np.float32)
        if t % 17 == 5:
            action[0] = np.nan
        if t % 23 == 7:
            action[-1] = np.inf
        obs, reward, terminated, truncated, info = env.step(action)
        seen.append(("step", obs.copy(), reward, terminated, truncated, _copy(info)))
        if terminated or truncated:
            obs, info = env.reset(seed=None if t % 2 else seed + t)
            seen.append(("reset", obs.copy(), _copy(info)))
    core = env.unwrapped.core
    seen.append(("state", {k: v.clone() for k, v in core.state_dict().items() if isinstance(v, torch.Tensor)}))
    return seen


def _assert_same(a, b, where=""):
    assert type(a) is type(b), (where, type(a), type(b))
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), (where, np.abs(a - b).max())
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert list(a) == list(b), (where, list(a), list(b))
        for key in a:
            _assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{k}]")
    else:
        assert a == b or (a != a and b != b), (where, a, b)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_a_seeded_gym_rollout_is_the_same_with_the_numpy_twins_off(name, monkeypatch):
    fast = _gym_rollout(CONFIGS[name])
    _twins_off(monkeypatch)
    reference = _gym_rollout(CONFIGS[name])
    assert sum(entry[0] == "reset" for entry in fast) >= 2 or name in ("paper-4", "s11-db")
    _assert_same(fast, reference, name)


def test_a_gym_rollout_is_the_batched_env_row_by_row():
    # the gymnasium env against the batched TuningEnv's full ``step`` (extras, TensorDict, log) on
    # one env: the same physics path (small_batches), so the same bits
    kwargs = dict(preset="paper-4", observation_params=PCA_SMALL, seed=7)
    env = TuningGymEnv(**kwargs)
    core = TuningGymEnv(**kwargs).core
    obs, info = env.reset(seed=7)
    with small_batches():
        batched, _ = core.reset(seed=7)
    np.testing.assert_array_equal(obs, batched["policy"][0].numpy())
    rng = np.random.default_rng(1)
    for _ in range(200):
        action = rng.uniform(-1.2, 1.2, size=4).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        with small_batches():
            batched, rewards, dones, extras = core.step(torch.from_numpy(action[None]))
        np.testing.assert_array_equal(obs, batched["policy"][0].numpy())
        np.testing.assert_array_equal(info["s11_db"], batched["s11_db"][0].numpy())
        assert reward == float(rewards[0]) and info["margin_db"] == float(batched["margin_db"][0])
        assert terminated == bool(extras["terminated"][0]) and truncated == bool(extras["time_outs"][0])
        assert info["limit_hits"] == int(extras["limit_hits"][0].sum())
        assert info["episode_steps"] == int(core.episode_steps[0])
        assert info["episode_invalid_actions"] == int(core.episode_invalid_actions[0])
        # the groups the lean step did not build come on demand, equal to the full step's
        lean = env.unwrapped.core.get_observations()
        assert sorted(lean.keys()) == sorted(batched.keys())
        for key in batched.keys():
            assert torch.equal(lean[key], batched[key]), key
        if terminated or truncated:
            obs, _ = env.reset()
            with small_batches():
                batched, _ = core.reset()
            np.testing.assert_array_equal(obs, batched["policy"][0].numpy())


def test_the_vector_env_is_the_same_with_the_numpy_twins_off(monkeypatch):
    def rollout():
        vec = gymnasium.make_vec("tunekit/CouplingMatrix-paper-4-v0", num_envs=4, vectorization_mode="vector_entry_point",
                                 max_steps=20, observation_params=PCA_SMALL, randomize_units=True)
        rng = np.random.default_rng(2)
        seen = [vec.reset(seed=2)]
        for _ in range(80):
            seen.append(vec.step(rng.uniform(-1.2, 1.2, size=vec.action_space.shape).astype(np.float32)))
        core = vec.unwrapped.core
        seen.append({k: v.clone() for k, v in core.state_dict().items() if isinstance(v, torch.Tensor)})
        return seen

    fast = rollout()
    _twins_off(monkeypatch)
    reference = rollout()
    for a, b in zip(fast, reference, strict=True):
        if isinstance(a, tuple):
            for x, y in zip(a, b, strict=True):
                if isinstance(x, dict) and "final_obs" in x:
                    x, y = dict(x), dict(y)
                    for i, (p, q) in enumerate(zip(x.pop("final_obs"), y.pop("final_obs"))):
                        assert (p is None) == (q is None) and (p is None or np.array_equal(p, q)), i
                _assert_same(x, y, "vec")
        else:
            _assert_same(a, b, "state")


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("preset", ["paper-4", "chebyshev-8"])
def test_the_direction_twin_scores_bit_for_bit(preset, dtype):
    model = CouplingMatrixFilter(preset=preset, dtype=dtype)
    gen = torch.Generator().manual_seed(1)
    n = 12
    units = model.units(torch.arange(n))
    z0 = model.sample_screws(n, gen).to(model.dtype)
    step = 0.05 * torch.randn(n, model.num_screws, generator=gen, dtype=torch.float64).to(model.dtype)
    z1 = torch.maximum(torch.minimum(z0 + step, model.screw_high), model.screw_low)
    raw0, raw1 = model.measure(z0, units), model.measure(z1, units)
    tuned = model.measure(model.tuned_screws(units), units)

    def sweeps():
        return [_MeasuredSweep(r.frequencies_mhz, r.s11, r.s21, r.s22) for r in (raw0, raw1, tuned)]

    for variant in ("weighted", "share", "cosine", "projection"):
        for core in ("dip", "window"):
            for clip in (True, False):
                term = Direction(variant=variant, core=core, clip=clip)
                term.setup(model)
                scores = []
                for small in (False, True):
                    s0, s1, s2 = sweeps()
                    with small_batches(small):
                        scores += [term(Transition.from_sweeps(a, b, model.spec)) for a, b in ((s0, s1), (s1, s2), (s2, s2))]
                for a, b in zip(scores[:3], scores[3:]):
                    assert a.dtype == b.dtype and torch.equal(a, b), (variant, core, clip)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_goal_and_limit_twins_are_bit_for_bit(dtype):
    for m in (1, 2, 3, 5, 7, 12):
        hits = torch.rand(6, m, generator=torch.Generator().manual_seed(m)) < 0.5
        transition = Transition(before=None, after=None, spec=None, screws_before=None,
                                screws_after=torch.zeros(6, m, dtype=dtype), limit_hits=hits,
                                success=hits[:, 0], actions=None, passband_index=torch.zeros(1),
                                worst_return_loss_before_db=torch.zeros(6), worst_return_loss_after_db=torch.zeros(6))
        for term in (Goal(), Goal(target=0.7, penalty=-0.13), Limit(), Limit(penalty=-0.37)):
            reference = term(transition)
            with small_batches():
                fast = term(transition)
            assert fast.dtype == reference.dtype == dtype and torch.equal(fast, reference), (m, term)


def test_the_db_curve_twin_is_bit_for_bit():
    model = CouplingMatrixFilter(preset="chebyshev-8")
    units = model.units(torch.arange(8))
    raw = model.measure(model.sample_screws(8, torch.Generator().manual_seed(4)).to(model.dtype), units)
    reference = _MeasuredSweep(raw.frequencies_mhz, raw.s11).s11_db()
    with small_batches():
        fast = _MeasuredSweep(raw.frequencies_mhz, raw.s11).s11_db()
    assert torch.equal(fast, reference)


def test_invalid_actions_are_counted_and_rejected_as_before():
    env = TuningGymEnv(preset="easy-2", observation_params=PCA_SMALL)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([np.nan, 3.0], dtype=np.float32))
    assert info["episode_invalid_actions"] == 2
    strict = TuningGymEnv(preset="easy-2", observation_params=PCA_SMALL, invalid_actions="reject")
    strict.reset(seed=0)
    with pytest.raises(Exception, match="action of env 0, screw 1 is inf"):
        strict.step(np.array([0.5, np.inf], dtype=np.float32))
    with pytest.raises(Exception, match=r"actions have shape \(1, 3\)"):
        strict.step(np.zeros(3, dtype=np.float32))


def test_the_lean_step_leaves_the_caller_s_arrays_alone():
    env = TuningGymEnv(preset="easy-2", observation_params=PCA_SMALL)
    env.reset(seed=0)
    for values in ([0.3, -0.2], [3.0, np.nan]):
        action = np.array(values, dtype=np.float32)
        env.step(action)
        np.testing.assert_array_equal(action, np.array(values, dtype=np.float32))  # not clipped in place
        tensor = torch.tensor([values], dtype=torch.float32)
        env.unwrapped.core.step(tensor)
        np.testing.assert_array_equal(tensor.numpy()[0], np.array(values, dtype=np.float32))
    env.reset(seed=1)
    _, _, _, _, info = env.step(np.array([0.3, -0.2], dtype=np.float32))
    before = env.unwrapped.core.get_observations()["s11_db"].clone()
    info["s11_db"][:] = 0.0  # the info's curve is the caller's copy
    assert torch.equal(env.unwrapped.core.get_observations()["s11_db"], before)


def test_a_batched_env_keeps_its_torch_path_outside_small_batches():
    model = CouplingMatrixFilter(preset="easy-2")
    from tunekit.observations import PCA
    from tunekit.rewards import Goal

    env = TuningEnv(model, PCA(n_components=4, num_samples=100), {"goal": (1.0, Goal())}, {"num_envs": 2}, seed=1)
    calls = []
    original = env._advance_numpy
    env._advance_numpy = lambda actions: calls.append(1) or original(actions)
    env.step(torch.zeros(2, 2))
    assert not calls  # seeded runs (tunekit run) keep their bits
    with small_batches():
        env.step(torch.zeros(2, 2))
    assert calls == [1]


def test_a_tuning_env_subclass_with_its_own_step_is_stepped_through_it():
    class Counting(TuningEnv):
        calls = 0

        def step(self, actions):
            Counting.calls += 1
            return super().step(actions)

    kwargs = dict(preset="easy-2", observation_params=PCA_SMALL)
    reference = TuningGymEnv(**kwargs)
    core = reference.core
    env = TuningGymEnv(env=Counting(core.filter, core.observation, core.rewards, core.settings, auto_reset=False))
    for gym_env in (reference, env):
        gym_env.reset(seed=4)
    for action in np.random.default_rng(0).uniform(-1, 1, size=(30, 2)).astype(np.float32):
        expected, got = reference.step(action), env.step(action)
        _assert_same(list(got), list(expected), "subclass")
        if expected[2] or expected[3]:
            reference.reset(), env.reset()
    assert Counting.calls == 30
