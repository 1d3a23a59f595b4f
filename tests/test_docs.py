from pathlib import Path

from lmag_core.docs import environment_markdown

ROOT = Path(__file__).resolve().parents[1]


def test_environment_md_is_generated_from_the_schema():
    current = (ROOT / "environment.md").read_text()
    assert current == environment_markdown(), "environment.md is stale: run `python -m lmag_core.docs > environment.md`"


def test_environment_md_documents_every_observation_and_preset():
    text = (ROOT / "environment.md").read_text()
    for name in ("cumsumfert", "istage", "xlai", "cleach", "tleachd", "RF5", "florida-1982", "zaragoza-1995"):
        assert name in text
