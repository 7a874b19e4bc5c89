"""The real captures the tests read: the copies in tests/data are the originals, unmodified."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from conftest import REAL_BVH, SHARED_DATA, VENDORED_DATA

SHA256 = {
    "meredith_walk.bvh": "f81412d16adb128b3ab0bf9c12dc5d847f89490bd2974b87d2c0ca604ee484a4",
    "mixamo_zyx.bvh": "2086d3b1760ebe7c73765e7dbfe4848a9c0509223f732f58ee0e49df9beeb748",
    "mocapbank_zxy.bvh": "c12f37b39d931ee0bc8b081984255587eb8983e1d1a61fa0681ca6d5ea58e348",
}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("name", REAL_BVH)
def test_vendored_copy_is_the_original(name: str) -> None:
    assert _sha256(VENDORED_DATA / name) == SHA256[name]
    if SHARED_DATA.is_dir():  # beside the project: the provided file must be the same bytes
        assert _sha256(SHARED_DATA / name) == SHA256[name]


def test_fixture_serves_every_real_file(shared_data: Path) -> None:
    assert sorted(p.name for p in shared_data.glob("*.bvh")) == sorted(REAL_BVH)
