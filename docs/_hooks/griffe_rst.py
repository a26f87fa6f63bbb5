r"""griffe extension: render the reStructuredText bits of mixip's docstrings as Markdown.

mixip's numpydoc docstrings use a few Sphinx constructs that mkdocstrings would otherwise
print literally:

- roles such as ``:class:`~mixip.registry.Registry``` or ``:meth:`fit``` become inline
  code (``Registry``, ``fit``); a leading ``~`` keeps the last dotted component only;
- ``:math:`x``` becomes inline MathJax ``\(x\)`` (pymdownx.arithmatex);
- a ``.. math::`` directive with its indented body becomes a ``$$ ... $$`` block.

The docstrings themselves are not changed; only the copy mkdocstrings renders.
"""

from __future__ import annotations

import re
import textwrap

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|meth|func|mod|attr|obj|data|exc|const|ref|term):"
                   r"`(~?)([^`<]+?)(?:\s*<[^`>]+>)?`")
_MATH_ROLE = re.compile(r":math:`([^`]+)`")
_MATH_DIRECTIVE = re.compile(r"^(?P<indent>[ \t]*)\.\. math::[ \t]*$")


def _role(match: re.Match) -> str:
    short, target = match.group(1), match.group(2).strip()
    if short:
        target = target.rsplit(".", 1)[-1]
    return f"`{target}`"


def _math_blocks(text: str) -> str:
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        head = _MATH_DIRECTIVE.match(lines[i])
        if not head:
            out.append(lines[i])
            i += 1
            continue
        indent = head.group("indent")
        i += 1
        body: list[str] = []
        while i < len(lines) and (not lines[i].strip()
                                  or len(lines[i]) - len(lines[i].lstrip()) > len(indent)):
            body.append(lines[i])
            i += 1
        while body and not body[-1].strip():
            body.pop()
        math = textwrap.dedent("\n".join(body)).strip("\n")
        out.append(f"{indent}$$")
        out.extend(f"{indent}{line}" if line else "" for line in math.split("\n"))
        out.append(f"{indent}$$")
        out.append("")
    return "\n".join(out)


def rst_to_markdown(text: str) -> str:
    """Return ``text`` with Sphinx roles and math converted to Markdown."""
    text = _math_blocks(text)
    text = _MATH_ROLE.sub(lambda m: f"\\({m.group(1)}\\)", text)
    return _ROLE.sub(_role, text)


class RstToMarkdown(griffe.Extension):
    """Convert reStructuredText roles and math in every loaded docstring."""

    def on_object(self, *, obj: griffe.Object, **kwargs) -> None:  # noqa: D102
        if obj.docstring is not None:
            obj.docstring.value = rst_to_markdown(obj.docstring.value)
