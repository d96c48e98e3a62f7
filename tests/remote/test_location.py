"""STORE arguments as paths or URLs, zarr stores over S3, and conditional creates, against moto."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zarr
import zarr.storage

from depthkit.errors import InputError
from depthkit.store import FRAME_CODEC
from depthkit.store.blocks import read_encoded_block, write_block
from depthkit.store.location import (
    Backend,
    Location,
    create_exclusive,
    obstore_config,
    parse_location,
    parse_storage_options,
    zarr_store,
)
from tests.s3server import S3Server


# -- options and locations ----------------------------------------------------------------
def test_storage_options_are_typed_and_nested() -> None:
    opts = parse_storage_options(
        [
            "endpoint_url=http://127.0.0.1:9000",
            "anon=false",
            "use_ssl=True",
            "max_concurrency=8",
            "timeout=2.5",
            "token=none",
            "client_kwargs.region_name=eu-west-1",
            'config_kwargs={"retries": {"max_attempts": 3}}',
            "key=a=b",  # only the first '=' splits
        ]
    )
    assert opts == {
        "endpoint_url": "http://127.0.0.1:9000",
        "anon": False,
        "use_ssl": True,
        "max_concurrency": 8,
        "timeout": 2.5,
        "token": None,
        "client_kwargs": {"region_name": "eu-west-1"},
        "config_kwargs": {"retries": {"max_attempts": 3}},
        "key": "a=b",
    }


def test_storage_options_later_pairs_win_and_base_is_kept() -> None:
    base = {"client_kwargs": {"verify": False}}
    opts = parse_storage_options(["anon=true", "anon=no", "client_kwargs.region_name=x"], base)
    assert opts == {"anon": False, "client_kwargs": {"verify": False, "region_name": "x"}}
    assert base == {"client_kwargs": {"verify": False}}  # not modified


@pytest.mark.parametrize("pair", ["endpoint_url", "=x", "a..b=1", "config={broken", ""])
def test_bad_storage_option_is_one_line_input_error(pair: str) -> None:
    with pytest.raises(InputError, match="--storage-option"):
        parse_storage_options([pair])


def test_storage_option_cannot_nest_under_a_plain_value() -> None:
    with pytest.raises(InputError, match="already set"):
        parse_storage_options(["client_kwargs=1", "client_kwargs.region_name=x"])


def test_locations(tmp_path: Path) -> None:
    local = parse_location(tmp_path / "run.zarr")
    assert local.is_local and local.local_path == tmp_path / "run.zarr"
    assert parse_location(f"file://{tmp_path}/run.zarr").local_path == tmp_path / "run.zarr"
    s3 = parse_location("s3://bucket/runs/a.zarr/", {"anon": True})
    assert (s3.protocol, s3.url, s3.is_s3, s3.is_local) == ("s3", "s3://bucket/runs/a.zarr", True, False)
    assert s3.child("shards/x").url == "s3://bucket/runs/a.zarr/shards/x"
    assert s3.child("shards/x").storage_options == {"anon": True}
    assert parse_location(s3, {"key": "k"}).storage_options == {"anon": True, "key": "k"}
    assert parse_location("memory://m/a.zarr").protocol == "memory"


@pytest.mark.parametrize(
    ("store", "match"),
    [("", "empty"), ("s3:///key", "no bucket"), ("nosuchproto://x/y", "cannot open nosuchproto"), ("a b://x", "not a")],
)
def test_bad_locations(store: str, match: str) -> None:
    with pytest.raises(InputError, match=match):
        parse_location(store)


def test_obstore_config_maps_s3fs_names() -> None:
    config, client = obstore_config(
        {
            "endpoint_url": "http://127.0.0.1:9000",
            "key": "k",
            "secret": "s",
            "anon": False,
            "client_kwargs": {"region_name": "eu-west-1"},
            "use_ssl": False,
            "virtual_hosted_style_request": False,
        }
    )
    assert config == {
        "endpoint": "http://127.0.0.1:9000",
        "access_key_id": "k",
        "secret_access_key": "s",
        "skip_signature": False,
        "region": "eu-west-1",
        "virtual_hosted_style_request": False,
    }
    assert client == {"allow_http": True}


def test_local_and_memory_stores(tmp_path: Path) -> None:
    assert isinstance(zarr_store(tmp_path / "a.zarr"), zarr.storage.LocalStore)
    assert isinstance(zarr_store("memory://depthkit-test/a.zarr"), zarr.storage.FsspecStore)


# -- zarr over S3 ---------------------------------------------------------------------------
def _depth(n: int, h: int = 12, w: int = 16) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 5000, (n, h, w), dtype=np.uint16)


@pytest.mark.parametrize(("writer", "reader"), [("fsspec", "obstore"), ("obstore", "fsspec")])
def test_depth_shards_round_trip_between_backends(s3: S3Server, writer: Backend, reader: Backend) -> None:
    url = s3.fresh()
    frames = _depth(70)
    w = zarr_store(url, backend=writer, storage_options=s3.storage_options)
    arr = zarr.create_array(
        w, name="shards/a/depth", shape=frames.shape, chunks=(1, 12, 16), shards=(64, 12, 16),
        dtype="uint16", compressors=FRAME_CODEC, fill_value=0,
    )  # fmt: skip
    write_block(arr, 0, frames[:64])
    write_block(arr, 1, frames[64:])
    r = zarr_store(url, backend=reader, read_only=True, storage_options=s3.storage_options)
    back = zarr.open_array(r, path="shards/a/depth", mode="r")
    assert np.array_equal(read_encoded_block(back, 0).decode_all(), frames[:64])
    assert np.array_equal(read_encoded_block(back, 1).decode_all(), frames[64:])
    assert np.array_equal(back[:], frames)


def test_default_backend_for_s3_is_obstore(s3: S3Server) -> None:
    store = zarr_store(s3.fresh(), storage_options=s3.storage_options)
    assert isinstance(store, zarr.storage.ObjectStore)


# -- conditional create ----------------------------------------------------------------------
def test_moto_honours_if_none_match(s3: S3Server) -> None:
    """The server itself refuses the second create (412), not a check in the client."""
    import boto3
    from botocore.exceptions import ClientError

    client = boto3.client(
        "s3", endpoint_url=s3.endpoint, aws_access_key_id="testing", aws_secret_access_key="testing",
        region_name="us-east-1",
    )  # fmt: skip
    client.put_object(Bucket=s3.bucket, Key="inm/marker", Body=b"1", IfNoneMatch="*")
    with pytest.raises(ClientError) as info:
        client.put_object(Bucket=s3.bucket, Key="inm/marker", Body=b"2", IfNoneMatch="*")
    assert info.value.response["ResponseMetadata"]["HTTPStatusCode"] == 412
    assert client.get_object(Bucket=s3.bucket, Key="inm/marker")["Body"].read() == b"1"


def _targets(s3: S3Server, tmp_path: Path) -> dict[str, tuple[Any, str, Any]]:
    """name -> (target, key, reader of the key's bytes)."""
    import s3fs

    url = s3.fresh("exclusive")
    obs = zarr_store(url, backend="obstore", storage_options=s3.storage_options)
    fss = zarr_store(url, backend="fsspec", storage_options=s3.storage_options)
    fs = s3fs.S3FileSystem(**s3.storage_options, skip_instance_cache=True)
    plain = f"{url.removeprefix('s3://')}/plain"
    local = zarr.storage.LocalStore(tmp_path / "local.zarr")
    memory = zarr.storage.MemoryStore()
    fs_memory = zarr_store(f"memory://{url.removeprefix('s3://')}")

    def get(store: Any, key: str) -> bytes:
        from zarr.core.buffer import default_buffer_prototype
        from zarr.core.sync import sync

        buf = sync(store.get(key, prototype=default_buffer_prototype()))
        return bytes(buf.to_bytes())

    return {
        "obstore": (obs, "shards/a/zarr.json", lambda k: get(obs, k)),
        "fsspec": (fss, "shards/b/zarr.json", lambda k: get(fss, k)),
        "s3fs": (fs, f"{plain}/zarr.json", lambda k: fs.cat_file(k)),
        "local": (local, "shards/a/zarr.json", lambda k: get(local, k)),
        "memory": (memory, "shards/a/zarr.json", lambda k: get(memory, k)),
        "fsspec-memory": (fs_memory, "shards/a/zarr.json", lambda k: get(fs_memory, k)),
    }


@pytest.mark.parametrize("name", ["obstore", "fsspec", "s3fs", "local", "memory", "fsspec-memory"])
def test_second_writer_loses(s3: S3Server, tmp_path: Path, name: str) -> None:
    target, key, read = _targets(s3, tmp_path)[name]
    assert create_exclusive(target, key, b'{"complete": true, "writer": 1}') is True
    assert create_exclusive(target, key, b'{"complete": true, "writer": 2}') is False
    assert read(key) == b'{"complete": true, "writer": 1}'


# Not over moto: its server checks If-None-Match and then stores, unlocked, so two creates
# racing in its request threads can both succeed (S3 itself decides atomically). The
# sequential test above is what moto can show for S3.
@pytest.mark.parametrize("name", ["local", "memory"])
def test_of_racing_writers_exactly_one_wins(s3: S3Server, tmp_path: Path, name: str) -> None:
    target, key, read = _targets(s3, tmp_path)[name]
    key = key.replace("zarr.json", "race.json")
    with ThreadPoolExecutor(8) as pool:
        won = list(pool.map(lambda i: create_exclusive(target, key, f"writer {i}".encode()), range(8)))
    assert won.count(True) == 1
    assert read(key) == f"writer {won.index(True)}".encode()


def test_read_only_store_refuses(s3: S3Server) -> None:
    store = zarr_store(s3.fresh(), backend="obstore", read_only=True, storage_options=s3.storage_options)
    with pytest.raises(ValueError, match="read-only"):
        create_exclusive(store, "x", b"1")


def test_location_is_not_a_target() -> None:
    with pytest.raises(ValueError, match="exclusively"):
        create_exclusive(Location("s3://b/k", "s3"), "x", b"1")


def test_obstore_uses_credentials_from_an_aws_profile(
    s3: S3Server, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """obstore alone ignores ~/.aws; the store borrows boto's chain, so a profile file works."""
    from depthkit.store.location import _boto_credentials

    (tmp_path / "credentials").write_text("[ci]\naws_access_key_id = profilekey\naws_secret_access_key = s\n")
    (tmp_path / "config").write_text("[profile ci]\nregion = eu-central-1\n")
    for var in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_SESSION_TOKEN", "AWS_REGION", "AWS_DEFAULT_REGION"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(tmp_path / "credentials"))
    monkeypatch.setenv("AWS_CONFIG_FILE", str(tmp_path / "config"))
    monkeypatch.setenv("AWS_PROFILE", "ci")
    provider, region = _boto_credentials()
    assert provider is not None and region == "eu-central-1"
    url = s3.fresh()
    store = zarr_store(url, backend="obstore", storage_options={"endpoint_url": s3.endpoint})
    zarr.create_array(store, name="a", shape=(3,), dtype="uint8")[:] = [1, 2, 3]
    assert np.asarray(zarr.open_array(store, path="a", mode="r")[:]).tolist() == [1, 2, 3]
