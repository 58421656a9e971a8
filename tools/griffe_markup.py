"""The docs site's griffe extension (``mkdocs.yml``): the docstrings' reST markup as Markdown, each object once.

The docstrings are Google style with reST inline markup: ``:class:`~daim_torchrl.mainland.Mainland``` roles and
``text::`` before a literal block. mkdocstrings reads Markdown, where a role would show as ``:class:`` and a
literal block would keep its ``::``. This extension rewrites, at load time and for the site only:

* a role into a code span: ``:class:`~a.b.C``` -> ```C```, ``:func:`a.b.f``` -> ```a.b.f```;
* a paragraph's closing ``::`` into ``:`` (Sphinx does the same; the indented block after it stays a code block).

And it hides every re-export inside the package (``from daim_torchrl.envs.mining import MiningEnv`` in
``envs/__init__.py``), so that each class and function is documented once, at the module that defines it: an API
page renders a package with its submodules (``show_submodules``) and would otherwise show a re-exported object twice.
The code is untouched; only what griffe hands to mkdocstrings changes.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:class|func|meth|attr|mod|data|obj|exc|const):`(~?)([^`]+)`")
LITERAL = re.compile(r"(?<=\S)::$", re.MULTILINE)


def _code_span(match: re.Match[str]) -> str:
    target = re.sub(r"\s+", "", match.group(2))
    return f"`{target.rsplit('.', 1)[-1] if match.group(1) else target}`"


def markdown(text: str) -> str:
    """A docstring's reST inline markup as Markdown.

    Examples:
        >>> markdown("Uses :class:`~daim_torchrl.mainland.Mainland` and :func:`evaluate_teams`::")
        'Uses `Mainland` and `evaluate_teams`:'
    """
    return LITERAL.sub(":", ROLE.sub(_code_span, text))


class RestMarkup(griffe.Extension):
    """Rewrites each docstring's reST markup and hides the package's internal re-exports (see the module)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        self._visit(pkg, pkg.path)

    def _visit(self, obj: griffe.Object, root: str) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown(obj.docstring.value)
        for member in list(obj.members.values()):
            if member.is_alias:
                if member.target_path.startswith(root + "."):
                    member.public = False  # hidden, yet still resolves the annotations that name it
            elif member.is_module or member.is_class or member.is_function or member.is_attribute:
                self._visit(member, root)
