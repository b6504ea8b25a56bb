"""The one JSON cleaner: what each kind of value becomes, and the cache keys it feeds."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from shapebench.geometry.cache import make_key
from shapebench.geometry.jsonable import jsonable


def test_each_kind_of_value():
    value = {7: [np.float64(1e-3), np.int32(4), np.bool_(True)], "arr": np.arange(3, dtype=np.int16),
             "path": Path("/a/b"), "nested": {"t": (1, 2.5, None, "x")}, "f32": np.float32(0.5),
             "obj": slice(1, 2), "nan": float("nan")}
    out = jsonable(value)
    assert out["7"] == [1e-3, 4, True] and type(out["7"][1]) is int and type(out["7"][2]) is bool
    assert out["arr"] == [0, 1, 2] and all(type(x) is int for x in out["arr"])
    assert out["path"] == "/a/b" and out["nested"] == {"t": [1, 2.5, None, "x"]}
    assert out["f32"] == 0.5 and type(out["f32"]) is float  # a number, never the string "0.5"
    assert out["obj"] == str(slice(1, 2)) and math.isnan(out["nan"])
    assert jsonable(slice(1, 2), fallback=repr) == "slice(1, 2, None)"
    assert json.loads(json.dumps(out, allow_nan=True))["7"] == [1e-3, 4, True]
    assert jsonable(np.complex128(1 + 2j)) == "(1+2j)"  # no JSON number: falls back
    assert list(jsonable({"b": 1, "a": {"d": 2, "c": 3}}, sort_keys=True)) == ["a", "b"]
    assert list(jsonable({"b": 1, "a": {"d": 2, "c": 3}}, sort_keys=True)["a"]) == ["c", "d"]
    assert jsonable(np.ones((2, 2)), array=lambda a: list(a.shape)) == [2, 2]


def test_cache_keys_unchanged():
    # The key this parameter set had before the cleaners were merged (bfedddb): existing
    # caches stay valid.
    params = {"k": np.int64(3), "x": np.float32(0.5), "arr": np.arange(4, dtype=np.int32),
              "path": Path("/a/b"), "nested": {"b": (1, 2.5, None, True), "a": "text"},
              7: [np.float64(1e-3)], "obj": slice(1, 2)}
    assert make_key("spectrum", "abc123", params, 2) == \
        "spectrum/5cb6e872ddaa749aec841408d2e0c872211db5be"
