"""A griffe extension for the API reference: jaxphong's docstrings describe a class's
fields in a block of `name: description` lines (under "Fields:", "Fields (note):", or
straight after the summary), which Google style does not know. Each described field
becomes that attribute's own docstring, shown with it, and the block leaves the class
docstring (a note in the heading, such as "L = number of lights", stays as a sentence).
Combined names ("near, far: ...") describe each of them. A second extension writes
combined argument entries as one per argument. Nothing in the code changes."""

from __future__ import annotations

import re

import griffe

_HEADER = re.compile(r"^Fields\b(?:\s*\((?P<note>[^)]*)\))?\s*:\s*$")
_ITEM = re.compile(r"^(?P<names>[A-Za-z_][\w]*(?:\s*,\s*[A-Za-z_][\w]*)*)\s*:\s+(?P<text>.*)$")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def _items(lines: list[str], base: int):
    """`name: text` items at indentation `base`, deeper lines continuing the last one."""
    items = []
    for line in lines:
        if _indent(line) == base and _ITEM.match(line.strip()):
            m = _ITEM.match(line.strip())
            items.append(([n.strip() for n in m["names"].split(",")], [m["text"]]))
        elif items and _indent(line) > base:
            items[-1][1].append(line.strip())
        else:
            return None
    return items


def _split(text: str, members) -> tuple[str, dict[str, str]]:
    """The docstring less its field block(s), and name -> description for the fields."""
    lines = text.split("\n")
    fields, out, i = {}, [], 0
    while i < len(lines):
        header = _HEADER.match(lines[i].strip())
        start = i + 1 if header else i
        j = start
        while j < len(lines) and lines[j].strip():
            j += 1
        block = lines[start:j]
        base = _indent(block[0]) if block else 0
        items = _items(block, base) if block and (header or i > 0 and not lines[i - 1].strip()) else None
        names = [n for ns, _ in items or [] for n in ns]
        if items and (header or len(items) > 1) and names and all(n in members for n in names):
            for ns, parts in items:
                description = " ".join(parts)
                for n in ns:
                    fields[n] = description
            if header and header["note"]:
                out.append(header["note"][0].upper() + header["note"][1:] + ".")
            i = j
            continue
        out.append(lines[i])
        i += 1
    return re.sub(r"\n{3,}", "\n\n", "\n".join(out)).strip(), fields


class FieldsAsAttributes(griffe.Extension):
    def on_package(self, *, pkg, **kwargs) -> None:
        for obj in _walk(pkg):
            if obj.kind is griffe.Kind.CLASS and obj.docstring is not None:
                members = {n for n, m in obj.members.items() if not m.is_alias}
                text, fields = _split(obj.docstring.value, members)
                if not fields:
                    continue
                obj.docstring = griffe.Docstring(text, lineno=obj.docstring.lineno,
                                                 endlineno=obj.docstring.endlineno, parent=obj)
                for name, description in fields.items():
                    member = obj.members[name]
                    if member.docstring is None:
                        member.docstring = griffe.Docstring(description, parent=member)


def _walk(obj):
    for member in list(obj.members.values()):
        if member.is_alias:
            continue
        yield member
        yield from _walk(member)


_ARGS = re.compile(r"^(Args|Arguments|Parameters)\s*:\s*$")


def _split_args(text: str, params: set[str]) -> str:
    """The docstring with each combined "a, b: description" entry of its Args section
    written as one entry per name (each with the description), so that every argument
    gets its own row, type and default from the signature (griffe matches an entry to a
    parameter by its exact name; "a, b" matches none, and would show as required)."""
    lines = text.split("\n")
    out, i = [], 0
    while i < len(lines):
        out.append(lines[i])
        if not _ARGS.match(lines[i].strip()):
            i += 1
            continue
        base = _indent(lines[i])
        i += 1
        item_indent = None
        while i < len(lines) and (not lines[i].strip() or _indent(lines[i]) > base):
            line = lines[i]
            if line.strip() and item_indent is None:
                item_indent = _indent(line)
            m = _ITEM.match(line.strip()) if line.strip() and _indent(line) == item_indent else None
            names = [n.strip() for n in m["names"].split(",")] if m else []
            if len(names) > 1 and all(n in params for n in names):
                j = i + 1
                while j < len(lines) and lines[j].strip() and _indent(lines[j]) > item_indent:
                    j += 1
                for n in names:
                    out.append(" " * item_indent + f"{n}: {m['text']}")
                    out.extend(lines[i + 1:j])
                i = j
                continue
            out.append(line)
            i += 1
    return "\n".join(out)


class CombinedArgsSplit(griffe.Extension):
    """Combined argument entries ("solver, max_steps, rtol: as `fit`.") as one entry per
    argument, for functions and for classes whose `__init__` is merged into them."""

    def on_package(self, *, pkg, **kwargs) -> None:
        for obj in _walk(pkg):
            if obj.docstring is None:
                continue
            if obj.kind is griffe.Kind.FUNCTION:
                params = {p.name for p in obj.parameters}
            elif obj.kind is griffe.Kind.CLASS and "__init__" in obj.members \
                    and not obj.members["__init__"].is_alias:
                params = {p.name for p in obj.members["__init__"].parameters}
            else:
                continue
            text = _split_args(obj.docstring.value, params)
            if text != obj.docstring.value:
                obj.docstring = griffe.Docstring(text, lineno=obj.docstring.lineno,
                                                 endlineno=obj.docstring.endlineno, parent=obj)
