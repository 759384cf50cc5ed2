"""Shared pytest setup."""

import os
import socket
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One intra-op thread: on 2-core machines torch's default pool makes small networks ~10x slower."""
    torch.set_num_threads(1)
    yield


#: Set to 1 (``.ci/run`` does) to make an unavailable PostgreSQL server a test failure instead of a skip.
REQUIRE_POSTGRES_ENV = "SB3_HCMIX_REQUIRE_POSTGRES"
_POSTGRES_URL_FILE = Path(__file__).resolve().parents[1] / ".ci" / "postgres_url"


@pytest.fixture
def postgres_url() -> str:
    """URL of a reachable PostgreSQL server: ``SB3_HCMIX_POSTGRES_URL``, or the one ``.ci/postgres.sh`` started
    (it writes ``.ci/postgres_url``). Without one the test is skipped, except under ``SB3_HCMIX_REQUIRE_POSTGRES=1``
    (CI), where it fails: CI must not silently skip the multi-machine storage tests."""
    url = os.environ.get("SB3_HCMIX_POSTGRES_URL", "").strip()
    if not url and _POSTGRES_URL_FILE.is_file():
        url = _POSTGRES_URL_FILE.read_text().strip()
    problem = None
    if not url:
        problem = "no PostgreSQL server: set SB3_HCMIX_POSTGRES_URL or run .ci/postgres.sh (writes .ci/postgres_url)"
    else:
        parts = urlsplit(url)
        try:
            socket.create_connection((parts.hostname or "localhost", parts.port or 5432), timeout=3).close()
        except OSError as exc:  # e.g. a .ci/postgres_url left behind by a server that has since stopped
            problem = f"PostgreSQL at {parts.hostname}:{parts.port or 5432} is not reachable ({exc})"
    if problem is not None:
        if os.environ.get(REQUIRE_POSTGRES_ENV, "").strip() == "1":
            pytest.fail(f"{problem}, and {REQUIRE_POSTGRES_ENV}=1")
        pytest.skip(problem)
    return url


#: Set to 1 (``.ci/run`` does) to make an unreachable Ray cluster a test failure instead of a skip.
REQUIRE_RAY_ENV = "SB3_HCMIX_REQUIRE_RAY"
_RAY_ADDRESS_FILE = Path(__file__).resolve().parents[1] / ".ci" / "ray_address"
_RAY_TOKEN_FILE = Path(__file__).resolve().parents[1] / ".ci" / "ray_auth_token"


@pytest.fixture
def ray_cluster() -> tuple[str, dict[str, str]]:
    """(address, environment for a driver process) of a reachable Ray cluster: ``SB3_HCMIX_RAY_ADDRESS`` (with Ray's
    own token variables, if it needs one), or the one ``.ci/ray.sh`` started (``.ci/ray_address``, its token in
    ``.ci/ray_auth_token``). Without one the test is skipped, except under ``SB3_HCMIX_REQUIRE_RAY=1`` (CI), where it
    fails: CI must not silently skip the cluster test."""
    env = dict(os.environ)
    address = os.environ.get("SB3_HCMIX_RAY_ADDRESS", "").strip()
    if not address and _RAY_ADDRESS_FILE.is_file():
        address = _RAY_ADDRESS_FILE.read_text().strip()
        if _RAY_TOKEN_FILE.is_file():
            env.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(_RAY_TOKEN_FILE))
    problem = None
    try:
        import ray  # noqa: F401
    except ModuleNotFoundError:
        problem = "Ray is not installed (pip install 'sb3-hcmix[cluster]')"
    if problem is None and not address:
        problem = "no Ray cluster: set SB3_HCMIX_RAY_ADDRESS or run .ci/ray.sh start (writes .ci/ray_address)"
    if problem is None:
        host, _, port = address.rpartition(":")
        try:
            socket.create_connection((host, int(port)), timeout=3).close()
        except (OSError, ValueError) as exc:  # e.g. a .ci/ray_address left behind by a cluster that has stopped
            problem = f"Ray cluster at {address} is not reachable ({exc})"
    if problem is not None:
        if os.environ.get(REQUIRE_RAY_ENV, "").strip() == "1":
            pytest.fail(f"{problem}, and {REQUIRE_RAY_ENV}=1")
        pytest.skip(problem)
    return address, env
