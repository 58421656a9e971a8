"""The docs site's griffe extension (``mkdocs.yml``): the docstrings' reST markup as Markdown, each object once.

The docstrings are Google style with reST inline markup: ``:class:`~daim_torchrl.mainland.Mainland``` roles and
``text::`` before a literal block. mkdocstrings reads Markdown, where a role would show as ``:class:`` and a
literal block would keep its ``::``. This extension rewrites, at load time and for the site only:

* a role into a code span: ``:class:`~a.b.C``` -> ```C```, ``:func:`a.b.f``` -> ```a.b.f```;
* a paragraph's closing ``::`` into ``:`` (Sphinx does the same; the indented block after it stays a code block).

A field declared with :func:`daim_torchrl.validation.param` (``alpha: float = param(1e-05, ge=0)``) shows its
default and its range (``alpha: float = 1e-05``, "Range: >= 0." after its docstring), not the call.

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


def param_default(value: Any) -> tuple[Any, str] | None:
    """``(default, range words)`` of a ``param(...)`` call expression, or None for any other value.

    Examples:
        >>> call = griffe.ExprCall(griffe.ExprName("param"), ["1e-05", griffe.ExprKeyword("ge", "0")])
        >>> param_default(call)
        ('1e-05', '>= 0')
    """
    if not isinstance(value, griffe.ExprCall) or str(value.function) != "param":
        return None
    positional = [a for a in value.arguments if not isinstance(a, griffe.ExprKeyword)]
    keywords = [a for a in value.arguments if isinstance(a, griffe.ExprKeyword)]
    factory = next((k.value for k in keywords if k.name == "default_factory"), None)
    default = positional[0] if positional else (f"{factory}()" if factory is not None else None)
    if default is None:
        return None
    words = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
    return default, ", ".join(f"{words[k.name]} {k.value}" if k.name in words else str(k)
                              for k in keywords if k.name != "default_factory")


class RestMarkup(griffe.Extension):
    """Rewrites each docstring's reST markup, shows ``param(...)`` fields' defaults and hides the package's
    internal re-exports (see the module)."""

    def on_attribute_instance(self, *, attr: griffe.Attribute, **kwargs: Any) -> None:
        found = param_default(attr.value)
        if found is None:
            return
        attr.value, bounds = found
        if bounds:
            note = f"Range: {bounds}."
            if attr.docstring is None:
                attr.docstring = griffe.Docstring(note, parent=attr)
            else:
                attr.docstring.value = f"{attr.docstring.value}\n\n{note}"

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
