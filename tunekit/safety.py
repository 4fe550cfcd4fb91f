"""Files from elsewhere and text for a person: nothing read executes code, nothing written leaks a secret.

- ``load_tensors``: every ``.pt`` file tunekit reads (checkpoints, observation fits, transfer mappings,
  inverse models, surrogates) goes through ``torch.load(weights_only=True)``: tensors, plain containers
  and the tensordict types (allowlisted by tensordict itself), never an arbitrary pickled callable.
- ``confined``: a path named inside a folder (``checkpoints/LATEST``, a recipe ``name``) stays inside it.
- ``no_links``: nothing inside a run folder is read or written through a symbolic link.
- ``load_tensors`` also checks a ``.pt`` zip's declared sizes before ``torch.load`` (no zip bombs).
- ``redact_url`` / ``redact_argv`` / ``redact_text``: a storage URL's password is shown as ``***`` in
  ``run.json``, messages, logs and plots; all three cut URLs with one parser, ``url_parts``.
- ``check_slug``: run and study names are one path component of safe characters.
"""

from __future__ import annotations

import os
import re
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple
from urllib.parse import unquote, unquote_plus

from tunekit.errors import TunekitError
from tunekit.limits import MAX_RECORD_BYTES, MAX_RECORD_EXPANSION, describe_bytes

SLUG = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
SLUG_RULE = "1-100 letters, digits, '.', '_' or '-', starting with a letter or digit"
SECRET_QUERY_KEYS = {"password", "passwd", "pwd", "secret", "token", "api_key", "apikey", "access_token", "sslpassword"}
MASK = "***"


class UnsafeFileError(TunekitError):
    """A file that cannot be read as plain tensors, or a path that leaves its folder."""


def load_tensors(path: str | Path, what: str, hint: str = "is it a file tunekit wrote?") -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU; refuses anything that would run code.

    Args:
        path: the ``.pt`` file.
        what: how a message names the file (``"checkpoint"``, ``"transfer mappings"``).
        hint: the question that ends the message on a damaged file.

    Raises:
        UnsafeFileError: the file is missing, damaged or holds objects other than tensors and plain data.
    """
    import tensordict  # noqa: F401  (registers its own types with torch's weights-only allowlist)
    import torch

    path = Path(path)
    if not path.is_file():
        raise UnsafeFileError(f"{what} {str(path)!r} does not exist or is not a file")
    check_record_size(path, what)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises unpickling, zip and runtime errors alike
        reason = str(exc)
        found = re.search(r"Unsupported global: GLOBAL (\S+)", reason)
        if found:
            name = f" ({found.group(1)})"
            raise UnsafeFileError(
                f"{what} {str(path)!r} holds Python objects other than tensors and plain data{name}; tunekit "
                "refuses to load it because unpickling such a file can run code. Recreate it with this tunekit"
            ) from None
        detail = re.search(r"WeightsUnpickler error: \s*(.+?)\n", reason)
        detail = detail.group(1) if detail else (reason.splitlines()[0][:200] if reason else "")
        raise UnsafeFileError(f"{what} {str(path)!r} cannot be read by torch.load ({type(exc).__name__}: {detail}); {hint}") from None


def check_record_size(path: Path, what: str) -> None:
    """Refuse a ``.pt`` zip whose records declare more than ``MAX_RECORD_EXPANSION`` times the file's size
    (``torch.save`` stores them uncompressed), or more than ``MAX_RECORD_BYTES``: read before anything
    is inflated, so a zip bomb costs nothing. A file that is no zip is left to ``torch.load``.
    """
    size = path.stat().st_size
    try:
        with zipfile.ZipFile(path) as archive:
            declared = sum(info.file_size for info in archive.infolist())
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        return
    if declared > min(MAX_RECORD_EXPANSION * size + (1 << 20), MAX_RECORD_BYTES):
        raise UnsafeFileError(
            f"{what} {str(path)!r} declares {describe_bytes(declared)} of records in a {describe_bytes(size)} file; "
            f"tunekit reads at most {MAX_RECORD_EXPANSION} times a file's size and {describe_bytes(MAX_RECORD_BYTES)} "
            "(tunekit.limits), and torch.save writes its records uncompressed, so this is no file tunekit wrote "
            "(a zip bomb?)")


def no_links(root: str | Path, relative: str, what: str) -> Path:
    """``root / relative``, refused where it or a folder between ``root`` and it is a symbolic link.

    Raises:
        UnsafeFileError: naming the link and where it points.
    """
    path = Path(root)
    for part in Path(relative).parts:
        path = path / part
        if path.is_symlink():
            try:
                target = os.readlink(path)
            except OSError:
                target = "?"
            raise UnsafeFileError(
                f"{what} {str(path)!r} is a symbolic link (to {target!r}); tunekit reads and writes a run folder "
                "only through its own files and folders, so that nothing lands outside it: replace the link by "
                "the file or folder itself")
    return path


def confined(parent: str | Path, name: str | Path, what: str) -> Path:
    """``parent / name``, refused when it resolves outside ``parent`` (absolute, ``..``, a link out).

    Raises:
        UnsafeFileError: naming ``what`` and the offending value.
    """
    text = str(name)
    if "\x00" in text:
        raise UnsafeFileError(f"{what} {text!r} contains a NUL byte")
    parent = Path(parent)
    candidate = parent / text
    try:
        inside = candidate.resolve().is_relative_to(parent.resolve())
    except (OSError, ValueError):
        inside = False
    if Path(text).is_absolute() or not inside:
        raise UnsafeFileError(f"{what} {text!r} points outside {str(parent)!r}; only a name inside that folder is accepted")
    return candidate


def is_slug(name: Any) -> bool:
    """Whether ``name`` is one safe path component (``SLUG_RULE``)."""
    return isinstance(name, str) and SLUG.fullmatch(name) is not None


def check_slug(name: Any, what: str) -> str:
    """``name`` when it is a slug (``SLUG_RULE``); else a ``TunekitError`` naming ``what``."""
    if not is_slug(name):
        raise TunekitError(f"{what} = {name!r} is not a valid name: use {SLUG_RULE} (it becomes a folder name)")
    return name


class UrlParts(NamedTuple):
    """A URL cut where a storage driver cuts it, the password kept whole (``url_parts``)."""

    scheme: str  #: ``postgresql+psycopg2``
    user: str | None  #: None without a userinfo (``user[:password]@``)
    password: str | None  #: None without ``:`` in the userinfo; as written, percent escapes kept
    rest: str  #: host, port, path, query and fragment, as written


_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*://")


def url_parts(url: str) -> UrlParts | None:
    """``url`` cut into scheme, user, password and the rest; None when it is not ``scheme://...``.

    The userinfo is everything before the last ``@``, so a password may hold ``@``, ``:``, ``/``,
    ``?`` or ``%40`` as typed; an ``@`` is the end of a userinfo only when the user name before the
    first ``:`` holds no ``/``, ``?`` or ``#`` (else the ``@`` is in a path or query). An ``@`` in the
    query of a URL with a password therefore counts as part of the password: more is hidden, never less.
    """
    if not isinstance(url, str) or (head := _SCHEME.match(url)) is None:
        return None
    scheme, tail = url[: head.end() - 3], url[head.end():]
    userinfo, at, rest = tail.rpartition("@")
    user, colon, password = userinfo.partition(":")
    if not at or any(c in user for c in "/?#"):
        return UrlParts(scheme, None, None, tail)
    return UrlParts(scheme, user, password if colon else None, rest)


def redact_url(url: str) -> str:
    """``url`` with its password (``user:pw@``) and secret query values (``?password=``) shown as ``***``.

    Cut by ``url_parts``; host, port, database and the other query values stay as written. Text that
    is not a URL comes back unchanged.
    """
    parts = url_parts(url)
    if parts is None:
        return url
    rest, later = parts.rest, ""
    if parts.user is None and (nested := _SCHEME.search(rest)):  # 'sqlite:///a.db,postgresql://u:pw@h/db'
        rest, later = rest[: nested.start()], redact_url(rest[nested.start():])
    userinfo = "" if parts.user is None else parts.user + ("" if parts.password is None else ":" + MASK) + "@"
    location, mark, query = rest.partition("?")
    if mark:
        query, hash_, fragment = query.partition("#")
        pairs = [pair.partition("=") for pair in query.split("&")]
        query = "&".join(k + eq + (MASK if eq and unquote_plus(k).lower() in SECRET_QUERY_KEYS else v) for k, eq, v in pairs)
        location += mark + query + hash_ + fragment
    return f"{parts.scheme}://{userinfo}{location}{later}"


def url_secrets(url: str) -> list[str]:
    """What of ``url`` must not be shown: its password as written and decoded, and the pieces of it
    (3 characters or more) between ``@ : / ? #``, which a driver that cut the URL elsewhere may echo
    in an error message (``invalid literal for int(): 'w0rd@host:1'``)."""
    parts = url_parts(url)
    if parts is None or not parts.password:
        return []
    found = {parts.password, unquote(parts.password)}
    for text in list(found):
        found.update(piece for piece in re.split(r"[@:/?#]", text) if len(piece) >= 3)
    return sorted(found, key=len, reverse=True)


_URL = re.compile(_SCHEME.pattern + r"\S+")


def redact_text(text: str, secrets: Iterable[str] = ()) -> str:
    """``text`` with every URL in it passed through ``redact_url``, and each of ``secrets`` (e.g.
    ``url_secrets(url)`` of the URL an error came from) shown as ``***``."""
    if not isinstance(text, str):
        return text
    if "://" in text:
        text = _URL.sub(lambda m: redact_url(m.group(0)), text)
    for secret in secrets:
        if secret:
            text = text.replace(secret, MASK)
    return text


def redact_argv(argv: Iterable[str]) -> list[str]:
    """A command line fit to store: URLs redacted, the value of ``--password``-like options masked."""
    out: list[str] = []
    hide_next = False
    for arg in argv:
        arg = str(arg)
        if hide_next:
            out.append(MASK)
            hide_next = False
            continue
        key, eq, _ = arg.partition("=")
        bare = key.lstrip("-").lower().replace("-", "_")
        if key.startswith("--") and bare in SECRET_QUERY_KEYS:
            if eq:
                out.append(f"{key}={MASK}")
            else:
                out.append(arg)
                hide_next = True
            continue
        url = _SCHEME.search(arg)  # one argument is one URL to its end, spaces in a password included
        out.append(arg[: url.start()] + redact_url(arg[url.start():]) if url else arg)
    return out
