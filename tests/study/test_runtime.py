from __future__ import annotations

import pandas as pd
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import study.runtime as runtime


def _blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_the_runtime_stage_times_with_blas_on_one_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    if not _blas_threads():
        pytest.skip("numpy's BLAS is not one threadpoolctl sees")
    seen: list[list[int]] = []

    def measure(*args: object) -> pd.DataFrame:
        seen.append(_blas_threads())
        return pd.DataFrame(columns=runtime.COLUMNS)

    monkeypatch.setattr(runtime, "_measure", measure)
    with threadpool_limits(limits=2, user_api="blas"):  # as numpy starts on a 2-core machine
        before = _blas_threads()
        table = runtime.measure_runtime(None, "ckpt", "set.parquet")
        assert _blas_threads() == before  # given back afterwards
    assert list(table.columns) == runtime.COLUMNS
    assert seen == [[1] * len(before)]
    assert "1 BLAS thread" in runtime.machine()
