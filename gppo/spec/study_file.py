"""A study file as YAML data: a safe loader that refuses every explicit tag and duplicate
keys, guards against alias bombs, deep nesting and files that are not text files of a sane size,
and the one-line error that names file, line and field.

The schema (what the data must hold) is :mod:`gppo.spec.study_spec`; this module only turns text
into plain dicts, lists and scalars, remembering where each came from.
"""

from __future__ import annotations

import re
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from gppo.errors import UsageError
from gppo.spec.sections import Loc

#: The most values a study file may expand to, each alias counted where it is used: a guard
#: against alias bombs (a few lines of nested ``*refs`` that expand to billions of values).
MAX_VALUES = 100_000
#: The largest study file read, in bytes. The shipped studies are 1-4 KB with their comments; a
#: file past this is not a study file (and a device such as /dev/zero never ends).
MAX_BYTES = 1 << 20
#: The deepest nesting of mappings and lists. A study is 4-5 levels deep; PyYAML composes
#: recursively, so a few hundred levels end in a RecursionError instead of a message.
MAX_DEPTH = 50


class StudyFileError(UsageError):
    """A study file that cannot be used; the message is one line naming file, line and field.

    Attributes:
        file: the file as given to :func:`load_study`.
        line: 1-based line of the problem (``None`` when the file could not be read).
        field: dotted path of the field at fault (``algorithms.0.overrides.lr``), or ``None``.
        problem: what is wrong.
        problems: every problem found, each formatted like the message (the first is the message).
    """

    def __init__(
        self,
        file: str,
        line: int | None,
        field: str | None,
        problem: str,
        problems: tuple[str, ...] = (),
    ) -> None:
        super().__init__(one_line(file, line, field, problem))
        self.file, self.line, self.field, self.problem = file, line, field, problem
        self.problems = problems or (str(self),)

    def __reduce__(self) -> tuple[Any, ...]:
        # Pickled with all its fields (an executor may carry it across processes).
        return (type(self), (self.file, self.line, self.field, self.problem, self.problems))


#: A word of a problem longer than this is quoted as an excerpt: a value a file gives can be
#: as long as the file, and an error line is for reading.
LONGEST_WORD = 200


def one_line(file: str, line: int | None, field: str | None, problem: str) -> str:
    words = [_excerpt(word) for word in problem.split()]
    parts = [
        file if line is None else f"{file}:{line}",
        *([field] if field else []),
        " ".join(words),
    ]
    return " ".join(": ".join(parts).split())


def _excerpt(word: str) -> str:
    if len(word) <= LONGEST_WORD:
        return word
    return f"{word[:60]}...[{len(word):,} characters]"


class _RefusedYamlError(Exception):
    """A refused YAML construct, with its 1-based line and its location in the data."""

    def __init__(self, line: int, loc: Loc, message: str) -> None:
        super().__init__(message)
        self.line, self.loc, self.message = line, loc, message


class _StudyLoader(yaml.SafeLoader):
    """PyYAML's safe loader that also refuses explicit tags and duplicate keys.

    It tracks the location of the node being composed, so a refusal names its field. Composed
    nodes keep their start marks, which is where the error lines come from.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._loc: list[str | int] = []

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        # index: the key node for a mapping value, an int for a sequence item, None for a key.
        step = index.value if isinstance(index, yaml.ScalarNode) else index
        loc = tuple(self._loc) if step is None else (*self._loc, step)
        event = self.peek_event()  # type: ignore[no-untyped-call]  # untyped in types-PyYAML
        tag = getattr(event, "tag", None)  # alias events have none
        if tag is not None:
            shown = str(tag).replace("tag:yaml.org,2002:", "!!")
            raise _RefusedYamlError(
                event.start_mark.line + 1, loc, f"YAML tags are not allowed here (found {shown})"
            )
        if step is None:
            return super().compose_node(parent, index)
        self._loc.append(step)
        try:
            return super().compose_node(parent, index)
        finally:
            self._loc.pop()

    def compose_mapping_node(self, anchor: Any) -> yaml.MappingNode:
        node = super().compose_mapping_node(anchor)
        seen: set[str] = set()
        for key, _ in node.value:
            if isinstance(key, yaml.ScalarNode):
                if key.value in seen:
                    loc = (*self._loc, key.value)
                    raise _RefusedYamlError(key.start_mark.line + 1, loc, "this key is given twice")
                seen.add(key.value)
        return node


# YAML 1.1 reads ``3e-4`` and ``1e5`` as strings (its floats need a dot); YAML 1.2 and every
# researcher read them as numbers. The class attribute is copied, so SafeLoader is unchanged.
_StudyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def read_text(path: Path, file: str) -> str:
    """The text of the study file ``path`` (``file``: the path as given, for messages).

    Only a regular file of at most :data:`MAX_BYTES` is read: a device, pipe or folder is
    refused before a byte is read, and no more than ``MAX_BYTES + 1`` bytes are ever read.

    Raises:
        StudyFileError: one line naming the file and the cause.
    """
    try:
        # stat, not open, decides: opening a pipe would wait for a writer.
        if not stat.S_ISREG(path.stat().st_mode):
            what = "a folder" if path.is_dir() else "a device, pipe or socket"
            raise StudyFileError(file, None, None, f"not a regular file ({what})")
        with path.open("rb") as handle:
            data = handle.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise StudyFileError(file, None, None, "no such study file") from None
    except OSError as err:
        raise StudyFileError(file, None, None, f"cannot read it: {err.strerror}") from None
    if len(data) > MAX_BYTES:
        raise StudyFileError(
            file, None, None, f"larger than {MAX_BYTES >> 10} KiB: not a study file"
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise StudyFileError(file, None, None, "not a UTF-8 text file") from None


def _check_depth(text: str, file: str) -> None:
    """Refuse nesting deeper than :data:`MAX_DEPTH` before the (recursive) composer sees it.

    PyYAML's parser is a state machine, so its events can be counted at any depth.
    """
    depth = 0
    try:
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(event, yaml.CollectionStartEvent):
                depth += 1
                if depth > MAX_DEPTH:
                    mark = event.start_mark
                    raise StudyFileError(
                        file,
                        None if mark is None else mark.line + 1,
                        None,
                        f"nested more than {MAX_DEPTH} levels deep (a study is about 5)",
                    )
            elif isinstance(event, yaml.CollectionEndEvent):
                depth -= 1
    except yaml.YAMLError:
        return  # the parse below reports it, with its line


def parse_yaml(text: str, file: str) -> tuple[Any, yaml.Node | None]:
    """The file's data (plain dicts, lists and scalars) and its root node (for line numbers)."""
    _check_depth(text, file)
    loader = _StudyLoader(text)
    try:
        root = loader.get_single_node()
        if root is None:
            return None, None
        if _expanded_size(root, {}, set()) > MAX_VALUES:
            raise StudyFileError(
                file,
                None,
                None,
                f"the file expands to more than {MAX_VALUES} values "
                "(YAML aliases used too often or recursively)",
            )
        return loader.construct_document(root), root
    except _RefusedYamlError as problem:
        raise StudyFileError(file, problem.line, dotted(problem.loc), problem.message) from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        line = None if mark is None else mark.line + 1
        context = f" ({err.context})" if err.context else ""
        raise StudyFileError(file, line, None, f"invalid YAML: {err.problem}{context}") from None
    except yaml.YAMLError as err:
        raise StudyFileError(file, None, None, f"invalid YAML: {err}") from None
    finally:
        loader.dispose()


def _expanded_size(node: yaml.Node, sizes: dict[int, int], active: set[int]) -> int:
    """Values under ``node`` with every alias expanded; cycles count as too many."""
    if id(node) in active:
        return MAX_VALUES + 1
    if id(node) not in sizes:
        active.add(id(node))
        if isinstance(node, yaml.MappingNode):
            children = [child for pair in node.value for child in pair]
        else:
            children = node.value if isinstance(node, yaml.SequenceNode) else []
        sizes[id(node)] = 1 + sum(_expanded_size(child, sizes, active) for child in children)
        active.discard(id(node))
    return sizes[id(node)]


def line_of(root: yaml.Node, loc: Loc) -> int:
    """1-based line of the deepest key or item of ``loc`` that the file has."""
    node, line = root, root.start_mark.line + 1
    for step in loc:
        if isinstance(node, yaml.MappingNode):
            pairs = [(k, v) for k, v in node.value if getattr(k, "value", None) == str(step)]
            if not pairs:
                break
            key, node = pairs[-1]
            line = key.start_mark.line + 1
        elif isinstance(node, yaml.SequenceNode) and isinstance(step, int):
            if not 0 <= step < len(node.value):
                break
            node = node.value[step]
            line = node.start_mark.line + 1
        else:
            break
    return line


def dotted(loc: Loc) -> str | None:
    return ".".join(str(step) for step in loc) or None


def read_study(path: str | Path) -> tuple[dict[str, Any], yaml.Node]:
    """A study file's mapping and its root node, before any of it is validated: everything
    wrong with the file as a file (missing, not a regular file, too large, too deep, invalid
    YAML, a refused tag, not a mapping) is found here, with nothing but YAML imported.

    Raises:
        StudyFileError: the one-line ``<file>:<line>: <problem>``.
    """
    file = str(path)
    data, root = parse_yaml(read_text(Path(path), file), file)
    if not isinstance(data, dict):
        raise StudyFileError(
            file,
            1 if root is None else root.start_mark.line + 1,
            None,
            f"a study file is a mapping (name:, seeds:, algorithms:, ...), not {kind_of(data)}",
        )
    assert root is not None  # a mapping came from a node
    return data, root


def kind_of(value: Any) -> str:
    if value is None:
        return "empty"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list | tuple):
        return "a list"
    return f"a {type(value).__name__} ({value!r})"


def shown(value: Any) -> str:
    if isinstance(value, Mapping | list | tuple):
        return kind_of(value)
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
