"""Facts about the uncased BERT WordPiece tokenizer that motivate the compact encoding (paper, section 3)."""

import numpy as np
import pytest

from lmag_core.text import CLS_ID, SEP_ID, make_encoder
from lmag_core.text.tokens import IntegerTokenTable, default_token_table, load_tokenizer
from lmag_core.variables import NORMALISED_MAX, VARIABLES


@pytest.fixture(scope="module")
def tokenizer():
    return load_tokenizer()


def ids(tokenizer, text: str) -> list[int]:
    return tokenizer(text, add_special_tokens=False)["input_ids"]


def test_the_papers_examples(tokenizer):
    assert ids(tokenizer, "360") == [9475]
    assert ids(tokenizer, "361") == [4029, 2487]
    assert ids(tokenizer, "0.1") == [1014, 1012, 1015]
    assert tokenizer.cls_token_id == CLS_ID == 101 and tokenizer.sep_token_id == SEP_ID == 102


def test_every_integer_up_to_300_is_one_token(tokenizer):
    encoded = tokenizer([str(i) for i in range(NORMALISED_MAX + 1)], add_special_tokens=False)["input_ids"]
    assert all(len(e) == 1 for e in encoded)
    assert len({e[0] for e in encoded}) == NORMALISED_MAX + 1
    assert tokenizer.unk_token_id not in {e[0] for e in encoded}


def test_table_lookup_equals_the_tokenizer(tokenizer):
    rng = np.random.default_rng(0)
    integers = rng.integers(0, NORMALISED_MAX + 1, size=(300, 25))
    integers[0], integers[1] = 0, NORMALISED_MAX
    table_ids = default_token_table().ids(integers)
    texts = [" ".join(map(str, row)) for row in integers]
    real = np.asarray(tokenizer(texts)["input_ids"])
    assert real.shape == (300, 27)
    np.testing.assert_array_equal(table_ids, real)
    np.testing.assert_array_equal(IntegerTokenTable(tokenizer).ids(integers), real)


def test_compact_encoder_ids_equal_the_tokenizer_on_its_text(tokenizer):
    rng = np.random.default_rng(1)
    encoder = make_encoder("compact")
    observations = []
    for _ in range(50):
        obs = {
            v.name: np.asarray(rng.uniform(v.low - 0.1 * (v.high - v.low), v.high * 1.1), np.float32)
            for v in VARIABLES
            if not v.per_layer
        }
        obs["sw"] = rng.uniform(0, 0.7, 9).astype(np.float32)
        observations.append(obs)
    fast, mask = encoder.encode_ids_batch(observations)
    slow = np.asarray(tokenizer(encoder.encode_batch(observations))["input_ids"])
    assert fast.shape == slow.shape == (50, 27) and (mask == 1).all()
    np.testing.assert_array_equal(fast, slow)


def test_table_rejects_unnormalised_numbers():
    with pytest.raises(ValueError, match="normalise first"):
        default_token_table().ids(np.array([[1, 301]]))
