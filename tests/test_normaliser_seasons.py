"""Normalisation ranges against whole DSSAT seasons: under the baselines and random actions, at most 1% of
values clip and every variable that varies physically takes at least 10 distinct integers."""

import numpy as np
import pytest
from conftest import needs_data

from lmag_core.env.baselines import make_baseline
from lmag_core.env.maize import DSSATMaizeEnv
from lmag_core.text.normaliser import clip_report
from lmag_core.variables import variable

# Florida's water table moves between 170 and 180 cm under heavy irrigation: 11 distinct physical values,
# but only 6 integers at the schema's 2 cm step (range 0..600). Proposed fix: wtdep range 0..300 (1 cm).
# The marker switches itself off once variables.py has that range, and then the test must pass.
WTDEP_TOO_COARSE = pytest.mark.xfail(
    variable("wtdep").high > 300, reason="wtdep range 0..600 cm too coarse for Florida", strict=True
)


def season_observations(env: DSSATMaizeEnv, policy=None, rng=None, seed: int = 0) -> list[dict]:
    """Every daily observation of one season, under a baseline policy or uniformly random actions."""
    obs, _ = env.reset(seed=seed)
    if policy is not None:
        policy.reset()
    observations = [obs]
    while True:
        if policy is not None:
            action = policy.decide(obs).env_action()
        else:
            n, w = rng.choice([0.0, 40.0, 80.0, 120.0, 160.0]), rng.choice([0.0, 6.0, 12.0, 18.0, 24.0])
            action = {"anfer": np.array([n], np.float32), "amir": np.array([w], np.float32)}
        obs, _, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        if terminated or truncated:
            return observations


def check_site(site: str, weather: str | None, baselines: list[str]) -> None:
    env = DSSATMaizeEnv(site=site, weather=weather, action_format="dict")
    observations = []
    for i, name in enumerate(baselines):
        observations += season_observations(env, policy=make_baseline(name), seed=i)
    observations += season_observations(env, rng=np.random.default_rng(0), seed=len(baselines))
    env.close()
    report = clip_report(observations)
    table = "\n".join(f"{k}: {v}" for k, v in report.to_dict().items())
    assert report.passed, f"{site}: {report.failures()}\n{table}"


@pytest.mark.slow
@WTDEP_TOO_COARSE
def test_ranges_fit_florida_seasons():
    check_site("florida", None, ["florida-guideline", "gym-dssat-expert", "null"])


@pytest.mark.slow
@needs_data
@WTDEP_TOO_COARSE
def test_ranges_fit_florida_1982_historical_seasons():
    check_site("florida-1982", "historical", ["florida-guideline", "gym-dssat-expert"])


@pytest.mark.slow
@needs_data
def test_ranges_fit_zaragoza_seasons():
    check_site("zaragoza-1995", "fixed", ["zaragoza-survey", "null"])
