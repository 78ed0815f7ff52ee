import pytest

from locbench.config import digest, freeze, merge, parse_assignments, parse_value
from locbench.errors import ConfigError

DEFAULTS = {"size": 64, "rate": 0.1, "name": "a", "flag": False, "nested": {"k": 1}, "opt": None}


def test_merge_overrides_and_coerces():
    out = merge(DEFAULTS, {"size": 32, "rate": 1, "nested": {"k": 2}, "opt": "x"})
    assert out == {**DEFAULTS, "size": 32, "rate": 1.0, "nested": {"k": 2}, "opt": "x"}
    assert isinstance(out["rate"], float)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"sise": 3}, "unknown option x.sise"),
        ({"nested": {"j": 1}}, "unknown option x.nested.j"),
        ({"size": "big"}, "option x.size: expected int"),
        ({"flag": 1}, "option x.flag: expected bool"),
    ],
)
def test_merge_rejects_unknown_keys_and_wrong_types(overrides, message):
    with pytest.raises(ConfigError, match=message):
        merge(DEFAULTS, overrides, where="x.")


def test_frozen_configuration_is_immutable():
    conf = freeze(merge(DEFAULTS, {}))
    with pytest.raises(TypeError):
        conf["size"] = 1
    with pytest.raises(TypeError):
        conf["nested"]["k"] = 3


def test_parse_assignments():
    assert parse_assignments(["a=1", "b.c=0.5", "d=hello", "e=true", "f=[1, 2]"]) == {
        "a": 1,
        "b": {"c": 0.5},
        "d": "hello",
        "e": True,
        "f": [1, 2],
    }
    assert parse_value("none") is None
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_assignments(["novalue"])


def test_digest_is_order_independent_and_sensitive():
    assert digest({"a": 1, "b": 2}) == digest({"b": 2, "a": 1})
    assert digest({"a": 1}) != digest({"a": 2})
