"""Reading a file the user names: a regular file of bounded size, read in one go.

A FIFO would block a read forever, `/dev/zero` never ends and a multi-gigabyte file exhausts memory;
each is an `OSError` with the path (the command line prints it as a usage error, exit 2) before a
byte is read. `yaml_data` also bounds what a YAML file expands to: aliases make a few lines stand
for billions of values, and whatever reads the result would walk them all.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

MAX_BYTES = 64 * 2**20  # a spec, a sweep file or a config file: far below this
MAX_YAML_VALUES = 100_000  # values a YAML document may expand to, its aliases followed


def read_bytes(path: str | Path, limit: int = MAX_BYTES) -> bytes:
    """The bytes of regular file `path` (at most `limit` of them, else OSError)."""
    path = Path(path)
    with open(path, "rb", opener=lambda p, flags: os.open(p, flags | os.O_NONBLOCK)) as f:
        info = os.fstat(f.fileno())
        if not stat.S_ISREG(info.st_mode):
            kind = "a FIFO" if stat.S_ISFIFO(info.st_mode) else "a device" if stat.S_ISCHR(info.st_mode) \
                or stat.S_ISBLK(info.st_mode) else "a socket" if stat.S_ISSOCK(info.st_mode) else "not a file"
            raise OSError(errno.EINVAL, f"not a regular file ({kind})", str(path))
        if info.st_size > limit:
            raise OSError(errno.EFBIG, f"{info.st_size / 2**20:.0f} MiB is too large (at most "
                                       f"{limit / 2**20:.0f} MiB)", str(path))
        return f.read(limit + 1)


def read_text(path: str | Path, limit: int = MAX_BYTES) -> str:
    """`read_bytes` decoded as UTF-8 (OSError naming the path if it is not)."""
    data = read_bytes(path, limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise OSError(errno.EINVAL, f"not a text file (byte {err.start} is not UTF-8)", str(path)) from None


def yaml_data(path: str | Path):
    """The YAML document in `path` (`yaml.safe_load`), bounded; ValueError if it is not YAML or
    expands to more than MAX_YAML_VALUES values."""
    import yaml

    try:
        data = yaml.safe_load(read_text(path))
    except yaml.YAMLError as err:
        raise ValueError(f"not valid YAML: {err}") from None
    budget = [MAX_YAML_VALUES]

    def walk(value) -> None:  # iterative would be longer; YAML nests far less than Python recurses
        budget[0] -= 1
        if budget[0] < 0:
            raise ValueError(f"the document expands to more than {MAX_YAML_VALUES} values (aliases?)")
        if isinstance(value, dict):
            for k, v in value.items():
                walk(k)
                walk(v)
        elif isinstance(value, list):
            for v in value:
                walk(v)

    try:
        walk(data)
    except RecursionError:
        raise ValueError("the document nests too deeply") from None
    return data
