"""The docs site (mkdocs.yml) cannot drift from the package or from docs/: every public module of ``daim_torchrl``
has its API page with its ``:::`` directive, and every page of docs/ is in the navigation. The build itself
(``mkdocs build --strict``: links, anchors, docstrings) runs in .ci/run, not here."""

from __future__ import annotations

import pkgutil
import re
import sys
from pathlib import Path

import pytest
import yaml

import daim_torchrl

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
# docs/data/<batch>/*.md are saved comparisons' tables: built as pages, kept out of the navigation (not_in_nav).
DATA = DOCS / "data"


class _Loader(yaml.SafeLoader):
    """mkdocs.yml with its ``!!python/...`` tags (the toc's slugify function) read as plain values."""


_Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)


def _config() -> dict:
    return yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=_Loader)


def _nav_pages(nav: object) -> list[str]:
    if isinstance(nav, str):
        return [nav]
    if isinstance(nav, dict):
        return [page for value in nav.values() for page in _nav_pages(value)]
    if isinstance(nav, list):
        return [page for item in nav for page in _nav_pages(item)]
    raise AssertionError(f"unexpected nav entry {nav!r}")


def _public_modules() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(daim_torchrl.__path__) if not m.name.startswith("_"))


def test_the_config_is_the_one_the_checks_assume():
    config = _config()
    assert config["docs_dir"] == "docs"
    assert config["strict"] is True
    assert config["not_in_nav"].split() == ["/data/"]
    assert all(level == "warn" for level in config["validation"].values()), config["validation"]


def test_every_public_module_has_an_api_page_in_the_nav():
    modules = _public_modules()
    assert {"mainland", "island", "archives", "es", "alignment", "envs", "algorithms"} <= set(modules)
    nav = set(_nav_pages(_config()["nav"]))
    for name in modules:
        page = DOCS / "api" / f"{name}.md"
        assert page.is_file(), f"daim_torchrl.{name} has no API page: write {page.relative_to(ROOT)}"
        directive = re.compile(rf"^::: daim_torchrl\.{re.escape(name)}\s*$", re.MULTILINE)
        assert directive.search(page.read_text()), f"{page.relative_to(ROOT)} lacks '::: daim_torchrl.{name}'"
        assert f"api/{name}.md" in nav, f"api/{name}.md is not in mkdocs.yml's nav"


def test_every_api_page_is_a_public_module():
    pages = sorted(p.stem for p in (DOCS / "api").glob("*.md"))
    assert pages == _public_modules()


def test_every_page_is_in_the_nav_and_every_nav_entry_is_a_page():
    nav = _nav_pages(_config()["nav"])
    assert len(nav) == len(set(nav)), "a page is twice in the nav"
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md") if DATA not in p.parents}
    assert {"index.md", "algorithm.md", "runs.md", "api/mainland.md"} <= pages
    assert sorted(pages - set(nav)) == [], "pages of docs/ missing from mkdocs.yml's nav"
    assert sorted(set(nav) - pages) == [], "nav entries without a page in docs/"


def test_the_griffe_extension_turns_rest_markup_into_markdown():
    pytest.importorskip("griffe")  # the docs extra
    sys.path.insert(0, str(ROOT / "tools"))
    from griffe_markup import markdown

    assert markdown(":class:`~daim_torchrl.mainland.Mainland`") == "`Mainland`"
    assert markdown(":meth:`Archive.add` and :func:`daim_torchrl.rollout.evaluate_teams`") == \
        "`Archive.add` and `daim_torchrl.rollout.evaluate_teams`"
    assert markdown(":class:`~daim_torchrl.mainland.\n    Mainland`") == "`Mainland`"  # a role across a line break
    assert markdown("the loop::\n\n    a = b") == "the loop:\n\n    a = b"
    assert markdown("``a::b`` and ``x`` ::\nno") == "``a::b`` and ``x`` ::\nno"  # only a paragraph's closing ::
    assert markdown("``double`` stays") == "``double`` stays"
