"""Observations as text: normalisation onto 0..300, encoders and token ids."""

from lmag_core.text.encoders import ENCODERS, CompactEncoder, DescriptiveEncoder, Encoder, make_encoder
from lmag_core.text.normaliser import ClipReport, Normaliser, clip_report, flatten
from lmag_core.text.tokens import CLS_ID, SEP_ID, IntegerTokenTable, bundled_model_dir, load_tokenizer

__all__ = [
    "CLS_ID",
    "ENCODERS",
    "SEP_ID",
    "ClipReport",
    "CompactEncoder",
    "DescriptiveEncoder",
    "Encoder",
    "IntegerTokenTable",
    "Normaliser",
    "bundled_model_dir",
    "clip_report",
    "flatten",
    "load_tokenizer",
    "make_encoder",
]
