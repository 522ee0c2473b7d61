"""``refertrack-bench serve`` end to end, briefly: the server survives garbage and disconnects, sessions stay apart."""

import pytest

from lerobot_refertrack.bench.serve import main


@pytest.mark.slow  # a server process, a warm-up and two short scenarios (~1 min)
def test_bench_serve_short_run():
    out = main(["--clients", "3", "--hz", "10", "--seconds", "3", "--image-size", "64", "--port", "8797"])
    for name in ("load", "faults"):
        r = out[name]
        assert r["alive"] and r["isolation_violations"] == 0 and r["errors_good_clients"] == 0
        assert r["handled"] >= 1 and r["handled"] + r["dropped"] <= r["sent"]
    assert out["faults"]["errors_server_total"] > out["load"]["errors_server_total"]  # the garbage was answered
