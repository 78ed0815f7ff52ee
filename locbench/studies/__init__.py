"""The paper's studies, one command and one report each (``locbench study NAME``).

Each study is a module imported on demand that declares its configuration and its
steps; one driver (:mod:`locbench.studies.pipeline`) runs them.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import import_module
from pathlib import Path
from types import ModuleType
from typing import Any

from locbench.errors import ConfigError, LocbenchError

STUDIES = {
    "fov": "locbench.studies.fov",
    "seq-length": "locbench.studies.seq_length",
    "occlusion": "locbench.studies.occlusion",
    "delta": "locbench.studies.delta",
}
PRESETS = ("full", "miniature")
# Seeds a study runs unless told otherwise: a finding is stated only when the paired rule
# separates it (locbench.run_statistics.paired_difference), and one training run cannot tell
# training noise from an effect; the miniature preset is a smoke test, its numbers mean
# nothing.
DEFAULT_SEEDS = {"full": 3, "miniature": 1}


def load_study(name: str) -> ModuleType:
    """The module of study ``name``."""
    if name not in STUDIES:
        raise LocbenchError(f"unknown study {name!r} (known: {', '.join(STUDIES)})")
    return import_module(STUDIES[name])


def run_study(name: str, assignments: Mapping[str, Any], context_args: Mapping[str, Any]) -> Path:
    """Resolve the study's configuration and run it; returns its README path.

    Args:
        name: a key of :data:`STUDIES`.
        assignments: ``--set`` values; keys the study declares configure it, the
            rest are localizer options.
        context_args: :class:`~locbench.studies.configuration.StudyContext` fields
            (``preset`` selects the study preset, default ``full``; ``seeds`` absent or
            None: :data:`DEFAULT_SEEDS` of the preset).
    """
    from locbench.studies import pipeline
    from locbench.studies.configuration import StudyContext, resolve_conf

    study = load_study(name)
    if context_args.get("reference") and not getattr(study, "has_published_numbers", False):
        raise ConfigError(
            f"option --reference: the {name} study has no published numbers to set beside it "
            "(the fov study has: the paper's Tables 3 and 4)"
        )
    preset = str(context_args.get("preset", "full"))
    conf, localizer_options = resolve_conf(study.default_conf, study.presets, preset, assignments)
    seeds = context_args.get("seeds") or tuple(range(DEFAULT_SEEDS.get(preset, 3)))
    context = StudyContext(**{**context_args, "preset": preset, "seeds": tuple(seeds),
                              "localizer_options": localizer_options})  # fmt: skip
    return pipeline.run(study.name, study.steps, conf, context)
