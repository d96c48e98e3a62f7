from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.s3server import S3Server, running_s3


@pytest.fixture(scope="session")
def s3() -> Iterator[S3Server]:
    """moto's S3 server on loopback for the whole session, one bucket made."""
    with running_s3() as server:
        yield server
