"""Griffe extension used by the docs build: Sphinx roles in docstrings -> checked cross-references.

The package's docstrings follow torchrl's convention (Google sections, reST roles such as
``:class:`~torchrl_gdq.modules.DuelingQModule```). mkdocstrings renders Markdown, so before
rendering every role is rewritten:

- a target inside ``torchrl_gdq`` (fully qualified, or a name visible from the docstring's
  scope: ``:meth:`validate``` in ``Map``) becomes an autorefs cross-reference
  ``[Name][torchrl_gdq.x.Name]``; the build is strict, so a reference to something that does
  not exist (a typo, a renamed class) fails it;
- a target outside the package (``torch.vmap``, ``torchrl.envs.VmasEnv``, ``ValueError``)
  becomes inline code: no inventory is fetched, the build needs no network;
- a line ending in a reST literal marker ``::`` keeps one ``:`` (the indented block below it
  is already a Markdown code block);
- two Napoleon conventions griffe's Google parser lacks: ``Example:`` is read as ``Examples:``
  (so doctests render as code), and an ``Args`` line naming several parameters
  (``pos, theta: ...``) becomes one entry per parameter.

Nothing here changes the package; it only runs inside ``mkdocs build``.
"""

from __future__ import annotations

import builtins
import re

import griffe

_ROLE = re.compile(r":(?:py:)?(class|func|meth|mod|attr|obj|exc|data|const):`(~?)([^`]+)`")
_LITERAL = re.compile(r"(\S)::[ \t]*$", re.MULTILINE)
_PACKAGE = "torchrl_gdq"
_EXAMPLE = re.compile(r"^(\s*)Example:[ \t]*$", re.MULTILINE)
_PARAM_SECTION = re.compile(
    r"^(\s*)(Args|Arguments|Parameters|Params|Keyword Args|Keyword Arguments|Other Parameters):\s*$"
)
_MULTI_NAME = re.compile(r"^(\s+)(\w+(?:,\s*\w+)+):(.*)$")


def _lookup(scope: griffe.Object, dotted: str) -> griffe.Object | griffe.Alias | None:
    """``dotted`` (e.g. ``Map.validate``) looked up in ``scope``'s members, then in its parents'."""
    head, *rest = dotted.split(".")
    node: griffe.Object | None = scope
    while node is not None:
        if head in node.members:
            found = node.members[head]
            try:
                for part in rest:
                    found = found.members[part]
            except (KeyError, griffe.AliasResolutionError):
                return None
            return found
        node = node.parent
    return None


def _canonical(found: griffe.Object | griffe.Alias | None) -> str | None:
    """Where ``found`` is defined (an imported name resolves to its definition)."""
    if found is None:
        return None
    try:
        return found.canonical_path
    except griffe.AliasResolutionError:  # imported from outside the loaded package
        return None


def _rewrite(obj: griffe.Object, text: str) -> str:
    def replace(match: re.Match[str]) -> str:
        role, tilde, target = match.groups()
        target = target.strip()
        if "<" in target and target.endswith(">"):  # :class:`title <target>`
            title, target = target[:-1].split("<", 1)
            title = title.strip()
        else:
            title = None
        shown = title or (target.rsplit(".", 1)[-1] if tilde else target.lstrip("."))
        if target.startswith("."):  # relative to the enclosing package
            node = obj if obj.is_module else obj.module
            found = _lookup(node.package if node.parent is None else node.parent, target[1:])
            path = _canonical(found) or f"{node.path}{target}"
            return f"[`{shown}`][{path}]"
        if target.split(".")[0] == _PACKAGE:
            return f"[`{shown}`][{target}]"
        found = _lookup(obj if obj.is_module or obj.is_class else obj.parent, target)
        path = _canonical(found)
        if path is not None and path.startswith(_PACKAGE):
            return f"[`{shown}`][{path}]"
        if "." in target or hasattr(builtins, target):  # torch.*, torchrl.*, builtins
            return f"`{shown}`"
        return f"[`{shown}`][{target}]"  # unknown unqualified name: let the strict build fail

    text = _ROLE.sub(replace, text)
    text = _EXAMPLE.sub(r"\1Examples:", text)
    text = _split_multi_names(text)
    return _LITERAL.sub(r"\1:", text)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _split_multi_names(text: str) -> str:
    """``a, b: text`` in an Args section -> ``a: text`` (with its continuation lines), then
    ``b: as ``a``.``."""
    out: list[str] = []
    section: int | None = None  # indent of the current parameter section's title
    pending: tuple[int, list[str]] | None = None  # (item indent, lines still to emit)

    def flush() -> None:
        nonlocal pending
        if pending is not None:
            out.extend(pending[1])
            pending = None

    for line in text.splitlines():
        if pending is not None and line.strip() and _indent(line) <= pending[0]:
            flush()
        title = _PARAM_SECTION.match(line)
        if title:
            flush()
            section = len(title.group(1))
            out.append(line)
            continue
        if section is not None and line.strip() and _indent(line) <= section:
            section = None
        multi = _MULTI_NAME.match(line) if section is not None else None
        if multi and _indent(line) > section:
            pad, names, desc = multi.groups()
            first, *others = [n.strip() for n in names.split(",")]
            out.append(f"{pad}{first}:{desc}")
            pending = (len(pad), [f"{pad}{name}: as ``{first}``." for name in others])
            continue
        out.append(line)
    flush()
    return "\n".join(out)


class RstRoles(griffe.Extension):
    """Rewrites reST roles and literal markers in every docstring of the loaded package."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        self._visit(pkg, set())

    def _visit(self, obj: griffe.Object, seen: set[str]) -> None:
        if obj.path in seen:
            return
        seen.add(obj.path)
        if obj.docstring is not None:
            obj.docstring.value = _rewrite(obj, obj.docstring.value)
        for member in obj.members.values():
            if not member.is_alias:
                self._visit(member, seen)
