"""Files from elsewhere and text for a person: nothing read executes code, nothing written leaks a secret.

- ``load_tensors``: every ``.pt`` file tunekit reads (checkpoints, observation fits, transfer mappings,
  inverse models, surrogates) goes through ``torch.load(weights_only=True)``: tensors, plain containers
  and the tensordict types (allowlisted by tensordict itself), never an arbitrary pickled callable.
- ``confined``: a path named inside a folder (``checkpoints/LATEST``, a recipe ``name``) stays inside it.
- ``redact_url`` / ``redact_argv`` / ``redact_text``: a storage URL's password is shown as ``***`` in
  ``run.json``, messages, logs and plots.
- ``check_slug``: run and study names are one path component of safe characters.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

from tunekit.errors import TunekitError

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


def redact_url(url: str) -> str:
    """``url`` with its password (``user:pw@``) and secret query values (``?password=``) shown as ``***``.

    Text that is not a URL comes back unchanged.
    """
    if not isinstance(url, str) or "://" not in url:
        return url
    try:
        parts = urlsplit(url)
    except ValueError:
        return re.sub(r"(://[^/@:]*:)[^/]*@", rf"\1{MASK}@", url)
    netloc = parts.netloc
    if "@" in netloc:
        userinfo, _, host = netloc.rpartition("@")
        if ":" in userinfo:
            userinfo = userinfo.split(":", 1)[0] + ":" + MASK
        netloc = f"{userinfo}@{host}"
    query = parts.query
    if query:
        pairs = parse_qsl(query, keep_blank_values=True)
        if any(k.lower() in SECRET_QUERY_KEYS for k, _ in pairs):
            query = urlencode([(k, MASK if k.lower() in SECRET_QUERY_KEYS else v) for k, v in pairs], safe="*")
    if (netloc, query) == (parts.netloc, parts.query):
        return url  # nothing secret; urlunsplit would also rewrite 'sqlite:///x' as 'sqlite:/x'
    return urlunsplit((parts.scheme, netloc, parts.path, query, parts.fragment))


_URL = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*://\S+")


def redact_text(text: str) -> str:
    """``text`` with every URL in it passed through ``redact_url``."""
    if not isinstance(text, str) or "://" not in text:
        return text
    return _URL.sub(lambda m: redact_url(m.group(0)), text)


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
        out.append(redact_text(arg))
    return out
