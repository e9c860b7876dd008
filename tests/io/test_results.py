"""Results files: deterministic cells and CSV, npz round trip, corrupt files named,
strict JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ttavo_jax.io.results import (
    CorruptFile,
    csv_text,
    format_cell,
    json_ready,
    json_text,
    npz_bytes,
    read_npz,
    write_json,
)


def test_format_cell():
    assert format_cell(True, 9) == "1" and format_cell(np.bool_(False), 9) == "0"
    assert format_cell(np.int32(-7), 9) == "-7"
    assert format_cell(np.float32(0.1), 9) == "0.100000001"
    assert format_cell(0.1, 17) == "0.10000000000000001"
    assert format_cell(math.nan, 9) == ""
    assert format_cell(-math.inf, 9) == "-inf" and format_cell(np.inf, 9) == "inf"
    assert format_cell("head-on", 9) == "head-on"


def test_csv_text_quotes_only_when_needed():
    text = csv_text(["a", "b,c"], [["1", 'say "hi"'], ["", "x\ny"]])
    assert text == 'a,"b,c"\n1,"say ""hi"""\n,"x\ny"\n'


def test_npz_round_trip_and_corrupt_files(tmp_path):
    arrays = {"x": np.arange(3.0), "s": np.asarray("text")}
    path = tmp_path / "a.npz"
    path.write_bytes(npz_bytes(arrays))
    back = read_npz(path)
    assert set(back) == {"x", "s"} and np.array_equal(back["x"], arrays["x"])
    assert npz_bytes(arrays) == npz_bytes(arrays)  # deterministic bytes
    with pytest.raises(FileNotFoundError):
        read_npz(tmp_path / "missing.npz")
    for junk in (b"not an archive", npz_bytes(arrays)[:40], b""):
        path.write_bytes(junk)
        with pytest.raises(CorruptFile, match="a.npz"):
            read_npz(path)


def test_json_is_strict(tmp_path):
    record = {"x": np.float32(0.5), "n": np.int64(3), "bad": [math.nan, math.inf],
              "arr": np.arange(2), "t": (1, 2)}  # fmt: skip
    assert json_ready(record) == {
        "x": 0.5, "n": 3, "bad": [None, None], "arr": [0, 1], "t": [1, 2]
    }  # fmt: skip
    write_json(tmp_path / "r.json", record)
    text = (tmp_path / "r.json").read_text()
    assert text == json_text(record) and text.endswith("\n")
    assert json.loads(text)["bad"] == [None, None]
