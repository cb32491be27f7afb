"""Reading a TOML file for a strict schema, and errors that point at the line of the offending field.

`TomlLines` maps a field path such as ("robots", 0, "start") to its line in the text (best effort, for
messages); `Checker` raises MapFormatError there; `schema_error` turns msgspec's validation error, which
names the field as `$.robots[0].start`, into one.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import msgspec

from shared.maps.errors import MapFormatError

FieldPath = tuple[str | int, ...]

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(
    r"""^\s*((?:[A-Za-z0-9_-]+|"[^"]*"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_-]+|"[^"]*"|'[^']*'))*)\s*="""
)
_STRING = re.compile(r""""(?:[^"\\\n]|\\.)*"|'[^'\n]*'""")


def _split_key(text: str) -> list[str]:
    parts = re.findall(r"""[A-Za-z0-9_-]+|"[^"]*"|'[^']*'""", text)
    return [q[1:-1] if q[:1] in "\"'" else q for q in parts]


def _bracket_balance(line: str) -> int:
    """Opening minus closing brackets and braces on a TOML line, outside strings and comments."""
    code = _STRING.sub('""', line).split("#", 1)[0]
    return code.count("[") + code.count("{") - code.count("]") - code.count("}")


class TomlLines:
    """Best-effort map from a field path (e.g. ("robots", 0, "start")) to its 1-based line in TOML text.

    Enough for error messages: it follows [table] and [[array]] headers and `key =` lines, and skips
    multi-line strings; it does not follow inline tables.
    """

    def __init__(self, text: str) -> None:
        self.text = text
        self.lines: dict[FieldPath, int] = {}
        self.offsets: dict[FieldPath, int] = {}  # text offset just after the key's '='
        counts: dict[tuple[str, ...], int] = {}
        table: FieldPath = ()
        in_multiline = False  # inside a multi-line string
        depth = 0  # open brackets of a multi-line array or inline table
        offset = 0
        for number, raw in enumerate(text.splitlines(keepends=True), start=1):
            line = raw.rstrip("\r\n")
            start = offset
            offset += len(raw)
            quotes = line.count('"""') + line.count("'''")
            if in_multiline:
                in_multiline = quotes % 2 == 0
                continue
            if depth > 0:
                depth += _bracket_balance(line)
                continue
            header = _HEADER.match(line)
            if header and not _KEY.match(line):
                names = tuple(_split_key(header.group(2)))
                if header.group(1) == "[[":
                    idx = counts.get(names, 0)
                    counts[names] = idx + 1
                    table = (*names, idx)
                else:
                    table = names
                self.lines.setdefault(table, number)
                continue
            key = _KEY.match(line)
            if key:
                path = (*table, *_split_key(key.group(1)))
                self.lines.setdefault(path, number)
                self.offsets.setdefault(path, start + key.end())
                depth = max(0, _bracket_balance(line[key.end() :]))
            in_multiline = quotes % 2 == 1

    def line_of(self, path: FieldPath) -> int | None:
        """The line of `path`, of its i-th string element, or of its nearest enclosing key or table."""
        if path in self.lines:
            return self.lines[path]
        if path and isinstance(path[-1], int) and path[:-1] in self.offsets:
            element = self._string_element_line(path[:-1], path[-1])
            if element is not None:
                return element
        for n in range(len(path) - 1, 0, -1):
            if path[:n] in self.lines:
                return self.lines[path[:n]]
        return None

    def _string_element_line(self, path: FieldPath, index: int) -> int | None:
        for k, m in enumerate(_STRING.finditer(self.text, self.offsets[path])):
            if k == index:
                return self.text.count("\n", 0, m.start()) + 1
        return None


_AT = re.compile(r"^(?P<detail>.*?)(?: - at `(?P<at>\$[^`]*)`)?$", re.DOTALL)


def _parse_field_path(at: str) -> FieldPath:
    """'$.robots[0].start[1]' -> ("robots", 0, "start", 1)."""
    out: list[str | int] = []
    for name, index in re.findall(r"\.([^.\[]+)|\[(\d+)\]", at[1:]):
        out.append(int(index) if index else name)
    return tuple(out)


def _dotted(path: FieldPath) -> str:
    text = ""
    for part in path:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text or "(top level)"


class Checker:
    """Raises MapFormatError at the line of a field path."""

    def __init__(self, path: Path, index: TomlLines) -> None:
        self.path = path
        self.index = index

    def fail(self, field: FieldPath, message: str) -> MapFormatError:
        return MapFormatError(self.path, f"{_dotted(field)}: {message}", line=self.index.line_of(field))

    def finite(self, field: FieldPath, values: tuple[float, ...]) -> None:
        if not all(math.isfinite(v) for v in values):
            raise self.fail(field, f"values must be finite, got {list(values)}")


def schema_error(checker: Checker, exc: msgspec.ValidationError) -> MapFormatError:
    m = _AT.match(str(exc))
    detail = m.group("detail") if m else str(exc)
    field = _parse_field_path(m.group("at")) if m and m.group("at") else ()
    unknown = re.match(r"Object contains unknown field `([^`]+)`", detail)
    if unknown:
        field = (*field, unknown.group(1))
        detail = "unknown field (a typo?)"
    return checker.fail(field, detail)


def read_toml(path: Path) -> tuple[str, dict[str, object]]:
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise MapFormatError(path, f"cannot read file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise MapFormatError(path, f"not UTF-8 text: {exc.reason}") from exc
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        where = re.search(r"\(at line (\d+), column \d+\)", message)
        line = int(where.group(1)) if where else text.count("\n") + 1
        raise MapFormatError(path, f"invalid TOML: {message}", line=line) from exc
