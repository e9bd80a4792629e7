"""``torchrl-bv tune``: a continued or resumed study draws what an uninterrupted one draws."""

import pytest

optuna = pytest.importorskip("optuna", reason="Optuna is not installed (torchrl_bv[optuna])")

from torchrl_bv.experiment.tune import TuneSettings, trial_sampler_seed, tune  # noqa: E402


def _runner(calls):
    """A stand-in for a training run: val_meta falls with the epoch, lowest at alpha 0.3."""

    def run_trial(overrides, run_dir, callback):
        alpha = float(overrides[-1].split("=", 1)[1])
        calls.append(alpha)
        curve = {}
        for epoch in range(4):
            curve[epoch] = (alpha - 0.3) ** 2 + 1.0 / (epoch + 1)
            callback(epoch, {"val_meta": curve[epoch]})
        return curve

    return run_trial


def _draws(summary):
    return [(t["number"], t["loss.alpha"], t["state"]) for t in summary["trials"]]


@pytest.mark.parametrize("stops", [(2, 3), (4, 11)])
def test_a_continued_study_equals_an_uninterrupted_one(tmp_path, stops):
    """Past TPE's 10 random startup trials too, with the median pruner at work."""
    settings = dict(startup_trials=2, warmup_epochs=1, last_epochs=2)
    fresh = tune(
        tmp_path / "fresh", ["seed=0"], _runner([]), TuneSettings(trials=stops[-1], **settings)
    )
    calls = []
    for trials in stops:
        continued = tune(
            tmp_path / "continued",
            ["seed=0"],
            _runner(calls),
            TuneSettings(trials=trials, **settings),
        )
    assert _draws(continued) == _draws(fresh)
    assert len(calls) == stops[-1]  # every trial ran once
    # the reported bug: the sampler, seeded anew, gave trial 2 the value of trial 0
    values = [t["loss.alpha"] for t in continued["trials"]]
    assert len(set(values)) == len(values)


def test_the_seed_is_the_studys_and_each_trial_draws_from_its_own_stream(tmp_path):
    a = tune(tmp_path / "a", ["seed=0"], _runner([]), TuneSettings(trials=3, sampler_seed=0))
    b = tune(tmp_path / "b", ["seed=0"], _runner([]), TuneSettings(trials=3, sampler_seed=1))
    assert [t["loss.alpha"] for t in a["trials"]] != [t["loss.alpha"] for t in b["trials"]]
    # trial n of seed s is drawn by TPESampler(seed=trial_sampler_seed(s, n)): its
    # startup trials are RandomSampler(seed) draws, uniform on [low, high]
    for trial in a["trials"]:
        sampler = optuna.samplers.RandomSampler(seed=trial_sampler_seed(0, trial["number"]))
        study = optuna.create_study(sampler=sampler)
        assert study.ask().suggest_float("loss.alpha", 0.0, 1.0) == trial["loss.alpha"]
    # no two (seed, number) pairs share a stream, unlike seed + number
    assert trial_sampler_seed(0, 1) != trial_sampler_seed(1, 0)
