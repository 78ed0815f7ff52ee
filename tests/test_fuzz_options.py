"""Property-based fuzzing of ``--set`` values (issue 39): every declared option of every
built-in localizer and study, given none, null, inf, nan, a number beyond a float, a
word, a list or a mapping of the wrong kind, as ``--set`` text.

The contract, checked where the commands check it (the runner's localizer setup, a
study's configuration and its own checks), before any work:

- the value is refused with a LocbenchError that exits 2, one line that names the
  option; or
- it is valid: the resolved configuration holds it typed as the option's default is
  (bool, int, finite float, text, a mapping, a list of text or of finite numbers); an
  option whose default is None holds None, a text or a finite number, its localizer's
  ``validate_conf`` having checked which. An option's default written as a user writes
  it (lists as bare words) is always valid and gives the default.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from testdata import record_fuzz_case, timed_fuzz

from locbench.config import parse_assignments, thaw
from locbench.errors import LocbenchError
from locbench.localizer import load_localizer_class
from locbench.runner import setup_localizers
from locbench.studies import STUDIES, load_study
from locbench.studies.configuration import resolve_conf
from locbench.studies.scenes import synthetic_config

FUZZ = settings(
    derandomize=True,  # the same cases on every run and machine
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
LOCALIZER_EXAMPLES, STUDY_EXAMPLES = 160, 80  # about 15 ms each
BUILT_IN = ("mean-pose", "retrieval", "sfm-sift", "posenet", "bayesian-posenet", "lstm", "lstm-reg")
HOSTILE = [
    "none", "null", "None", "NULL", "inf", "-inf", "nan", "NaN", "1e999", "-1e999", "true",
    "false", "0", "-1", "1", "2.5", "1e-3", "abc", "", " ", "[]", "[none]", "[inf]", "[nan]",
    "[1e999]", "[1, 2]", "[0.5, 2]", "[a, b]", "['a', 'b']", "[true]", "{}", "{'x': 1}", "''",
    "[", "]", "[a, 'b]", "(1, 2)", "1_0", "0x10",
]  # fmt: skip
VALUES = st.sampled_from(HOSTILE) | st.text(max_size=6) | st.floats().map(repr)


def as_text(default: object) -> str:
    """A default as a user writes it after ``--set key=``: lists as bare words."""
    if default is None or isinstance(default, bool):
        return str(default).lower()
    if isinstance(default, list | tuple):
        return f"[{', '.join(map(as_text, default))}]"
    if isinstance(default, Mapping):
        return repr(thaw(default))
    return str(default) if isinstance(default, str) else repr(default)


def options(conf: Mapping, prefix: str = "") -> list[tuple[str, object]]:
    """(dotted path, default) of every option of ``conf``, a mapping's own path included."""
    out = []
    for key, default in conf.items():
        out.append((f"{prefix}{key}", default))
        if isinstance(default, Mapping):
            out += options(default, f"{prefix}{key}.")
    return out


def value_at(conf: Mapping, path: str) -> object:
    for part in path.split("."):
        conf = conf[part]
    return conf


def typed_like(value: object, default: object) -> bool:
    """Whether ``value`` has the declared type of an option whose default is ``default``."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if default is None:
        return value is None or isinstance(value, str) or (number and math.isfinite(value))
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, float) and math.isfinite(value)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, Mapping):
        return isinstance(value, Mapping) and all(
            typed_like(value[k], d) for k, d in default.items()
        )
    items = list(value) if isinstance(value, list | tuple) else None
    if items is None:
        return False
    if default and all(isinstance(d, str) for d in default):
        return all(isinstance(v, str) for v in items)
    if default and all(isinstance(d, int | float) for d in default):
        return all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in items
        )
    return True


def check_refusal(exc: LocbenchError, path: str) -> None:
    message = str(exc)
    assert getattr(exc, "exit_code", 2) == 2, message
    assert "\n" not in message, message
    assert message.startswith("option ") or message.startswith("unknown option "), message
    assert path.split(".")[-1] in message, f"{path}: names another option: {message}"


LOCALIZER_OPTIONS = [
    (name, path, default)
    for name in BUILT_IN
    for path, default in options(load_localizer_class(name).default_conf)
]
STUDY_OPTIONS = [
    (name, path, default)
    for name in STUDIES
    for path, default in options(load_study(name).default_conf)
]


@pytest.mark.filterwarnings("ignore")
def test_every_localizer_option_is_typed_or_refused_in_one_line():
    @settings(FUZZ, max_examples=LOCALIZER_EXAMPLES)
    @given(data=st.data(), option=st.sampled_from(LOCALIZER_OPTIONS), shared=st.booleans())
    def case(data, option, shared):
        name, path, default = option
        text = data.draw(VALUES | st.just(as_text(default)))
        key = path if shared else f"{name}.{path}"  # --set key=... or --set name.key=...
        try:
            (setup,) = setup_localizers([name], None, parse_assignments([f"{key}={text}"]), "cpu")
        except LocbenchError as exc:
            assert text != as_text(default), f"{name}.{path}: its default refused: {exc}"
            check_refusal(exc, path)
            record_fuzz_case("localizer options", "refused")
            return
        value = value_at(setup.conf, path)
        assert typed_like(value, default), f"{name}.{path}={text!r} gave {value!r}"
        assert text != as_text(default) or value == thaw(default), (path, value)
        record_fuzz_case("localizer options", "typed")

    with timed_fuzz("localizer options"):
        case()


def test_every_study_option_is_typed_or_refused_in_one_line():
    @settings(FUZZ, max_examples=STUDY_EXAMPLES)
    @given(data=st.data(), option=st.sampled_from(STUDY_OPTIONS))
    def case(data, option):
        name, path, default = option
        text = data.draw(VALUES | st.just(as_text(default)))
        study = load_study(name)
        try:  # what `locbench study` checks before any scene is rendered or job run
            conf, _ = resolve_conf(
                study.default_conf, study.presets, "full", parse_assignments([f"{path}={text}"])
            )
            study.steps.check(conf)
            study.steps.variants(conf)
            synthetic_config(conf["scene"])
        except LocbenchError as exc:
            assert text != as_text(default), f"{name} {path}: its default refused: {exc}"
            check_refusal(exc, path)
            record_fuzz_case("study options", "refused")
            return
        value = value_at(conf, path)
        assert typed_like(value, default), f"{name} {path}={text!r} gave {value!r}"
        assert text != as_text(default) or thaw(value) == thaw(default), (path, value)
        record_fuzz_case("study options", "typed")

    with timed_fuzz("study options"):
        case()
