"""A YAML reader for files an operator writes: bounded, strict, and never a traceback.

PyYAML's ``safe_load`` builds whatever the text says: a key given twice silently keeps the last
value, nine aliases over nine levels stand for 387 million nodes that any walk of the result
visits, and a file is read whole whatever its size. Here the file is refused before it is read
when it is larger than :data:`MAX_BYTES`, its bytes must be UTF-8 text, a mapping may not repeat
a key, and the document, with every alias expanded, may not exceed :data:`MAX_NODES` nodes.
Every refusal is a :class:`~mocapd.config.errors.ConfigError` ``FILE: problem``.
"""

from __future__ import annotations

import os
from typing import Any

import yaml

from mocapd.config.errors import ConfigError

MAX_BYTES = 1 << 20
"""1 MiB: a configuration of 64 stations with comments is under 10 KB."""
MAX_NODES = 100_000
"""Nodes of the document with its aliases expanded: a hundred times a full configuration's,
and walked in milliseconds."""

_Base: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # LibYAML's parser where built


class _Loader(_Base):  # type: ignore[misc]
    """The safe loader, refusing a mapping that gives one key twice."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[object] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # "<<: *defaults": its keys may be overridden here
            key = self.construct_object(key_node, deep=True)
            try:
                twice = key in seen
                seen.add(key)
            except TypeError:
                continue  # unhashable: the base class says so with its line
            if twice:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} is given twice", key_node.start_mark
                )
        return dict(super().construct_mapping(node, deep=deep))


def load_yaml(file: str, data: bytes | None = None) -> object:
    """The document in ``file`` (or in ``data``, named ``file``), within the bounds above."""
    if data is None:
        data = _read(file)
    if len(data) > MAX_BYTES:
        raise ConfigError(file, "", f"is {len(data)} bytes, more than a configuration"
                          f" ({MAX_BYTES} at most)")  # fmt: skip
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ConfigError(file, "", f"is not UTF-8 text (byte 0x{data[e.start]:02x} at offset"
                          f" {e.start})") from None  # fmt: skip
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        if _expanded(node, {}) > MAX_NODES:
            raise ConfigError(file, "", f"has more than {MAX_NODES} nodes with its aliases"
                              " expanded (an alias bomb, or an alias inside itself)")  # fmt: skip
        return loader.construct_document(node)
    except ConfigError:
        raise
    except yaml.reader.ReaderError as e:
        line = text.count("\n", 0, e.position) + 1
        raise ConfigError(file, "", f"line {line}: not valid YAML: character {e.character!r}"
                          " is not allowed (a control character)") from None  # fmt: skip
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = " ".join((getattr(e, "problem", None) or str(e)).split())
        raise ConfigError(file, "", f"{where}not valid YAML: {problem}") from None
    except RecursionError:
        raise ConfigError(file, "", "not valid YAML: nested too deeply") from None
    except (ValueError, TypeError, OverflowError) as e:  # a scalar its tag cannot hold
        raise ConfigError(file, "", f"not valid YAML: {e}") from None
    finally:
        loader.dispose()


def _read(file: str) -> bytes:
    try:
        with open(file, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > MAX_BYTES:
                raise ConfigError(file, "", f"is {size} bytes, more than a configuration"
                                  f" ({MAX_BYTES} at most)")  # fmt: skip
            return f.read(MAX_BYTES + 1)  # a device or a pipe may say 0 and never end
    except OSError as e:
        raise ConfigError(file, "", f"cannot read: {e.strerror or e}") from None


def _expanded(node: yaml.Node, sizes: dict[int, int]) -> int:
    """Nodes under ``node`` counting each alias's target every time it is used (memoised per
    node, so the count costs one visit of each distinct node; a node inside itself counts as
    too many)."""
    if (known := sizes.get(id(node))) is not None:
        return known
    sizes[id(node)] = MAX_NODES + 1  # seen again before it is done: a cycle
    n = 1
    if isinstance(node, yaml.SequenceNode):
        n += sum(_expanded(c, sizes) for c in node.value)
    elif isinstance(node, yaml.MappingNode):
        n += sum(_expanded(k, sizes) + _expanded(v, sizes) for k, v in node.value)
    sizes[id(node)] = n = min(n, MAX_NODES + 1)
    return n
