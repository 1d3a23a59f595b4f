"""Encoders: compact (the paper's 27 tokens) and descriptive sentences, by name, for 9 and 7 soil layers."""

import numpy as np
import pytest

from lmag_core.text import CLS_ID, SEP_ID, CompactEncoder, DescriptiveEncoder, make_encoder
from lmag_core.text.normaliser import Normaliser
from lmag_core.variables import STATE_VARIABLES, VARIABLES, flat_names


def observation(n_layers: int = 9, seed: int = 0) -> dict[str, np.ndarray]:
    """A random in-range observation shaped as the environment's (scalars (1,)), with a few recognisable values."""
    rng = np.random.default_rng(seed)
    obs = {}
    for var in VARIABLES:
        if var.per_layer:
            obs[var.name] = rng.uniform(var.low, var.high, n_layers).astype(np.float32)
        else:
            obs[var.name] = np.array([rng.uniform(var.low, var.high)], dtype=np.float32)
    obs["dap"] = np.array([45.0], np.float32)
    obs["xlai"] = np.array([2.13], np.float32)
    return obs


def test_registry_builds_by_name_and_rejects_unknown():
    assert isinstance(make_encoder("compact"), CompactEncoder)
    assert isinstance(make_encoder("descriptive", numbers="physical"), DescriptiveEncoder)
    with pytest.raises(ValueError, match="unknown encoder"):
        make_encoder("verbose")
    with pytest.raises(ValueError, match="compact encoder writes normalised numbers only"):
        make_encoder("compact", numbers="physical")
    with pytest.raises(ValueError, match="numbers must be"):
        make_encoder("descriptive", numbers="words")


def test_compact_is_the_normalised_integers_in_schema_order():
    obs = observation()
    text = make_encoder("compact").encode(obs)
    integers = Normaliser(STATE_VARIABLES, 9).normalise(obs)
    assert text == " ".join(map(str, integers))
    parts = text.split(" ")
    assert len(parts) == 25
    names = flat_names(9)
    assert parts[names.index("dap")] == "45" and parts[names.index("xlai")] == "64"  # 2.13 / 10 * 300 = 63.9


@pytest.mark.parametrize("n_layers", [9, 7])
def test_compact_ids_have_cls_values_sep(n_layers):
    encoder = make_encoder("compact", n_layers=n_layers)
    ids, mask = encoder.encode_ids_batch([observation(n_layers, s) for s in range(5)])
    assert ids.shape == (5, 16 + n_layers + 2) and (mask == 1).all()
    assert (ids[:, 0] == CLS_ID).all() and (ids[:, -1] == SEP_ID).all()
    assert encoder.encode_ids(observation(n_layers)).shape == (16 + n_layers + 2,)


def test_encoders_are_deterministic():
    for name, numbers in [
        ("compact", "normalised"),
        ("descriptive", "normalised"),
        ("descriptive", "physical"),
    ]:
        a, b = make_encoder(name, numbers=numbers), make_encoder(name, numbers=numbers)
        obs = observation(seed=3)
        assert a.encode(obs) == a.encode(obs) == b.encode(obs)
        assert a.encode(obs) != a.encode(observation(seed=4))


def test_descriptive_sentences_physical_and_normalised():
    obs = observation()
    physical = make_encoder("descriptive", numbers="physical").encode(obs)
    assert "Days after planting is 45 d." in physical
    assert "Leaf area index is 2.13 m²/m²." in physical
    assert f"Volumetric soil water content of layer 9 is {obs['sw'][8]:.3f} cm³/cm³." in physical
    assert physical.count(". ") == 24  # 25 sentences
    normalised = make_encoder("descriptive").encode(obs)
    assert "Days after planting is 45." in normalised and "Leaf area index is 64." in normalised
    assert "m²" not in normalised


def test_descriptive_partial_observation_and_seven_layers():
    encoder = make_encoder("descriptive", variables=("xlai", "sw", "dap"), numbers="physical", n_layers=7)
    text = encoder.encode(observation(7))
    assert text.startswith("Leaf area index is 2.13") and text.endswith("Days after planting is 45 d.")
    assert "of layer 7 is" in text and "of layer 8" not in text
    assert "Solar radiation" not in text
    with pytest.raises(ValueError, match="expected 7"):
        encoder.encode(observation(9))


def test_descriptive_ids_are_padded_with_a_mask():
    encoder = make_encoder("descriptive", variables=("dap", "xlai"), numbers="physical")
    short = observation()
    long_ = observation()
    long_["dap"] = np.array([123.0], np.float32)
    long_["xlai"] = np.array([7.777], np.float32)
    ids, mask = encoder.encode_ids_batch([short, long_])
    assert ids.shape == mask.shape and ids[0, 0] == CLS_ID
    lengths = mask.sum(axis=1)
    assert ids[0, lengths[0] - 1] == SEP_ID and ids[1, lengths[1] - 1] == SEP_ID
    assert (ids[mask == 0] == 0).all()


def test_compact_subset_changes_length_not_order():
    encoder = make_encoder("compact", variables=("xlai", "dap"))
    assert encoder.encode(observation()) == "64 45"
    assert encoder.encode_ids(observation()).shape == (4,)


def test_0d_scalars_encode_as_their_shape_1_observation():
    """Observations written by hand with 0-d (or plain number) scalars give the same text and ids."""
    obs = observation()
    by_hand = {k: v if k == "sw" else np.asarray(v[0]) for k, v in obs.items()}
    by_hand["dap"] = 45.0
    for name, numbers in [("compact", "normalised"), ("descriptive", "physical")]:
        encoder = make_encoder(name, numbers=numbers)
        assert encoder.encode(by_hand) == encoder.encode(obs)
        np.testing.assert_array_equal(encoder.encode_ids(by_hand), encoder.encode_ids(obs))
