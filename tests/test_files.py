"""Standard JSON for the files other tools read (render sidecar, validate's rows.json)."""

import json

import numpy as np

from mitsuspray._files import strict_json_text


def test_strict_json_writes_null_for_nan_and_infinities():
    obj = {"a": np.float64("nan"), "b": [1.5, float("inf"), -np.inf], "c": {"d": np.float32(2.0)},
           "e": (np.int64(3), "x")}
    text = strict_json_text(obj)
    assert json.loads(text) == {"a": None, "b": [1.5, None, None], "c": {"d": 2.0}, "e": [3, "x"]}
    assert "NaN" not in text and "Infinity" not in text
