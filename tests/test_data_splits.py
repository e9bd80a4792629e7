"""Splits by episode and by transition, and open-loop sequence windows."""

import pytest
import torch

from torchrl_bv.data import SplitError, WindowError, sample_windows, split_by_episode, split_random
from torchrl_bv.data.synthetic import example_transitions


@pytest.fixture(scope="module")
def data():
    lengths = torch.randint(20, 200, (60,), generator=torch.Generator().manual_seed(0))
    return example_transitions(episode_length=lengths.tolist())


def _episodes(td):
    return set(td["episode"].tolist())


def test_by_episode_disjoint_and_complete(data):
    splits = split_by_episode(data, seed=0)
    sets = [_episodes(s) for s in splits]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    assert set.union(*sets) == _episodes(data)
    assert sum(len(s) for s in splits) == len(data)
    lengths = torch.unique(data["episode"], return_counts=True)[1]
    for part in splits:  # every episode that is in a split is there whole
        ids, counts = torch.unique(part["episode"], return_counts=True)
        assert torch.equal(counts, lengths[ids])


def test_by_episode_proportions(data):
    n = len(data)
    longest = int(torch.unique(data["episode"], return_counts=True)[1].max())
    for seed in range(5):
        splits = split_by_episode(data, fractions=(0.7, 0.21, 0.09), seed=seed)
        # each cut is at the boundary nearest its target, so within half... one episode of it
        assert abs(len(splits.train) - 0.7 * n) <= longest / 2
        assert abs(len(splits.train) + len(splits.validation) - 0.91 * n) <= longest / 2
        assert abs(len(splits.test) - 0.09 * n) <= longest


def test_by_episode_cut_is_nearest_boundary():
    # episodes 10, 10, 10, 10, 60 (N = 100); with seed 0 the shuffle is checked by hand
    data = example_transitions(episode_length=[10, 10, 10, 10, 60])
    splits = split_by_episode(data, fractions=(0.7, 0.21, 0.09), seed=0)
    order = torch.randperm(5, generator=torch.Generator().manual_seed(0)).tolist()
    lengths = [[10, 10, 10, 10, 60][i] for i in order]
    bounds = [sum(lengths[:k]) for k in range(6)]
    cut1 = min(range(6), key=lambda k: abs(bounds[k] - 70))
    cut2 = min(range(cut1, 6), key=lambda k: abs(bounds[k] - 91))
    assert _episodes(splits.train) == set(order[:cut1])
    assert _episodes(splits.validation) == set(order[cut1:cut2])
    assert _episodes(splits.test) == set(order[cut2:])


def test_by_episode_deterministic(data):
    a, b = split_by_episode(data, seed=3), split_by_episode(data, seed=3)
    c = split_by_episode(data, seed=4)
    assert all(torch.equal(x["episode"], y["episode"]) for x, y in zip(a, b))
    assert _episodes(a.train) != _episodes(c.train)
    # inside a split, episodes keep their dataset order and stay contiguous
    assert bool((a.train["episode"].diff() >= 0).all())


def test_by_episode_errors(data):
    with pytest.raises(
        SplitError, match=r"fractions: expected values summing to 1, got \[0.7, 0.2, 0.2\]"
    ):
        split_by_episode(data, fractions=(0.7, 0.2, 0.2))
    with pytest.raises(SplitError, match="fractions: expected 3 values in"):
        split_by_episode(data, fractions=(0.5, 0.5))
    with pytest.raises(SplitError, match="2 episode\\(s\\) cannot fill 3 non-empty splits"):
        split_by_episode(example_transitions(episode_length=[5, 5]))
    # few episodes: each non-empty split still gets one
    small = split_by_episode(example_transitions(episode_length=[50, 5, 5]), seed=0)
    assert [len(_episodes(s)) for s in small] == [1, 1, 1]
    # ... also when the nearest boundary for train is the very end (no test split)
    lengths = [5, 5, 100]
    data = example_transitions(episode_length=lengths)
    for seed in range(6):
        train, val, test = split_by_episode(data, fractions=(0.9, 0.1, 0.0), seed=seed)
        assert len(_episodes(train)) >= 1 and len(_episodes(val)) >= 1 and len(test) == 0
        assert len(train) + len(val) == 110


def test_random_split(data):
    n = len(data)
    splits = split_random(data, seed=1)
    assert [len(s) for s in splits] == [
        round(0.7 * n),
        round(0.91 * n) - round(0.7 * n),
        n - round(0.91 * n),
    ]
    key = lambda td: set(zip(td["episode"].tolist(), td["step"].tolist()))  # noqa: E731
    keys = [key(s) for s in splits]
    assert not (keys[0] & keys[1] or keys[0] & keys[2] or keys[1] & keys[2])
    assert len(set.union(*keys)) == n
    again = split_random(data, seed=1)
    assert torch.equal(again.test["step"], splits.test["step"])
    # episodes are spread: most episodes appear in more than one split
    shared = _episodes(splits.train) & _episodes(splits.validation)
    assert len(shared) > 0.8 * len(_episodes(data))


def test_windows_are_consecutive_inside_one_episode(data):
    val = split_by_episode(data, seed=0).validation
    w = sample_windows(val, horizon=10, num_windows=64, seed=0)
    assert w.batch_size == (64, 10)  # H = 10 transitions
    assert bool((w["episode"] == w["episode"][:, :1]).all())
    torch.testing.assert_close(w["step"] - w["step"][:, :1], torch.arange(10).expand(64, 10))
    # H + 1 chained states: next observation of j is the observation of j + 1
    torch.testing.assert_close(w["next", "observation"][:, :-1], w["observation"][:, 1:])
    # without replacement, distinct starts
    starts = list(zip(w["episode"][:, 0].tolist(), w["step"][:, 0].tolist()))
    assert len(set(starts)) == 64


def test_windows_match_the_source_rows():
    data = example_transitions(episode_length=[3, 8])
    w = sample_windows(data, horizon=5, num_windows=4, seed=0)
    # the only valid starts are rows 3..6 (episode 1, steps 0..3)
    assert sorted(w["step"][:, 0].tolist()) == [0, 1, 2, 3]
    for k in range(4):
        row = 3 + int(w["step"][k, 0])
        torch.testing.assert_close(w["observation"][k], data["observation"][row : row + 5])
        torch.testing.assert_close(w["action"][k], data["action"][row : row + 5])


def test_windows_deterministic_and_with_replacement(data):
    a = sample_windows(data, horizon=1, num_windows=16, seed=5)
    b = sample_windows(data, horizon=1, num_windows=16, seed=5)
    assert torch.equal(a["observation"], b["observation"])
    small = example_transitions(episode_length=[4])
    w = sample_windows(small, horizon=3, num_windows=10, seed=0, replace=True)
    assert w.batch_size == (10, 3) and set(w["step"][:, 0].tolist()) <= {0, 1}


def test_windows_errors():
    data = example_transitions(episode_length=[5, 7])
    with pytest.raises(
        WindowError,
        match=r"no episode is long enough for horizon=8 \(needs 8 consecutive transitions, "
        r"the longest run has 7\)",
    ):
        sample_windows(data, horizon=8, num_windows=1)
    assert sample_windows(data, horizon=7, num_windows=1).batch_size == (1, 7)
    with pytest.raises(
        WindowError, match="num_windows=5 exceeds the 4 distinct windows for horizon=5"
    ):
        sample_windows(data, horizon=5, num_windows=5)
    for bad in (-1, 0, True):
        with pytest.raises(WindowError, match=f"horizon: expected an integer >= 1, got {bad}"):
            sample_windows(data, horizon=bad, num_windows=1)
    with pytest.raises(WindowError, match="num_windows: expected an integer >= 1, got 0"):
        sample_windows(data, horizon=1, num_windows=0)


def test_random_split_gives_few_windows(data):
    val = split_random(data, seed=0).validation
    with pytest.raises(WindowError, match="no episode is long enough for horizon=10"):
        sample_windows(val, horizon=10, num_windows=1)
