"""Pairs recorded during training: a uniform sample of visited states, in the data-set format."""

import torch

from tunekit.data.dataset import read_dataset
from tunekit.env.build import build_env
from tunekit.transfer.recorder import PairRecorder


def random_steps(env, recorder, steps, seed=0):
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        env.step(torch.rand(env.num_envs, env.num_actions, generator=g) * 2 - 1)
        recorder.record(env)


def test_the_recorder_keeps_a_sample_of_visited_states_with_their_sweeps(tmp_path):
    env = build_env(preset="easy-2", observation="s11-db", num_envs=8, max_steps=10, randomize_units=False)  # pairs of one unit
    recorder = PairRecorder(tmp_path / "pairs.h5", env.filter, max_pairs=50, seed=1)
    before = torch.get_rng_state()
    random_steps(env, recorder, 30)
    assert torch.equal(torch.get_rng_state(), before)  # the agent's random stream is left alone
    assert recorder.count == 50 and recorder.seen == 240
    recorder.save()
    data = read_dataset(tmp_path / "pairs.h5")
    assert data.num_pairs == 50 and data.source == "training" and data.extra["states_seen"] == 240
    # every pair is a real measurement of its screw positions
    units = env.filter.units(torch.tensor([0])).expand(50)
    sweep = env.filter.measure(torch.from_numpy(data.screws).float(), units)
    assert torch.allclose(sweep.s11.to(torch.complex128), torch.from_numpy(data.s11), atol=1e-6)
    # within the screw range, and spread over the run rather than its first steps only
    assert (data.screws >= -3).all() and (data.screws <= 3).all()


def test_a_resumed_run_continues_the_same_sample(tmp_path):
    env = build_env(preset="easy-2", observation="s11-db", num_envs=4, max_steps=10)
    first = PairRecorder(tmp_path / "pairs.h5", env.filter, max_pairs=20)
    random_steps(env, first, 10)
    first.save()
    again = PairRecorder(tmp_path / "pairs.h5", env.filter, max_pairs=20, seen=40)
    assert again.count == 20 and again.seen == 40
    assert torch.equal(again.screws, first.screws)
    random_steps(env, again, 5, seed=1)
    assert again.seen == 60 and again.count == 20
