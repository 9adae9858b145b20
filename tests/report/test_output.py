"""report/output.py: standard JSON, atomic writes (nothing left on any error), output paths checked."""

import json
import math
import os

import numpy as np
import pytest

from nec_casadi.errors import InputError
from nec_casadi.report.output import (
    check_output_dir,
    check_output_file,
    json_text,
    standard,
    write_json_atomic,
    write_text_atomic,
)


def test_standard_json_has_no_nan_literal():
    obj = {"a": math.nan, "b": [1.0, math.inf, -math.inf], "c": np.float64("nan"), "d": np.arange(3),
           "e": np.bool_(True), "f": (np.int64(4), "x")}
    text = json_text(obj)
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None, None], "c": None, "d": [0, 1, 2], "e": True,
                                "f": [4, "x"]}
    assert standard({"k": [np.float32(0.5)]}) == {"k": [0.5]}


def test_atomic_write_leaves_nothing_on_error(tmp_path):
    target = tmp_path / "out.bin"

    def interrupted(tmp):
        tmp.write_text("partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_text_atomic(target, writer=interrupted)
    assert os.listdir(tmp_path) == []
    write_json_atomic(target, {"x": math.nan})
    assert json.loads(target.read_text()) == {"x": None} and os.listdir(tmp_path) == ["out.bin"]


def test_atomic_write_keeps_the_usual_mode(tmp_path):
    old = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "m.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "m.txt").stat().st_mode & 0o777 == 0o644  # not mkstemp's 0600


def test_atomic_write_onto_a_folder_is_an_input_error(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(InputError, match="cannot write"):
        write_text_atomic(tmp_path / "d", "x")
    assert os.listdir(tmp_path) == ["d"]


def test_output_paths_checked(tmp_path):
    (tmp_path / "file").write_text("x")
    assert check_output_file(None) is None
    assert check_output_file(tmp_path / "ok.json") == tmp_path / "ok.json"
    for bad, why in [(tmp_path / "missing" / "x.json", "does not exist"), (tmp_path / "file" / "x.json", "not a folder"),
                     (tmp_path, "is a folder"), ("/proc/x.json", "/proc")]:
        with pytest.raises(InputError, match=why):
            check_output_file(bad)
    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    for bad, why in [(tmp_path / "file", "not a folder"), (tmp_path / "file" / "sub", "not a folder"),
                     ("/sys/x", "/sys")]:
        with pytest.raises(InputError, match=why):
            check_output_dir(bad)
