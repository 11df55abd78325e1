"""The numba backend's numbers hash to the committed values on this CPU target (issue 23, 4b).

tests/kernel_hashes.py says what is hashed and how another machine checks them; ``.ci/run``
runs this suite twice: under the host's best target and under numba's lowest
(``NUMBA_CPU_NAME=generic``) with another BLAS kernel and glibc's non-FMA variants.
"""

from __future__ import annotations

import json
import os

import kernel_hashes
import pytest

from offboard.model.kernel_support import NUMERICS


@pytest.fixture(scope="module")
def computed() -> dict[str, str]:
    return kernel_hashes.compute()


@pytest.mark.parametrize("key", kernel_hashes.KEYS)
def test_kernel_outputs_hash_to_the_committed_value(key: str, computed: dict[str, str]) -> None:
    stored = json.loads(kernel_hashes.HASHES.read_text())
    target = os.environ.get("NUMBA_CPU_NAME") or "host"
    assert computed[key] == stored[key], f"{key} differs under CPU target {target}"


def test_the_committed_hashes_are_of_these_numerics() -> None:
    assert json.loads(kernel_hashes.HASHES.read_text())["numerics"] == NUMERICS
