"""A real S3-protocol server on loopback for tests: moto's, in a thread of the test process.

Object-store code is tested against the wire protocol (signed requests, conditional
puts, ranged reads), not against an in-process fake of the client library.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

__all__ = ["S3Server", "running_s3"]

REGION = "us-east-1"


@dataclass(frozen=True)
class S3Server:
    endpoint: str  # http://127.0.0.1:PORT
    bucket: str
    storage_options: dict[str, Any] = field(default_factory=dict)  # s3fs-style, as `--storage-option` gives

    def url(self, key: str = "") -> str:
        """``s3://BUCKET/KEY`` (a fresh key per caller keeps tests apart)."""
        return f"s3://{self.bucket}/{key}" if key else f"s3://{self.bucket}"

    def fresh(self, stem: str = "store") -> str:
        return self.url(f"{stem}-{uuid.uuid4().hex[:8]}.zarr")


@contextmanager
def running_s3(bucket: str = "depthkit-test") -> Iterator[S3Server]:
    """Start moto's S3 server on 127.0.0.1 on a free port, create `bucket`, stop it at the end."""
    import boto3
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)  # port 0: the OS picks a free one
    server.start()
    try:
        host, port = server.get_host_and_port()
        endpoint = f"http://{host}:{port}"
        options: dict[str, Any] = {
            "endpoint_url": endpoint,
            "key": "testing",
            "secret": "testing",
            "client_kwargs": {"region_name": REGION},
        }
        boto3.client(
            "s3",
            endpoint_url=endpoint,
            aws_access_key_id="testing",
            aws_secret_access_key="testing",
            region_name=REGION,
        ).create_bucket(Bucket=bucket)
        yield S3Server(endpoint, bucket, options)
    finally:
        server.stop()
