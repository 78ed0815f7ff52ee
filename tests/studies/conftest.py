"""Each study run once per session on its miniature preset, in one shared model cache.

The folders are read by the studies' tests (tests/studies/test_studies.py) and copied by
the re-decision tests (tests/studies/test_redecide.py): nothing writes into them.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from locbench.studies import run_study

# What each study runs with in the tests: fov with the paper's numbers beside its cells,
# on the two localizers with published twins (Tables 3 and 4).
STUDY_OPTIONS: dict[str, tuple[str | None, dict]] = {
    "delta": (None, {}),
    "seq-length": (None, {}),
    "occlusion": (None, {}),
    "fov": ("paper", {"localizers": ["posenet", "lstm-reg"]}),
}


@pytest.fixture(scope="session")
def workdir(tmp_path_factory) -> Path:
    """The model cache the studies share, so a model fitted for one study with the same
    scene and options is reused by the next, as it is for users."""
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def miniature_study(tmp_path_factory, workdir) -> Callable[[str], Path]:
    """``miniature_study(name)``: the folder of study ``name`` (:data:`STUDY_OPTIONS`), run
    at its first use in the session and checked to be complete; read it, never write."""
    done: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in done:
            reference, assignments = STUDY_OPTIONS[name]
            out = tmp_path_factory.mktemp("studies") / name
            readme = run_study(
                name,
                assignments,
                {"out": out, "workdir": workdir, "device": "cpu", "preset": "miniature",
                 "reference": reference},
            )  # fmt: skip
            assert readme == out / "README.md"
            manifest = json.loads((out / "study.json").read_text())
            assert manifest["study"] == name and manifest["preset"] == "miniature"
            for relative in manifest["variants"].values():  # every variant a full run folder
                run_dir = out / relative
                assert (run_dir / "run.json").is_file() and (run_dir / "README.md").is_file()
            for table in ("table.md", "table.tex", "table.csv"):
                assert (out / table).stat().st_size > 0
            text = readme.read_text()
            for link in [line for line in text.splitlines() if line.startswith("![")]:
                assert (out / link.split("(")[1].rstrip(")")).is_file(), link
            done[name] = out
        return done[name]

    return get
