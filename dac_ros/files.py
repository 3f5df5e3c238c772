"""Files replaced whole: the one atomic write (a temporary file beside the target, then renamed over it) used by
checkpoints, results CSVs and the timing table, so that a process killed mid-write, or a reader meanwhile, sees
either the old file or the new one, never half of one."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, newline: str | None = None) -> Iterator[IO[str]]:
    """A text file to write `path`'s new content to; it replaces `path` when the block ends without an error,
    and is removed, leaving `path` as it was, when the block raises. The folder is made where missing. The
    temporary name is unique, so concurrent writers never share one: the last rename wins."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline=newline) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_json_atomic(path: str | os.PathLike, data: Any, indent: int | None = None) -> None:
    """`data` as JSON at `path`, atomically (`atomic_write`)."""
    with atomic_write(path) as f:
        f.write(json.dumps(data, indent=indent) + ("\n" if indent is not None else ""))
