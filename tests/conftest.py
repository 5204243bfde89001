"""Every test leaves the process as it found it: our packages' module-level settings (the
UPPER_CASE names a benchmark or a test may set, such as ``neural.fast.SMALL_PRODUCTS``), torch's
thread count, default dtype and grad mode, and numpy's error handling are restored after each
test, so that no test's outcome depends on which tests ran before it (the default tier runs in
random order: pytest-randomly, its seed in the header)."""

from __future__ import annotations

import sys
from typing import Any, Iterator

import numpy as np
import pytest

#: the packages whose module-level settings are restored
OURS = ("stl", "oracle", "neural", "study", "infra", "benchmarks")


def _settings() -> dict[tuple[str, str], Any]:
    """(module, NAME) -> value for every UPPER_CASE module attribute of our loaded modules."""
    out = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or name.split(".")[0] not in OURS:
            continue
        for attr, value in vars(mod).items():
            if attr.isupper() and not attr.startswith("__"):
                out[name, attr] = value
    return out


@pytest.fixture(autouse=True)
def _restore_process_state() -> Iterator[None]:
    import torch

    settings = _settings()
    threads, dtype, grad, errs = torch.get_num_threads(), torch.get_default_dtype(), torch.is_grad_enabled(), np.geterr()
    yield
    for (name, attr), value in settings.items():
        mod = sys.modules.get(name)
        if mod is not None and vars(mod).get(attr, value) is not value:
            setattr(mod, attr, value)
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    torch.set_default_dtype(dtype)
    torch.set_grad_enabled(grad)
    np.seterr(**errs)
