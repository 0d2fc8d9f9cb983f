"""Policy tests run torch on one thread, as the agent does: on a loaded 2-core machine, OpenMP's
spinning worker threads otherwise stall small ops for seconds. Restored after each test so other
packages' tests keep their own setting."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
