"""Normaliser: affine map onto 0..300, clipping with counts, named flattening, clip_report."""

import numpy as np
import pytest

from lmag_core.text.normaliser import Normaliser, clip_report, flatten
from lmag_core.variables import NORMALISED_MAX, STATE_VARIABLES, VARIABLES, flat_names, scalar, variable


def observation(n_layers: int = 9, fraction: float = 0.5) -> dict[str, np.ndarray]:
    """Every variable at ``fraction`` of its range; sw layers at distinct values."""
    obs = {}
    for var in VARIABLES:
        value = var.low + fraction * (var.high - var.low)
        if var.per_layer:
            obs[var.name] = np.linspace(0.1, 0.1 + 0.01 * (n_layers - 1), n_layers, dtype=np.float32)
        else:
            obs[var.name] = np.asarray(value, dtype=np.float32)
    return obs


def test_endpoints_and_midpoint_of_every_variable():
    norm = Normaliser(STATE_VARIABLES, n_layers=9)
    lows = {v.name: np.asarray(v.low, np.float32) for v in VARIABLES}
    highs = {v.name: np.asarray(v.high, np.float32) for v in VARIABLES}
    lows["sw"], highs["sw"] = np.zeros(9, np.float32), np.full(9, 0.6, np.float32)
    assert (norm.normalise(lows) == 0).all()
    assert (norm.normalise(highs) == NORMALISED_MAX).all()
    mid = observation(fraction=0.5)
    mid["sw"] = np.full(9, 0.3, np.float32)
    assert (norm.normalise(mid) == 150).all()
    assert sum(norm.clip_counts.values()) == 0


def test_affine_steps_and_round_half_up():
    steps = np.arange(0, 300)
    for var in VARIABLES:
        norm = Normaliser((var.name,), n_layers=1)
        below = var.low + (steps + 0.4) * var.resolution
        above = var.low + (steps + 0.6) * var.resolution
        assert (norm.normalise_values(below[:, None])[:, 0] == steps).all(), var.name
        assert (norm.normalise_values(above[:, None])[:, 0] == steps + 1).all(), var.name
    xlai = Normaliser(("xlai",), n_layers=0)
    assert xlai.normalise_values(np.array([[4.5 / 30], [5.5 / 30]]))[:, 0].tolist() == [
        5,
        6,
    ]  # half up, not even


def test_clipping_is_counted_per_value_and_resettable():
    norm = Normaliser(STATE_VARIABLES, n_layers=9)
    obs = observation()
    obs["xlai"] = np.asarray(12.0, np.float32)  # above 10
    obs["tmax"] = np.asarray(-35.0, np.float32)  # below -20
    obs["sw"] = np.array([0.7] + [0.2] * 8, np.float32)  # layer 1 above 0.6
    out = norm.normalise(obs)
    names = norm.flat_names
    assert (
        out[names.index("xlai")] == 300 and out[names.index("tmax")] == 0 and out[names.index("sw1")] == 300
    )
    counts = norm.clip_counts
    assert counts["xlai"] == counts["tmax"] == counts["sw1"] == 1
    assert sum(counts.values()) == 3
    assert norm.clip_counts_by_variable["sw"] == 1 and norm.clip_counts_by_variable["dap"] == 0
    norm.normalise(obs)
    assert norm.clip_counts["xlai"] == 2 and norm.n_observations == 2
    norm.reset_clip_counts()
    assert sum(norm.clip_counts.values()) == 0 and norm.n_observations == 0


def test_flatten_is_by_name_for_nine_and_seven_layers():
    for n_layers in (9, 7):
        obs = observation(n_layers)
        values = flatten(obs)
        names = flat_names(n_layers)
        assert values.shape == (16 + n_layers,) and len(names) == len(values)
        for name in STATE_VARIABLES:
            if variable(name).per_layer:
                layers = [values[names.index(f"{name}{i + 1}")] for i in range(n_layers)]
                np.testing.assert_allclose(layers, obs[name])
            else:
                assert values[names.index(name)] == pytest.approx(float(obs[name]))
        # the variable after sw is swfac whatever the layer count
        assert names[names.index(f"sw{n_layers}") + 1] == "swfac"


def test_scalars_read_alike_as_shape_1_0d_or_numbers():
    """The environment's shape-(1,) scalars, 0-d arrays and numbers flatten and normalise to the same values."""
    obs = observation()
    observed = {k: v.reshape(-1) for k, v in obs.items()}  # as the environment returns them
    numbers = {k: v if variable(k).per_layer else float(v) for k, v in obs.items()}
    norm = Normaliser(STATE_VARIABLES, n_layers=9)
    for other in (observed, numbers):
        np.testing.assert_array_equal(flatten(other), flatten(obs))
        np.testing.assert_array_equal(norm.normalise(other), norm.normalise(obs))
    assert scalar(observed, "dap") == scalar(obs, "dap") == scalar(numbers, "dap") == 150.0
    with pytest.raises(ValueError, match="scalar variable"):
        flatten({**observed, "dap": np.array([1.0, 2.0], np.float32)})
    with pytest.raises(ValueError, match="per soil layer"):
        scalar(observed, "sw")


def test_subset_and_inferred_layers():
    norm = Normaliser(("xlai", "sw", "dap"))
    out = norm.normalise(observation(7))
    assert norm.n_layers == 7 and norm.flat_names == (
        "xlai",
        "sw1",
        "sw2",
        "sw3",
        "sw4",
        "sw5",
        "sw6",
        "sw7",
        "dap",
    )
    assert out[0] == 150 and out[-1] == 150
    with pytest.raises(ValueError, match="9 soil layers, expected 7"):
        norm.normalise(observation(9))


def test_bad_observations_raise():
    norm = Normaliser(STATE_VARIABLES, n_layers=9)
    obs = observation()
    del obs["xlai"]
    with pytest.raises(KeyError, match="xlai"):
        norm.normalise(obs)
    obs = observation()
    obs["dap"] = np.asarray(np.nan, np.float32)
    with pytest.raises(ValueError, match="dap"):
        norm.normalise(obs)
    with pytest.raises(KeyError, match="unknown observation variable"):
        Normaliser(("not_a_variable",))


def test_denormalise_inverts_to_within_one_step():
    norm = Normaliser(STATE_VARIABLES, n_layers=9)
    physical = norm.flatten(observation(fraction=0.37))
    back = norm.denormalise(norm.normalise_values(physical))
    steps = np.array(
        [
            variable(n.rstrip("0123456789") if n.startswith("sw") and n != "swfac" else n).resolution
            for n in norm.flat_names
        ]
    )
    assert (np.abs(back - physical) <= steps / 2 + 1e-6).all()


def synthetic_season(n_days: int = 150, n_layers: int = 9) -> list[dict[str, np.ndarray]]:
    """Observations sweeping each range smoothly (wtdep constant, as without a water table)."""
    days = []
    for day in range(n_days):
        t = day / (n_days - 1)
        obs = observation(n_layers, fraction=0.05 + 0.6 * t)
        obs["sw"] = np.linspace(0.1, 0.4, n_layers, dtype=np.float32) * (0.5 + 0.5 * t)
        obs["wtdep"] = np.asarray(0.0, np.float32)
        days.append(obs)
    return days


def test_clip_report_passes_a_smooth_season_and_exempts_constants():
    report = clip_report(synthetic_season())
    rows = {r.name: r for r in report.rows}
    assert rows["wtdep"].exempt and rows["wtdep"].distinct_physical == 1
    assert rows["dap"].distinct_integers >= 10 and not rows["dap"].exempt
    assert report.clip_fraction == 0 and report.passed, report.failures()
    assert set(report.to_dict()) == set(STATE_VARIABLES)


def test_clip_report_fails_on_clipping_and_on_coarse_ranges():
    season = synthetic_season()
    for obs in season[:10]:
        obs["xlai"] = np.asarray(25.0, np.float32)  # 4 variables x 10 days clip
        obs["topwt"] = np.asarray(40000.0, np.float32)
        obs["grnwt"] = np.asarray(20000.0, np.float32)
        obs["totir"] = np.asarray(2000.0, np.float32)
    report = clip_report(season)
    assert report.clip_fraction == pytest.approx(40 / (150 * 25))
    assert report.clip_fraction > 0.01 and not report.passed
    assert any("clipped" in f for f in report.failures())

    coarse = synthetic_season()
    for day, obs in enumerate(coarse):
        obs["cumsumfert"] = np.asarray(
            day * 1.0, np.float32
        )  # 150 distinct kg, only ~5 integers (40 kg steps)
    report = clip_report(coarse)
    row = {r.name: r for r in report.rows}["cumsumfert"]
    assert row.distinct_physical == 150 and row.distinct_integers < 10
    assert not row.ok and not report.passed
    assert any(f.startswith("cumsumfert") for f in report.failures())
