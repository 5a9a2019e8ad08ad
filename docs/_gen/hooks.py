"""mkdocs hook: the repository's stored study results and the example are part of the site.

The generated blocks of the docs pages link to the studies' stored files (``studies/results/...``)
and the pages to ``examples/...``; this hook adds those files to the site under the same paths as in
the repository (``site/studies/results/...``), so that ``mkdocs build --strict`` checks the links
against the files themselves. Per-run tables (``.parquet``) and binary archives stay out of the site.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from mkdocs.structure.files import File, InclusionLevel

ROOT = Path(__file__).resolve().parents[2]
#: repository folders mirrored into the site, and the suffixes left out of it
MIRRORED = ("studies/results", "examples")
SKIPPED = {".parquet", ".npz", ".pyc"}
LINK = re.compile(r"(!?\[[^\]\n]*\]\()([^)\s]+)(\))")


def on_files(files, config):
    for top in MIRRORED:
        for path in sorted((ROOT / top).rglob("*")):
            if not path.is_file() or path.suffix in SKIPPED or "__pycache__" in path.parts:
                continue
            uri = path.relative_to(ROOT).as_posix()
            if files.get_file_from_path(uri) is None:
                f = File.generated(config, uri, abs_src_path=str(path), inclusion=InclusionLevel.NOT_IN_NAV)
                files.append(f)
    return files


def on_page_markdown(markdown, page, config, files):
    """A mirrored page (a study's ``summary.md``) may link to files by their path from the
    repository root, as the README does: such a link is pointed from the page's own place."""
    src = page.file.src_uri
    if not src.startswith(MIRRORED):
        return markdown
    here = Path(src).parent.as_posix()

    def fix(m):
        target = m.group(2)
        path, _, anchor = target.partition("#")
        if not path.startswith(("studies/", "examples/", "docs/")) or files.get_file_from_path(
                os.path.normpath(os.path.join(here, path))) is not None:
            return m.group(0)
        site = path[len("docs/"):] if path.startswith("docs/") else path
        return m.group(1) + os.path.relpath(site, here) + ("#" + anchor if anchor else "") + m.group(3)

    return LINK.sub(fix, markdown)
