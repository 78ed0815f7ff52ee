import re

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


def test_parse_assignments_nests_keys_and_keeps_the_text():
    assert parse_assignments(["a=1", "b.c=0.5", "d=hello", "e=true", "f=[1, 2]"]) == {
        "a": "1",
        "b": {"c": "0.5"},
        "d": "hello",
        "e": "true",
        "f": "[1, 2]",
    }
    assert parse_value("none") is None
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_assignments(["novalue"])


TYPED = {**DEFAULTS, "words": ["a", "b"], "sizes": [2, 3], "rates": [0.5]}


@pytest.mark.parametrize(
    "text, expected",
    [
        ("size=32", {"size": 32}),
        ("rate=1", {"rate": 1.0}),
        ("rate=-2.5e-3", {"rate": -2.5e-3}),
        ("flag=TRUE", {"flag": True}),
        # a text option takes the text: "none" is a word (posenet.backbone.freeze_until)
        ("name=none", {"name": "none"}),
        ("name=12", {"name": "12"}),
        ("nested.k=7", {"nested": {"k": 7}}),
        # an option declared None takes any literal, or the text
        ("opt=null", {"opt": None}),
        ("opt=2.5", {"opt": 2.5}),
        ("opt=imagenet", {"opt": "imagenet"}),
        # lists: Python literals, or bare words (the README's cameras=[fisheye-180])
        ("words=[fisheye-180]", {"words": ["fisheye-180"]}),
        (
            "words=[fisheye-180, 'pinhole-90', none]",
            {"words": ["fisheye-180", "pinhole-90", "none"]},
        ),
        ("words=['a', 'b']", {"words": ["a", "b"]}),
        ("words=[]", {"words": []}),
        ("words=[12, none]", {"words": ["12", "none"]}),
        ("words=['a,b']", {"words": ["a,b"]}),
        ("sizes=[4, 6.5]", {"sizes": [4, 6.5]}),
        ("rates=[1, 0.25]", {"rates": [1.0, 0.25]}),
    ],
)
def test_set_values_are_typed_by_the_declared_type(text, expected):
    assert merge(TYPED, parse_assignments([text])) == {**TYPED, **expected}


@pytest.mark.parametrize(
    "text, message",
    [
        ("size=none", "option x.size: expected int like 64, got 'none'"),
        ("size=null", "option x.size: expected int"),
        ("size=2.5", "option x.size: expected int"),
        ("size=1e999", "option x.size: expected int"),
        ("rate=inf", "option x.rate: expected a finite float"),
        ("rate=1e999", "option x.rate: expected a finite float"),
        ("rate=nan", "option x.rate: expected a finite float"),
        ("rate=none", "option x.rate: expected a finite float"),
        ("flag=1", "option x.flag: expected bool (true or false)"),
        ("flag=none", "option x.flag: expected bool"),
        ("nested=none", "option x.nested: expected a mapping"),
        ("nested.k=none", "option x.nested.k: expected int"),
        ("opt=1e999", "option x.opt: expected a finite number"),
        ("words=none", "option x.words: expected a list"),
        ("words=fisheye-180", "option x.words: expected a list"),
        ("words=[a, 'b]", "option x.words: expected a list"),
        ("words=[a, 'b,c']", "option x.words: expected a list"),
        ("words=[[a]]", "option x.words: expected a list"),
        ("sizes=[none]", "option x.sizes: expected a list of finite numbers"),
        ("sizes=[inf]", "option x.sizes: expected a list of finite numbers"),
        ("sizes=[1e999]", "option x.sizes: expected a list of finite numbers"),
        ("sizes=[true]", "option x.sizes: expected a list of finite numbers"),
    ],
)
def test_set_values_of_another_type_are_one_line_errors(text, message):
    with pytest.raises(ConfigError, match=re.escape(message)) as caught:
        merge(TYPED, parse_assignments([text]), where="x.")
    assert "\n" not in str(caught.value)


def test_python_values_are_typed_too():
    with pytest.raises(ConfigError, match="option x.size: expected int"):
        merge(TYPED, {"size": None}, where="x.")
    with pytest.raises(ConfigError, match="option x.rate: expected a finite float"):
        merge(TYPED, {"rate": float("inf")}, where="x.")
    with pytest.raises(ConfigError, match="option x.sizes: expected a list of finite numbers"):
        merge(TYPED, {"sizes": [float("nan")]}, where="x.")
    # typed once: a merged configuration merges again unchanged
    typed = merge(TYPED, parse_assignments(["rates=[1]", "name=none", "words=[a]"]))
    assert merge(TYPED, typed) == typed


def test_digest_is_order_independent_and_sensitive():
    assert digest({"a": 1, "b": 2}) == digest({"b": 2, "a": 1})
    assert digest({"a": 1}) != digest({"a": 2})
