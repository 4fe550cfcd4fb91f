"""Small sampled data sets shared by the data-set, surrogate and measured-model tests."""

from contextlib import contextmanager

import torch

from tunekit.recipe import recipe_from_dict


def easy_recipe(**filter_params):
    """The two-screw preset at 41 points, so files stay tiny and fits take seconds."""
    return recipe_from_dict({"seed": 3, "filter": {"kind": "coupling-matrix", "preset": "easy-2", "num_points": 41,
                                                   **filter_params}})


def sample_easy(path, pairs: int, chunk_pairs: int = 64, **filter_params):
    """Sample ``pairs`` random states of the easy-2 unit into ``path``; returns the data set read back."""
    from tunekit.data.dataset import read_dataset
    from tunekit.data.sampling import sample_dataset

    sample_dataset(easy_recipe(**filter_params), pairs, path, chunk_pairs=chunk_pairs, live=False)
    return read_dataset(path)


@contextmanager
def one_thread():
    """Small networks train many times faster on one thread of a busy 2-core machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
