"""Reading files that may come from anyone: a results folder's JSON and parquet, a checkpoint's
files, a suite's TOML. Every such read goes through `open_plain`, so that no file can block a
command, exhaust its memory or overflow its stack.

- Only plain files are read. A FIFO would block `open` until something writes to it, and a
  character device such as /dev/zero never ends; both are refused before a byte is read.
- A file is read whole only up to a limit: TEXT_LIMIT for JSON and TOML, DATA_LIMIT for parquet
  files and saved policies, far above what the harness writes.
- A JSON or TOML document may nest at most MAX_DEPTH levels: Python's parsers recurse (100,000
  nested brackets end in RecursionError), and tomllib takes quadratic time over a long dotted key.
"""

import json
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import BinaryIO

import pyarrow as pa
import pyarrow.parquet as pq

TEXT_LIMIT = 4 << 20  # bytes of a JSON or TOML file; a run's config.json is a few kB
DATA_LIMIT = 1 << 30  # bytes of a parquet file or a saved policy
MAX_DEPTH = 32  # nesting of a JSON or TOML document; the harness writes at most 4 levels
# MAX_DEPTH parts of a dotted key (`[a.b.c]`, `a."b".c = 1`), looked for before tomllib parses
DOTTED_KEY = re.compile(r"""(?:(?:[A-Za-z0-9_-]+|"[^"\n]*"|'[^'\n]*')[ \t]*\.[ \t]*){%d}""" % MAX_DEPTH)
KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
         (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class Refused(ValueError):
    """A file the harness does not read: not a plain file, too large, or nested too deep."""


def open_plain(path: Path) -> BinaryIO:
    """`path` opened for reading in binary; `Refused` where it is not a plain file. Opened with
    O_NONBLOCK, so that a FIFO returns at once instead of waiting for a writer."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise Refused(f"{path} is {kind(mode)}, not a plain file")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def kind(mode: int) -> str:
    """What a file of `mode` that is not a plain file is, in words: "a FIFO", "a folder"."""
    return next((name for test, name in KINDS if test(mode)), "a special file")


def not_plain(path: Path) -> str | None:
    """What `path` is where it is there but not a plain file (`kind`), else None. It is not opened,
    so a FIFO cannot block."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return None
    return None if stat.S_ISREG(mode) else kind(mode)


def read_limit(path: Path) -> int:
    """The most the harness reads of a file of this name: TEXT_LIMIT for JSON and TOML, else DATA_LIMIT."""
    return TEXT_LIMIT if Path(path).suffix in (".json", ".toml") else DATA_LIMIT


def read(path: Path, limit: int) -> bytes:
    """The whole of a plain file of at most `limit` bytes."""
    with open_plain(path) as f:
        size = os.fstat(f.fileno()).st_size
        data = f.read(limit + 1) if size <= limit else b""
    if size > limit or len(data) > limit:
        raise Refused(f"{path} is {max(size, len(data)):,} bytes, more than the {limit:,} the harness reads of it")
    return data


def check_depth(document: object, path: Path) -> None:
    """Refuse a parsed document nested deeper than MAX_DEPTH (walked without recursion)."""
    stack = [(document, 0)]
    while stack:
        node, depth = stack.pop()
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else None
        if children is None:
            continue
        if depth >= MAX_DEPTH:
            raise Refused(f"{path} is nested deeper than {MAX_DEPTH} levels")
        stack.extend((child, depth + 1) for child in children)


def load_json(path: Path) -> object:
    """A JSON document from a plain file: `Refused`, or another ValueError where it is not JSON."""
    data = read(path, TEXT_LIMIT)
    try:
        document = json.loads(data)
    except RecursionError:
        raise Refused(f"{path} is nested deeper than {MAX_DEPTH} levels") from None
    check_depth(document, path)
    return document


def load_toml(path: Path) -> dict:
    """A TOML document from a plain file: `Refused`, UnicodeDecodeError or tomllib.TOMLDecodeError
    (both ValueErrors) where it is not TOML."""
    text = read(path, TEXT_LIMIT).decode()
    if DOTTED_KEY.search(text):
        raise Refused(f"{path} has a dotted key of more than {MAX_DEPTH} parts")
    try:
        document = tomllib.loads(text)
    except RecursionError:
        raise Refused(f"{path} is nested deeper than {MAX_DEPTH} levels") from None
    check_depth(document, path)
    return document


def load_parquet(path: Path) -> pa.Table:
    """A parquet file's table: `Refused`, or a pyarrow.ArrowException where it is not parquet."""
    return pq.read_table(pa.BufferReader(read(path, DATA_LIMIT)))


def shown(value: object, width: int = 60) -> str:
    """A value read from a results folder, as one line of at most about `width` characters: text that
    is not printable (a newline, a terminal escape) shown as Python writes it, escaped."""
    text = str(value)
    cut = text[:width] + ("..." if len(text) > width else "")
    return cut if cut.isprintable() else repr(cut)
