"""Writing the JSON files other tools read (metrics.json, manifests, tables), and reading
the user's input files within the input limits (regular files, size, nesting, value length)."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from pathlib import Path
from typing import Any

from .errors import ConfigError, elide


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN/inf; a missing number is null
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as strict JSON (non-finite floats become null), indented, UTF-8."""
    path = Path(path)
    path.write_text(json.dumps(_finite(data), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


# ----------------------------------------------------------------------------- reading input files
# input limits, checked before anything is parsed (docs/bad-input.md)
MAX_INPUT_BYTES = 4 * 1024 * 1024       # a scenario or spec file (the largest example is ~4 kB)
MAX_NESTING = 32                        # tables and arrays inside one another
MAX_STRING_CHARS = 4096                 # one string value
_BOM = "\ufeff"


def read_input_text(path: str | Path, what: str) -> str:
    """The text of a user's input file (``what``: "scenario file", "campaign spec").

    Regular files only (not a FIFO, a device such as /dev/zero or a directory), at most
    MAX_INPUT_BYTES, UTF-8 with an optional byte-order mark (dropped). Every failure is a
    ConfigError naming the path."""
    import stat

    shown = elide(str(path))
    try:
        info = os.stat(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"`{shown}`: cannot read the {what} ({_os_reason(exc)})") from None
    if not stat.S_ISREG(info.st_mode):
        kind = ("a directory" if stat.S_ISDIR(info.st_mode) else "a FIFO" if stat.S_ISFIFO(info.st_mode)
                else "a device" if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode)
                else "a socket" if stat.S_ISSOCK(info.st_mode) else "not a regular file")
        raise ConfigError(f"`{shown}`: cannot read the {what}: expected a regular file, got {kind}")
    if info.st_size > MAX_INPUT_BYTES:
        raise ConfigError(f"`{shown}`: the {what} has {info.st_size} bytes, expected at most {MAX_INPUT_BYTES}")
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_INPUT_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"`{shown}`: cannot read the {what} ({_os_reason(exc)})") from None
    if len(data) > MAX_INPUT_BYTES:
        raise ConfigError(f"`{shown}`: the {what} has more than {MAX_INPUT_BYTES} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"`{shown}`: cannot read the {what} (UnicodeDecodeError: not UTF-8 at byte "
                          f"{exc.start})") from None
    return text[1:] if text.startswith(_BOM) else text


def not_regular(path: str | Path) -> str | None:
    """Why ``path`` is not a regular file, the link itself looked at (``os.lstat``): "a
    symbolic link", "a FIFO", "a device", "a directory", "a socket"; None for a regular file
    (a missing path raises FileNotFoundError). A store's own files must be regular: reading
    a FIFO blocks and a link to ``/dev/zero`` never ends."""
    import stat

    mode = os.lstat(path).st_mode
    if stat.S_ISREG(mode):
        return None
    return ("a symbolic link" if stat.S_ISLNK(mode) else "a directory" if stat.S_ISDIR(mode)
            else "a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")


def describe_os_error(exc: OSError) -> str:
    """One line for an OSError: the path (elided), the reason and the errno's name."""
    import errno as _errno

    name = _errno.errorcode.get(exc.errno or 0, "")
    where = exc.filename if exc.filename is not None else None
    reason = exc.strerror or str(exc) or exc.__class__.__name__
    text = f"`{elide(str(where))}`: " if where is not None else ""
    return text + f"{reason} ({exc.__class__.__name__}{' ' + name if name else ''})"


def _os_reason(exc: BaseException) -> str:
    return f"{exc.__class__.__name__}: {getattr(exc, 'strerror', None) or elide(str(exc))}"


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """``tomllib.loads`` with the input limits: nesting depth, string length; a leading
    byte-order mark is dropped. Errors are ConfigError naming ``source`` (or the key)."""
    import tomllib

    text, shown = _prepared(text, source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"`{shown}`: not valid TOML ({elide(str(exc), 300)})") from None
    except RecursionError:
        raise ConfigError(f"`{shown}`: nested too deeply, expected at most {MAX_NESTING} levels") from None
    _check_limits(data, "", shown)
    return data


def parse_json(text: str, source: str) -> dict[str, Any]:
    """``json.loads`` with the limits of :func:`parse_toml` (nesting depth, string length, a
    leading byte-order mark dropped), and, as TOML has, no key given twice in one object.
    Errors are ConfigError naming ``source`` (or the key)."""
    text, shown = _prepared(text, source)

    def unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        data: dict[str, Any] = {}
        for key, value in pairs:
            if key in data:   # json keeps the last silently; an input is never ignored silently
                raise ConfigError(f"`{shown}`: the key {elide(repr(key), 60)} is given twice in one object")
            data[key] = value
        return data

    try:
        data = json.loads(text, object_pairs_hook=unique)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"`{shown}`: not valid JSON ({exc.msg}: line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise ConfigError(f"`{shown}`: nested too deeply, expected at most {MAX_NESTING} levels") from None
    _check_limits(data, "", shown)
    return data


def _prepared(text: str, source: str) -> tuple[str, str]:
    """The text without a leading byte-order mark and the source as messages show it; a text
    nested deeper than MAX_NESTING is refused before a recursive parser sees it."""
    if text.startswith(_BOM):
        text = text[1:]
    shown = elide(source)
    depth = _bracket_depth(text)
    if depth > MAX_NESTING:
        raise ConfigError(f"`{shown}`: nested {depth} levels deep, expected at most {MAX_NESTING}")
    return text, shown


def _bracket_depth(text: str) -> int:
    """The deepest nesting of [ and { outside strings and comments (an upper bound of the
    TOML nesting; cheap, and done before the recursive parser sees the text)."""
    depth = best = 0
    quote = ""
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 2
                continue
            if c == quote:
                quote = ""
        elif c in "\"'":
            quote = c
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        elif c in "[{":
            depth += 1
            best = max(best, depth)
        elif c in "]}":
            depth = max(depth - 1, 0)
        i += 1
    return best


def _check_limits(value: Any, where: str, source: str, depth: int = 0) -> None:
    if depth > MAX_NESTING:
        raise ConfigError(f"`{where or source}`: nested more than {MAX_NESTING} levels deep")
    if isinstance(value, (_dt.date, _dt.time)):   # (datetime is a date)
        kind = "date-time" if isinstance(value, _dt.datetime) else "date" if isinstance(value, _dt.date) else "time"
        raise ConfigError(f"`{where or source}`: expected a number, string, boolean, table or array, got the TOML "
                          f"{kind} {elide(value.isoformat(), 40)} (dates and times are no values of this format; "
                          "quote it to make it a string)")
    if isinstance(value, str) and len(value) > MAX_STRING_CHARS:
        raise ConfigError(f"`{where or source}`: expected a string of at most {MAX_STRING_CHARS} characters, "
                          f"got {len(value)} characters ({elide(repr(value), 60)})")
    if isinstance(value, dict):
        for key, item in value.items():
            if len(key) > MAX_STRING_CHARS:
                raise ConfigError(f"`{elide(key, 60)}`: a key of {len(key)} characters, expected at most "
                                  f"{MAX_STRING_CHARS}")
            _check_limits(item, f"{where}.{key}" if where else key, source, depth + 1)
    elif isinstance(value, list):
        for item in value:
            _check_limits(item, where, source, depth + 1)


# ----------------------------------------------------------------------------- the machine
def available_memory_bytes() -> int | None:
    """Memory this process can still allocate: the least of the system's available memory
    (/proc/meminfo MemAvailable), the cgroup's limit less its use, and the address-space
    limit (``ulimit -v``) less this process's size; None where none of them is known."""
    import resource

    candidates: list[int] = []
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    candidates.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit_text = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit_text != "max":
            used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
            candidates.append(max(int(limit_text) - used, 0))
    except (OSError, ValueError):
        pass
    try:
        soft, _hard = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            size = 0
            with open("/proc/self/status", encoding="ascii") as fh:
                for line in fh:
                    if line.startswith("VmSize:"):
                        size = int(line.split()[1]) * 1024
                        break
            candidates.append(max(soft - size, 0))
    except (OSError, ValueError, IndexError):
        pass
    return min(candidates) if candidates else None
