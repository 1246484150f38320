"""One Registrar shared by a thread pool gives results bitwise equal to serial calls (issue 29)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest

import biequi
from conftest import assert_same_result, moved_pairs


@pytest.mark.parametrize("options", [dict(max_points=0, refine_iterations=0), dict()], ids=["model alone", "defaults"])
def test_thread_pool_sharing_one_registrar_matches_serial_calls(tiny_path, golden, options):
    reg = biequi.Registrar(tiny_path, threads=2, **options)
    pairs = moved_pairs(golden, 16)
    serial = [reg.register(x, y) for x, y in pairs]
    with ThreadPoolExecutor(max_workers=8) as pool:
        # Each pair twice, so that the same input also runs concurrently with itself.
        concurrent = list(pool.map(lambda p: reg.register(*p), pairs + pairs))
    for got, want in zip(concurrent, serial + serial):
        assert_same_result(got, want)
