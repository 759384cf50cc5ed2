"""Optuna storages: an embedded file by default, any database URL to share a study across machines."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import re
import warnings
from collections.abc import Callable
from pathlib import Path

import optuna

_URL_SCHEMES = ("sqlite", "postgresql", "postgres", "mysql", "mariadb", "oracle", "mssql")
#: SQLAlchemy drivers tried, in order, for a URL without an explicit ``+driver`` (module, driver name).
_DRIVERS = {
    "postgresql": (("psycopg", "psycopg"), ("psycopg2", "psycopg2"), ("pg8000", "pg8000")),
    "mysql": (("MySQLdb", "mysqldb"), ("pymysql", "pymysql"), ("mysql.connector", "mysqlconnector")),
}
_EXTRAS = {"postgresql": "pip install 'sb3-hcmix[postgres]' (psycopg 3)", "mysql": "pip install pymysql"}


def resolve_storage(
    storage: str | os.PathLike[str] | None,
    default_path: str | os.PathLike[str],
    *,
    heartbeat_interval: int = 30,
    grace_period: int = 120,
):
    """Turn a ``--storage`` argument into an Optuna storage.

    - ``None``: an Optuna journal file at ``default_path`` (embedded, safe for several processes on one machine:
      the journal is append-only with file locks, so an interrupted worker never corrupts finished trials);
    - a path ending in ``.log``/``.journal``/``.jsonl``: a journal file there;
    - a path ending in ``.db``/``.sqlite``/``.sqlite3``: SQLite there (``sqlite:///...``);
    - a database URL (``postgresql://…``, ``mysql://…``, ``sqlite:///…``): an RDB storage, the multi-machine option.
      Without an explicit driver (``postgresql+psycopg://``) the first installed one is used (psycopg 3, then
      psycopg2, pg8000; for MySQL mysqlclient, PyMySQL, mysql-connector). ``postgres://`` means ``postgresql://``.

    RDB storages get Optuna's heartbeat (``heartbeat_interval``, ``grace_period`` seconds): a trial whose worker was
    killed (or whose machine was lost) is marked FAIL by the next worker and queued again (:func:`retry_stale_trial`)
    instead of staying RUNNING forever. Optuna's journal storage has no trial heartbeat (its file backend's
    ``grace_period`` is about stale *lock files*, which it handles itself); on a journal, dead workers of the same
    machine are recognised by their pid (:func:`tuning.workers.fail_stale_trials`).

    Raises:
        ValueError: for an unsupported URL scheme, a missing database driver, an unreachable database, an empty
            string or a path with an unknown suffix.
    """
    if storage is None:
        return _journal(Path(default_path))
    text = os.fspath(storage)
    if not text.strip():
        raise ValueError("storage must be a database URL or a file path, got an empty string")
    if "://" in text:
        url = _with_driver(text)
        try:
            return _rdb(url, heartbeat_interval, grace_period)
        except Exception as exc:  # sqlalchemy's OperationalError, ArgumentError, ...
            detail = scrub(f"{type(exc).__name__}: {_first_line(exc)}", text)
            raise ValueError(f"cannot open storage {redact(text)}: {detail}") from None  # the cause may quote it
    path = Path(text)
    if path.suffix in (".db", ".sqlite", ".sqlite3"):
        _check_own_file(path, "an SQLite database", lambda head: head.startswith(b"SQLite format 3\x00"))
        path.parent.mkdir(parents=True, exist_ok=True)
        return _rdb(f"sqlite:///{path.resolve()}", heartbeat_interval, grace_period)
    if path.suffix in (".log", ".journal", ".jsonl"):
        return _journal(path)
    raise ValueError(
        f"storage must be a database URL or a path ending in .db/.sqlite (SQLite) or .log/.journal (journal file), "
        f"got {text!r}"
    )


def describe_storage(storage: str | os.PathLike[str] | None, default_path: str | os.PathLike[str]) -> str:
    """A human-readable name of the storage (passwords redacted)."""
    if storage is None:
        return f"journal file {Path(default_path)}"
    text = os.fspath(storage)
    return redact(text) if "://" in text else f"file {text}"


#: Query parameters of a database URL that hold secrets (``?password=``, libpq's ``sslpassword``, tokens).
_SECRET_QUERY_RE = re.compile(r"pass|pwd|secret|token|key", re.IGNORECASE)


def parse_url(text: str):
    """A database URL as SQLAlchemy's ``URL``; a raw ``@`` or ``/`` in the password is taken as part of it.

    The credentials end at the *last* ``@`` before the query (SQLAlchemy splits at the first one, so
    ``u:p@ss@host`` would give the password ``p`` and the host ``ss@host``); they are percent-encoded before parsing.

    Raises:
        ValueError: if ``text`` cannot be parsed as a URL.
    """
    from urllib.parse import quote, unquote

    from sqlalchemy.engine import make_url

    head, sep, rest = text.partition("://")
    if not sep:
        raise ValueError("not a URL (no ://)")
    location, qsep, query = rest.partition("?")
    if "@" in location:
        userinfo, host = location.rsplit("@", 1)
        user, colon, password = userinfo.partition(":")
        userinfo = quote(unquote(user), safe="") + (":" + quote(unquote(password), safe="") if colon else "")
        location = f"{userinfo}@{host}"
    try:
        return make_url(f"{head}://{location}{qsep}{query}")
    except Exception as exc:  # sqlalchemy's ArgumentError quotes the whole URL: never pass it on
        raise ValueError(f"cannot parse the URL ({type(exc).__name__})") from None


def redact(url: str) -> str:
    """A storage argument fit for messages, logs and files: the password and secret query parameters -> ``***``.

    ``postgresql://u:S3/cr3t@h/db?sslpassword=x`` -> ``postgresql://u:***@h/db?sslpassword=***``. A path is returned
    unchanged; a URL that cannot be parsed keeps only its scheme.
    """
    text = os.fspath(url)
    if "://" not in text:
        return text
    try:
        parsed = parse_url(text)
    except ValueError:
        return text.split("://", 1)[0] + "://***"
    query = {k: ("***" if _SECRET_QUERY_RE.search(k) else v) for k, v in parsed.query.items()}
    return parsed.set(query=query).render_as_string(hide_password=True).replace("%2A%2A%2A", "***")


def scrub(message: str, url: str) -> str:
    """``message`` with ``url`` and every secret in it (raw or percent-encoded) replaced by their redacted form."""
    from urllib.parse import quote

    out = message.replace(url, redact(url))
    secrets: list[str] = []
    with contextlib.suppress(ValueError):
        parsed = parse_url(url)
        secrets += [parsed.password] if parsed.password else []
        for k, v in parsed.query.items():
            if _SECRET_QUERY_RE.search(k):
                secrets += [v] if isinstance(v, str) else list(v)
    for secret in sorted({s for s in secrets if s}, key=len, reverse=True):
        out = out.replace(secret, "***").replace(quote(secret, safe=""), "***")
    return out


def with_password_from_env(storage: str | None, variable: str | None) -> str | None:
    """``--storage URL --storage-env VAR``: the URL with the password read from environment variable ``VAR``.

    A password on the command line is visible to every user of the machine (``ps``); from the environment it is
    not. ``variable=None`` returns ``storage`` unchanged (PostgreSQL's drivers also read ``PGPASSWORD`` themselves).

    Raises:
        ValueError: if ``VAR`` is unset or empty, ``storage`` is not a database URL, or already holds a password.
    """
    if variable is None:
        return storage
    if not variable or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", variable):
        raise ValueError(f"--storage-env must name an environment variable, got {variable!r}")
    if storage is None or "://" not in os.fspath(storage):
        raise ValueError(f"--storage-env {variable} needs a database URL in --storage, got {storage!r}")
    password = os.environ.get(variable)
    if not password:
        raise ValueError(f"--storage-env: environment variable {variable} is not set (or empty)")
    parsed = parse_url(os.fspath(storage))
    if parsed.password:
        raise ValueError(f"--storage {redact(storage)} already holds a password; give it either in the URL or "
                         f"through --storage-env {variable}, not both")
    return parsed.set(password=password).render_as_string(hide_password=False)


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [""])[0]


def _with_driver(url: str) -> str:
    if "@" in url.split("://", 1)[1].partition("?")[0]:
        # credentials: re-encoded, so that a raw "@" or "/" in the password reaches the driver intact
        url = parse_url(url).render_as_string(hide_password=False)
    head, rest = url.split("://", 1)
    scheme, _, driver = head.partition("+")
    scheme = scheme.lower()
    if scheme not in _URL_SCHEMES:
        raise ValueError(f"storage URL scheme must be one of {list(_URL_SCHEMES)}, got {scheme!r} in {redact(url)!r}")
    if scheme == "postgres":
        scheme = "postgresql"
    if scheme == "mariadb" and not driver:
        scheme = "mysql"
    if driver or scheme not in _DRIVERS:
        return f"{scheme}{'+' + driver if driver else ''}://{rest}"
    for module, name in _DRIVERS[scheme]:
        if importlib.util.find_spec(module.split(".")[0]) is not None:
            return f"{scheme}+{name}://{rest}"
    raise ValueError(
        f"no database driver for {scheme}:// URLs is installed (tried {[m for m, _ in _DRIVERS[scheme]]}); "
        f"{_EXTRAS[scheme]}"
    )


#: A trial whose worker died is run again with the same hyperparameters at most this many times.
TRIAL_RETRIES = 3
#: Attributes of the worker that ran a trial: not copied to its retry (another worker runs that one).
_WORKER_ATTRS = ("host", "pid", "interrupted", "fail_reason", "surplus")


def retry_stale_trial(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    """Queue a trial whose worker died again, with the same hyperparameters (a WAITING trial, picked up first).

    Optuna's ``RetryHeartbeatStaleTrialCallback`` (``RetryFailedTrialCallback`` before Optuna 4.9), without the
    dead worker's attributes; an RDB storage calls it for every trial its heartbeat declares stale, and
    :func:`tuning.workers.fail_stale_trials` for trials of dead worker processes of this machine.
    """
    import copy

    retry = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None) or \
        optuna.storages.RetryFailedTrialCallback
    clean = copy.copy(trial)
    clean.user_attrs = {k: v for k, v in trial.user_attrs.items() if k not in _WORKER_ATTRS}
    with warnings.catch_warnings():  # "experimental" since Optuna 2.8
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        retry(max_retry=TRIAL_RETRIES)(study, clean)


def _rdb(url: str, heartbeat_interval: int, grace_period: int) -> optuna.storages.RDBStorage:
    """An RDB storage with Optuna's heartbeat: a RUNNING trial silent for ``grace_period`` s is failed (by the next
    worker that starts a trial) and retried (:func:`retry_stale_trial`)."""
    import inspect

    params = inspect.signature(optuna.storages.RDBStorage).parameters
    # the callback's keyword was renamed in Optuna 4.9 (failed_trial_callback is deprecated there)
    callback = "heartbeat_stale_trial_callback" if "heartbeat_stale_trial_callback" in params else \
        "failed_trial_callback"
    with warnings.catch_warnings():  # heartbeat is "experimental" since Optuna 2.9; we rely on it knowingly
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RDBStorage(url, heartbeat_interval=heartbeat_interval, grace_period=grace_period,
                                          **{callback: retry_stale_trial})


def _is_journal_head(head: bytes) -> bool:
    import json

    try:
        first = json.loads(head.split(b"\n", 1)[0])
    except ValueError:
        return False
    return isinstance(first, dict) and "op_code" in first


def _check_own_file(path: Path, kind: str, looks_right: Callable[[bytes], bool]) -> None:
    """Refuse (``ValueError``) a non-empty existing file that is not ``kind``: Optuna would append to a user's file."""
    if not path.is_file() or path.stat().st_size == 0:
        if path.exists() and not path.is_file():
            raise ValueError(f"storage path {str(path)!r} exists and is not a file")
        return
    with open(path, "rb") as fh:
        head = fh.read(65536)
    if not looks_right(head):
        raise ValueError(f"storage file {str(path)!r} exists and is not {kind}; it is left untouched: choose "
                         "another path")


def _journal(path: Path):
    _check_own_file(path, "an Optuna journal", _is_journal_head)
    path.parent.mkdir(parents=True, exist_ok=True)
    backend = optuna.storages.journal.JournalFileBackend(str(path))
    return optuna.storages.JournalStorage(backend)
