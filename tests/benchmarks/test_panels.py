"""The tuning and test panels: disjoint from each other and from every scene the suite
renders by default, and covering both worlds, the three lenses and the sizes (nothing is
rendered here)."""

import ast
import runpy
import sys
from pathlib import Path

import pytest

from locbench import cli
from locbench.benchmarks import peers, structure
from locbench.benchmarks.panels import PANELS, SIZES, panel
from locbench.datasets.synthetic import SyntheticConfig
from locbench.datasets.synthetic.generator import CAMERAS
from locbench.datasets.synthetic.world import WORLDS
from locbench.errors import LocbenchError
from locbench.studies import PRESETS, STUDIES, load_study
from locbench.studies.configuration import resolve_conf
from locbench.studies.scenes import synthetic_config

ROOT = Path(__file__).resolve().parents[2]


def literal_seeds(folder: Path) -> set[int]:
    """Every integer a Python file under ``folder`` that names the synthetic generator
    gives a seed: ``seed=N`` keywords, ``"seed": N`` dict entries and ``"--seed", "N"``
    arguments (an over-approximation: job seeds count too)."""
    seeds: set[int] = set()
    for path in folder.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        # only these render generated scenes; parsing every file would take seconds
        if not any(word in text for word in ("SyntheticConfig", "synthetic", "--seed")):
            continue
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.keyword) and node.arg == "seed":
                values = [node.value]
            elif isinstance(node, ast.Dict):
                values = [v for k, v in zip(node.keys, node.values, strict=True)
                          if isinstance(k, ast.Constant) and k.value == "seed"]  # fmt: skip
            elif isinstance(node, ast.List | ast.Tuple):
                items = node.elts
                values = [b for a, b in zip(items, items[1:], strict=False)
                          if isinstance(a, ast.Constant) and a.value == "--seed"]  # fmt: skip
            else:
                continue
            for value in values:
                text = str(value.value) if isinstance(value, ast.Constant) else ""
                if text.isdigit():
                    seeds.add(int(text))
    return seeds


def default_configs() -> list[SyntheticConfig]:
    """The scenes the suite renders by default: the default scene (``bench structure``'s
    and ``bench peers``' DEFAULT_SCENES, which render it with every camera) and every
    study's scene under every preset."""
    configs = [SyntheticConfig(), structure.SCENE]
    for name in STUDIES:
        study = load_study(name)
        for preset in PRESETS:
            conf, _ = resolve_conf(study.default_conf, study.presets, preset, {})
            configs.append(synthetic_config(conf["scene"]))
    return configs


def panel_configs(name: str) -> list[SyntheticConfig]:
    return [scene.config() for scene in panel(name)]


def test_the_panels_seeds_are_their_own():
    tuning = {c.seed for c in panel_configs("tuning")}
    test = {c.seed for c in panel_configs("test")}
    assert len(tuning) == len(panel("tuning")) and len(test) == len(panel("test"))
    assert not tuning & test  # different worlds and walks in the two panels
    # nothing else in the suite draws a world or a walk from a panel's seed
    taken = {c.seed for c in default_configs()}
    taken |= literal_seeds(ROOT / "tests") | literal_seeds(ROOT / "locbench")
    assert taken  # the scan found the suite's seeds (0 at least)
    assert not (tuning | test) & taken, sorted((tuning | test) & taken)


def test_no_panel_scene_is_a_scene_rendered_by_default():
    defaults = default_configs()
    assert structure.SCENE in defaults
    assert {world for world, _ in peers.DEFAULT_SCENES} <= set(WORLDS)
    for name in PANELS:
        for config in panel_configs(name):
            assert config not in defaults
            config.validate()


@pytest.mark.parametrize("name", ["tuning", "test"])
def test_each_panel_covers_both_worlds_the_three_lenses_and_the_sizes(name):
    scenes = panel(name)
    assert len(scenes) == 6
    # every world with every lens once
    assert sorted((s.world, s.camera) for s in scenes) == sorted(
        (w, c) for w in WORLDS for c in CAMERAS
    )
    sizes = [(s.width, s.height) for s in scenes]
    assert {sizes.count(size) for size in SIZES} == {2}  # every size twice ...
    for world in WORLDS:  # ... once per world
        assert sorted((s.width, s.height) for s in scenes if s.world == world) == list(SIZES)
    assert min(SIZES) == (640, 480) and max(SIZES) == (1280, 720)


def test_no_cell_is_in_both_panels():
    cells = {name: {(s.world, s.camera, s.width) for s in panel(name)} for name in PANELS}
    assert not cells["tuning"] & cells["test"]


def test_an_unknown_panel_names_the_option():
    with pytest.raises(LocbenchError, match="option --panel: unknown panel 'train'"):
        panel("train")


@pytest.mark.parametrize("bench", ["structure", "peers"])
@pytest.mark.parametrize(
    "args, flags",
    [
        (["--worlds", "indoor"], "--worlds"),
        (["--cameras", "fisheye-130", "--width", "640"], "--cameras, --width"),
        (["--seed", "0"], "--seed"),  # the default's value too
    ],
)
def test_panel_with_a_scene_option_is_a_one_line_error_with_exit_code_2(
    bench, args, flags, tmp_path, capsys
):
    data = tmp_path / "data"
    argv = ["bench", bench, "--panel", "test", "--data", str(data), *args]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"locbench: error: option --panel: cannot be combined with {flags} "
                   "(the panel's scenes fix them)"]  # fmt: skip
    assert not data.exists()  # nothing rendered


# runpy warns that the module is imported already (by this file): it runs afresh anyway
@pytest.mark.filterwarnings("ignore:.*found in sys.modules:RuntimeWarning")
@pytest.mark.parametrize("bench", ["structure", "peers"])
def test_as_a_module_the_error_is_one_line_with_exit_code_2(bench, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [bench, "--panel", "tuning", "--worlds", "indoor"])
    with pytest.raises(SystemExit) as stop:
        runpy.run_module(f"locbench.benchmarks.{bench}", run_name="__main__")
    assert stop.value.code == 2
    assert capsys.readouterr().err == (
        "locbench: error: option --panel: cannot be combined with --worlds "
        "(the panel's scenes fix them)\n"
    )
