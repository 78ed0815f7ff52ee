"""MkDocs hook: the committed reports' figures (reports/**/*.png) as files of the site.

The pages show the figures ``make reports`` commits under reports/; copying them into
docs/ would let the two drift apart, so the site takes them from where they are, at the
same relative paths (``reports/synthetic/indoor-fisheye-180.png`` from the docs root).
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]


def on_files(files, config):
    for image in sorted((ROOT / "reports").rglob("*.png")):
        uri = image.relative_to(ROOT).as_posix()
        files.append(File.generated(config, uri, abs_src_path=str(image)))
    return files
