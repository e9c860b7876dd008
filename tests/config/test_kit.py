"""config/kit.py: every validator names the file and the key in one line."""

from __future__ import annotations

import pickle

import pytest

from ttavo_jax.config import kit
from ttavo_jax.config.kit import ConfigError

F, K = "f.toml", "a.b"

# (validator call on F, K, expected message fragment)
FAILURES = [
    (lambda: kit.number(F, K, "x"), "expected a number, got a string"),
    (lambda: kit.number(F, K, True), "expected a number, got a boolean"),
    (lambda: kit.number(F, K, float("nan")), "must be finite"),
    (lambda: kit.number(F, K, 10**400), "must be finite"),
    (lambda: kit.at_least(F, K, 0.5, 1.0), "must be ≥ 1, got 0.5"),
    (lambda: kit.at_least(F, K, 1.0, 1.0, inclusive=False), "must be > 1, got 1"),
    (lambda: kit.positive(F, K, 0), "must be > 0, got 0"),
    (lambda: kit.nonnegative(F, K, -1), "must be ≥ 0, got -1"),
    (lambda: kit.at_most(F, K, 200.0, 180.0), "must be ≤ 180, got 200"),
    (lambda: kit.integer(F, K, 1.0), "expected an integer, got a float"),
    (lambda: kit.integer(F, K, False), "expected an integer, got a boolean"),
    (lambda: kit.integer(F, K, 0, 1), "must be ≥ 1, got 0"),
    (lambda: kit.integer(F, K, 10**15, 1, 10**9), "must be ≤ 1,000,000,000"),
    (lambda: kit.uint32(F, K, 2**32), "must be < 2**32"),
    (lambda: kit.uint32(F, K, -1), "must be ≥ 0"),
    (lambda: kit.boolean(F, K, 1), "expected a boolean, got an integer"),
    (lambda: kit.string(F, K, []), "expected a string, got an array"),
    (lambda: kit.choice(F, K, "c", ("a", "b")), "must be one of a | b, got 'c'"),
    (lambda: kit.choice(F, K, 3, ("a", "b")), "expected a string, got an integer"),
    (lambda: kit.name(F, K, "a/b"), "non-empty string without '/'"),
    (lambda: kit.name(F, K, ""), "non-empty string without '/'"),
    (lambda: kit.vector(F, K, [1.0], 2, "a pair [x, y]"), "a pair [x, y], got 1 el"),
    (lambda: kit.vector(F, K, {}, 2, "a pair [x, y]"), "a pair [x, y], got a table"),
    (lambda: kit.number_range(F, K, [1, 2, 3], 0.0), "[low, high] or a number"),
    (lambda: kit.number_range(F, K, [2, 1], 0.0), "low 2 > high 1"),
    (lambda: kit.number_range(F, K, 0.0, 0.0, inclusive=False), "must be > 0"),
    (lambda: kit.integer_range(F, K, [3, 1], 0), "min 3 > max 1"),
    (lambda: kit.integer_range(F, K, [1], 0), "[min, max] or an integer"),
    (lambda: kit.integer_range(F, K, 20, 0, 16), "must be ≤ 16"),
    (lambda: kit.table(F, K, 1), "must be a table, got an integer"),
    (lambda: kit.table_array(F, K, {"x": 1}), "must be an array of tables ([[a.b]])"),
    (lambda: kit.steps(F, K, 1e9, 0.1), "more than the limit of 10,000,000"),
    (lambda: kit.steps(F, K, 1e308, 1e-308), "more than the limit"),
    (lambda: kit.steps(F, K, 0.01, 0.1), "0.01 s is shorter than dt 0.1 s"),
    (lambda: kit.steps(F, K, 0.01, 0.1, too_short="must be ≥ dt"), "must be ≥ dt"),
    (lambda: kit.steps(F, K, 100.0, 0.1, maximum=999), "limit of 999"),
]


@pytest.mark.parametrize("call,fragment", FAILURES, ids=[f for _, f in FAILURES])
def test_validator_messages_name_file_and_key(call, fragment):
    with pytest.raises(ConfigError) as info:
        call()
    err = info.value
    assert err.file == F and err.key.startswith(K) and fragment in err.message
    assert str(err) == f"{F}: {err.key}: {err.message}" and "\n" not in str(err)


def test_sub_keys_name_the_element():
    with pytest.raises(ConfigError) as info:
        kit.vector(F, K, [1.0, "x"], 2, "a pair")
    assert info.value.key == "a.b[1]"
    with pytest.raises(ConfigError) as info:
        kit.number_range(F, K, [-1.0, 2.0], 0.0)
    assert info.value.key == "a.b[0]"


def test_valid_values_come_back_normalised():
    assert kit.number(F, K, 3) == 3.0 and isinstance(kit.number(F, K, 3), float)
    assert kit.integer(F, K, 5, 1, 5) == 5
    assert kit.uint32(F, K, 2**32 - 1) == 2**32 - 1
    assert kit.vector(F, K, [1, 2], 2, "a pair") == (1.0, 2.0)
    assert kit.number_range(F, K, 2.0, 0.0) == (2.0, 2.0)
    assert kit.number_range(F, K, [1, 2], 0.0) == (1.0, 2.0)
    assert kit.integer_range(F, K, [1, 3], 1) == (1, 3)
    assert kit.steps(F, K, 250.0, 0.1) == 2500
    assert kit.steps(F, K, kit.MAX_STEPS * 0.1, 0.1) == kit.MAX_STEPS
    assert kit.choice(F, K, "a", ("a",)) == "a" and kit.boolean(F, K, False) is False


def test_check_keys():
    kit.check_keys(F, "t.", {"a": 1}, ("a",), ("b",))
    with pytest.raises(ConfigError, match=r"^f.toml: t.c: unknown key$"):
        kit.check_keys(F, "t.", {"a": 1, "c": 2}, ("a",), ("b",))
    with pytest.raises(ConfigError, match=r"^f.toml: t.a: missing required key$"):
        kit.check_keys(F, "t.", {"b": 1}, ("a",), ("b",))


def test_error_contract():
    err = ConfigError("p.toml", "x", "two\n  lines")
    assert (err.file, err.key, err.message) == ("p.toml", "x", "two lines")
    assert str(err) == "p.toml: x: two lines"
    assert isinstance(err, Exception)
    back = pickle.loads(pickle.dumps(err))  # crosses process boundaries intact
    assert (back.file, back.key, back.message, str(back)) == (
        err.file,
        err.key,
        err.message,
        str(err),
    )


def test_read_toml_errors(tmp_path):
    good = tmp_path / "g.toml"
    good.write_text("[a]\nb = 1\n")
    assert kit.read_toml(good) == {"a": {"b": 1}}
    with pytest.raises(ConfigError, match=r"m.toml: \(file\): file not found"):
        kit.read_toml(tmp_path / "m.toml")
    with pytest.raises(ConfigError, match=r"\(file\): is a directory"):
        kit.read_toml(tmp_path)
    bad = tmp_path / "s.toml"
    bad.write_text("a = = 1\n")
    with pytest.raises(ConfigError, match=r"s.toml: \(toml syntax\): .*line 1"):
        kit.read_toml(bad)
    bad.write_bytes(b"a = '\xff'\n")
    with pytest.raises(ConfigError, match=r"s.toml: \(toml"):
        kit.read_toml(bad)
    with pytest.raises(ConfigError, match=r"^<default>: \(toml syntax\): "):
        kit.loads_toml("a = = 1", "<default>")
