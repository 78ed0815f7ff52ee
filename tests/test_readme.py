"""The README's "Writing a localizer" example, installed and run end to end."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
from test_cli import locbench

from locbench import store
from locbench.datasets import get_dataset
from locbench.localizer import load_localizer_class

README = Path(__file__).parents[1] / "README.md"
# The site's page of the whole contract repeats the README's example and contract lines.
DOCS_PAGE = Path(__file__).parents[1] / "docs" / "writing-a-localizer.md"


def readme_examples(path: Path = README) -> list[str]:
    section = path.read_text().split("# Writing a localizer", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, re.S)


def readme_example() -> str:
    return readme_examples()[0]


def test_the_docs_page_shows_the_readme_example_as_it_is():
    """The example and the contract lines are tested here once: the docs page's copies
    must be the README's, byte for byte, so the two never drift apart."""
    assert readme_examples(DOCS_PAGE)[:2] == readme_examples()[:2]


def test_example_passes_the_contract_kit(tmp_path):
    """The README's three lines run locbench.testing on the README's localizer."""
    example, contract = readme_examples()[:2]
    assert "LocalizerContract" in contract and len(contract.strip().splitlines()) <= 8
    (tmp_path / "my_localizer.py").write_text(example)
    (tmp_path / "test_my_localizer.py").write_text(contract)
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(tmp_path)},
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "8 passed" in out.stdout, out.stdout  # every check ran; none was skipped


def test_example_runs_by_dotted_path(cambridge_scene, tmp_path, monkeypatch):
    (tmp_path / "my_localizer.py").write_text(readme_example())
    monkeypatch.syspath_prepend(str(tmp_path))
    cls = load_localizer_class("my_localizer:TinyImageLocalizer")
    scene = get_dataset("cambridge").load_scene(cambridge_scene.root, cambridge_scene.scene)
    localizer = cls()
    localizer.fit(scene.train, tmp_path)
    predictions = localizer.localize(scene.test[0])
    # Test images are noisy copies of training images: the tiny image finds them.
    for frame, prediction in zip(scene.test[0], predictions, strict=True):
        source = cambridge_scene.train[cambridge_scene.test_source[frame.name]]
        np.testing.assert_allclose(prediction.cam_from_world.matrix(), source.matrix(), atol=1e-12)


def test_example_installed_as_an_entry_point(cambridge_scene, tmp_path):
    site = tmp_path / "site"
    (site / "my_localizer-0.1.dist-info").mkdir(parents=True)
    (site / "my_localizer.py").write_text(readme_example())
    (site / "my_localizer-0.1.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: my-localizer\nVersion: 0.1\n"
    )
    (site / "my_localizer-0.1.dist-info" / "entry_points.txt").write_text(
        "[locbench.localizers]\ntiny-image = my_localizer:TinyImageLocalizer\n"
    )
    listing = locbench("localizers", extra_path=[site])
    assert "tiny-image" in listing.stdout and "nearest training thumbnail" in listing.stdout
    run_dir = tmp_path / "run"
    out = locbench(
        "compare", "--dataset", "cambridge", "--root", cambridge_scene.root,
        "--localizers", "tiny-image", "--set", "size=8",
        "--out", run_dir, "--workdir", tmp_path / "cache", extra_path=[site],
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    row = store.read_csv(run_dir / "metrics.csv").iloc[0]
    assert row["localizer"] == "tiny-image" and row["localized_fraction"] == 1.0
    job = store.read_json(run_dir / "jobs" / "cambridge__Toy__tiny-image__seed0" / "job.json")
    assert job["conf"] == {"size": 8}
