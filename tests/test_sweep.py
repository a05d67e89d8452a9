"""Sweeps: config validation, resumability after an interruption, a local Dask cluster."""

import json

import pytest

from nsomo_cosim.analysis import sweep as S
from nsomo_cosim.analysis.cli import main


def _cfg(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


GRID = 'observer = "NSOMO"\nmode = "grid"\nt_final = 2.0\n[space]\nk = [10.0, 20.0]\nmu = [0.4, 0.6]\n'


def test_bad_configs_named(tmp_path):
    with pytest.raises(ValueError, match="unknown key"):
        S.load_sweep(_cfg(tmp_path, "bogus = 1\n" + GRID))
    with pytest.raises(ValueError, match="unknown NSOMO parameter 'K'"):
        S.load_sweep(_cfg(tmp_path, 'observer = "NSOMO"\n[space]\nK = [1.0]\n'))
    with pytest.raises(ValueError, match="non-empty list"):
        S.load_sweep(_cfg(tmp_path, 'observer = "NSOMO"\n[space]\nk = []\n'))
    with pytest.raises(ValueError, match=r"\[lo, hi\]"):
        S.load_sweep(_cfg(tmp_path, 'observer = "GM"\nmode = "random"\n[space]\nK = [5.0, 1.0]\n'))
    # values outside a parameter's domain are refused before any point runs, in both modes
    with pytest.raises(ValueError, match=r"mu = 1.5 is outside the parameter's domain: nsomo.mu must lie in"):
        S.load_sweep(_cfg(tmp_path, 'observer = "NSOMO"\nmode = "random"\n[space]\nmu = [0.5, 1.5]\n'))
    with pytest.raises(ValueError, match=r"T = -1.0 is outside the parameter's domain"):
        S.load_sweep(_cfg(tmp_path, 'observer = "SOMO"\n[space]\nT = [-1.0, 5.0]\n'))
    with pytest.raises(ValueError, match="unknown NSOMO parameter 'discretization'"):
        S.load_sweep(_cfg(tmp_path, 'observer = "NSOMO"\n[space]\ndiscretization = [1.0]\n'))


def test_interrupted_sweep_resumes_without_duplicates(tmp_path):
    cfg = S.load_sweep(_cfg(tmp_path, GRID))
    out = tmp_path / "r"
    s1 = S.run_sweep(cfg, out, workers=1, max_points=3, progress=False)  # "interrupted" after 3 of 4
    assert s1["finished"] == 3 and not s1["complete"]
    with open(out / "results.jsonl", "a") as f:
        f.write('{"params": {"k": 20.0, "mu"')  # a line cut by the interruption
    s2 = S.run_sweep(cfg, out, workers=1, progress=False)
    assert s2["finished"] == 4 and s2["complete"]
    keys = [json.dumps(json.loads(line)["params"], sort_keys=True) for line in (out / "results.jsonl").read_text()
            .splitlines() if line.strip().endswith("}")]
    assert len(set(keys)) == 4
    other = S.load_sweep(_cfg(tmp_path, GRID.replace("20.0", "25.0")))
    with pytest.raises(ValueError, match="different sweep config"):
        S.run_sweep(other, out, workers=1, progress=False)
    assert (out / "pareto.png").is_file()


def test_invalid_point_is_recorded_not_fatal(tmp_path):
    """A point only its run can find wrong (GM K = 2000 at 1 kHz: K h = 2, the explicit update unstable) is
    recorded with its reason and the sweep goes on."""
    cfg = S.load_sweep(_cfg(tmp_path, 'observer = "GM"\nt_final = 2.0\n[space]\nK = [2000.0, 7.5]\n'))
    s = S.run_sweep(cfg, tmp_path / "r", workers=1, progress=False)
    assert s["failed"] == 1 and "unstable" in [r for r in
                                               map(json.loads, (tmp_path / "r" / "results.jsonl").read_text()
                                                   .splitlines()) if "error" in r][0]["error"]


def test_local_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
    try:
        cfg = S.load_sweep(_cfg(tmp_path, GRID))
        s = S.run_sweep(cfg, tmp_path / "d", scheduler=cluster.scheduler_address, progress=False)
        assert s["finished"] == 4 and s["best"]["iae_sum"] > 0
    finally:
        cluster.close()


@pytest.mark.slow
def test_unreachable_scheduler_fails_fast(tmp_path, capsys):
    rc = main(["sweep", str(_cfg(tmp_path, GRID)), "--out", str(tmp_path / "x"), "--scheduler",
               "tcp://127.0.0.1:9", "--no-progress"])
    assert rc == 2
    assert "no Dask scheduler at tcp://127.0.0.1:9" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("reply", [None, b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\nok"])
def test_a_port_that_is_no_scheduler_fails_within_the_bound(reply):
    """A silent listener, and one that answers HTTP (a Dask dashboard): both used to hang or ask for exabytes."""
    import socket
    import threading
    import time

    from nsomo_cosim.analysis.sweep import _connect

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    conns = []

    def serve():
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            conns.append(c)
            if reply:
                c.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    t0 = time.perf_counter()
    with pytest.raises(ConnectionError, match="127.0.0.1"):
        _connect(f"tcp://127.0.0.1:{srv.getsockname()[1]}", timeout=1.0)
    assert time.perf_counter() - t0 < 5.0
    srv.close()
    for c in conns:
        c.close()


KILLED_SWEEP = """
import sys
from nsomo_cosim.analysis.cli import main
sys.exit(main(["sweep", sys.argv[1], "--out", sys.argv[2], "--workers", "2", "--no-progress"]))
"""


@pytest.mark.slow
def test_pool_workers_die_with_a_killed_sweep(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    import psutil

    cfg = _cfg(tmp_path, GRID.replace("t_final = 2.0", "t_final = 20.0").replace("[10.0, 20.0]", "[10.0, 20.0, 30.0]"))
    p = subprocess.Popen([sys.executable, "-c", KILLED_SWEEP, str(cfg), str(tmp_path / "k")])
    proc = psutil.Process(p.pid)
    deadline = time.time() + 60
    while time.time() < deadline and len(proc.children()) < 2:
        time.sleep(0.2)
    kids = proc.children(recursive=True)
    assert len(kids) >= 2, "the pool did not start"
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=10)
    gone, alive = psutil.wait_procs(kids, timeout=10)
    assert not alive, f"workers outlived their killed parent: {[k.pid for k in alive]}"


@pytest.mark.slow
def test_cli_seeds_100_batch(tmp_path):
    assert main(["run", "paper-2dof", "--out", str(tmp_path / "s"), "--seeds", "100", "--t-final", "2",
                 "--no-progress"]) == 0
    m = json.loads((tmp_path / "s" / "metrics.json").read_text())
    assert len(m["config"]["seeds_used"]) == 100 and "iae_std" in m["NSOMO"]
